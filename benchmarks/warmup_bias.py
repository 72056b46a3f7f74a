"""What the warm-up plays: train.py's first start_training env steps, the untrained net's search (paper §3.2, §6).

Before the first update the agent acts through the search on its initial net. With value and reward heads of
random weights (the CPU preset's default) the search's Q tells the root candidates apart, and by the same
preference in every state, so the actions it takes and the improved-policy targets it stores lean one way.
With those heads zeroed (`--zero-init-heads`, EZ-V2's init) every candidate's Q is equal, and the warm-up plays
the initial policy (mu = 0), which spreads the actions evenly. Printed, over the warm-up's finished episodes: the
executed actions' mean and standard deviation per action dimension, the mean of each stored policy target's
highest-weighted candidate, the mean highest target weight (even weights: 1/M), the finished episodes and the
rewarded steps.

Run: python benchmarks/warmup_bias.py --steps 2000                                  (the default run)
     python benchmarks/warmup_bias.py --steps 2000 --agent ez-v2 [--zero-init-heads]  (any train.py flags)
"""

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from minizero import gnn, train  # noqa: E402
from minizero.selfplay import Observer, SelfPlay, make_envs  # noqa: E402


def warmup_stats(replay) -> dict:
    """The warm-up's statistics from the replay's rows (continuous actions)."""
    D, n = replay.data, replay.size
    acted = torch.arange(n) < D["episode_end"][:n]  # rows with an action (not an episode's final row)
    action, policy, cands = D["action"][:n][acted], D["policy"][:n][acted], D["candidates"][:n][acted]
    best = cands[torch.arange(len(cands)), policy.argmax(-1)]  # [N, action_dim]
    return {"transitions": int(acted.sum()), "episodes": int((~acted).sum()),
            "rewarded steps": int((D["reward"][:n][acted] > 0).sum()),
            "action mean": action.mean(0).numpy().round(2), "action std": action.std(0).numpy().round(2),
            "best candidate mean": best.mean(0).numpy().round(2),
            "highest target weight": round(float(policy.max(-1).values.mean()), 3),
            "even weight": round(1 / policy.shape[1], 3)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2000, help="warm-up env steps to play (summed over the envs)")
    args, train_flags = p.parse_known_args(argv)                               # the rest are train.py's flags
    cfg = train.parse_config(train_flags)
    device = train.pick_device(cfg.device)
    train.configure_cpu(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator(device=device).manual_seed(cfg.seed)
    env, observer = make_envs(cfg, 1)[0], Observer(cfg, device)
    obs, info = env.reset(seed=0)
    obs_shape = observer(obs[None], np.asarray(observer.aux(info))[None]).shape[1:]
    env.close()
    play = SelfPlay(cfg, device, seed_offset=0)
    net = gnn.make_net(train.net_config(cfg, play.envs[0], play.observer)).to(device)
    if not net.config.continuous:
        raise SystemExit(f"error: --env {cfg.env} has discrete actions; this benchmark reads continuous ones")
    replay = train.make_replay(cfg, net.config, obs_shape)
    timers, steps = dict(encode=0.0, search=0.0, env=0.0), 0
    while steps < args.steps:
        steps += play.step(net, replay, gen, timers)[0]
    stats = warmup_stats(replay)
    print(f"{cfg.agent} {cfg.env}, zero-init heads {cfg.zero_init_heads}, seed {cfg.seed}, {steps} env steps:")
    for k, v in stats.items():
        print(f"  {k}: {v}")
    return stats


if __name__ == "__main__":
    main()
