"""roca.py: Q is built from the slot world model and is invariant to slot order; each optimizer moves only its own
nets; the model learns transitions, rewards and terminations; a tiny run writes train.py's CSV, `kill` saves a
checkpoint that --resume continues, and bad input is refused by name before any work."""
import os
import signal
import sys

import numpy as np
import pytest
import torch
from conftest import disk_state, interrupt_when, refused_by

from minizero import roca
from minizero.train import LOG_FIELDS, load_checkpoint

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
K, D, A = 5, 8, 3


def net_and_batch(frames=2, n=32, seed=0):
    torch.manual_seed(seed)
    net = roca.ROCA(D * frames, frames, A, hidden=16, gamma=0.9)
    s = torch.randn(n, K, D * frames)
    batch = {"s": s, "a": torch.rand(n, A) * 2 - 1, "r": torch.rand(n), "d": (torch.rand(n) < 0.3).float(),
             "s2": torch.cat([s[..., D:], torch.randn(n, K, D)], -1)}
    return net, batch


def test_q_is_the_models_reward_plus_the_discounted_continued_value_and_ignores_slot_order():
    net, b = net_and_batch()
    s, a = b["s"], b["a"]
    with torch.no_grad():
        nxt, r, c = net.model(s, a)
        q = net.q(s, a, net.values)
        v = torch.cat([h(nxt) for h in net.values], -1)
        torch.testing.assert_close(q, r[:, None] + 0.9 * torch.sigmoid(c)[:, None] * v)
        assert torch.equal(nxt[..., :D], s[..., D:])                        # older frame shifted, newest predicted
        perm = torch.randperm(K)
        torch.testing.assert_close(net.q(s[:, perm], a, net.values), q, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(net.model(s[:, perm], a)[0], nxt[:, perm], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(net.policy(s[:, perm], sample=False)[0], net.policy(s, sample=False)[0])
    a_pi, logp = net.policy(s)
    assert a_pi.abs().max() < 1 and torch.isfinite(logp).all()


def test_each_optimizer_moves_only_its_own_nets_and_targets_follow_by_tau():
    net, b = net_and_batch()
    cfg = roca.Config(tau=0.1)
    opts = roca.make_optimizers(net, cfg)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    a_pi, logp = net.policy(b["s"])
    l_actor = (logp - net.q(b["s"], a_pi, net.values).min(-1).values).mean()
    roca.step(opts["actor"], l_actor, list(net.actor.parameters()), 1e-3)   # the actor's loss reaches T, R and V
    norm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in net.actor.parameters()]))
    assert norm <= 1e-3 * 1.0001                                            # clipped before the step
    after = net.state_dict()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    assert moved and all(k.startswith("actor.") for k in moved)
    assert all(p.grad is None for p in net.transition.parameters())
    values = [p.clone() for p in net.values.parameters()]
    targets = [p.clone() for p in net.target_values.parameters()]
    roca.update(net, opts, b, cfg)
    for v0, t0, v1, t1 in zip(values, targets, net.values.parameters(), net.target_values.parameters()):
        torch.testing.assert_close(t1, t0 + 0.1 * (v1 - t0))                # Polyak toward the updated values
    assert not torch.equal(values[0], next(net.values.parameters()))


def test_the_value_target_subtracts_the_fixed_temperature_times_log_pi():
    net, b = net_and_batch()
    values = {}
    for alpha in (0.0, 0.5):
        cfg = roca.Config(ent_coef=alpha, lr=0.0)                            # lr 0: the nets stay where they are
        torch.manual_seed(1)
        values[alpha] = roca.update(net, roca.make_optimizers(net, cfg), b, cfg)["value"]
        with torch.no_grad():
            torch.manual_seed(1)                                             # the same a~ as the update drew
            a_new, logp = net.policy(b["s"])
            y = net.q(b["s"], a_new, net.target_values).min(-1).values - alpha * logp
            want = sum(torch.nn.functional.mse_loss(h(b["s"])[:, 0], y) for h in net.values).item()
        assert values[alpha] == pytest.approx(want, rel=1e-5)
    assert values[0.0] != pytest.approx(values[0.5], rel=1e-3)              # the temperature is in the target


def test_the_world_model_learns_transitions_rewards_and_terminations():
    net, b = net_and_batch(frames=1, n=64)
    b["s2"] = b["s"] * 0.5 + b["a"][:, None, :1]                            # a learnable next state
    b["r"] = b["a"][:, 0]
    b["d"] = (b["a"][:, 1] > 0).float()
    opts = roca.make_optimizers(net, roca.Config(lr=3e-3))
    first = roca.update(net, opts, b, roca.Config(lr=3e-3))
    for _ in range(150):
        last = roca.update(net, opts, b, roca.Config(lr=3e-3))
    assert last["consistency"] < 0.2 * first["consistency"] and last["reward"] < 0.2 * first["reward"]
    with torch.no_grad():
        c = torch.sigmoid(net.model(b["s"], b["a"])[2])
    assert ((c > 0.5).float() == 1 - b["d"]).float().mean() > 0.9             # continuation = not terminated


TINY = ["--env", "ObjectReaching", "--num-envs", "2", "--hidden", "16", "--batch-size", "8", "--start-training",
        "20", "--eval-interval", "40", "--eval-episodes", "2", "--max-episode-steps", "10", "--checkpoint-interval",
        "40", "--device", "cpu"]


def test_tiny_run_writes_the_csv_and_a_killed_run_resumes(tmp_path, slots_ckpt):
    args = TINY + ["--slots-checkpoint", slots_ckpt("ObjectReaching"), "--run-dir", str(tmp_path)]
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "roca.py")] + args
    code, err = interrupt_when(cmd + ["--env-steps", "100000"], str(tmp_path / "checkpoint.pt"), signal.SIGTERM)
    assert code == 143 and "interrupted: saved" in err, err[-2000:]
    ck = load_checkpoint(str(tmp_path / "checkpoint.pt"), (roca.FORMAT,))
    steps = ck["counters"]["env_steps"]
    assert steps >= 40 and ck["replay"]["size"] > 0
    result = roca.main(args + ["--env-steps", str(steps + 40), "--resume"])
    assert result["env_steps"] >= steps + 40 and result["updates"] > ck["counters"]["updates"]
    lines = open(tmp_path / "progress.csv").read().splitlines()
    assert lines[0].split(",") == LOG_FIELDS and len(lines) - 1 >= 2
    row = dict(zip(LOG_FIELDS, lines[-1].split(",")))
    assert 0 <= float(row["success_rate"]) <= 1 and np.isfinite(float(row["loss_consistency"]))


@pytest.mark.parametrize("flags,reason", [(["--env", "Shapes2D"], "continuous-action"), (["--tau", "2"], "--tau"),
                                          (["--env-steps", "0"], "--env-steps"), (["--resume"], "no checkpoint"),
                                          (["--slots-checkpoint", "nothing.pt"], "nothing.pt")])
def test_bad_input_is_refused_by_name_before_any_work(flags, reason, tmp_path, capsys, signal_handlers_kept):
    before = disk_state(tmp_path)
    message = refused_by(roca.main, TINY + ["--run-dir", str(tmp_path / "run")] + flags, capsys)
    assert reason in message and "Traceback" not in message, message
    assert disk_state(tmp_path) == before
