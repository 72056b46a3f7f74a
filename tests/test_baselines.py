"""baselines.py and ppo_slots.py (OCRL's PPO on frozen slots; OC-SA / OC-CA's PPO on pixels with Slot Attention trained online): a
tiny run per env and method finishes and writes train.py's CSV; `kill` or
Ctrl-C saves a checkpoint that --resume continues; the slot pooling ignores slot order; the env wrapper hands out
slots; the grid parses; bad input is refused by name before any work, and a run dir holding a run is kept unless
resumed or overwritten (train.py's rules); a signal exits 130 / 143 after saving."""
import csv
import itertools
import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import disk_state, interrupt_when, refused_by, small_slots_checkpoint

pytest.importorskip("stable_baselines3")

from minizero import baselines, ppo_slots, slots  # noqa: E402
from minizero.envs import make_env  # noqa: E402
from minizero.train import LOG_FIELDS  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ["--num-envs", "2", "--n-steps", "16", "--batch-size", "16", "--n-epochs", "1", "--eval-interval", "32",
        "--eval-episodes", "3", "--max-episode-steps", "10", "--d-model", "16", "--nhead", "2",
        "--dim-feedforward", "32", "--threads", "1", "--device", "cpu"]


def run_baseline(args, timeout=300):
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "minizero", "baselines.py")] + args, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    return proc


@pytest.mark.parametrize("env", ["Shapes2D", "ObjectReaching"])
def test_tiny_run_writes_the_train_csv(env, tmp_path, slots_ckpt):
    proc = run_baseline(["--env", env, "--env-steps", "64", "--seed", "1", "--run-dir", str(tmp_path),
                         "--slots-checkpoint", slots_ckpt(env)] + TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(tmp_path / "progress.csv") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    assert reader.fieldnames == LOG_FIELDS  # plot.py reads both methods' runs the same way
    assert [int(r["env_steps"]) for r in rows] == [32, 64]  # every --eval-interval env steps (2 envs x 16)
    for r in rows:
        assert 0.0 <= float(r["success_rate"]) <= 1.0 and np.isfinite(float(r["mean_return"]))
    assert int(rows[-1]["updates"]) == 2 and rows[-1]["loss_total"] != ""  # one PPO epoch of 32 / 16 minibatches
    assert (tmp_path / "model.zip").stat().st_size > 0


@pytest.mark.parametrize("pool", ["cls", "query"])   # OCRL and OC-SA's Transformer; OC-CA's cross-attention
def test_pooling_ignores_slot_order(pool):
    space = ppo_slots.gym.spaces.Box(-np.inf, np.inf, (5, 12), np.float32)
    torch.manual_seed(0)
    pool = ppo_slots.SlotTransformer(space, d_model=16, nhead=2, dim_feedforward=32, dropout=0.0, pool=pool).eval()
    x = torch.randn(3, 5, 12)  # [B, K, D]
    out = pool(x)
    assert out.shape == (3, pool.features_dim)
    torch.testing.assert_close(pool(x[:, torch.randperm(5)]), out)  # a set of slots: no positional encoding
    assert not torch.allclose(pool(x[[1, 2, 0]]), out)  # but the batch entries are not mixed up


@pytest.mark.parametrize("method", ["oc-sa", "oc-ca"])
def test_online_slots_are_trained_by_the_policy_loss_and_resume(method, tmp_path):
    """OC-SA / OC-CA read pixels: the PPO loss trains the CNN and Slot Attention with the heads (nothing frozen), a
    tiny run writes train.py's CSV, and --resume continues it."""
    cfg = baselines.validate(baselines.Config(method=method, env="ObjectReaching", d_model=16, nhead=2,
                                              dim_feedforward=32, slot_dim=16, run_dir=str(tmp_path)))
    kw = baselines.policy_kwargs(cfg)["features_extractor_kwargs"]
    assert kw["pool"] == ("query" if method == "oc-ca" else "cls") and kw["online"]["num_slots"] == 10
    space = ppo_slots.gym.spaces.Box(0, 255, (3, 64, 64), np.uint8)          # SB3 hands images channel-first
    torch.manual_seed(0)
    net = ppo_slots.SlotTransformer(space, **kw)
    net(torch.rand(4, 3, 64, 64)).square().sum().backward()
    for part in (net.online.cnn, net.online.slot_attention.to_k, net.online.slot_attention.queries):
        grads = [p.grad for p in (part.parameters() if isinstance(part, torch.nn.Module) else [part])]
        assert all(g is not None and g.abs().sum() > 0 for g in grads)
    args = ["--method", method, "--env", "ObjectReaching", "--seed", "1", "--run-dir", str(tmp_path),
            "--slot-dim", "16"] + TINY
    proc = run_baseline(args + ["--env-steps", "32"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = run_baseline(args + ["--env-steps", "64", "--resume"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_rows(tmp_path / "progress.csv")
    assert [int(r["env_steps"]) for r in rows] == [32, 64] and int(rows[-1]["updates"]) == 2
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in rows)


def test_wrapper_gives_slots_carried_through_the_episode():
    torch.manual_seed(0)
    model = slots.SLATE(slots.SlateConfig(vocab_size=16, num_slots=4, slot_dim=8, mlp_dim=16, d_model=16,
                                          num_layers=1, num_heads=2))
    env = ppo_slots.SlotsObservation(make_env("Shapes2D", max_steps=5), model.eval(), "cpu")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 8) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    np.testing.assert_array_equal(env.extractor.slots[0].numpy(), obs)  # the next step starts from these
    obs2, *_ = env.step(0)
    assert obs2.shape == (4, 8) and not np.array_equal(obs, obs2)
    env.reset(seed=0)
    assert env.extractor.slots.shape == (1, 4, 8)  # reset() restarted from fresh slots, batch of one


def test_grid_lines_parse_into_configs():
    lines = baselines.grid_commands(baselines.Config(env="Shapes2D", seed=2, env_steps=1000))
    assert len(lines) == int(np.prod([len(v) for v in baselines.GRID.values()]))
    assert len(set(lines)) == len(lines)
    import tyro
    cfgs = [tyro.cli(baselines.Config, args=line.split()[2:]) for line in lines]
    assert {c.lr for c in cfgs} == set(baselines.GRID["lr"]) and all(c.seed == 2 and c.env == "Shapes2D" for c in cfgs)
    assert len({c.run_dir for c in cfgs}) == len(cfgs)
    # every other non-default flag travels into each line, booleans included
    cfg = baselines.Config(env="Shapes2D", slots="oracle", threads=1, eval_deterministic=False, lr=0.5)
    cfgs = [tyro.cli(baselines.Config, args=line.split()[2:]) for line in baselines.grid_commands(cfg)]
    assert all(c.slots == "oracle" and c.threads == 1 and not c.eval_deterministic for c in cfgs)
    assert {c.lr for c in cfgs} == set(baselines.GRID["lr"])  # the grid's own values win over the caller's
    # the online-slot methods search their own, smaller grid, in run dirs of their own
    cfgs = {m: [tyro.cli(baselines.Config, args=line.split()[2:])
                for line in baselines.grid_commands(baselines.Config(env="ObjectReaching", method=m))]
            for m in ("ocrl", "oc-sa", "oc-ca")}
    assert len(cfgs["oc-sa"]) == 6 and all(c.method == "oc-sa" for c in cfgs["oc-sa"])
    grid = set(itertools.product(*baselines.ONLINE_SLOTS_GRID.values()))
    assert {(c.lr, c.ent_coef) for c in cfgs["oc-ca"]} == grid
    dirs = [{c.run_dir for c in cfgs[m]} for m in cfgs]
    assert not (dirs[0] & dirs[1] or dirs[0] & dirs[2] or dirs[1] & dirs[2])
    with pytest.raises(SystemExit, match="--method 'nope' is not known"):
        baselines.main(["--grid", "--method", "nope"])


def test_grid_table_ranks_points_by_their_last_evaluations(tmp_path):
    def write(point, seed, returns):
        os.makedirs(tmp_path / point / f"seed{seed}")
        rows = "".join(f"{1000 * (i + 1)},0.0,{r}\n" for i, r in reversed(list(enumerate(returns))))  # any row order
        (tmp_path / point / f"seed{seed}" / "progress.csv").write_text("env_steps,success_rate,mean_return\n" + rows)
    good, bad = "lr0.001_n_steps128_batch_size32_ent_coef0.0_clip_range0.2", \
        "lr0.0001_n_steps512_batch_size128_ent_coef0.01_clip_range0.1"
    write(good, 0, [-5.0, 1.0, 2.0, 3.0])  # last 3 evals: mean 2
    write(good, 1, [9.0, 0.0, 0.0, 0.0])  # the early 9 is outside the last 3
    write(bad, 0, [4.0, -1.0, -1.0, 2.0])  # best last eval, worse last 3
    os.makedirs(tmp_path / "not_a_grid_point" / "seed0")
    (tmp_path / "not_a_grid_point" / "seed0" / "progress.csv").write_text(
        "env_steps,success_rate,mean_return\n1,0,99\n")
    table = baselines.grid_table(str(tmp_path)).splitlines()
    assert len(table) == 4 and "99" not in "".join(table)
    assert table[2].split(" | ")[:7] == ["| 0.001", "128", "32", "0.0", "0.2", "2", "4000"]
    assert table[2].split(" | ")[7:10] == ["+1.00 +- 1.00", "+1.50 +- 1.50", "0.00 +- 0.00 |"]  # (2, 0), (3, 0)
    assert table[3].startswith("| 0.0001 | 512 | 128 | 0.01 | 0.1 | 1 | 4000 | +0.00 | +2.00 |")
    with pytest.raises(ValueError, match="no ocrl grid runs"):
        baselines.grid_table(str(tmp_path / "empty"))
    # an OC-SA grid's points name only its two values; the OCRL points above are not OC-SA's
    write("lr0.0003_ent_coef0.01", 0, [0.5, 0.25])
    table = baselines.grid_table(str(tmp_path), "oc-sa").splitlines()
    assert len(table) == 3 and table[2].startswith("| 0.0003 | 0.01 | 1 | 2000 | +0.38 | +0.25 |")


def test_bad_input_is_refused(tmp_path):
    proc = run_baseline(["--env", "Shapes2D", "--slots-checkpoint", str(tmp_path / "none.pt"), "--run-dir", str(tmp_path)])
    assert proc.returncode == 1 and "pretrain_slots.py pretrain" in proc.stderr and "Traceback" not in proc.stderr
    with pytest.raises(ValueError, match="--nhead"):
        baselines.validate(baselines.Config(d_model=30, nhead=8))
    with pytest.raises(ValueError, match="--batch-size"):
        baselines.validate(baselines.Config(batch_size=1))


def test_oracle_wrapper_reads_the_ground_truth_objects():
    env = baselines.OracleSlotsObservation(make_env("Shapes2D", max_steps=5), num_objects=5)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5, 11) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert (obs[:, 0] == 1).all()  # every shape present at the start
    pos = env.unwrapped._pos.copy()
    obs2, *_ = env.step(4 * 1 + 3)  # object 1 right: its centroid x grows unless it bumped
    if (env.unwrapped._pos[1] != pos[1]).any():
        assert obs2[1, 2] > obs[1, 2] and np.allclose(obs2[[0, 2, 3, 4]], obs[[0, 2, 3, 4]])
    else:
        np.testing.assert_array_equal(obs2, obs)


def test_tiny_oracle_run_needs_no_slots_checkpoint(tmp_path):
    proc = run_baseline(["--env", "Shapes2D", "--slots", "oracle", "--env-steps", "64", "--run-dir", str(tmp_path),
                         "--slots-checkpoint", str(tmp_path / "missing.pt")] + TINY)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "progress.csv").exists()
    proc = run_baseline(["--env", "Shapes2D", "--slots", "bogus", "--run-dir", str(tmp_path)] + TINY)
    assert proc.returncode != 0 and "--slots 'bogus' is not known" in proc.stderr


def read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_or_kill_saves_a_checkpoint_that_resumes(tmp_path, sig):
    """Started as a background job is (SIGINT ignored, as under `nohup ... &`), either signal stops the run at its
    next env step and saves PPO as its last update left it: whole rollouts only (2 envs x 16 steps). --resume then
    goes on from there, keeps the rows logged so far and refuses other settings or a broken state file."""
    args = ["--env", "Shapes2D", "--slots", "oracle", "--seed", "1", "--run-dir", str(tmp_path)] + TINY
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "baselines.py"), "--env-steps", "1000000"] + args
    code, err = interrupt_when(cmd, str(tmp_path / "state.json"), sig)  # state.json: saved after the first evaluation
    assert code == 128 + sig and "interrupted: saved" in err, (code, err[-2000:])  # 130 / 143
    state = json.load(open(tmp_path / "state.json"))
    steps, before = state["env_steps"], read_rows(tmp_path / "progress.csv")
    assert 32 <= steps < 1000000 and steps % 32 == 0
    assert int(before[-1]["env_steps"]) <= steps + 32  # no row beyond the rollout that was dropped

    proc = run_baseline(args + ["--env-steps", str(steps + 64), "--resume"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"resumed {tmp_path / 'model.zip'} at {steps} env steps" in proc.stdout
    after = read_rows(tmp_path / "progress.csv")
    assert after[:len(before)] == before  # the rows logged before the stop are kept as they were
    got = [int(r["env_steps"]) for r in after]
    assert got == sorted(set(got)) and got[-1] == steps + 64
    # PPO's update count went on from the checkpoint's: 2 minibatches per rollout, over all rollouts but the last
    # (its row is logged at its last step, before PPO learns from it, as in the tiny-run test above)
    assert int(after[-1]["updates"]) == 2 * ((steps + 64) // 32 - 1)
    assert json.load(open(tmp_path / "state.json"))["env_steps"] == steps + 64
    if sig == signal.SIGINT:
        return  # the refusals once
    proc = run_baseline(args + ["--env-steps", str(steps + 128), "--resume", "--lr", "0.1"])
    assert proc.returncode != 0 and "--lr 0.0003 (given: 0.1)" in proc.stderr
    proc = run_baseline(args + ["--env-steps", str(steps + 64), "--resume"])
    assert proc.returncode != 0 and "pass a larger --env-steps" in proc.stderr
    (tmp_path / "state.json").write_text("{not json")
    proc = run_baseline(args + ["--env-steps", str(steps + 128), "--resume"])
    assert proc.returncode != 0 and "is not a baselines.py state file" in proc.stderr
    proc = run_baseline(["--env", "Shapes2D", "--slots", "oracle", "--run-dir", str(tmp_path / "none"), "--resume"]
                        + TINY)
    assert proc.returncode != 0 and "no " in proc.stderr and "model.zip" in proc.stderr


# ----------------------------------------------------------------------------------------------
# The run's edges, as train.py's: bad input refused before any work, a run never replaced by accident.
# ----------------------------------------------------------------------------------------------
ORACLE = ["--env", "Shapes2D", "--slots", "oracle"]


def refusal(argv, capsys) -> str:
    return refused_by(baselines.main, argv, capsys)


BAD_INPUTS = [  # (flags, the flag the message must name, the value or reason it must give); TINY's rollout: 2 x 16
    (["--lr", "0"], "--lr", "got 0.0"),
    (["--n-steps", "0"], "--n-steps", "got 0"),
    (["--batch-size", "1"], "--batch-size", "got 1"),
    (["--batch-size", "64"], "--batch-size", "at most a rollout's 32 env steps"),
    (["--env-steps", "0"], "--env-steps", "got 0"),
    (["--env-steps", "many"], "--env-steps", "many"),
    (["--eval-interval", "0"], "--eval-interval", "got 0"),
    (["--gamma", "0"], "--gamma", "got 0.0"),
    (["--gamma", "nan"], "--gamma", "got nan"),
    (["--gae-lambda", "1.5"], "--gae-lambda", "got 1.5"),
    (["--clip-range", "0"], "--clip-range", "got 0.0"),
    (["--ent-coef", "-0.01"], "--ent-coef", "got -0.01"),
    (["--nhead", "3"], "--nhead", "divisible"),
    (["--seed", "-1"], "--seed", "got -1"),
    (["--env", "Pong"], "--env", "Pong"),
    (["--method", "ppo"], "--method", "ppo"),
    (["--method", "oc-sa"], "--method", "drop --slots"),               # ORACLE's --slots oracle is ocrl's flag
    (["--device", "tpu"], "--device", "tpu"),
    (["--resume", "--overwrite"], "--overwrite", "--resume"),
    (["--resume"], "--resume", "model.zip"),
    (["--run-dir", "{file}"], "--run-dir", "is a file"),
    (["--slots", "learned", "--slots-checkpoint", "{file}.missing"], "--slots-checkpoint", "not found"),
]


@pytest.mark.parametrize("flags,flag,reason", BAD_INPUTS)
def test_bad_input_is_refused_by_name_before_any_work(flags, flag, reason, tmp_path, capsys, signal_handlers_kept):
    """Each bad flag value ends the command with one error line that names the flag and its value (or what is
    wrong with it), and the disk is as it was: no run dir made, no file touched."""
    (tmp_path / "file").write_text("not a folder")
    flags = [f.replace("{file}", str(tmp_path / "file")) for f in flags]
    before = disk_state(tmp_path)
    message = refusal(ORACLE + ["--run-dir", str(tmp_path / "run")] + TINY + flags, capsys)
    assert flag in message and reason in message and "Traceback" not in message, message
    assert disk_state(tmp_path) == before


def test_a_slots_checkpoint_of_another_image_size_is_refused_before_any_work(tmp_path, capsys, signal_handlers_kept):
    small = small_slots_checkpoint(tmp_path)
    message = refusal(["--env", "Shapes2D", "--slots-checkpoint", small, "--run-dir", str(tmp_path / "run")] + TINY,
                      capsys)
    assert "32x32" in message and "64x64" in message and "Traceback" not in message, message
    assert not (tmp_path / "run").exists()


def test_a_run_dir_holding_a_run_is_kept_unless_resumed_or_overwritten(tmp_path, capsys, signal_handlers_kept):
    """Any of model.zip, state.json, progress.csv in --run-dir is a run: refused (exit 1, one line naming the files
    and both ways on) with the disk as it was. --overwrite replaces that run; the user's other files stay, and the
    temp file a killed writer left is removed."""
    args = ORACLE + ["--env-steps", "64", "--run-dir", str(tmp_path)] + TINY
    (tmp_path / "notes.txt").write_text("the user's own file")
    held = []
    for name in baselines.RUN_FILES:
        (tmp_path / name).write_bytes(b"an earlier run's " + name.encode())
        held.append(name)
        before = disk_state(tmp_path)
        message = refusal(args, capsys)
        assert all(x in message for x in held + ["--resume", "--overwrite"]), message
        assert disk_state(tmp_path) == before
    proc = run_baseline(args)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and "--overwrite" in proc.stderr, proc.stderr
    assert disk_state(tmp_path) == before
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()  # its PID now names no running process
    (tmp_path / f"model.zip.tmp{child.pid}").write_bytes(b"half a file")
    result = baselines.main(args + ["--overwrite"])
    assert result["interrupted"] == 0 and result["env_steps"] == 64
    assert [int(r["env_steps"]) for r in read_rows(tmp_path / "progress.csv")] == [32, 64]  # the new run's rows alone
    assert json.load(open(tmp_path / "state.json"))["env_steps"] == 64
    assert (tmp_path / "notes.txt").read_text() == "the user's own file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.zip", "notes.txt", "progress.csv", "state.json"]
