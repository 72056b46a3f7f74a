"""Does the learned Shapes2D reward know the game's rules on states it has not seen? A diagnostic.

Shapes2D rewards follow two rules: a move into a wall or another object costs -0.1 extra (a bump); pushing an
object into the cross scores +1 (a goal). A model with these rules right, searched one step deep, plays the
"one-step greedy" policy that scores +2.07 on the 30 evaluation episodes (random: -1.11). This probe scores a
reward model on 300 fresh states (random layouts, 0-29 random moves in), for all 16 actions at once:
- mean predicted reward of bump, plain and goal actions (true: -0.11, -0.01, +0.99);
- how often its argmax action is a bump (random: ~0.27), and how often it finds the goal where there is one.

Two uses:
    python benchmarks/probe_reward.py runs/S2D_x/checkpoint.pt ...    # the reward head of train.py runs
    python benchmarks/probe_reward.py --fit 8000 20000               # a fresh reward GNN fitted to N random
                                                                     # transitions (oracle slots), supervised
    python benchmarks/probe_reward.py --fit-buffer runs/S2D_x/checkpoint.pt   # ... fitted to a run's replay
The fits use the CPU preset's transition-reward GNN (hidden 128), Adam 1e-3, batch 256, 3000 steps, one thread.
"""
import argparse
import copy
import time

import numpy as np
import torch
import torch.nn.functional as F

from minizero import gnn
from minizero.envs import make_env
from minizero.selfplay import ORACLE_OBJECTS, oracle_slots
from minizero.train import load_checkpoint
from minizero.worldmodel import load_net

NUM_ACTIONS = 16


def oracle(frames) -> torch.Tensor:
    return oracle_slots(np.stack([o for o, _ in frames]), np.stack([i["segmentation"] for _, i in frames]),
                        ORACLE_OBJECTS["Shapes2D"])


def test_states(n: int = 300):
    """Oracle slots [n, 5, 11] of fresh states and the true reward of every action there [n, 16]."""
    rng, frames, rewards = np.random.default_rng(1), [], []
    for i in range(n):
        env = make_env("Shapes2D")
        obs, info = env.reset(seed=50_000 + i)       # seeds apart from training (0+) and evaluation (10_000+)
        for _ in range(rng.integers(0, 30)):
            obs, _, term, _, info = env.step(int(rng.integers(NUM_ACTIONS)))
            if term:
                obs, info = env.reset(seed=60_000 + i)
        frames.append((obs, info))
        rewards.append([copy.deepcopy(env).step(a)[1] for a in range(NUM_ACTIONS)])
    return oracle(frames), torch.tensor(rewards)


def random_transitions(n: int, seed: int = 0):
    """n random-policy transitions: oracle slots, actions, rewards."""
    rng, env = np.random.default_rng(seed), make_env("Shapes2D")
    obs, info = env.reset(seed=seed)
    frames, actions, rewards = [], [], []
    for _ in range(n):
        a = int(rng.integers(NUM_ACTIONS))
        frames.append((obs, info)), actions.append(a)
        obs, r, term, trunc, info = env.step(a)
        rewards.append(r)
        if term or trunc:
            obs, info = env.reset(seed=int(rng.integers(2**31)))
    return oracle(frames), torch.tensor(actions), torch.tensor(rewards, dtype=torch.float32)


@torch.no_grad()
def reward_stats(net, states, true_r) -> dict:
    """Mean predicted reward of bump / plain / goal actions, and how often the argmax action is a bump or a goal."""
    n = len(states)
    slots = net.initial_inference(states).state.repeat_interleave(NUM_ACTIONS, 0)
    pred = net.recurrent_inference(slots, torch.arange(NUM_ACTIONS).repeat(n)).reward.view(n, NUM_ACTIONS)
    bump, goal = true_r < -0.05, true_r > 0.5
    best = pred.argmax(1)
    return dict(bump=float(pred[bump].mean()), plain=float(pred[~bump & ~goal].mean()), goal=float(pred[goal].mean()),
                picks_bump=float(bump[torch.arange(n), best].float().mean()), bump_share=float(bump.float().mean()),
                finds_goal=float(goal[torch.arange(n), best][goal.any(1)].float().mean()),
                goal_states=int(goal.any(1).sum()))


def score(net, states, true_r) -> str:
    r = reward_stats(net, states, true_r)
    return (f"predicted bump {r['bump']:+.3f} plain {r['plain']:+.3f} goal {r['goal']:+.3f} | argmax is a bump "
            f"{r['picks_bump']:.3f} (all actions {r['bump_share']:.3f}) | finds the goal {r['finds_goal']:.3f} "
            f"({r['goal_states']} states have one)")


def fit(slots, actions, rewards, tests, steps: int = 3000, batch: int = 256, log_every: int = 1000):
    """A fresh transition-reward GNN fitted to (slots, action) -> reward alone; prints its score every log_every."""
    c = gnn.NetConfig(num_actions=NUM_ACTIONS, num_slots=slots.shape[1], slot_dim=slots.shape[2], hidden=128,
                      reward_from="transition", zero_init_heads=False)
    torch.manual_seed(0)
    net = gnn.make_net(c)
    opt = torch.optim.Adam(net.reward_head.parameters(), lr=1e-3)
    gen, t0 = torch.Generator().manual_seed(0), time.perf_counter()
    for step in range(1, steps + 1):
        i = torch.randint(0, len(slots), (batch,), generator=gen)
        logits = net.predict_reward(None, net.represent(slots[i]), actions[i])
        loss = -(gnn.scalar_to_support(rewards[i], c.reward_support) * F.log_softmax(logits, -1)).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % log_every == 0:
            print(f"  step {step:5d} ({time.perf_counter() - t0:4.0f} s): {score(net, *tests)}", flush=True)
    return net


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="*", help="train.py checkpoints (Shapes2D, --slots oracle)")
    p.add_argument("--fit", type=int, nargs="*", default=[], help="fit on this many random transitions")
    p.add_argument("--fit-buffer", nargs="*", default=[], help="fit on the replay of these checkpoints")
    p.add_argument("--steps", type=int, default=3000)
    a = p.parse_args()
    torch.set_num_threads(1)
    tests = test_states()
    for path in a.checkpoints:
        net, cfg, counters = load_net(path)
        if cfg.env != "Shapes2D" or cfg.slots != "oracle":
            raise SystemExit(f"{path}: this probe reads oracle slots, so it needs a Shapes2D --slots oracle run")
        print(f"{path} ({counters['env_steps']} env steps, {counters['updates']} updates): {score(net, *tests)}")
    for n in a.fit:
        slots, actions, rewards = random_transitions(n)
        print(f"fit on {n} random transitions ({int((rewards > 0.5).sum())} goals):")
        fit(slots, actions, rewards, tests, a.steps)
    for path in a.fit_buffer:
        R = load_checkpoint(path)["replay"]
        rows = torch.arange(R["size"])
        rows = rows[rows < R["episode_end"][rows]]      # rows that took an action
        print(f"fit on the replay of {path}: {len(rows)} transitions ({int((R['reward'][rows] > 0.5).sum())} goals):")
        fit(R["obs"][rows], R["action"][rows], R["reward"][rows], tests, a.steps)


if __name__ == "__main__":
    main()
