"""Where the learner's time goes: one update of train.py split into its phases (paper §3.2, eq. 1).

Builds the default run's nets (or any train.py flags), fills a replay with episodes of the right shapes (random
slots, actions and search targets: an update's cost depends on the shapes, not the values), then times updates of
train.learn_step, split into sampling, value targets (the target net on the TD bootstrap rows it has not valued
since its last refresh, train.TargetValues: few once the warm-up updates have valued most rows, so the run's own
timers, --progress below, give the cost over whole refresh intervals), reanalysis (a fresh search with the
target net), the unroll forward of eq. 1, backward and the optimiser step. With
--reanalysis-workers N the search runs in Ray actors one batch ahead: "sample" then includes sending the next
batch's roots, and "reanalysis" is the learner's wait for this batch's search.

`--progress CSV` instead reads a run's progress.csv and prints what each 1k env steps cost between two of its rows,
split into learning, search, env stepping, evaluation and slot encoding (the main job's benchmark; its timers are
cumulative seconds).

Run: python benchmarks/bench_train.py                        (the default run: ObjectReaching, learned slots)
     python benchmarks/bench_train.py --updates 50 --agent ez-v2    (any train.py flags)
     python benchmarks/bench_train.py --reanalysis-workers 1        (reanalysis in a Ray actor, one batch ahead)
     python benchmarks/bench_train.py --progress runs/ObjectReaching_objectzero_s0/progress.csv --rows 1 2
"""

import argparse
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from minizero import gnn, train  # noqa: E402
from minizero.selfplay import Observer, make_envs  # noqa: E402


def filled_replay(cfg, net, obs_shape, episodes: int, length: int, gen: torch.Generator):
    """A replay of `episodes` episodes of `length` steps with random contents of the run's shapes."""
    c = net.config
    replay = train.make_replay(cfg, c, obs_shape)
    M = cfg.num_candidates if c.continuous else c.num_actions
    for e in range(episodes):
        if cfg.agent == "ez-v2":
            obs = [torch.randint(0, 256, obs_shape, dtype=torch.uint8, generator=gen) for _ in range(length + 1)]
        else:
            obs = [torch.randn(obs_shape, generator=gen) for _ in range(length + 1)]
        act = (lambda: torch.rand(c.action_dim, generator=gen) * 2 - 1) if c.continuous else \
            (lambda: torch.randint(c.num_actions, (), generator=gen))
        ep = {"obs": obs, "action": [act() for _ in range(length)],
              "reward": [torch.rand((), generator=gen) for _ in range(length)],
              "policy": [torch.softmax(torch.randn(M, generator=gen), 0) for _ in range(length)],
              "candidates": [torch.rand(M, c.action_dim, generator=gen) * 2 - 1 if c.continuous else torch.zeros(0)
                             for _ in range(length)],
              "root_value": [torch.rand((), generator=gen) for _ in range(length)]}
        replay.add_episode(ep, terminated=bool(e % 2))
    return replay


PHASES = ("learn", "search", "env", "eval", "encode")


def cost_per_1k(csv_path: str, first: int, last: int) -> dict:
    """Wall seconds per 1k env steps between rows `first` and `last` (0 = the first evaluation) of a progress.csv,
    and each timer's share of them; also the seconds per update."""
    import csv
    rows = list(csv.DictReader(open(csv_path)))
    a, b = rows[first], rows[last]
    steps = (int(b["env_steps"]) - int(a["env_steps"])) / 1000
    if steps <= 0:
        raise ValueError(f"rows {first} and {last} of {csv_path} span no env steps; pick two rows in order")
    out = {"wall": (float(b["wall_time"]) - float(a["wall_time"])) / steps}
    out.update({k: (float(b[f"time_{k}"]) - float(a[f"time_{k}"])) / steps for k in PHASES})
    updates = int(b["updates"]) - int(a["updates"])
    out["s_per_update"] = (float(b["time_learn"]) - float(a["time_learn"])) / updates if updates else float("nan")
    return out


def main(argv=None):
    if argv is None:
        argv = sys.argv[1:]
    if "--progress" in argv:
        q = argparse.ArgumentParser(description="cost per 1k env steps from a run's progress.csv")
        q.add_argument("--progress", required=True)
        q.add_argument("--rows", type=int, nargs=2, default=(0, -1), help="the two rows (0 = the first evaluation)")
        a = q.parse_args(argv)
        c = cost_per_1k(a.progress, *a.rows)
        print("wall s per 1k env steps:", round(c["wall"], 1), "|", ", ".join(f"{k} {c[k]:.1f}" for k in PHASES),
              f"| {c['s_per_update']:.2f} s per update")
        return c
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=30, help="timed updates (after 3 untimed ones)")
    p.add_argument("--episodes", type=int, default=100, help="episodes in the replay")
    p.add_argument("--update-index", type=int, default=10_000,
                   help="the update number the targets are made for (after start_mix_step, stale rows use the "
                        "search value as eq. 3 says)")
    args, train_flags = p.parse_known_args(argv)                               # the rest are train.py's flags
    cfg = train.parse_config(train_flags)
    device = train.pick_device(cfg.device)
    train.configure_cpu(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    env = make_envs(cfg, 1)[0]
    observer = Observer(cfg, device)
    net = gnn.make_net(train.net_config(cfg, env, observer)).to(device)
    obs, info = env.reset(seed=0)
    obs_shape = observer(obs[None], np.asarray(info[observer.info_key])[None]).shape[1:]
    env.close()
    target_net = gnn.make_net(net.config).to(device)
    target_net.load_state_dict(net.state_dict())
    target_net.requires_grad_(False)
    opt = train.make_optimizer(net, cfg)
    length = cfg.max_episode_steps or 100
    replay = filled_replay(cfg, net, obs_shape, args.episodes, length, gen)
    batches = None                                                             # --reanalysis-workers N: Ray actors
    if cfg.reanalysis_workers:
        from minizero.workers import RayBatches
        batches = RayBatches(cfg, net.config)
    values = train.TargetValues()                                              # as train.py keeps them
    for u in range(3):                                                         # warm-up: allocator, caches
        train.learn_step(net, target_net, opt, replay, cfg, args.update_index + u, gen, device, batches=batches,
                         values=values)
    phases = train.Phases()
    t = time.perf_counter()
    for u in range(3, 3 + args.updates):
        train.learn_step(net, target_net, opt, replay, cfg, args.update_index + u, gen, device, phases=phases,
                         batches=batches, values=values)
    per_update = (time.perf_counter() - t) / args.updates
    if batches:
        batches.close()
    print(f"{cfg.agent} {cfg.env}: batch {cfg.batch_size}, unroll {cfg.num_unroll}, hidden {cfg.hidden}, "
          f"reanalyse {cfg.reanalyze_fraction:g} of the batch with {cfg.num_simulations} simulations"
          f"{f' in {cfg.reanalysis_workers} Ray actor(s)' if cfg.reanalysis_workers else ''}, "
          f"{torch.get_num_threads()} thread(s), {device}")
    print("| phase | ms per update | share |")
    print("|---|---|---|")
    for name, sec in phases.seconds.items():
        print(f"| {name} | {1000 * sec / args.updates:.1f} | {sec / args.updates / per_update:.0%} |")
    print(f"| **total** | **{1000 * per_update:.1f}** | 100% |")
    return per_update, {k: v / args.updates for k, v in phases.seconds.items()}


if __name__ == "__main__":
    main()
