"""Self-play and reanalysis in Ray actors (workers.py, `train.py --workers N --reanalysis-workers N`): what an actor
hands back, the targets of a batch re-searched in an actor, and tiny runs on a local Ray that hold the replay ratio
and resume. The Ray tests share one xdist worker
(`pytest -n 2 --dist loadgroup`), so that two local Ray instances never start side by side."""
import os
import signal
import sys

import pytest
import torch

from minizero import gnn, train, workers
from minizero.selfplay import Observer, make_envs
from conftest import ROOT, interrupt_when
from test_train import TINY, reaching_replay, read_csv, run_train, tiny


def test_player_hands_back_whole_episodes_and_their_steps():
    """An actor's chunk: at least the asked-for env steps, every finished episode whole (one more observation than
    actions, as the replay stores it), and the results line up with the episodes."""
    cfg = train.parse_config(["--env", "Shapes2D", "--slots", "oracle", "--run-dir", "unused"] + TINY)
    env, observer = make_envs(cfg, 1)[0], Observer(cfg, torch.device("cpu"))
    net = gnn.make_net(train.net_config(cfg, env, observer))
    player = workers.Player(cfg, net.config.to_dict(), seed_offset=0)
    steps, finished, episodes, timers = player.play_steps(net.state_dict(), 40)
    assert steps >= 40 and len(episodes) == len(finished) >= 2         # 12-step episodes in 2 envs
    for (ep, terminated), (ret, success) in zip(episodes, finished):
        assert len(ep["obs"]) == len(ep["action"]) + 1 == len(ep["reward"]) + 1
        assert abs(sum(ep["reward"]) - ret) < 1e-5
        assert terminated == success or not terminated               # Shapes2D ends early only on the goal
    assert timers["search"] > 0 and set(timers) == {"encode", "search", "env"}
    # the weights sent are the ones played with: a net whose policy is all on one action plays only it
    sd = {k: v.clone() for k, v in net.state_dict().items()}
    sd["policy_head.out.bias"] = torch.tensor([50.0] + [0.0] * (len(sd["policy_head.out.bias"]) - 1))
    _, _, episodes, _ = workers.Player(cfg, net.config.to_dict(), 0).play_steps(sd, 40)
    played = [int(a) for ep, _ in episodes for a in ep["action"]]
    assert played and set(played) == {0}


@pytest.mark.xdist_group("ray")
def test_a_run_resumed_with_two_workers_on_a_local_ray_keeps_the_replay_ratio(tmp_path):
    pytest.importorskip("ray")
    """Started in one process, resumed with two actors (the workers may change on --resume, like --threads)."""
    args = ["--env", "Shapes2D", "--agent", "objectzero", "--slots", "oracle"] + TINY
    run_train(args + ["--env-steps", "60"], tmp_path)
    first = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]
    run_train(args + ["--workers", "2", "--env-steps", "120", "--resume"], tmp_path)
    ck = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))
    c = ck["counters"]
    assert 60 <= first["env_steps"] and 120 <= c["env_steps"] and c["resumes"] == 1
    assert c["updates"] == int((c["env_steps"] - 16) * 0.5)         # the ratio owed, as in one process
    assert ck["replay"]["size"] > 24                                # the actors' episodes reached the replay
    rows = read_csv(tmp_path / "progress.csv")
    assert int(rows[0]["env_steps"]) == first["env_steps"] and int(rows[-1]["env_steps"]) == c["env_steps"]
    assert float(rows[-1]["time_search"]) > 0                       # the actors' timers are summed in
    assert not any(n.startswith("checkpoint.pt.tmp") for n in os.listdir(tmp_path))


@pytest.mark.xdist_group("ray")
def test_sigterm_with_workers_saves_and_says_so(tmp_path):
    """ray.init installs its own SIGTERM exit and ray.wait turns our stop exception into a plain KeyboardInterrupt;
    a run with both kinds of workers must still save, exit 143 and say how to resume."""
    pytest.importorskip("ray")
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "train.py"), "--run-dir", str(tmp_path), "--env", "Shapes2D",
           "--slots", "oracle", "--workers", "1", "--reanalysis-workers", "1", "--env-steps", "100000"] + \
        tiny(checkpoint_interval=20)
    code, err = interrupt_when(cmd, str(tmp_path / "checkpoint.pt"), signal.SIGTERM)
    assert code == 143 and "interrupted: saved" in err and "(SIGTERM)" in err, (code, err[-2000:])
    assert train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]["env_steps"] >= 20


@pytest.mark.xdist_group("ray")
def test_a_batch_re_searched_in_an_actor_gets_the_targets_the_learner_would_make():
    """RayBatches: the batch handed over is the one the learner's generator samples first, its targets equal the
    learner's own for the same rows (the same search, the same noise), the next batch is already sent, and a target
    net refreshed after update u reaches the actor with the batch sent at update u + 1 (the one sent at u, before
    the refresh, is searched with the net before it)."""
    pytest.importorskip("ray")
    cfg, net, replay, _ = reaching_replay(reanalysis_workers=1, target_update_interval=2)
    cpu = torch.device("cpu")
    batches = workers.RayBatches(cfg, net.config)
    try:
        gen = torch.Generator().manual_seed(3)
        expected_idx = replay.sample(cfg.batch_size, cfg.priority_alpha, cfg.priority_beta,
                                     torch.Generator().manual_seed(3))[0]
        target = gnn.make_net(net.config)
        target.load_state_dict(net.state_dict())

        def targets(update, net_now):  # the actor's search with net_now's TD values, and the learner's own
            idx, _, plan, searched = batches.next(replay, target, update, gen)
            got = train.make_targets(replay, idx, net_now, cfg, update, cpu, plan=plan, searched=searched)
            return idx, got, train.make_targets(replay, idx, net_now, cfg, update, cpu)

        def check(update, net_now):
            idx, got, here = targets(update, net_now)
            assert got["reanalysed"] == here["reanalysed"] == cfg.batch_size // 2
            for k in ("value", "policy", "candidates"):
                torch.testing.assert_close(got[k], here[k], rtol=0, atol=0)
            return idx

        assert torch.equal(check(0, net), expected_idx)
        assert batches.ahead[0] == 1                                  # update 1's batch is already being searched
        check(1, net)
        old = gnn.make_net(net.config)
        old.load_state_dict(target.state_dict())
        with torch.no_grad():                                        # the refresh after update 1
            for p in target.parameters():
                p.add_(0.05 * torch.randn_like(p))
        check(2, old)                                                # sent at update 1: the old net's search
        check(3, target)                                             # sent at update 2: the new one's
        _, got, here = targets(4, old)
        assert not torch.allclose(got["policy"], here["policy"])    # the check tells the two nets apart
    finally:
        batches.close()


@pytest.mark.xdist_group("ray")
def test_a_run_with_a_reanalysis_worker_keeps_the_ratio_and_resumes_with_both_kinds(tmp_path):
    pytest.importorskip("ray")
    args = ["--env", "Shapes2D", "--agent", "objectzero", "--slots", "oracle"] + TINY
    proc = run_train(args + ["--reanalysis-workers", "2", "--env-steps", "60"], tmp_path)  # the roots split in two
    assert "Ray actors: 0 self-play, 2 reanalysis" in proc.stderr
    first = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]
    proc = run_train(args + ["--workers", "1", "--reanalysis-workers", "1", "--env-steps", "120", "--resume"], tmp_path)
    assert "Ray actors: 1 self-play, 1 reanalysis" in proc.stderr
    c = train.load_checkpoint(str(tmp_path / "checkpoint.pt"))["counters"]
    assert 60 <= first["env_steps"] and first["updates"] == int((first["env_steps"] - 16) * 0.5)
    assert c["updates"] == int((c["env_steps"] - 16) * 0.5) and c["resumes"] == 1
    rows = read_csv(tmp_path / "progress.csv")
    assert int(rows[-1]["reanalysed"]) > 0 and float(rows[-1]["loss_policy"]) > 0
