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
