"""How do a Shapes2D run's noise-free evaluation episodes end? A diagnostic.

The noise-free policy is a deterministic function of the state, so once it picks an action that leaves the state
as it was (a bump, or a move of an object already scored and removed), it repeats it to the time limit. This
plays the first N evaluation episodes (seeds 10_000 + i, as selfplay.evaluate) with a checkpoint's noise-free
search and prints, per episode: return, goals, bumps, distinct states, and the period of the loop it ends in.

    python benchmarks/trace_eval.py runs/S2D_v8_rr125_s1/checkpoint.pt --episodes 10
    python benchmarks/trace_eval.py runs/S2D_v8_rr125_s0/checkpoint.pt --episodes 4 --explain

--explain also prints, at each episode's first repeated state, what the net believes of every action beside the
truth: the true reward r and the predicted one, the net's value of the true next state and of the model's next
state, the true one-step Q (r + discount * V(true next state)), the search's completed Q, and the policy prior.
"""
import argparse
import copy

import torch

from minizero.envs import GOAL_REWARD, make_env
from minizero.selfplay import ORACLE_OBJECTS, oracle_slots, run_search
from minizero.worldmodel import load_net


@torch.no_grad()
def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="a train.py checkpoint of a Shapes2D --slots oracle run")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--explain", action="store_true", help="per-action table at the first repeated state")
    a = p.parse_args()
    torch.set_num_threads(1)
    net, cfg, _ = load_net(a.checkpoint)
    if cfg.env != "Shapes2D" or cfg.slots != "oracle":
        raise SystemExit(f"{a.checkpoint}: this trace reads oracle slots, so it needs a Shapes2D --slots oracle run")
    gen = torch.Generator().manual_seed(0)
    for i in range(a.episodes):
        env = make_env("Shapes2D")
        obs, info = env.reset(seed=10_000 + i)
        states, ret, goals, bumps, done = [], 0.0, 0, 0, False
        explained = not a.explain
        while not done:
            states.append(env.unwrapped._pos.tobytes())
            x = slots_of(obs, info)
            out = run_search(net, x, cfg, evaluation=True, gen=gen)
            action = int(out.action)
            if not explained and states[-1] in states[:-1]:
                explain(net, cfg, env, x, out, f"episode {i}, step {len(states) - 1}")
                explained = True
            obs, r, term, trunc, info = env.step(action)
            ret, goals, bumps, done = ret + r, goals + (r > GOAL_REWARD / 2), bumps + (r < -0.05), term or trunc
        last = states[-1]
        period = next((k for k in range(1, 10) if len(states) > k and states[-1 - k] == last), None) if trunc else None
        print(f"episode {i}: return {ret:+.2f}, {goals} goals, {bumps} bumps, {len(states)} steps, "
              f"{len(set(states))} distinct states, " + (f"ends in a loop of period {period}" if period else
                                                        "success" if term else "no short loop at the end"))


def slots_of(obs, info) -> torch.Tensor:
    """One Shapes2D observation -> its ground-truth slots [1, N, 11], what an oracle run's net reads."""
    return oracle_slots(obs[None], info["segmentation"][None], ORACLE_OBJECTS["Shapes2D"])


def explain(net, cfg, env, x, out, where: str):
    """What the net believes of every action at state x, beside the env's truth (one step, from copies of env)."""
    root = net.initial_inference(x)
    A = root.policy.shape[-1]
    model = net.recurrent_inference(root.state.expand(A, *root.state.shape[1:]), torch.arange(A))
    prior = torch.softmax(root.policy[0], -1)
    print(f"{where}: repeated state, V(s) {root.value.item():+.3f}, chosen action {int(out.action)}")
    print("  action  r      r_hat  V(s' true) V(s' model) Q true  completed Q  prior")
    for act in range(A):
        e = copy.deepcopy(env)
        o, r, term, _, inf = e.step(act)
        v = 0.0 if term else net.initial_inference(slots_of(o, inf)).value.item()
        print(f"  {act:6d} {r:+.3f} {model.reward[act].item():+.3f} {v:+10.3f} {model.value[act].item():+11.3f} "
              f"{r + cfg.discount * v:+.3f} {out.completed_q[0, act].item():+11.3f}  {prior[act].item():.3f}")


if __name__ == "__main__":
    main()
