"""Environment speed (steps/s, uniform random actions), ObjectReaching's random-policy success rate, and the
random policy's return on the evaluation episodes of BlockLifting and Shapes2D (the reference of every curve).

    python benchmarks/bench_envs.py                              # all envs, 64 and 128 px
    python benchmarks/bench_envs.py --envs BlockLifting          # one env
    MUJOCO_GL=osmesa python benchmarks/bench_envs.py --envs BlockLifting   # compare GL backends

Columns: "obs" = step() with the RGB observation only (segmentation=False, what RL training uses),
"obs+mask" = step() with the segmentation mask too (what the frame collector uses), "physics" = the
simulator step alone, no rendering. Resets are included in the timing. A frame skip of 10 is part
of every ObjectReaching step.
"""
import argparse
import os
import time

import numpy as np

import minizero.envs as E


def steps_per_second(step, reset, seconds: float) -> float:
    """Run step() (which returns done) for about `seconds`, resetting when done; steps per second."""
    reset()
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        n += 1
        if step():
            reset()
    return n / (time.perf_counter() - start)


def bench_env(name: str, size: int, seconds: float, **kw) -> dict:
    rng = np.random.default_rng(0)
    out = {}
    for label, seg in (("obs", False), ("obs+mask", True)):
        env = E.make_env(name, size=size, segmentation=seg, **kw) if name != "Shapes2D" else E.make_env(name, size=size)
        sample = env.action_space.sample

        def step():
            _, _, terminated, truncated, _ = env.step(sample())
            return terminated or truncated
        out[label] = steps_per_second(step, lambda: env.reset(seed=int(rng.integers(1 << 30))), seconds)
        if label == "obs+mask":
            out["physics"] = physics_steps_per_second(env.unwrapped, seconds)
        env.close()
    return out


def physics_steps_per_second(u, seconds: float) -> float:
    """The simulator alone: pybullet PD loop, robosuite step, or the Shapes2D rules."""
    rng = np.random.default_rng(1)
    if isinstance(u, E.ObjectReachingEnv):
        def step():
            *_, touched = u._simulate(rng.uniform(-1, 1, 3))
            return touched or u._t >= u.max_steps
    elif isinstance(u, E.BlockLiftingEnv):
        def step():
            return u._env.step(rng.uniform(-1, 1, 4))[2]
    else:
        def step():
            u._move(*divmod(int(rng.integers(16)), 4))
            u._t += 1
            return u._t >= u.max_steps or bool((u._pos[:-1, 0] < 0).all())
    return steps_per_second(step, lambda: u.reset(seed=int(rng.integers(1 << 30))), seconds)


def reaching_success_rate(episodes: int, seed: int = 0) -> dict:
    """Uniform random policy on ObjectReaching, physics only (the outcome does not depend on rendering)."""
    from compare_causalworld import random_policy
    r = random_policy(episodes, seed)
    return {"episodes": episodes, "success": float(r["success"].mean()),
            "distractor": float((~r["success"] & ~r["timeouts"]).mean()), "mean_length": float(r["lengths"].mean()),
            "median_length": float(np.median(r["lengths"]))}


def random_policy_return(name: str, episodes: int = 30) -> dict:
    """Uniform random actions on the evaluation episodes (seeds 10_000 + i, as selfplay.evaluate; episode i draws
    its actions from default_rng(i)). Success is the last step's info["is_success"], as the evaluation counts it."""
    env = E.make_env(name, segmentation=False) if name == "BlockLifting" else E.make_env(name)
    space = env.action_space
    discrete, returns, success = hasattr(space, "n"), [], []
    for i in range(episodes):
        env.reset(seed=10_000 + i)
        rng, ret, done = np.random.default_rng(i), 0.0, False
        while not done:
            a = int(rng.integers(space.n)) if discrete else rng.uniform(space.low, space.high).astype(np.float32)
            _, r, term, trunc, info = env.step(a)
            ret, done = ret + r, term or trunc
        returns.append(ret)
        success.append(bool(info.get("is_success", False)))
    env.close()
    returns = np.array(returns)
    return {"episodes": episodes, "return": float(returns.mean()), "se": float(returns.std() / np.sqrt(episodes)),
            "success": float(np.mean(success))}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--envs", nargs="+", default=list(E.ENVS))
    parser.add_argument("--sizes", nargs="+", type=int, default=[64, 128])
    parser.add_argument("--seconds", type=float, default=4.0, help="timing window per cell")
    parser.add_argument("--episodes", type=int, default=300, help="ObjectReaching random-policy episodes")
    parser.add_argument("--eval-episodes", type=int, default=30,
                        help="random-policy return on the evaluation seeds of BlockLifting and Shapes2D (0: skip)")
    args = parser.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
          f"cpus={os.cpu_count()}")
    rows = []
    for name in args.envs:
        variants = [{"visuals": v} for v in E.LIFT_VISUALS] if name == "BlockLifting" else [{}]
        for kw in variants:
            for size in args.sizes:
                r = bench_env(name, size, args.seconds, **kw)
                label = name + (f" ({kw['visuals']})" if kw else "")
                rows.append((label, size, r["obs"], r["obs+mask"], r["physics"]))
                print(f"  {label:28s} {size:4d} px  obs {r['obs']:8.1f}  obs+mask {r['obs+mask']:8.1f}  "
                      f"physics {r['physics']:8.1f}", flush=True)
    print("\n| env | size | steps/s obs | steps/s obs+mask | steps/s physics only |\n|---|---|---|---|---|")
    for label, size, obs, both, phys in rows:
        print(f"| {label} | {size} | {obs:.0f} | {both:.0f} | {phys:.0f} |")
    if "ObjectReaching" in args.envs and args.episodes > 0:
        t = time.perf_counter()
        s = reaching_success_rate(args.episodes)
        print(f"\nObjectReaching uniform random policy over {s['episodes']} episodes: success {s['success']:.3f}, "
              f"distractor touched first {s['distractor']:.3f}, timed out {1 - s['success'] - s['distractor']:.3f}, "
              f"mean length {s['mean_length']:.1f} steps, median {s['median_length']:.1f} ({time.perf_counter() - t:.0f} s)")
    for name in [n for n in ("BlockLifting", "Shapes2D") if n in args.envs and args.eval_episodes > 0]:
        t = time.perf_counter()
        s = random_policy_return(name, args.eval_episodes)
        print(f"{name} uniform random policy on the {s['episodes']} evaluation episodes: return {s['return']:.2f} "
              f"+- {s['se']:.2f} (SE), success {s['success']:.3f} ({time.perf_counter() - t:.0f} s)")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
