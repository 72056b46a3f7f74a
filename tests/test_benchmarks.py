"""Benchmark and probe scripts: the Shapes2D probes run on a tiny train.py checkpoint, refuse runs they cannot
read, and score against the true game rules; scripts that need optional packages refuse clearly without them."""
import importlib.util
import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from minizero.envs import DIRECTIONS, GRID, make_env
from minizero.slots import DEFAULT_SLOTS
from minizero.train import SHIPPED_SLOTS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import bench_envs  # noqa: E402
import probe_reward  # noqa: E402

TINY = ["--env", "Shapes2D", "--slots", "oracle", "--num-envs", "2", "--num-simulations", "4", "--num-candidates",
        "4", "--hidden", "16", "--batch-size", "8", "--start-training", "16", "--eval-episodes", "2",
        "--eval-interval", "1000", "--checkpoint-interval", "1000", "--max-episode-steps", "12", "--env-steps", "30"]


def run(script, *args, timeout=300):
    return subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", script), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("s2d")
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "minizero", "train.py"), "--run-dir", str(d)] + TINY,
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return d / "checkpoint.pt"


def test_probe_reward_scores_a_checkpoint_and_refuses_other_runs(tiny_checkpoint, tmp_path):
    proc = run("probe_reward.py", str(tiny_checkpoint))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "argmax is a bump" in proc.stdout and "finds the goal" in proc.stdout
    ck = torch.load(tiny_checkpoint, weights_only=True)
    ck["config"]["env"] = "ObjectReaching"
    torch.save(ck, tmp_path / "other.pt")
    proc = run("probe_reward.py", str(tmp_path / "other.pt"))
    assert proc.returncode != 0 and "Shapes2D --slots oracle" in proc.stderr


def test_trace_eval_prints_one_line_per_episode(tiny_checkpoint):
    proc = run("trace_eval.py", str(tiny_checkpoint), "--episodes", "2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = [line for line in proc.stdout.splitlines() if line.startswith("episode")]
    assert len(lines) == 2 and all("distinct states" in line for line in lines)


def test_trace_eval_explain_prints_every_action_at_the_first_repeated_state(tiny_checkpoint):
    """100 noise-free steps on a 5x5 grid revisit a state, so each episode gets one table: a row per action, whose
    true reward is a step, a bump or a goal, and whose true Q is r + discount * V(true next state)."""
    proc = run("trace_eval.py", str(tiny_checkpoint), "--episodes", "1", "--explain")
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    head = next(k for k, line in enumerate(lines) if "repeated state" in line)
    rows = [line.split() for line in lines[head + 2: head + 2 + 16]]
    assert [int(r[0]) for r in rows] == list(range(16))
    for r in rows:
        reward, v_true, q_true = float(r[1]), float(r[3]), float(r[5])
        assert min(abs(reward - x) for x in (-0.01, -0.11, 0.99)) < 1e-6
        assert abs(q_true - (reward + 0.99 * v_true)) < 2e-3


def test_probe_reward_ground_truth_follows_the_rules():
    """Every bump the probe records is a move off the grid or into another shape, and every goal a move into the
    cross; the other moves are plain steps."""
    _, true_r = probe_reward.test_states(20)
    rng = np.random.default_rng(1)
    for i in range(20):  # rebuild each test state as test_states does
        env = make_env("Shapes2D")
        env.reset(seed=50_000 + i)
        for _ in range(rng.integers(0, 30)):
            if env.step(int(rng.integers(16)))[2]:
                env.reset(seed=60_000 + i)
        pos = env.unwrapped._pos
        for a in range(16):
            obj, d = divmod(a, 4)
            new = pos[obj] + DIRECTIONS[d]
            hit = [j for j in range(5) if j != obj and (pos[j] == new).all()]
            off = pos[obj, 0] >= 0 and not ((0 <= new) & (new < GRID)).all()
            kind = "plain" if pos[obj, 0] < 0 else "bump" if off or (hit and hit[0] != 4) else \
                "goal" if hit else "plain"
            assert {"bump": -0.11, "goal": 0.99, "plain": -0.01}[kind] == pytest.approx(float(true_r[i, a]))


@pytest.mark.skipif(importlib.util.find_spec("sheeprl") is not None, reason="sheeprl is installed")
def test_bench_dreamerv3_names_the_missing_package():
    proc = run("bench_dreamerv3.py", "--steps", "1", timeout=120)
    assert proc.returncode != 0
    assert "pip install sheeprl" in proc.stderr


def test_random_policy_return_reproduces_the_shapes2d_reference():
    """The random-policy reference every Shapes2D curve is read against: -1.11 +- 0.34 (SE), success 0.067, on the
    30 evaluation episodes (data/results/README.md). A change to the env's rules or its seeding moves it, and the
    level that plot.py draws in Fig. 2 must be this measurement."""
    from minizero import plot

    s = bench_envs.random_policy_return("Shapes2D", 30)
    assert abs(s["return"] - (-1.107)) < 1e-3 and abs(s["success"] - 2 / 30) < 1e-9
    drawn = {"success_rate": round(s["success"], 3), "mean_return": round(s["return"], 2)}
    assert plot.RANDOM_POLICY["Shapes2D"] == drawn


# ---------------------------------------------------------------- ObjectReaching probe

import probe_reaching  # noqa: E402


def test_auc_orders_and_ties():
    a, b = torch.tensor([2.0, 3.0]), torch.tensor([0.0, 1.0])
    assert probe_reaching.auc(a, b) == 1.0 and probe_reaching.auc(b, a) == 0.0
    assert probe_reaching.auc(torch.ones(3), torch.ones(2)) == 0.5


class _FixedDraw:
    """An rng whose uniform() returns given candidates: the planner then chooses among actions we know."""

    def __init__(self, cands):
        self.cands = cands

    def uniform(self, low, high, size):
        assert tuple(np.shape(self.cands)) == tuple(np.atleast_1d(size))
        return self.cands


@pytest.mark.parametrize("name", ["greedy", "greedy-safe"])
def test_greedy_planners_take_a_touch_of_the_target_and_the_safe_one_avoids_distractors(name):
    from minizero import envs as E
    env = make_env("ObjectReaching")
    u = env.unwrapped
    env.reset(seed=0)
    for cube, want_safe, want_greedy in [(u._target, 2, 2), ((u._target + 1) % 4, 0, 1)]:
        centre = u._cube_pos[cube]
        u.set_joint_positions(E.finger_ik(centre + [0.0, 0.0, 0.01]))        # the tip just above this cube
        down = E.joints_to_action(E.finger_ik(centre))
        away = E.joints_to_action(u.joint_positions() + [0.0, 0.0, 0.3])  # bend away from the floor
        cands = np.stack([down, away] if cube != u._target else [away, down])
        outcomes = [probe_reaching.outcome(env, a) for a in cands]
        assert sorted(outcomes) == ([0, 2] if cube == u._target else [0, 1])  # the cases the planners must tell
        a = probe_reaching.planner_action(name, env, _FixedDraw(cands), 2)
        assert probe_reaching.outcome(env, a) == (want_safe if name == "greedy-safe" else want_greedy)
    env.close()


def tiny_reaching_run(d, slots: list[str]) -> str:
    """The TINY train.py run on ObjectReaching with these --slots flags, in folder d; its checkpoint's path."""
    args = [a if a != "Shapes2D" else "ObjectReaching" for a in TINY if a not in ("--slots", "oracle")] + slots
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "minizero", "train.py"), "--run-dir", str(d)] + args,
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return str(d / "checkpoint.pt")


@pytest.fixture(scope="module")
def tiny_reaching_checkpoint(tmp_path_factory):
    return tiny_reaching_run(tmp_path_factory.mktemp("or"), ["--slots", "oracle"])


def test_probe_reaching_scores_oracle_and_state_runs_and_refuses_other_runs(tiny_checkpoint, tiny_reaching_checkpoint,
                                                                            tmp_path):
    state_run = tiny_reaching_run(tmp_path, ["--slots", "state"])
    for ckpt in (tiny_reaching_checkpoint, state_run):
        proc = run("probe_reaching.py", str(ckpt), "--episodes", "1", "--candidates", "4")
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "greedy on the model's Q" in proc.stdout and proc.stdout.count("candidates: r_hat") == 3
        assert "self-play's replay:" in proc.stdout and "its stored other steps" in proc.stdout
    proc = run("probe_reaching.py", str(tiny_checkpoint), "--episodes", "1")
    assert proc.returncode != 0 and "ObjectReaching run with --slots oracle, state or state-pose" in proc.stderr
    proc = run("probe_reaching.py", str(state_run), "--replay")  # the replay lines alone, no episodes played
    assert proc.returncode == 0 and "self-play's replay:" in proc.stdout and "greedy" not in proc.stdout
    proc = run("probe_reaching.py", str(tiny_checkpoint), "--replay")
    assert proc.returncode != 0 and "--replay reads ObjectReaching runs" in proc.stderr


def test_replay_episodes_counts_what_self_play_stored():
    from minizero.targets import Replay
    rb = Replay((2,), torch.float32, (), torch.long, 3, (0,))
    for T, term, paid in ((3, True, 1.0), (5, False, 0.0), (1, True, 0.0)):  # target, time limit, distractor
        rb.add_episode({"obs": [torch.zeros(2)] * (T + 1), "action": [torch.tensor(1)] * T,
                        "reward": [0.0] * (T - 1) + [paid], "policy": [torch.ones(3) / 3] * T,
                        "candidates": [torch.zeros(0)] * T, "root_value": [0.0] * T}, term)
    rb.data["priority"][0] = 4.0  # the others start at 1 (new data comes in at the top priority)
    e = probe_reaching.replay_episodes(rb.state_dict(), num_unroll=5, alpha=0.5)
    # 9 rows start an unroll; those from rows 0-2 reach the paid row 2; mass (4 ** 0.5 + 1 + 1) / (2 + 8)
    assert e == {"episodes": 3, "mean_length": 3.0, "ended_by_touch": pytest.approx(2 / 3), "rewarded": 1,
                 "paid_unrolls": pytest.approx(3 / 9), "paid_mass": pytest.approx(0.4)}

    class RowNet:  # V(s) = the stored row's number, r_hat = 0; just enough to see which rows land in which group
        def initial_inference(self, obs):
            return SimpleNamespace(value=obs[:, 0], state=obs)

        def recurrent_inference(self, state, action):
            return SimpleNamespace(value=torch.zeros(len(state)), reward=torch.zeros(len(state)))

    rb.data["obs"][:rb.size, 0] = torch.arange(rb.size, dtype=torch.float32)
    fit = probe_reaching.replay_fit(RowNet(), rb.state_dict(), 0.99)
    # rows 0-2 + final 3 (target, paid on row 2); 4-8 + final 9 (time limit); 10 + final 11 (distractor)
    assert {k: (g["n"], g["v"]) for k, g in fit.items()} == {"target": (1, 2.0), "distractor": (1, 10.0),
                                                             "other": (6, pytest.approx((0 + 1 + 4 + 5 + 6 + 7) / 6))}


def test_touch_information_states_hold_both_classes():
    r = probe_reaching.touch_information(24, steps=20)
    assert 0.0 < r["touching"] < 1.0 and 0.0 <= r["heldout_auc"] <= 1.0


def test_settling_shows_the_finger_getting_closer_over_steps():
    err = probe_reaching.settling(6)
    assert err.shape == (6, 8) and np.median(err[:, -1]) < np.median(err[:, 0]) - 0.03  # > 3 cm closer after 8 steps


def test_reward_dataset_lines_up_its_inputs_and_the_fit_learns_a_learnable_label():
    d = probe_reaching.reward_dataset(6)
    n = len(d["label"])
    assert n == 6 * 24 and d["action"].shape == (n, 3) and set(d["label"].tolist()) <= {0.0, 1.0}
    two = d["mask, 2 frames"]
    torch.testing.assert_close(two[..., 11:], d["mask"])                 # the newest frame last
    assert not torch.equal(two[..., :11], d["mask"])                      # the finger moved between the two
    assert (d["state"][:, 0, 0] == 1).all() and (d["layout"][::24] == torch.arange(6)).all()
    for g in (8, 16):                                                     # mask slots, then the pooled masks
        torch.testing.assert_close(d[f"mask + {g}x{g} map"][..., :11], d["mask"])
        assert d[f"mask + {g}x{g} map"].shape == (6, 5, 11 + g * g)
    torch.testing.assert_close(d["mask + 16x16 map, 2 frames"][..., 267:], d["mask + 16x16 map"])
    torch.testing.assert_close(d["state without velocities"], d["state"][..., :11])
    torch.testing.assert_close(d["state without velocities, 2 frames"][..., 11:], d["state"][..., :11])
    assert not torch.equal(d["state without velocities, 2 frames"][:, 0, :11], d["state"][:, 0, :11])  # it moved
    assert d["slate"].shape == (6, DEFAULT_SLOTS["ObjectReaching"], 64) and torch.isfinite(d["slate"]).all()
    torch.testing.assert_close(d["slate, 2 frames"][..., 64:], d["slate"])      # the previous frame's slots first
    assert not torch.equal(d["slate, 2 frames"][..., :64], d["slate"])
    assert d["slate_checkpoint"] == probe_reaching.SHIPPED_SLATE
    torch.randn(3)                                                        # another global torch RNG state
    again = probe_reaching.reward_dataset(2)                              # the same seed: the same inputs
    torch.testing.assert_close(again["slate"], d["slate"][:2])
    torch.testing.assert_close(again["mask + 16x16 map"], d["mask + 16x16 map"][:2])
    # a label its inputs determine (does the action turn the first joint past the middle?) is learned on held-out
    # layouts; this checks the fit and the split, not ObjectReaching
    d["label"] = (d["action"][:, 0] > 0).float()
    r = probe_reaching.fit_reward_head(d, "state", steps=300)
    assert r["heldout_auc"] > 0.9 and r["train_positives"] > 0


def test_reward_info_cache_is_reused_and_refused_for_another_slate(tmp_path):
    """Part 5's --cache: a second run reads the file; one asking for another SLATE is told to delete it."""
    cache = str(tmp_path / "info.pt")
    args = ["--reward-info", "2", "--steps", "5", "--inputs", "state", "slate, 2 frames", "--cache", cache]
    first = run("probe_reaching.py", *args)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "slate, 2 frames" in first.stdout and os.path.exists(cache)
    assert torch.load(cache, weights_only=True)["slate_checkpoint"] == probe_reaching.SHIPPED_SLATE
    again = run("probe_reaching.py", *args)
    assert again.returncode == 0 and "held-out AUC" in again.stdout
    other = run("probe_reaching.py", *args, "--slate", "data/slots/Shapes2D_slate.pt")
    assert other.returncode != 0 and "holds another dataset" in other.stderr


def test_trace_reaching_counts_every_episode_once_and_refuses_other_runs(tiny_checkpoint, tiny_reaching_checkpoint):
    proc = run("trace_reaching.py", str(tiny_reaching_checkpoint), "--episodes", "2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    counts = [int(line.split(": ")[1].split(" of ")[0]) for line in proc.stdout.splitlines() if line.startswith("ends")]
    assert len(counts) == 3 and sum(counts) == 2
    proc = run("trace_reaching.py", str(tiny_checkpoint))
    assert proc.returncode != 0 and "needs an ObjectReaching one" in proc.stderr


@pytest.fixture(scope="module")
def tiny_slate_reaching_checkpoint(tmp_path_factory):
    """A tiny ObjectReaching run on the shipped SLATE slots."""
    return tiny_reaching_run(tmp_path_factory.mktemp("or_slate"), [])


def test_trace_reaching_of_slate_slots_repeats_for_a_seed(tiny_slate_reaching_checkpoint):
    """The trace of a run is a function of its seed: one seed gives one trace. The shipped slots start every
    episode from learned slots (nothing drawn) and the evaluation episodes are fixed, so another seed gives the same
    trace too: a difference would be randomness the trace does not control."""
    import trace_reaching

    first, again, other = (trace_reaching.trace(tiny_slate_reaching_checkpoint, 2, seed=s) for s in (0, 0, 1))
    assert first == again == other
    assert all(0.0 < r["action_std"] <= 1.0 for r in first)


def test_trace_reaching_outcomes_agree_with_the_touch_rule():
    """Random actions end most episodes on a cube within a few dozen steps. An episode that ends on the target has
    the fingertip within the 2.1 cm touch distance of it; one that ends on a distractor or at the time limit does
    not."""
    import trace_reaching
    from minizero.envs import REACH_THRESHOLD

    rows = trace_reaching.trace(None, 6)
    limit = make_env("ObjectReaching").unwrapped.max_steps
    assert {r["outcome"] for r in rows} <= {"target", "distractor", "time limit"}
    assert {"target", "distractor"} <= {r["outcome"] for r in rows}  # both touches occur, so the rule is exercised
    for r in rows:
        assert (r["distance"] < REACH_THRESHOLD) == (r["outcome"] == "target"), r
        assert r["steps"] == limit if r["outcome"] == "time limit" else 1 <= r["steps"] <= limit, r
        assert 0.0 <= r["action_std"] <= 1.0, r          # actions lie in [-1, 1]


def test_slot_draws_move_sampled_slots_only_and_matching_ignores_slot_order():
    import probe_slot_draws

    from minizero.envs import collect_frames

    d = collect_frames("ObjectReaching", 5, seed=12345, progress=False)
    frames, masks = d["frames"], d["masks"]
    from minizero.slots import load_checkpoint

    sampled, learned = (probe_slot_draws.draws(load_checkpoint(os.path.join(ROOT, "data", "slots", name))[0],
                                               frames, masks, 2)
                        for name in ("ObjectReaching_slate.pt", "ObjectReaching_slate_boqsa.pt"))
    assert sampled["draw_distance"][0] > 0.1 and sampled["agreement"][0] < 1.0
    assert learned["draw_distance"][0] == 0.0 and learned["agreement"][0] == pytest.approx(1.0)
    assert 0 < sampled["image_distance"] and len(sampled["fg_ari"]) == 2
    s, m = torch.randn(3, 4, 8), torch.rand(3, 4, 5, 5).softmax(1)
    perm = torch.tensor([2, 0, 3, 1])
    assert probe_slot_draws.matched_distance(s, m, s[:, perm], m[:, perm]) == pytest.approx(0.0, abs=1e-6)
    assert probe_slot_draws.matched_distance(s, m, s + 1, m) == pytest.approx(2.0 * 2 ** 0.5, rel=1e-5)


def test_slot_iters_at_the_trained_three_iterations_give_the_shipped_metrics():
    """At 3 iterations the probe scores a checkpoint exactly as `slots.py evaluate` did (its metrics JSON): same
    frames, same slot samples. The shipped checkpoint has learned starting slots and draws nothing, so its numbers
    are exact."""
    import json

    import probe_slot_iters

    path = os.path.join(ROOT, SHIPPED_SLOTS["ObjectReaching"])
    shipped = json.load(open(path.replace(".pt", "_metrics.json")))
    (three, five) = probe_slot_iters.scores(path, (3, 5))
    assert three["fg_ari"] == pytest.approx(shipped["fg_ari"], abs=1e-4)
    assert three["mbo"] == pytest.approx(shipped["mbo"], abs=1e-4)
    assert five["iters"] == 5 and five["fg_ari"] != three["fg_ari"]


def test_slot_colors_names_the_target_blue_and_matches_evaluate_s_finger_iou():
    """Each held-out scene has one blue cube (the target), the moving finger and the two fixed ones; the probe's
    finger IoU is evaluate's id-1 IoU (the shipped checkpoint draws no slots, so it is exact), and cube names come
    from the pixels, not the ids."""
    import json

    import probe_slot_colors

    env = make_env("ObjectReaching")
    obs, info = env.reset(seed=3)
    names = probe_slot_colors.object_names(obs, info["segmentation"])
    env.close()
    assert names[1] == "finger" and names[info["target_id"]] == "blue" and sorted(names) == [1, 2, 3, 4, 5, 6, 7]
    assert list(names.values()).count("blue") == 1 and list(names.values()).count("fixed finger") == 2
    assert set(names.values()) <= {"finger", "fixed finger", "blue", "green", "red", "yellow"}
    path = os.path.join(ROOT, SHIPPED_SLOTS["ObjectReaching"])
    shipped = json.load(open(path.replace(".pt", "_metrics.json")))
    owners, frames, masks = probe_slot_colors.heldout_owners(path)
    scores = probe_slot_colors.iou_by_name(owners, frames, masks)
    assert scores["finger"][1] == 2000 and scores["blue"][1] >= 1950     # the finger hides the blue cube in a few
    assert scores["finger"][0] == pytest.approx(shipped["best_iou_by_id"]["1"], abs=1e-3)
    # background shares: one slot owning everything puts every part in the background's slot; a perfect
    # segmentation (slot = object id) puts only the stage there
    everything = probe_slot_colors.background_shares(np.zeros_like(masks[:16]), frames[:16], masks[:16])
    perfect = probe_slot_colors.background_shares(masks[:16].astype(np.int64), frames[:16], masks[:16])
    assert set(everything.values()) == {1.0}
    assert perfect == {"stage": 1.0, "finger": 0.0, "fixed fingers": 0.0, "cubes": 0.0}


def test_bench_train_splits_an_update_into_its_phases():
    import bench_train
    flags = ["--env", "Shapes2D", "--slots", "oracle", "--hidden", "16", "--batch-size", "8", "--num-simulations", "4",
             "--num-candidates", "4", "--max-episode-steps", "12", "--reanalyze-fraction", "0.5"]
    per_update, phases = bench_train.main(["--updates", "2", "--episodes", "3"] + flags)
    assert set(phases) == {"sample", "value targets", "reanalysis", "unroll", "backward", "optimizer"}
    assert 0 < sum(phases.values()) <= per_update * 1.01                    # the phases are parts of the update
    _, phases = bench_train.main(["--updates", "2", "--episodes", "3"] + flags[:-1] + ["0"])
    assert "reanalysis" not in phases                                         # no reanalysis: no search timed
