"""Object Reaching held to the real CausalWorld: data/reference/causalworld_target.npz is a recording of
CausalWorld 1.2 running OCRL's target task (benchmarks/record_causalworld.py, in a side venv); these tests run
our scene on its commands, states and layouts (benchmarks/compare_causalworld.py prints the same numbers)."""
import os
import sys

import numpy as np
import pytest

import minizero.envs as E

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import compare_causalworld as C  # noqa: E402


@pytest.fixture(scope="module")
def ref():
    return C.load_reference(os.path.join(ROOT, C.REFERENCE))


@pytest.fixture(scope="module")
def env():
    env = E.ObjectReachingEnv()
    yield env
    env.close()


def test_the_recording_is_what_its_readme_says(ref):
    assert ref["held_frames"].shape == (24, 13, 64, 64, 3) and ref["full_frame"].shape == (240, 320, 3)
    assert ref["random_lengths"].shape == (200,) and ref["vel_joint_positions"].shape == (6000, 3)
    assert ref["step_joint_positions"].shape == (6, 61, 3)
    np.testing.assert_allclose(ref["held_cube_positions"][..., 2], E.CUBE_Z, atol=1e-6)
    np.testing.assert_allclose(ref["held_joint_positions"][:, 0], np.tile(E.JOINTS_RAISED, (24, 1)), atol=1e-6)


def test_forward_kinematics_gives_causalworld_s_fingertip(ref):
    q, tip = ref["held_joint_positions"].reshape(-1, 3), ref["held_tip_positions"].reshape(-1, 3)
    ok = ~np.isnan(q).any(1)
    ours = np.array([E.fingertip_position(x) for x in q[ok]])
    np.testing.assert_allclose(ours, tip[ok], atol=1e-5)                 # float32 recording


def test_frames_at_recorded_states_are_causalworld_s(env, ref):
    """Same joints and cubes: OCRL's path (320x240, then PIL bilinear) reproduces CausalWorld's frame to the
    pixel; our cheaper composited path stays within 3 grey levels of it."""
    ours, ocrl, theirs = C.frames_at_recorded_states(env, ref, episodes=range(0, 24, 4))
    assert np.abs(ocrl.astype(float) - theirs).mean() < 0.05
    mad = np.abs(ours.astype(float) - theirs).mean((1, 2, 3))
    assert mad.max() < 3.0
    assert C.histogram_intersection(ours, theirs) > 0.97


def test_colour_make_up_matches_causalworld_s(ref):
    frames = ref["held_frames"][np.arange(13)[None, :] * 5 <= ref["held_lengths"][:, None]]
    assert C.histogram_intersection(C.random_frames(200), frames) >= 0.7
    # and the measure can fail: a frame of another look (the table painted grey) scores far lower
    grey = frames.copy()
    grey[..., :] = grey.mean(-1, keepdims=True).astype(np.uint8)
    assert C.histogram_intersection(grey, frames) < 0.7


def test_replaying_causalworld_s_commands_follows_its_finger(env, ref):
    """From the same pose and layout, CausalWorld's recorded commands move our finger as they moved its finger;
    the few steps off by more than 10 mm follow a contact (with a fixed finger or the wall), where small
    differences grow."""
    rep = C.replay(env, ref)
    assert np.mean(rep["tip_error"] < 0.01) >= 0.8
    assert np.median(rep["joint_error"]) < 0.01
    assert np.sum(rep["ends"] == rep["recorded_ends"]) >= 20                     # of 24 episodes


def test_finger_speed_is_causalworld_s(env, ref):
    cw = np.median(C.peak_speeds(ref["held_joint_velocities"], ref["held_lengths"]))
    ours = np.median(C.peak_speeds(C.replay_speeds(env, ref), ref["held_lengths"]))
    assert 7.0 < cw < 12.0 and abs(ours - cw) < 1.0


def test_full_range_steps_match_causalworld_s(env, ref):
    """Each joint across its whole action range, from the raised pose: our trajectory is CausalWorld's, no joint
    exceeds 12 rad/s, and the contact-free steps settle (within 0.05 rad) as quickly."""
    q, qd = C.step_responses(env, ref)
    assert np.median(np.abs(q - ref["step_joint_positions"])) < 0.02
    assert np.abs(qd).max() <= 12.0 and np.abs(ref["step_joint_velocities"]).max() <= 12.0
    for i in range(len(q)):
        assert abs(C.settle_steps(q[i]) - C.settle_steps(ref["step_joint_positions"][i])) <= 2


def test_random_policy_episodes_are_causalworld_s(ref):
    ours = C.random_policy(200)
    cw_success, cw_lengths = ref["random_success"].mean(), ref["random_lengths"]
    assert abs(ours["success"].mean() - cw_success) < 0.08                           # 2.5 standard errors
    assert abs(np.median(ours["lengths"]) - np.median(cw_lengths)) <= 2
    assert ours["timeouts"].sum() <= 2 and ours["lengths"].max() < 100
    # two-sample Kolmogorov-Smirnov distance of the episode lengths (0.136 = the 5 % critical value for 200 + 200)
    grid = np.arange(1, 127)
    cdf = lambda x: (x[:, None] <= grid).mean(0)                                      # noqa: E731
    assert np.abs(cdf(ours["lengths"]) - cdf(cw_lengths)).max() < 0.136


def test_velocity_is_as_predictable_from_pose_and_target(ref):
    cw = C.knn_r2(np.hstack([ref["vel_joint_positions"], ref["vel_commanded_targets"]]),
                  ref["vel_joint_velocities_next"])
    vel = C.velocity_data(3000)
    ours = C.knn_r2(np.hstack([vel["q"], vel["target"]]), vel["qd_next"], test=500)
    assert cw > 0.5 and abs(ours - cw) < 0.1


# ---------------------------------------------------------------------------------------------------------------
# benchmarks/eval_causalworld.py: a trained agent on the real CausalWorld (side venv) and on ours.
# ---------------------------------------------------------------------------------------------------------------
CW_PYTHON, OCRL = os.path.expanduser("~/cwvenv/bin/python"), os.path.expanduser("~/OCRL")


def fake_run(d, **config):
    """A run dir whose checkpoint has train.py's format, the given Config fields and a small ObjectZero net."""
    import dataclasses

    import torch

    from minizero import gnn, train
    c = gnn.NetConfig(action_dim=3, num_slots=2, slot_dim=4, hidden=8)
    os.makedirs(d, exist_ok=True)
    torch.save({"format": train.TRAIN_FORMAT, "config": dataclasses.asdict(train.Config(**config)),
                "net_config": c.to_dict(), "net": gnn.make_net(c).state_dict(),
                "counters": {"env_steps": 0}}, os.path.join(d, "checkpoint.pt"))
    return str(d)


def test_eval_causalworld_refuses_what_it_cannot_evaluate(tmp_path):
    """No side venv needed: every check runs before CausalWorld is imported."""
    import eval_causalworld as EV
    cases = [(fake_run(tmp_path / "state", slots="state"), "--slots state"),
             (fake_run(tmp_path / "oracle", slots="oracle"), "object masks"),
             (fake_run(tmp_path / "ez", agent="ez-v2"), "'ez-v2' agent"),
             (fake_run(tmp_path / "shapes", env="Shapes2D"), "Shapes2D run"),
             (str(tmp_path / "missing"), "does not exist")]
    os.makedirs(tmp_path / "empty")
    cases.append((str(tmp_path / "empty"), "no checkpoint.pt"))
    for run_dir, message in cases:
        with pytest.raises(SystemExit, match=message):
            EV.main(["--run-dir", run_dir, "--episodes", "1", "--out", str(tmp_path / "x.csv")])
    learned = fake_run(tmp_path / "learned")                       # a valid agent, but no OCRL checkout
    with pytest.raises(SystemExit, match="no OCRL checkout"):
        EV.main(["--run-dir", learned, "--ocrl", str(tmp_path / "no_ocrl"), "--out", str(tmp_path / "x.csv")])
    assert not os.path.exists(tmp_path / "x.csv")


def test_eval_causalworld_outcomes_count_a_failure_at_the_time_limit_apart_from_another_cube():
    import eval_causalworld as EV
    results = [(True, 12), (False, 126), (False, 30), (True, 126), (False, 125)]   # limit 126
    assert EV.outcomes(results, 126) == (0.4, 0.2)     # a success on the last step is no time-out; 125 steps touched
    assert all(x != x for x in EV.outcomes([], 126))   # NaN, no episodes


def test_eval_causalworld_runs_a_tiny_agent_on_the_real_simulator(tmp_path, slots_ckpt):
    """A tiny train.py run (this venv) evaluated by the script in the side venv: one CSV row, rates in [0, 1]."""
    if not (os.path.exists(CW_PYTHON) and os.path.isdir(OCRL)):
        pytest.skip("needs the CausalWorld side venv ~/cwvenv and an OCRL checkout ~/OCRL (data/reference/README.md)")
    import csv
    import subprocess

    from minizero import train
    run = tmp_path / "run"
    cfg = train.parse_config(["--run-dir", str(run), "--env-steps", "40", "--num-envs", "2", "--num-simulations", "4",
                              "--num-candidates", "4", "--hidden", "32", "--batch-size", "8", "--start-training",
                              "16", "--eval-episodes", "2", "--eval-interval", "1000", "--checkpoint-interval",
                              "1000", "--max-episode-steps", "12", "--threads", "1",
                              "--slots-checkpoint", slots_ckpt("ObjectReaching")])
    train.train(cfg)
    out = tmp_path / "eval.csv"
    proc = subprocess.run([CW_PYTHON, os.path.join(ROOT, "benchmarks", "eval_causalworld.py"), "--run-dir", str(run),
                           "--episodes", "2", "--ours-episodes", "1", "--ocrl", OCRL, "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "mean |CausalWorld - ours.ocrl_frame()| = 0.000" in proc.stdout   # the frame is our render path's
    with open(out) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1 and rows[0]["run_dir"] == str(run)
    assert (rows[0]["episodes"], rows[0]["ours_episodes"], rows[0]["seed"]) == ("2", "1", "0")
    assert int(rows[0]["env_steps"]) >= 40                                   # the checkpoint's own count
    for sim in ("causalworld", "ours"):                                      # success + time limit + another cube
        assert 0.0 <= float(rows[0][f"success_{sim}"]) <= 1.0 - float(rows[0][f"timeout_{sim}"]) <= 1.0
    assert float(rows[0]["seconds"]) > 0
