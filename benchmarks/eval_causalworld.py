"""Evaluate trained ObjectZero agents on the real CausalWorld simulator (OCRL's "cw-target" task) and on ours.

For each train.py run dir (its checkpoint.pt), the agent acts as train.py's evaluation does (the noise-free
Gumbel search on its learned model, one env, slots from its frozen extractor reset at every episode start) in:

  causalworld  OCRL's CwTargetEnv (envs/cw_envs/target.py, config cw-target-N4C4S1S1-hard), imported from an
               OCRL checkout and built as benchmarks/record_causalworld.py builds it (make_env, OCRL_CONFIG).
               Every episode is the first of a fresh CwTargetEnv(config, seed). OCRL's wrapper sets
               info["is_success"] = reward > 0, and the sparse reward is positive exactly when the moving
               fingertip touches the blue target cube (mean |tip - centre| < 0.021 m). Touching any cube ends
               the episode; so does CausalWorld's time limit (episode_length > 125, i.e. 126 steps). Success =
               is_success on the episode's last step; a failure either touched another cube or ran out of time,
               and the CSV keeps the share of episodes that ran out of time (timeout_*).
  ours         minizero's ObjectReachingEnv, with the time limit set to CausalWorld's (126 steps) whatever the
               run trained with, and the same loop.

The CSV's seconds cover both; the printed s/episode of CausalWorld include building a fresh CausalWorld per episode.

Observations need no conversion: OCRL's image wrapper (CausalRLRenderAndStateWrapper + SelectObsKeyWrapper
"image") returns CausalWorld's 320x240 RGB render resized by PIL bilinear to uint8 [64, 64, 3], values 0..255,
channels last in RGB order, which is our env's layout and envs.ObjectReachingEnv.ocrl_frame's render path
(our observation itself is a cheaper composite of that render, within ~2 grey levels: tests/test_causalworld.py).
The script checks shape and dtype of every frame.

Episode e of --seed s uses env seed 10_000 + 100_000 * s + e on both simulators (their layouts differ: each
samples its own), and the search's torch generator is seeded with s. Only image agents are evaluated: a run with
--slots state / oracle reads the simulator's state or masks, which CausalWorld's frames do not give.

It needs the side venv with CausalWorld 1.2, torch and minizero (data/reference/README.md):

  ~/cwvenv/bin/python benchmarks/eval_causalworld.py --run-dir runs/ObjectReaching_objectzero_s0 \
      --episodes 100 --ocrl ~/OCRL --out data/results/ObjectReaching/objectzero/causalworld_eval.csv
"""
import argparse
import os
import sys
import time

import numpy as np
import torch

from minizero import selfplay

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIELDS = ["run_dir", "env_steps", "seed", "episodes", "success_causalworld", "success_ours", "timeout_causalworld",
          "timeout_ours", "ours_episodes", "seconds"]


def load_agent(run_dir: str):
    """(cfg, net, its env steps) of a run dir, refusing what is not an image-slot ObjectZero agent on Object Reaching."""
    from minizero import gnn, train

    path = os.path.join(run_dir, "checkpoint.pt")
    if not os.path.isdir(run_dir):
        raise SystemExit(f"error: run dir {run_dir!r} does not exist")
    if not os.path.exists(path):
        raise SystemExit(f"error: {run_dir!r} has no checkpoint.pt (train.py writes one every --checkpoint-interval)")
    ck = train.load_checkpoint(path)                                   # weights_only=True, format checked
    cfg = train.saved_config(ck["config"])
    if cfg.agent != "objectzero":
        raise SystemExit(f"error: {run_dir!r} is a {cfg.agent!r} agent; this evaluates ObjectZero (--agent objectzero)")
    if cfg.slots != "learned":
        raise SystemExit(f"error: {run_dir!r} was trained with --slots {cfg.slots}, which reads the simulator's "
                         f"{'state' if cfg.slots.startswith('state') else 'object masks'}, not images; CausalWorld's "
                         "frames give only images, so only --slots learned runs can be evaluated on it")
    if cfg.env != "ObjectReaching":
        raise SystemExit(f"error: {run_dir!r} is a {cfg.env} run; CausalWorld's target task is ObjectReaching")
    if not os.path.isabs(cfg.slots_checkpoint) and not os.path.exists(cfg.slots_checkpoint):
        cfg.slots_checkpoint = os.path.join(ROOT, cfg.slots_checkpoint)  # train.py's default is repo-relative
    net = gnn.make_net(ck["net_config"])
    net.load_state_dict(ck["net"])
    return cfg, net.eval(), ck["counters"]["env_steps"]


def play(net, cfg, observer, reset, step, gen) -> tuple[bool, int]:
    """One episode: reset() -> frame, step(action) -> (frame, done, success). Returns (success, steps)."""
    observer.reset()
    frame, done, success, t = reset(), False, False, 0
    while not done:
        if not (isinstance(frame, np.ndarray) and frame.shape == (64, 64, 3) and frame.dtype == np.uint8):
            raise ValueError(f"expected a uint8 [64, 64, 3] frame, got {getattr(frame, 'dtype', type(frame))} "
                             f"{getattr(frame, 'shape', '')}")
        out = selfplay.run_search(net, observer(frame[None]), cfg, evaluation=True, gen=gen)
        frame, done, success = step(selfplay.env_action(out, 0))
        t += 1
    return success, t


def outcomes(results: list[tuple[bool, int]], limit: int) -> tuple[float, float]:
    """(success rate, share of episodes that ran out of time) of play()'s (success, steps) results; the rest of the
    episodes touched another cube first. NaN for no episodes."""
    if not results:
        return float("nan"), float("nan")
    return (float(np.mean([s for s, _ in results])),
            float(np.mean([not s and n >= limit for s, n in results])))


def frame_difference(cw_env, cw_frame) -> float:
    """Mean |difference| (grey levels) between CausalWorld's first frame and ours.ocrl_frame() of the same layout."""
    import record_causalworld as R
    from minizero.envs import ObjectReachingEnv

    pos, colors, target = R.Reader(cw_env).cubes()
    ours = ObjectReachingEnv(segmentation=False)
    ours.reset(options=dict(cube_positions=pos, cube_colors=colors, target=target))
    diff = float(np.abs(ours.ocrl_frame().astype(float) - cw_frame).mean())
    ours.close()
    return diff


def evaluate_causalworld(net, cfg, observer, CwTargetEnv, seeds, gen):
    import record_causalworld as R

    results, limit = [], None
    for seed in seeds:
        env = R.make_env(CwTargetEnv, seed, render=True)   # render_mode "image": OCRL's 64x64 frames
        limit = env.unwrapped._max_episode_length + 1      # done when episode_length > max_episode_length

        def reset(env=env, first=not results):
            frame = env.reset()                            # a second reset would draw another layout
            if first:                                      # once: the frame is the one our env's render path makes
                print(f"first frame: uint8 {frame.shape}, mean |CausalWorld - ours.ocrl_frame()| = "
                      f"{frame_difference(env, frame):.3f} grey levels", flush=True)
            return frame

        def step(a, env=env):
            obs, reward, done, info = env.step(a)
            return obs, done, bool(info["is_success"])

        results.append(play(net, cfg, observer, reset, step, gen))
        env.close()
    return results, limit


def evaluate_ours(net, cfg, observer, seeds, gen, max_steps: int):
    from minizero.envs import ObjectReachingEnv

    env, results = ObjectReachingEnv(max_steps=max_steps, segmentation=False), []
    for seed in seeds:
        def step(a):
            obs, reward, term, trunc, info = env.step(a)
            return obs, term or trunc, bool(info["is_success"])

        results.append(play(net, cfg, observer, lambda: env.reset(seed=seed)[0], step, gen))
    env.close()
    return results


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir", nargs="+", required=True, help="train.py run dirs, each with checkpoint.pt")
    ap.add_argument("--episodes", type=int, default=100, help="episodes on the real CausalWorld")
    ap.add_argument("--ours-episodes", type=int, default=None, help="episodes on our env (default: --episodes)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ocrl", default="~/OCRL", help="OCRL checkout (github.com/jsikyoon/OCRL)")
    ap.add_argument("--out", default="data/results/ObjectReaching/objectzero/causalworld_eval.csv")
    args = ap.parse_args(argv)
    ours_episodes = args.episodes if args.ours_episodes is None else args.ours_episodes
    if args.episodes < 1 or ours_episodes < 0:
        raise SystemExit("error: --episodes must be >= 1 and --ours-episodes >= 0")
    agents = [(d, *load_agent(d)) for d in args.run_dir]   # every refusal before the slow part
    ocrl = os.path.abspath(os.path.expanduser(args.ocrl))
    if not os.path.exists(os.path.join(ocrl, "envs", "cw_envs", "target.py")):
        raise SystemExit(f"error: no OCRL checkout at {ocrl!r} (envs/cw_envs/target.py missing); see "
                         "data/reference/README.md for the side venv and the checkout")
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # record_causalworld: the shims, make_env
    sys.path.insert(0, os.path.join(ocrl, "envs"))                  # only envs/cw_envs (as record_causalworld)
    try:
        import record_causalworld  # noqa: F401  (numpy / CausalWorld shims on import)
        from cw_envs.target import CwTargetEnv
    except ImportError as e:
        raise SystemExit(f"error: {e}; run this with the side venv's python (~/cwvenv/bin/python, "
                         "data/reference/README.md)") from e
    from minizero.common import atomic_write_text, configure_cpu

    configure_cpu(1)
    first = 10_000 + 100_000 * args.seed
    lines = [",".join(FIELDS)]
    for run_dir, cfg, net, env_steps in agents:
        observer = selfplay.Observer(cfg, torch.device("cpu"))   # the run's frozen slot extractor
        gen = torch.Generator().manual_seed(args.seed)
        t0 = time.perf_counter()
        cw, limit = evaluate_causalworld(net, cfg, observer, CwTargetEnv, range(first, first + args.episodes), gen)
        t1 = time.perf_counter()
        ours = evaluate_ours(net, cfg, observer, range(first, first + ours_episodes), gen, limit)
        t2 = time.perf_counter()
        (cw_success, cw_timeout), (our_success, our_timeout) = outcomes(cw, limit), outcomes(ours, limit)
        for name, r, sec in (("causalworld", cw, t1 - t0), ("ours", ours, t2 - t1)):
            if r:
                steps, (success, timeout) = sum(n for _, n in r), outcomes(r, limit)
                print(f"{run_dir} {name}: success {success:.3f} over {len(r)} episodes (time limit {timeout:.3f}, "
                      f"another cube {1 - success - timeout:.3f}), {steps} steps, {sec / len(r):.2f} s/episode, "
                      f"{steps / sec:.1f} steps/s", flush=True)
        row = dict(run_dir=run_dir, env_steps=env_steps, seed=args.seed, episodes=args.episodes,
                   success_causalworld=round(cw_success, 4), success_ours=round(our_success, 4),
                   timeout_causalworld=round(cw_timeout, 4), timeout_ours=round(our_timeout, 4),
                   ours_episodes=ours_episodes, seconds=round(t2 - t0, 1))
        lines.append(",".join(str(row[f]) for f in FIELDS))
        atomic_write_text("\n".join(lines) + "\n", args.out)        # after each run: partial results survive
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
