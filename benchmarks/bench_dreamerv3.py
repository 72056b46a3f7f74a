"""Speed of DreamerV3 (sheeprl's implementation, the paper's monolithic model-based baseline) on our envs.

DreamerV3 belongs in the comparison if it trains at a usable speed on 2 CPU cores. This runs
sheeprl's own DreamerV3 (size S, its default) on minizero's gymnasium envs, twice per env:
  1. `learning_starts` env steps and no update (start-up and acting cost),
  2. `learning_starts + steps` env steps at `replay_ratio` gradient steps per env step,
and prints the seconds per 1k env steps of the difference: acting plus learning, start-up excluded.

    pip install -r requirements.txt && pip install sheeprl==0.8.4   # keeps torch 2.13.0, numpy 1.26
    python benchmarks/bench_dreamerv3.py --envs Shapes2D ObjectReaching --steps 500

sheeprl is not in requirements-baselines.txt: DreamerV3 is measured here, not trained in any test or figure
(see benchmarks/RESULTS.md for why). sheeprl writes its logs under a temporary folder that is deleted.
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time

ENV_IDS = {"Shapes2D": "minizero.envs:minizero/Shapes2D-v0", "ObjectReaching": "minizero.envs:minizero/ObjectReaching-v0",
           "BlockLifting": "minizero.envs:minizero/BlockLifting-v0"}


def run_sheeprl(env: str, total_steps: int, learning_starts: int, replay_ratio: float, threads: int,
                timeout: float) -> tuple[float, bool]:
    """Wall seconds of one sheeprl DreamerV3 run of `total_steps` env steps on one env, on the CPU, and whether it
    finished: a run stopped at `timeout` gives a lower bound."""
    args = [sys.executable, "-m", "sheeprl", "exp=dreamer_v3", "env=gym", f"env.id={ENV_IDS[env]}",
            "env.num_envs=1", "env.sync_env=True", "env.capture_video=False", f"algo.total_steps={total_steps}",
            f"algo.learning_starts={learning_starts}", f"algo.replay_ratio={replay_ratio}", "algo.run_test=False",
            "fabric.accelerator=cpu", "buffer.size=100000", "buffer.checkpoint=False", "checkpoint.every=1000000",
            "checkpoint.save_last=False", "metric.log_every=1000000"]
    env_vars = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    with tempfile.TemporaryDirectory() as cwd:
        t = time.perf_counter()
        try:
            done = subprocess.run(args, cwd=cwd, env=env_vars, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return time.perf_counter() - t, False
        wall = time.perf_counter() - t
    if done.returncode != 0:
        raise RuntimeError(f"sheeprl failed on {env} (exit {done.returncode}):\n{done.stderr[-3000:]}")
    return wall, True


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["Shapes2D", "ObjectReaching"], choices=sorted(ENV_IDS))
    p.add_argument("--steps", type=int, default=500, help="env steps with learning, timed")
    p.add_argument("--learning-starts", type=int, default=256, help="env steps before the first update")
    p.add_argument("--replay-ratio", type=float, default=0.5, help="gradient steps per env step (sheeprl DMC: 0.5)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--timeout", type=float, default=1800, help="seconds per sheeprl run; past it, a lower bound")
    a = p.parse_args()
    try:
        import sheeprl  # noqa: F401
    except ImportError:
        sys.exit("bench_dreamerv3.py needs sheeprl: pip install sheeprl==0.8.4 (it keeps torch 2.13.0)")
    print(f"DreamerV3 (sheeprl, size S), 1 env, replay ratio {a.replay_ratio}, {a.threads} threads")
    for env in a.envs:
        base, _ = run_sheeprl(env, a.learning_starts, a.learning_starts, a.replay_ratio, a.threads, a.timeout)
        print(f"{env:15s} start-up + {a.learning_starts} acting steps: {base:6.1f} s", flush=True)
        full, finished = run_sheeprl(env, a.learning_starts + a.steps, a.learning_starts, a.replay_ratio, a.threads,
                                     a.timeout)
        per_k, at_least = (full - base) / a.steps * 1000, "" if finished else "at least "
        print(f"{env:15s} then {a.steps} steps with {a.steps * a.replay_ratio:.0f} updates: {at_least}{full - base:6.1f} s"
              f" = {at_least}{per_k:6.0f} s per 1k env steps ({at_least}{per_k * 50 / 3600:5.1f} h for 50k)"
              + ("" if finished else f" (stopped at --timeout {a.timeout:.0f} s)"), flush=True)


if __name__ == "__main__":
    main()
