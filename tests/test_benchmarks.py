"""The benchmark scripts: the random-policy reference, the learner's phase split, the search's timing (and its
refusal when mctx, a benchmark-only install, is missing), the reward probe's dataset, fit and cache, and the
position probe's readouts."""
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from minizero.slots import load_checkpoint

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import bench_envs  # noqa: E402
import probe_positions  # noqa: E402
import probe_reward  # noqa: E402


def run(script, *args, timeout=300):
    return subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", script), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_auc_orders_and_ties():
    a, b = torch.tensor([2.0, 3.0]), torch.tensor([0.0, 1.0])
    assert probe_reward.auc(a, b) == 1.0 and probe_reward.auc(b, a) == 0.0
    assert probe_reward.auc(torch.ones(3), torch.ones(2)) == 0.5


def test_reward_dataset_lines_up_its_inputs_and_the_fit_learns_a_learnable_label():
    d = probe_reward.reward_dataset(6)
    n = len(d["label"])
    assert n == 6 * 24 and d["action"].shape == (n, 3) and set(d["label"].tolist()) <= {0.0, 1.0}
    assert d["mask"].shape == (6, 5, 11) and torch.isfinite(d["mask"]).all()
    tip = d["mask and fingertip"]                                          # one object more: the fingertip's pixel
    assert tip.shape == (6, 6, 11) and (tip[:, 5, 0] == 1).all() and torch.allclose(tip[:, 1:5], d["mask"][:, 1:5])
    assert torch.isclose(tip[:, 5, 7], torch.tensor(1 / 64)).all()       # sqrt(area) of one pixel in 64 x 64
    torch.testing.assert_close(d["mask and fingertip, 2 frames"][..., 11:], tip)
    assert (d["state"][:, 0, 0] == 1).all() and (d["layout"][::24] == torch.arange(6)).all()
    torch.testing.assert_close(d["state without velocities"], d["state"][..., :11])
    torch.testing.assert_close(d["state without velocities, 2 frames"][..., 11:], d["state"][..., :11])
    assert not torch.equal(d["state without velocities, 2 frames"][:, 0, :11], d["state"][:, 0, :11])  # it moved
    k = load_checkpoint(probe_reward.SHIPPED_SLATE)[0].cfg.num_slots                # the shipped model's K
    assert d["slate"].shape == (6, k, 64) and torch.isfinite(d["slate"]).all()
    torch.testing.assert_close(d["slate, 2 frames"][..., 64:], d["slate"])      # the previous frame's slots first
    assert not torch.equal(d["slate, 2 frames"][..., :64], d["slate"])
    assert d["slate_checkpoint"] == probe_reward.SHIPPED_SLATE
    torch.randn(3)                                                        # another global torch RNG state
    again = probe_reward.reward_dataset(2)                              # the same seed: the same inputs
    torch.testing.assert_close(again["slate"], d["slate"][:2])
    torch.testing.assert_close(again["mask"], d["mask"][:2])
    # a label its inputs determine (does the action turn the first joint past the middle?) is learned on held-out
    # layouts; this checks the fit and the split, not ObjectReaching
    d["label"] = (d["action"][:, 0] > 0).float()
    r = probe_reward.fit_reward_head(d, "state", steps=300)
    assert r["heldout_auc"] > 0.9 and r["train_positives"] > 0


def test_reward_cache_is_reused_and_refused_for_another_slate(tmp_path):
    """--cache: a second run reads the file; one asking for another SLATE is told to delete it."""
    cache = str(tmp_path / "info.pt")
    args = ["--layouts", "2", "--steps", "5", "--inputs", "state", "slate, 2 frames", "--cache", cache]
    first = run("probe_reward.py", *args)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "slate, 2 frames" in first.stdout and os.path.exists(cache)
    assert torch.load(cache, weights_only=True)["slate_checkpoint"] == probe_reward.SHIPPED_SLATE
    again = run("probe_reward.py", *args)
    assert again.returncode == 0 and "held-out AUC" in again.stdout
    other = run("probe_reward.py", *args, "--slate", "data/slots/Shapes2D_slate.pt")
    assert other.returncode != 0 and "holds another dataset" in other.stderr


def test_random_policy_return_reproduces_the_shapes2d_reference():
    """The random-policy reference every Shapes2D curve is read against: -1.11 +- 0.34 (SE), success 0.067, on the
    30 evaluation episodes (data/results/README.md). A change to the env's rules or its seeding moves it, and the
    level that plot.py draws in Fig. 2 must be this measurement."""
    from minizero import plot

    s = bench_envs.random_policy_return("Shapes2D", 30)
    assert abs(s["return"] - (-1.107)) < 1e-3 and abs(s["success"] - 2 / 30) < 1e-9
    drawn = {"success_rate": round(s["success"], 3), "mean_return": round(s["return"], 2)}
    assert plot.RANDOM_POLICY["Shapes2D"] == drawn


def test_bench_train_splits_an_update_into_its_phases():
    import bench_train
    flags = ["--env", "Shapes2D", "--slots", "oracle", "--hidden", "16", "--batch-size", "8", "--num-simulations", "4",
             "--num-candidates", "4", "--max-episode-steps", "12", "--reanalyze-fraction", "0.5"]
    per_update, phases = bench_train.main(["--updates", "2", "--episodes", "3"] + flags)
    assert set(phases) == {"sample", "value targets", "reanalysis", "unroll", "backward", "optimizer"}
    assert 0 < sum(phases.values()) <= per_update * 1.01                    # the phases are parts of the update
    _, phases = bench_train.main(["--updates", "2", "--episodes", "3"] + flags[:-1] + ["0"])
    assert "reanalysis" not in phases                                         # no reanalysis: no search timed



def test_cost_per_1k_reads_the_timers_between_two_rows(tmp_path):
    import bench_train
    path = tmp_path / "progress.csv"
    cols = "env_steps,updates,wall_time,time_learn,time_search,time_env,time_eval,time_encode"
    path.write_text(f"{cols}\n5000,0,400,0,200,50,80,30\n10000,625,1900,1200,390,110,110,52\n")
    c = bench_train.cost_per_1k(str(path), 0, 1)
    assert c["wall"] == 300 and c["learn"] == 240 and c["search"] == 38 and c["encode"] == 4.4
    assert abs(c["s_per_update"] - 1200 / 625) < 1e-12
    with pytest.raises(ValueError, match="span no env steps"):
        bench_train.cost_per_1k(str(path), 1, 0)


def test_bench_mcts_times_our_search_beside_mctx_or_names_the_missing_install():
    out = run("bench_mcts.py", "--no-net", "--batches", "2", "--repeats", "1", "--mctx")
    try:
        import mctx  # noqa: F401
    except ImportError:  # refused before any timing, naming the install
        assert out.returncode == 1 and "pip install mctx" in out.stderr and "|" not in out.stdout
        out = run("bench_mcts.py", "--no-net", "--batches", "2", "--repeats", "1")
        assert out.returncode == 0 and "mctx" not in out.stdout
    line = [row for row in out.stdout.splitlines() if row.strip().startswith("2 |")]
    assert len(line) == 1 and float(line[0].split("|")[1]) > 0 and float(line[0].split("|")[3]) > 0


def test_position_probe_gnn_head_finds_a_position_held_by_one_slot_in_any_order():
    """The GNN head reads a position that one slot carries, wherever that slot sits among the others (sum over
    slots), far better than the mean guess; and errors() measures pixels per point."""
    rng = np.random.default_rng(0)
    y = rng.uniform(0, 64, (1200, 4)).astype(np.float32)
    x = rng.normal(size=(1200, 4, 16)).astype(np.float32)
    slot = rng.integers(0, 4, 1200)
    x[np.arange(1200), slot, :4] = (y - 32) / 16                                  # one slot holds it, flagged
    x[np.arange(1200), slot, 4:] = 3.0
    (_, pred), = probe_positions.fit_gnn_head(x[:1000], y[:1000], x[1000:], steps=300)[-1:]
    tip, target = probe_positions.errors(pred, y[1000:])
    guess = probe_positions.errors(np.repeat(y[:1000].mean(0, keepdims=True), 200, 0), y[1000:])
    assert tip < 0.3 * guess[0] and target < 0.3 * guess[1]
    assert probe_positions.errors(y[:2] + np.array([3, 4, 0, 0]), y[:2]) == (5.0, 0.0)


def test_position_probe_runs_on_the_shipped_slots():
    out = run("probe_positions.py", "--checkpoint", "data/slots/ObjectReaching_slate.pt", "--frames", "150",
              "--heldout", "130", "--steps", "6")
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [r for r in out.stdout.splitlines() if r.startswith("| ") and "px" not in r]
    assert [r.split(" | ")[0] for r in rows] == ["| mean position", "| ridge over the K slots side by side",
                                               "| GNN head, 2 updates", "| GNN head, 4 updates", "| GNN head, 6 updates"]
    assert all(np.isfinite(float(v)) for r in rows for v in r.strip(" |").split(" | ")[1:])


def test_warmup_bias_reads_the_played_actions_and_each_target_s_best_candidate():
    import warmup_bias
    from minizero import targets
    replay = targets.Replay((2,), torch.float32, (3,), torch.float32, 4, (4, 3))
    cands = torch.linspace(-1, 1, 12).reshape(4, 3)
    for actions, best, reward in (([0.5, -0.5], 3, [0.0, 1.0]), ([-0.1, 0.3, 0.7], 0, [0.0, 0.0, 0.0])):
        T = len(actions)
        replay.add_episode({"obs": [torch.zeros(2)] * (T + 1), "action": [torch.full((3,), a) for a in actions],
                            "reward": [torch.tensor(r) for r in reward],
                            "policy": [torch.eye(4)[best] * 0.7 + 0.075] * T, "candidates": [cands] * T,
                            "root_value": [torch.tensor(0.0)] * T}, terminated=True)
    s = warmup_bias.warmup_stats(replay)
    assert (s["transitions"], s["episodes"], s["rewarded steps"]) == (5, 2, 1)  # final rows are not transitions
    np.testing.assert_allclose(s["action mean"], [0.18] * 3, atol=0.005)
    np.testing.assert_allclose(s["best candidate mean"], (2 * cands[3] + 3 * cands[0]).numpy() / 5, atol=0.005)
    assert s["highest target weight"] == pytest.approx(0.775) and s["even weight"] == 0.25


def test_warmup_bias_plays_the_warm_up_of_any_train_flags():
    import warmup_bias
    tiny = ["--slots", "state", "--frame-stack", "1", "--num-envs", "2", "--num-simulations", "4",
            "--num-candidates", "4", "--hidden", "16", "--max-episode-steps", "8", "--threads", "1"]
    s = warmup_bias.main(["--steps", "24"] + tiny + ["--zero-init-heads"])
    assert 24 - 2 * 8 <= s["transitions"] <= 24 and s["even weight"] == 0.25  # finished episodes only
