"""train.py end to end at a tiny budget: each agent and env finishes and writes its CSV and checkpoint;
resume continues the counters; the same seed gives the same first losses; bad input is refused clearly."""
import csv
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from conftest import disk_state, interrupt_when, refused_by, small_slots_checkpoint
from minizero import common, mcts, selfplay, train

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY_FLAGS = {"num-envs": 2, "num-simulations": 4, "num-candidates": 4, "hidden": 32, "batch-size": 8,
              "start-training": 16, "replay-ratio": 0.5, "eval-episodes": 2, "eval-interval": 1000,
              "checkpoint-interval": 1000, "target-update-interval": 5, "start-mix-step": 3, "fresh-threshold": 10,
              "reanalyze-fraction": 0.5, "max-episode-steps": 12, "threads": 1}


def tiny(**overrides):
    """CLI flags of a run small enough for a test; overrides use underscores (checkpoint_interval=20)."""
    flags = dict(TINY_FLAGS, **{k.replace("_", "-"): v for k, v in overrides.items()})
    return [x for k, v in flags.items() for x in (f"--{k}", str(v))]


TINY = tiny()


def run_train(args, tmp_path, timeout=420):
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "train.py"), "--run-dir", str(tmp_path)] + args
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("env,agent", [("Shapes2D", "objectzero"), ("Shapes2D", "ez-v2"),
                                       ("ObjectReaching", "objectzero"), ("ObjectReaching", "ez-v2")])
def test_tiny_run_writes_csv_and_checkpoint(env, agent, tmp_path, slots_ckpt):
    extra = ["--slots-checkpoint", slots_ckpt(env)] if agent == "objectzero" else []
    run_train(["--env", env, "--agent", agent, "--env-steps", "60"] + TINY + extra, tmp_path)
    rows = read_csv(tmp_path / "progress.csv")
    assert int(rows[-1]["env_steps"]) >= 60
    assert int(rows[-1]["updates"]) > 0  # it learned, not only acted
    assert 0.0 <= float(rows[-1]["success_rate"]) <= 1.0
    ck = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))
    assert ck["counters"]["env_steps"] == int(rows[-1]["env_steps"])
    assert ck["replay"]["size"] > 24  # transitions plus the final row of each finished episode


def test_resume_continues_counters(tmp_path):
    args = ["--env", "Shapes2D", "--agent", "ez-v2"] + TINY
    run_train(args + ["--env-steps", "30"], tmp_path)
    first_ck = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))
    first, first_timers = first_ck["counters"], first_ck["timers"]
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "minizero", "train.py"), "--run-dir", str(tmp_path)]
                          + args + ["--env-steps", "60", "--resume", "--lr", "0.1"], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode != 0 and "--lr 0.001 (given: 0.1)" in proc.stderr, proc.stderr[-1500:]  # not silently
    run_train(args + ["--env-steps", "60", "--resume"], tmp_path)
    ck = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))
    c = ck["counters"]
    assert first["env_steps"] >= 30 and c["env_steps"] >= 60 and c["resumes"] == 1
    # the learner owes updates by the replay ratio over all env steps, across the resume
    assert c["updates"] == int((c["env_steps"] - 16) * 0.5)
    rows = read_csv(tmp_path / "progress.csv")
    assert [int(r["env_steps"]) for r in rows] == sorted(int(r["env_steps"]) for r in rows)
    assert int(rows[0]["env_steps"]) == first["env_steps"]  # the first run's log is kept
    for k in ("search", "learn", "eval"):  # the cumulative time columns continue across the resume
        assert ck["timers"][k] >= first_timers[k] > 0
        assert float(rows[-1][f"time_{k}"]) >= float(rows[0][f"time_{k}"])


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_or_kill_saves_a_checkpoint_that_resumes(tmp_path, sig):
    """Started as a background job is (SIGINT ignored, e.g. `nohup ... &`), Ctrl-C's signal and `kill`'s both save."""
    args = ["--env", "Shapes2D", "--agent", "ez-v2"] + tiny(checkpoint_interval=20)
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "train.py"), "--run-dir", str(tmp_path),
           "--env-steps", "100000"] + args
    code, err = interrupt_when(cmd, str(tmp_path / "checkpoint.pt"), sig)  # the first periodic checkpoint: it runs
    assert code == 128 + sig and "interrupted: saved" in err, (code, err[-2000:])  # 130 / 143: a script can tell
    assert f"--run-dir {tmp_path} --resume" in err and "Traceback" not in err
    c = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]
    assert 20 <= c["env_steps"] < 100000
    run_train(args + ["--env-steps", str(c["env_steps"] + 10), "--resume"], tmp_path)
    c2 = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]
    assert c2["env_steps"] >= c["env_steps"] + 10 and c2["updates"] >= c["updates"] and c2["resumes"] == 1


def test_same_seed_same_first_losses(tmp_path):
    def losses(d):
        cfg = train.parse_config(["--env", "Shapes2D", "--agent", "ez-v2", "--env-steps", "40", "--run-dir", str(d),
                                  "--seed", "3"] + TINY)
        train.train(cfg)
        return [(r["loss_total"], r["loss_value"], r["loss_policy"]) for r in read_csv(d / "progress.csv")]

    a, b = losses(tmp_path / "a"), losses(tmp_path / "b")
    assert a == b and float(a[0][0]) > 0


def test_adamw_keeps_the_weights_that_adam_s_coupled_decay_erases():
    """Where the data's gradient is much weaker than wd * w (a head on a reward that is almost always 0), Adam's
    coupled L2 shrinks every weight by ~lr per step; AdamW's decoupled decay barely touches it."""
    kept = {}
    for name in ("adam", "adamw"):
        torch.manual_seed(0)
        layer = torch.nn.Linear(8, 8)
        w0 = layer.weight.detach().abs().mean()
        opt = train.make_optimizer(layer, train.parse_config(["--optimizer", name, "--lr", "1e-3"]))
        x = torch.randn(64, 8)
        for _ in range(400):
            loss = 1e-9 * (layer(x) * torch.randn(64, 8)).mean()  # a faint data gradient, no direction
            opt.zero_grad()
            loss.backward()
            opt.step()
        kept[name] = float(layer.weight.detach().abs().mean() / w0)
    assert kept["adam"] < 0.2 and kept["adamw"] > 0.99, kept


def test_missing_slots_checkpoint_names_the_fix(tmp_path):
    cfg = train.parse_config(["--env", "Shapes2D", "--slots-checkpoint", str(tmp_path / "none.pt"),
                              "--run-dir", str(tmp_path / "run")])
    with pytest.raises(train.StartError, match="pretrain_slots.py pretrain"):
        train.train(cfg)
    assert not (tmp_path / "run").exists()  # refused before the run dir was made


def test_resume_from_corrupt_checkpoint_is_refused(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt"):
        train.load_checkpoint(str(tmp_path / "checkpoint.pt"))


def test_non_finite_loss_names_the_term():
    means = {"value": torch.tensor(1.0), "policy": torch.tensor(float("nan"))}
    with pytest.raises(FloatingPointError, match="non-finite policy loss"):
        train.check_finite(torch.tensor(1.0), means, 7, "runs/x/checkpoint.pt")


def test_scale_grad_halves_the_gradient_only():
    x = torch.ones(3, requires_grad=True)
    y = train.scale_grad(x, 0.5)
    y.sum().backward()
    assert torch.equal(y, torch.ones(3)) and torch.allclose(x.grad, torch.full((3,), 0.5))


def test_oracle_slots_read_the_masks():
    seg = torch.zeros(1, 8, 8, dtype=torch.uint8)
    seg[0, 0:2, 4:8] = 1                      # object 1: rows 0-1, cols 4-7; object 2 absent
    obs = torch.zeros(1, 8, 8, 3, dtype=torch.uint8)
    obs[0, 0:2, 4:8] = torch.tensor([255, 0, 51], dtype=torch.uint8)
    s = selfplay.oracle_slots(obs.numpy(), seg.numpy(), 2)
    assert s.shape == (1, 2, 11)
    grid = torch.linspace(-1, 1, 8)
    present, cy, cx, y0, y1, x0, x1, size = s[0, 0, :8]
    assert present == 1 and torch.isclose(cy, grid[:2].mean()) and torch.isclose(cx, grid[4:].mean())
    assert (y0, y1, x0, x1) == (grid[0], grid[1], grid[4], grid[7])
    assert torch.isclose(size, torch.tensor(8 / 64).sqrt())
    torch.testing.assert_close(s[0, 0, 8:], torch.tensor([1.0, 0.0, 0.2]))
    assert torch.equal(s[0, 1], torch.zeros(11))   # an absent object is all zeros


def test_oracle_slots_need_objectzero(tmp_path):
    with pytest.raises(ValueError, match="--slots oracle needs --agent objectzero"):
        train.parse_config(["--slots", "oracle", "--agent", "ez-v2", "--run-dir", str(tmp_path)])
    with pytest.raises(ValueError, match="--reward-from 'action' is not known"):
        train.parse_config(["--reward-from", "action", "--run-dir", str(tmp_path)])
    with pytest.raises(ValueError, match="--reward-from transition needs --agent objectzero"):
        train.parse_config(["--reward-from", "transition", "--agent", "ez-v2", "--run-dir", str(tmp_path)])
    assert train.parse_config(["--env", "Shapes2D", "--agent", "ez-v2", "--run-dir", str(tmp_path)]).reward_from == "next"
    cfg = train.parse_config(["--env", "Shapes2D", "--slots", "oracle", "--run-dir", str(tmp_path)])
    assert cfg.reward_from == "transition"
    obs = selfplay.Observer(cfg, torch.device("cpu"))
    assert (obs.num_slots, obs.slot_dim) == (selfplay.ORACLE_OBJECTS["Shapes2D"], 11 * cfg.frame_stack)


def test_configure_cpu_flushes_denormals():
    from minizero.common import configure_cpu
    configure_cpu(0)
    assert torch.tensor([1e-40]).item() == 0.0       # a float32 denormal becomes zero on entry
    assert torch.tensor([1e-30]).item() != 0.0       # normal small floats are kept


def test_state_slots_are_the_env_s_object_states(tmp_path):
    """--slots state feeds info["object_state"] to the net (ObjectReaching, BlockLifting) and a tiny run trains on it."""
    with pytest.raises(ValueError, match="--slots state is implemented for ObjectReaching and BlockLifting, not Sha"):
        train.parse_config(["--env", "Shapes2D", "--slots", "state", "--run-dir", str(tmp_path)])
    with pytest.raises(ValueError, match="--slots state needs --agent objectzero"):
        train.parse_config(["--slots", "state", "--agent", "ez-v2", "--run-dir", str(tmp_path)])
    cfg = train.parse_config(["--slots", "state", "--frame-stack", "2", "--run-dir", str(tmp_path)])
    play = selfplay.SelfPlay(cfg, torch.device("cpu"), seed_offset=0)
    x = play.observer(play.obs, play.aux)
    assert play.observer.info_key == "object_state" and x.shape == (cfg.num_envs, 5, 28)
    torch.testing.assert_close(x[..., 14:], torch.as_tensor(play.aux))
    run_train(["--slots", "state", "--frame-stack", "1", "--env-steps", "40"] + TINY, tmp_path / "run")
    assert train.load_checkpoint(str(tmp_path / "run" / "checkpoint.pt"))["net_config"]["slot_dim"] == 14
    lift = train.parse_config(["--env", "BlockLifting", "--slots", "state", "--run-dir", str(tmp_path / "lift")])
    observer = selfplay.Observer(lift, torch.device("cpu"))
    env = selfplay.make_envs(lift, 1)[0]
    _, info = env.reset(seed=0)
    x = observer(np.zeros((1, 64, 64, 3), np.uint8), observer.aux(info)[None])
    assert x.shape == (1, 2, 14 * lift.frame_stack) and torch.equal(x[0, :, -14:], torch.as_tensor(info["object_state"]))
    env.close()


def test_stacked_frames_dynamics_predicts_only_the_newest_frame(tmp_path):
    """With --frame-stack 2 (the default) the net's dynamics shifts the older frame along and predicts the newest;
    --frame-stack 1 (the paper) predicts the whole slot."""
    run_train(["--slots", "state", "--frame-stack", "2", "--env-steps", "40"] + TINY, tmp_path / "run")
    nc = train.load_checkpoint(str(tmp_path / "run" / "checkpoint.pt"))["net_config"]
    assert nc["slot_dim"] == 28 and nc["stacked_frames"] == 2
    cfg = train.parse_config(["--slots", "state", "--frame-stack", "1", "--run-dir", str(tmp_path / "b")])
    play = selfplay.SelfPlay(cfg, torch.device("cpu"), seed_offset=0)
    assert train.net_config(cfg, play.envs[0], play.observer).stacked_frames == 1


def test_frame_stack_concatenates_each_env_s_last_observations():
    """Oldest first; an env whose episode starts again repeats its first observation; the nets read the result."""
    cfg = train.validate(train.Config(env="Shapes2D", agent="ez-v2", frame_stack=3, device="cpu"))
    observer = selfplay.Observer(cfg, torch.device("cpu"))
    o1, o2, o3 = (torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8).numpy() for _ in range(3))
    t = [torch.as_tensor(o) for o in (o1, o2, o3)]
    assert torch.equal(observer(o1), torch.cat([t[0]] * 3, -1))
    assert torch.equal(observer(o2), torch.cat([t[0], t[0], t[1]], -1))
    observer.reset([1])                                   # env 1 starts a new episode, env 0 goes on
    x = observer(o3)
    assert torch.equal(x[0], torch.cat([t[0][0], t[1][0], t[2][0]], -1)) and torch.equal(x[1], torch.cat([t[2][1]] * 3, -1))
    env = selfplay.make_envs(cfg, 1)[0]
    net = train.gnn.make_net(train.net_config(cfg, env, observer))
    assert net.config.in_channels == 9 and net.eval().initial_inference(x).value.shape == (2,)
    observer.reset()
    assert torch.equal(observer(o2), torch.cat([t[1]] * 3, -1))
    oracle = selfplay.Observer(train.validate(train.Config(env="Shapes2D", slots="oracle", frame_stack=2)), "cpu")
    assert oracle.slot_dim == 22


@pytest.mark.parametrize("agent,slots,stack", [("ez-v2", "learned", 1), ("objectzero", "oracle", 1),
                                               ("objectzero", "learned", 1), ("objectzero", "oracle", 2)])
def test_replay_keeps_every_frame_of_an_episode(agent, slots, stack):
    """What self-play stores for step t is what the agent saw at step t, not a view the next step overwrites."""
    cfg = train.validate(train.Config(env="Shapes2D", agent=agent, slots=slots, num_envs=1, num_simulations=2,
                                      num_candidates=2, hidden=16, max_episode_steps=6, device="cpu",
                                      frame_stack=stack))
    play = selfplay.SelfPlay(cfg, torch.device("cpu"), seed_offset=0)
    seen, observe = [], play.observer

    class Recording:  # a copy of everything the agent is shown, taken when it is shown
        reset, aux = staticmethod(observe.reset), staticmethod(observe.aux)

        def __call__(self, obs, seg=None):
            x = observe(obs, seg)
            seen.append(x[0].clone())
            return x

    play.observer = Recording()
    net = train.gnn.make_net(train.net_config(cfg, play.envs[0], observe))
    replay = train.make_replay(cfg, net.config, observe(play.obs, play.aux).shape[1:])
    observe.reset()
    gen, timers = torch.Generator().manual_seed(0), dict(encode=0.0, search=0.0, env=0.0)
    while replay.size == 0:
        play.step(net, replay, gen, timers)
    stored = replay.data["obs"][:replay.size]  # the 6 steps and the final observation
    assert len(stored) == 7
    torch.testing.assert_close(stored, torch.stack(seen[:7]).to(stored.dtype))
    assert not all(torch.equal(stored[0], s) for s in stored[1:])  # the episode did change the picture


def test_reanalysis_remakes_policy_targets_and_keeps_td_values_before_t1():
    import dataclasses

    cfg = train.validate(train.Config(env="Shapes2D", slots="oracle", frame_stack=1, num_envs=1, num_simulations=4,
                                      num_candidates=4, hidden=16, max_episode_steps=10, reanalyze_fraction=0.5,
                                      start_mix_step=10**9, device="cpu"))
    play = selfplay.SelfPlay(cfg, torch.device("cpu"), seed_offset=0)
    torch.manual_seed(0)
    net = train.gnn.make_net(train.net_config(cfg, play.envs[0], play.observer))
    replay = train.make_replay(cfg, net.config, (5, 11))
    gen, timers = torch.Generator().manual_seed(0), dict(encode=0.0, search=0.0, env=0.0)
    while replay.size == 0:
        play.step(net, replay, gen, timers)
    idx, cpu = torch.tensor([0, 1, 2, 3]), torch.device("cpu")
    targets_with = lambda c, update: train.make_targets(replay, idx, net, c, update, cpu)
    stored = targets_with(dataclasses.replace(cfg, reanalyze_fraction=0.0), 0)
    before_t1 = targets_with(cfg, 0)
    assert stored["reanalysed"] == 0 and before_t1["reanalysed"] == 2
    torch.testing.assert_close(before_t1["value"], stored["value"])  # before T1 every value target is TD
    assert not torch.allclose(before_t1["policy"][:2], stored["policy"][:2])  # a fresh search, fresh noise
    torch.testing.assert_close(before_t1["policy"][2:], stored["policy"][2:])
    # after T1, every sample older than T2: the reanalysed half also takes the search value (eq. 3)
    stale = targets_with(dataclasses.replace(cfg, start_mix_step=0, fresh_threshold=0), 1)
    assert not torch.allclose(stale["value"][:2], stored["value"][:2])
    torch.testing.assert_close(stale["value"][2:], stored["value"][2:])


def test_eval_only_evaluates_the_checkpoint_and_trains_nothing(tmp_path):
    args = ["--env", "Shapes2D", "--slots", "oracle"] + TINY
    run_train(args + ["--env-steps", "30"], tmp_path)
    before = (tmp_path / "checkpoint.pt").read_bytes()
    proc = run_train(args + ["--resume", "--eval-only"], tmp_path)
    assert "evaluation success rate" in proc.stdout and "without Gumbel noise" in proc.stdout
    proc = run_train(args + ["--resume", "--eval-only", "--eval-noise"], tmp_path)
    assert "with Gumbel noise" in proc.stdout
    assert (tmp_path / "checkpoint.pt").read_bytes() == before  # nothing trained, nothing written
    assert len(read_csv(tmp_path / "progress.csv")) == 1


def test_shapes2d_preset_sets_its_recipe_and_flags_still_override(tmp_path):
    cfg = train.parse_config(["--preset", "shapes2d", "--run-dir", str(tmp_path)])
    assert (cfg.env, cfg.replay_ratio, cfg.value_max, cfg.zero_init_heads, cfg.eval_noise) == \
        ("Shapes2D", 0.125, 5.0, False, True)
    assert cfg.reward_from == "transition"  # the Shapes2D default follows the preset's env
    cfg = train.parse_config(["--preset", "shapes2d", "--replay-ratio", "0.5", "--run-dir", str(tmp_path)])
    assert cfg.replay_ratio == 0.5 and cfg.lr == 1e-3
    assert (cfg.frame_stack, cfg.optimizer, cfg.start_training) == (1, "adam", 1000)  # its own recipe's
    cfg = train.parse_config(["--preset", "paper", "--run-dir", str(tmp_path)])  # the paper's values, not the CPU's
    assert (cfg.frame_stack, cfg.value_max, cfg.w_consistency, cfg.optimizer, cfg.hidden) == (1, 299.0, 2.0, "sgd", 512)


def reaching_replay(**overrides):
    """A tiny ObjectReaching (state slots, continuous actions) run's config, net and a replay of self-play rows."""
    cfg = train.validate(train.Config(**{**dict(slots="state", frame_stack=1, num_envs=1, num_simulations=4,
                                                num_candidates=4, hidden=16, max_episode_steps=8,
                                                reanalyze_fraction=0.5, device="cpu"), **overrides}))
    play = selfplay.SelfPlay(cfg, torch.device("cpu"), seed_offset=0)
    torch.manual_seed(0)
    net = train.gnn.make_net(train.net_config(cfg, play.envs[0], play.observer))
    replay = train.make_replay(cfg, net.config, (5, 14))
    gen, timers = torch.Generator().manual_seed(0), dict(encode=0.0, search=0.0, env=0.0)
    while replay.size < 12:
        play.step(net, replay, gen, timers)
    return cfg, net, replay, gen


def test_continuous_policy_loss_is_the_cross_entropy_to_the_improved_policy_over_the_candidates():
    cfg, net, replay, gen = reaching_replay()
    idx, cpu = torch.tensor([0, 1, 2, 3]), torch.device("cpu")
    tg = train.make_targets(replay, idx, net, cfg, 0, cpu)

    def policy_term(**changed):
        return float(train.unroll_loss(net, replay, idx, torch.ones(4), {**tg, **changed}, cfg, cpu)[1]["policy"].detach())

    other_pi = torch.softmax(torch.randn(tg["policy"].shape), -1) * (tg["policy"].sum(-1, keepdim=True) > 0)
    assert policy_term(policy=other_pi) != policy_term()                           # reads the improved policy
    assert policy_term(candidates=tg["candidates"] * 0.5) != policy_term()         # over the searched candidates
    with torch.no_grad():                                                          # k = 0 by hand
        mu, sigma = net.initial_inference(replay.data["obs"][tg["rows"][:, 0]]).policy
        logp = train.squashed_normal_log_prob(mu[:, None], sigma[:, None], tg["candidates"][:, 0])
        first = -(tg["policy"][:, 0] * logp).sum(-1) * tg["policy_mask"][:, 0]
    only_first = {**tg, "policy_mask": tg["policy_mask"] * (torch.arange(tg["policy_mask"].shape[1]) == 0)}
    got = train.unroll_loss(net, replay, idx, torch.ones(4), only_first, cfg, cpu)[1]["policy"]
    torch.testing.assert_close(got, first.mean())


def test_run_search_is_gumbel_search_with_the_configured_candidates_and_root_noise_from_its_generator():
    cfg, net, replay, _ = reaching_replay()
    x = replay.data["obs"][:3]
    out = selfplay.run_search(net, x, cfg, evaluation=False, gen=torch.Generator().manual_seed(7))
    with torch.no_grad():
        ref = mcts.gumbel_search(net.initial_inference(x), mcts.recurrent_fn_from_net(net), 4, 4,
                                 generator=torch.Generator().manual_seed(7), discount=cfg.discount,
                                 num_policy_samples=1, num_wide_samples=3, wide_scale=cfg.wide_scale)
    torch.testing.assert_close(out.candidates, ref.candidates)
    torch.testing.assert_close(out.continuous_action, ref.continuous_action)
    other = selfplay.run_search(net, x, cfg, evaluation=False, gen=torch.Generator().manual_seed(8))
    assert not torch.equal(other.candidates, out.candidates)                       # the generator's noise is used


# ----------------------------------------------------------------------------------------------
# The run's edges: bad input refused before any work, a run never replaced by accident, exit statuses, signals
# during a write, temp files of killed runs, the slots file of a resumed run, kill -9 at any moment.
# ----------------------------------------------------------------------------------------------
def refusal(argv, capsys) -> str:
    return refused_by(train.main, argv, capsys)


SLOTS_DIR = os.path.join(ROOT, "data", "slots")
REACHING = ["--agent", "objectzero", "--env", "ObjectReaching", "--slots-checkpoint"]
BAD_INPUTS = [  # (flags, the flag the message must name, the value or reason it must give)
    (["--eval-interval", "0"], "--eval-interval", "got 0"),
    (["--eval-interval", "-50"], "--eval-interval", "got -50"),
    (["--checkpoint-interval", "0"], "--checkpoint-interval", "got 0"),
    (["--target-update-interval", "0"], "--target-update-interval", "got 0"),
    (["--discount", "nan"], "--discount", "got nan"),
    (["--discount", "2"], "--discount", "got 2.0"),
    (["--discount", "0"], "--discount", "got 0.0"),
    (["--value-max", "0"], "--value-max", "got 0.0"),
    (["--replay-ratio", "nan"], "--replay-ratio", "got nan"),
    (["--replay-ratio", "-1"], "--replay-ratio", "got -1.0"),
    (["--replay-ratio", "1e-6"], "--replay-ratio", "owes no update"),
    (["--priority-alpha", "nan"], "--priority-alpha", "got nan"),
    (["--priority-beta", "inf"], "--priority-beta", "got inf"),
    (["--lr", "0"], "--lr", "got 0.0"),
    (["--max-grad-norm", "-1"], "--max-grad-norm", "got -1.0"),
    (["--w-value", "-1"], "--w-value", "got -1.0"),
    (["--reanalyze-fraction", "1.5"], "--reanalyze-fraction", "got 1.5"),
    (["--td-steps", "0"], "--td-steps", "got 0"),
    (["--num-unroll", "0"], "--num-unroll", "got 0"),
    (["--hidden", "0"], "--hidden", "got 0"),
    (["--max-episode-steps", "-1"], "--max-episode-steps", "got -1"),
    (["--seed", "-1"], "--seed", "got -1"),
    (["--env-steps", "0"], "--env-steps", "got 0"),
    (["--env-steps", "many"], "--env-steps", "many"),
    (["--batch-size", "100000"], "--batch-size", "100000"),
    (["--start-training", "40000"], "--start-training", "40000"),
    (["--frame-stack", "0"], "--frame-stack", "got 0"),
    (["--workers", "-1"], "--workers", "got -1"),
    (["--ray-address", "auto"], "--ray-address", "--workers"),
    (["--agent", "alphazero"], "--agent", "alphazero"),
    (["--env", "Pong"], "--env", "ObjectReaching"),
    (["--preset", "gpu"], "--preset", "gpu"),
    (["--optimizer", "rmsprop"], "--optimizer", "rmsprop"),
    (["--slots", "bogus"], "--slots", "bogus"),
    (["--device", "tpu"], "--device", "tpu"),
    pytest.param(["--device", "cuda"], "--device", "no CUDA GPU", id="cuda-without-a-gpu",
                 marks=pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")),
    (["--resume", "--overwrite"], "--overwrite", "--resume"),
    (["--eval-only"], "--eval-only", "--resume"),
    (["--resume"], "--resume", "no checkpoint"),
    (["--run-dir", "{file}"], "--run-dir", "is a file"),
    (["--run-dir", "{file}/run"], "--run-dir", "cannot be made"),
    (REACHING + [os.path.join(SLOTS_DIR, "BlockLifting_slate.pt")], "--slots-checkpoint", "BlockLifting frames"),
    (REACHING + [os.path.join(SLOTS_DIR, "Shapes2D_slate_cnn.pt")], "--slots-checkpoint", "Shapes2D frames"),
    (REACHING + ["{earlier}"], "--slots-checkpoint", "earlier ObjectReaching"),
    (REACHING + ["{file}.missing"], "--slots-checkpoint", "not found"),
]


@pytest.mark.parametrize("flags,flag,reason", BAD_INPUTS)
def test_bad_input_is_refused_by_name_before_any_work(flags, flag, reason, tmp_path, capsys, signal_handlers_kept):
    """Each bad flag value ends the command with one error line that names the flag and its value (or what is
    wrong with it), and the disk is as it was: no run dir made, no file touched."""
    (tmp_path / "file").write_text("not a folder")
    if "{earlier}" in flags:  # a checkpoint of Object Reaching's frames before the scene became CausalWorld's
        from minizero.slots import SLATE, SlateConfig, save_checkpoint
        save_checkpoint(str(tmp_path / "earlier.pt"), SLATE(SlateConfig(vocab_size=16, num_slots=4, slot_dim=16,
                                                                         d_model=16)), {"env": "ObjectReaching"})
    flags = [f.replace("{file}", str(tmp_path / "file")).replace("{earlier}", str(tmp_path / "earlier.pt"))
             for f in flags]
    before = disk_state(tmp_path)
    message = refusal(["--env", "Shapes2D", "--agent", "ez-v2", "--run-dir", str(tmp_path / "run")] + TINY + flags,
                      capsys)
    assert flag in message and reason in message and "Traceback" not in message, message
    assert disk_state(tmp_path) == before


def test_a_run_dir_holding_a_run_is_kept_unless_resumed_or_overwritten(tmp_path, capsys, signal_handlers_kept):
    args = ["--env", "Shapes2D", "--agent", "ez-v2", "--run-dir", str(tmp_path), "--env-steps", "30"] + TINY
    (tmp_path / "notes.txt").write_text("the user's own file")
    for held in (["checkpoint.pt"], ["progress.csv"], ["checkpoint.pt", "progress.csv"]):
        for name in held:
            (tmp_path / name).write_bytes(b"an earlier run's " + name.encode())
        before = disk_state(tmp_path)
        message = refusal(args, capsys)
        assert all(x in message for x in held + ["--resume", "--overwrite"]), message
        assert disk_state(tmp_path) == before
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "minizero", "train.py")] + args, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr and "--overwrite" in proc.stderr, proc.stderr
    assert disk_state(tmp_path) == before
    result = train.main(args + ["--overwrite"])
    assert result["interrupted"] == 0 and result["env_steps"] >= 30
    rows = read_csv(tmp_path / "progress.csv")
    assert [int(r["env_steps"]) for r in rows] == [result["env_steps"]]  # the new run's rows alone
    assert train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]["resumes"] == 0
    assert (tmp_path / "notes.txt").read_text() == "the user's own file"


def test_a_signal_during_a_checkpoint_write_waits_for_the_write(tmp_path, monkeypatch, signal_handlers_kept):
    """A SIGTERM that arrives while a periodic checkpoint is written stops the run once it is written; a second one
    during the emergency save is held too, so both saves finish and the run exits 143 with a checkpoint."""
    writes, real_save = [], train.atomic_torch_save

    def signalled_save(obj, path):
        os.kill(os.getpid(), signal.SIGTERM)  # arrives while the checkpoint is being written
        real_save(obj, path)
        writes.append(obj["counters"]["env_steps"])

    monkeypatch.setattr(train, "atomic_torch_save", signalled_save)
    with pytest.raises(SystemExit) as e:
        train.main(["--env", "Shapes2D", "--agent", "ez-v2", "--run-dir", str(tmp_path), "--env-steps", "100000"]
                   + tiny(checkpoint_interval=10))
    assert e.value.code == 128 + signal.SIGTERM
    assert len(writes) == 2 and 10 <= writes[0] == writes[1] < 100000  # the periodic save, then the emergency one
    assert train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]["env_steps"] == writes[0]
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temp file left behind


def test_temp_files_of_killed_runs_are_removed_at_the_start(tmp_path):
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()  # its PID now names no running process
    names = {"dead": f"checkpoint.pt.tmp{child.pid}", "own": f"progress.csv.tmp{os.getpid()}",
             "alive": f"checkpoint.pt.tmp{os.getppid()}", "other": "notes.txt.tmp1"}
    for name in names.values():
        (tmp_path / name).write_bytes(b"half a file")
    cfg = train.parse_config(["--env", "Shapes2D", "--agent", "ez-v2", "--run-dir", str(tmp_path)] + TINY)
    assert train.open_run(cfg) == (None, "")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([names["alive"], names["other"]])


def test_resume_refuses_a_slots_file_other_than_the_run_s(tmp_path, capsys, signal_handlers_kept, slots_ckpt):
    slots_file = tmp_path / "slots.pt"
    slots_file.write_bytes(open(slots_ckpt("Shapes2D"), "rb").read())
    args = ["--env", "Shapes2D", "--slots-checkpoint", str(slots_file), "--run-dir", str(tmp_path / "run"),
            "--env-steps", "30"] + TINY
    train.main(args)
    ck = train.load_checkpoint(str(tmp_path / "run" / "checkpoint.pt"))
    assert ck["slots_sha256"] == train.file_sha256(str(slots_file))
    original = slots_file.read_bytes()
    blob = torch.load(slots_file, weights_only=True)
    name = next(k for k, v in blob["state_dict"].items() if v.is_floating_point())
    blob["state_dict"][name] += 0.01  # the same format, env and shapes: only the weights differ
    torch.save(blob, slots_file)
    before = disk_state(tmp_path / "run")
    message = refusal(args + ["--resume"], capsys)
    assert "--resume" in message and "not the file this run started with" in message, message
    assert disk_state(tmp_path / "run") == before
    slots_file.write_bytes(original)
    resumed, _ = train.open_run(train.parse_config(args + ["--resume"]))
    assert resumed["counters"] == ck["counters"]


def kill_9(cmd, run_dir, at) -> int:
    """Start cmd and SIGKILL it: at="write" the moment a checkpoint or CSV temp file shows up after its first
    checkpoint (mid-write, when the poll catches one; else just after that write), or `at` seconds after the
    start. Returns the exit status (-9, or 0 if it finished first)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt, start = os.path.join(run_dir, "checkpoint.pt"), time.time()
    first = os.path.getmtime(ckpt) if os.path.exists(ckpt) else None
    while proc.poll() is None and time.time() < start + 240:
        if at != "write":
            if time.time() > start + at:
                break
        elif first is None:
            first = os.path.getmtime(ckpt) if os.path.exists(ckpt) else None
        elif any(common.TEMP_FILE.match(n) for n in os.listdir(run_dir)) or os.path.getmtime(ckpt) != first:
            break
        time.sleep(0.001)
    proc.kill()
    return proc.wait()


def test_kill_9_at_any_moment_then_resume_loses_nothing_that_was_saved(tmp_path):
    """kill -9 during a checkpoint write, then once more at a moment into the resumed run: every checkpoint left is
    whole, and resuming to the end gives counters that owe no update, one CSV row per evaluation (none lost, none
    twice) equal to the checkpoint's log, and no temp file. The last run goes on 32 env steps past the others, so its
    fresh episodes (a resume drops those under way) end and fill the replay."""
    args = ["--env", "Shapes2D", "--slots", "oracle"] + tiny(checkpoint_interval=8, eval_interval=8, replay_ratio=0.25)
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "train.py"), "--run-dir", str(tmp_path),
           "--env-steps", "40"] + args
    assert kill_9(cmd, str(tmp_path), "write") == -signal.SIGKILL
    saved = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]
    kill_9(cmd + ["--resume"], str(tmp_path), random.Random(0).uniform(2, 9))  # in its start-up or its training
    assert train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]["env_steps"] >= saved["env_steps"]
    run_train(args + ["--env-steps", "72", "--resume"], tmp_path)
    ck = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))
    c, log, rows = ck["counters"], ck["log"], read_csv(tmp_path / "progress.csv")
    assert c["env_steps"] >= 72 and c["updates"] == int((c["env_steps"] - 16) * 0.25) and 1 <= c["resumes"] <= 2
    steps = [int(r["env_steps"]) for r in rows]
    assert [s // 8 for s in steps] == list(range(1, c["env_steps"] // 8 + 1))  # one row per 8 steps: none lost or twice
    assert steps[-1] == c["env_steps"]
    assert [(int(r["env_steps"]), int(r["updates"])) for r in rows] == [(r["env_steps"], r["updates"]) for r in log]
    assert not [n for n in os.listdir(tmp_path) if common.TEMP_FILE.match(n)]


def test_a_slots_checkpoint_of_another_image_size_is_refused_before_any_work(tmp_path, capsys, signal_handlers_kept):
    small = small_slots_checkpoint(tmp_path)
    message = refusal(["--env", "Shapes2D", "--slots-checkpoint", small, "--run-dir", str(tmp_path / "run"),
                       "--env-steps", "30"] + TINY, capsys)
    assert "32x32" in message and "64x64" in message, message
    assert not (tmp_path / "run").exists()


def test_oracle_tip_slots_add_the_fingertip_pixel(tmp_path):
    """--slots oracle-tip: the oracle's five objects and a sixth, one pixel at the fingertip; ObjectReaching only."""
    with pytest.raises(ValueError, match="--slots oracle-tip is implemented for ObjectReaching only"):
        train.parse_config(["--env", "Shapes2D", "--slots", "oracle-tip", "--run-dir", str(tmp_path)])
    cfg = train.parse_config(["--slots", "oracle-tip", "--frame-stack", "1", "--run-dir", str(tmp_path)])
    plain = train.parse_config(["--slots", "oracle", "--frame-stack", "1", "--run-dir", str(tmp_path)])
    tip, oracle = selfplay.Observer(cfg, torch.device("cpu")), selfplay.Observer(plain, torch.device("cpu"))
    assert (tip.num_slots, tip.slot_dim) == (6, 11)
    env = selfplay.make_envs(cfg, 1)[0]
    obs, info = env.reset(seed=3)
    grid = torch.linspace(-1, 1, obs.shape[0])
    for _ in range(5):
        seg = tip.aux(info)
        assert set(np.unique(seg)) <= set(range(7)) and (seg == 6).sum() == 1
        s, o = tip(obs[None], seg[None])[0], oracle(obs[None], info["segmentation"][None])[0]
        torch.testing.assert_close(s[1:5], o[1:5])                    # the cubes are the oracle's
        assert torch.allclose(s[0, 1:3], o[0, 1:3], atol=0.05)       # the finger loses at most its tip pixel
        col, row = np.floor(info["fingertip_pixel"]).astype(int)
        torch.testing.assert_close(s[5, 1:3], torch.stack([grid[row], grid[col]]))
        obs, *_, info = env.step(env.action_space.sample())


def test_target_values_are_the_target_net_s_values_kept_until_the_refresh_clears_them():
    """make_targets with a TargetValues gives the value targets it gives without one; the values it keeps are
    read, not recomputed, while the target net is unchanged (so a changed net is not seen), and learn_step's
    copy of the net into the target net clears them, so the next targets are the new net's."""
    cfg, net, replay, gen = reaching_replay(reanalyze_fraction=0.0, target_update_interval=2)
    idx, cpu = torch.tensor([0, 1, 2, 3]), torch.device("cpu")
    target = train.gnn.make_net(net.config)
    target.load_state_dict(net.state_dict())
    values = train.TargetValues()
    fresh = train.make_targets(replay, idx, target, cfg, 0, cpu)["value"]
    encoded, initial_value = [], target.initial_value
    target.initial_value = lambda x: encoded.append(len(x)) or initial_value(x)  # counts the rows valued
    kept = train.make_targets(replay, idx, target, cfg, 0, cpu, values=values)["value"]
    torch.testing.assert_close(kept, fresh)
    assert values.known.sum() < idx.numel() * (cfg.num_unroll + 1)  # each bootstrap row valued once
    assert encoded == [int(values.known.sum())]                     # in one call, each distinct row once
    train.make_targets(replay, idx, target, cfg, 0, cpu, values=values)
    assert encoded == [int(values.known.sum())]                     # the same batch again: nothing re-valued
    target.initial_value = initial_value
    with torch.no_grad():
        for p in target.parameters():
            p.add_(0.5 * torch.randn_like(p))
    changed = train.make_targets(replay, idx, target, cfg, 0, cpu)["value"]
    assert not torch.allclose(changed, fresh)
    torch.testing.assert_close(train.make_targets(replay, idx, target, cfg, 0, cpu, values=values)["value"], fresh)
    opt = train.make_optimizer(net, cfg)
    train.learn_step(net, target, opt, replay, cfg, 0, gen, cpu, values=values)  # update 0: no copy yet
    assert values.known.any()
    train.learn_step(net, target, opt, replay, cfg, 1, gen, cpu, values=values)  # update 1: the copy
    assert not values.known.any()
    torch.testing.assert_close(train.make_targets(replay, idx, target, cfg, 2, cpu, values=values)["value"],
                               train.make_targets(replay, idx, target, cfg, 2, cpu)["value"])
