"""How do an ObjectReaching run's noise-free evaluation episodes end? A diagnostic.

A success rate below the random policy's 0.257 means the learned policy does something worse than chance. This
plays the first N evaluation episodes (seeds 10_000 + i, as selfplay.evaluate) with a checkpoint's noise-free
search, or with uniform random actions (--random), and counts how each ends: on the target (success), on a
distractor, or at the 125-step limit. Per episode it also records the steps taken, the fingertip's final
distance to the target (mean abs over x, y, z, as the env's 2.1 cm touch test), and how much the actions vary
(the mean over the 3 joints of each joint's standard deviation across the episode; uniform random actions: 0.58).

A run on SLATE slots draws each episode's first slots from N(mu, sigma) (slots.py) with torch's global generator,
so --seed fixes those draws: the same seed gives the same trace, and different seeds show how much the counts move
with the draws alone (state and mask slots draw nothing).

    python benchmarks/trace_reaching.py runs/ObjectReaching_objectzero_s0/checkpoint.pt
    python benchmarks/trace_reaching.py --random
    python benchmarks/trace_reaching.py runs/ObjectReaching_objectzero_s0/checkpoint.pt --seed 1
"""
import argparse

import numpy as np
import torch

from minizero.envs import make_env
from minizero.selfplay import Observer, env_action, make_envs, run_search
from minizero.worldmodel import load_net


@torch.no_grad()
def trace(checkpoint: str | None, episodes: int, seed: int = 0) -> list[dict]:
    """One dict per episode: outcome ("target", "distractor" or "time limit"), steps, final distance, action std.
    seed: torch's global generator (the slot-init draws of SLATE slots)."""
    torch.manual_seed(seed)
    if checkpoint:
        net, cfg, counters = load_net(checkpoint)
        if cfg.env != "ObjectReaching":
            raise SystemExit(f"{checkpoint}: a {cfg.env} run; this trace needs an ObjectReaching one")
        observer, gen = Observer(cfg, torch.device("cpu")), torch.Generator().manual_seed(0)
        env = make_envs(cfg, 1)[0]  # the run's own env settings (image size, episode length)
        print(f"{checkpoint}: {counters['env_steps']} env steps, {counters['updates']} updates")
    else:
        env = make_env("ObjectReaching")
    rng, rows = np.random.default_rng(0), []
    for i in range(episodes):
        obs, info = env.reset(seed=10_000 + i)
        if checkpoint:
            observer.reset()
        actions, done = [], False
        while not done:
            if checkpoint:
                x = observer(obs[None], np.asarray(info[observer.info_key])[None])
                action = env_action(run_search(net, x, cfg, evaluation=True, gen=gen), 0)
            else:
                action = rng.uniform(-1, 1, 3).astype(np.float32)
            obs, reward, term, trunc, info = env.step(action)
            actions.append(action)
            done = term or trunc
        u = env.unwrapped
        distance = float(np.abs(u._cube_pos[u._target] - u.tip_position()).mean())
        outcome = "target" if reward > 0 else "distractor" if term else "time limit"
        rows.append(dict(outcome=outcome, steps=len(actions), distance=distance,
                         action_std=float(np.std(np.stack(actions), axis=0).mean())))
    env.close()
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", help="a train.py checkpoint of an ObjectReaching run")
    p.add_argument("--random", action="store_true", help="uniform random actions instead of a checkpoint")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0, help="torch's seed: the draws of SLATE's first slots per episode")
    a = p.parse_args()
    if bool(a.checkpoint) == a.random:
        p.error("give a checkpoint or --random (one of them)")
    torch.set_num_threads(1)
    rows = trace(a.checkpoint, a.episodes, a.seed)
    for k in ("target", "distractor", "time limit"):
        ended = [r for r in rows if r["outcome"] == k]
        steps = f", {np.mean([r['steps'] for r in ended]):.0f} steps on average" if ended else ""
        print(f"ends on the {k}: {len(ended)} of {len(rows)}{steps}")
    d = [r["distance"] for r in rows if r["outcome"] == "time limit"]
    if d:
        print(f"time-limit episodes: final tip-to-target distance {100 * np.median(d):.1f} cm (median)")
    print(f"action std per joint within an episode: {np.mean([r['action_std'] for r in rows]):.2f} (mean)")


if __name__ == "__main__":
    main()
