"""How good is a trained world model along an unroll? A diagnostic (worldmodel.py has
C-SWM's ranking metrics).

From the last 3000 replay rows of a train.py checkpoint that have 5 real steps ahead, it unrolls the learned
dynamics with the actions actually taken and prints, per depth k = 1..5:
- the slot MSE against the encoded slots, beside "copy the last slots" (no change);
- the reward error, beside "predict the mean reward";
- the value gap |v(s^_k) - v(s_k)| between the predicted state and the real one.
It runs on ObjectZero checkpoints (slots in the replay).

    python benchmarks/probe_dynamics.py runs/S2D_oz_oracle_v3_s0/checkpoint.pt
"""
import sys

import torch

from minizero import gnn
from minizero.train import load_checkpoint


@torch.no_grad()
def main(path: str, rows: int = 3000, depth: int = 5):
    torch.set_num_threads(1)
    ck = load_checkpoint(path)
    net = gnn.make_net(ck["net_config"])
    net.load_state_dict(ck["net"])
    net.eval()
    if net.config.arch != "objectzero":
        raise SystemExit(f"{path} is a {net.config.arch!r} run; this probe compares slots, so it needs objectzero")
    R = ck["replay"]
    n, end, obs, act, rew = R["size"], R["episode_end"], R["obs"], R["action"], R["reward"]
    idx = torch.arange(max(0, n - rows), n)
    idx = idx[idx + depth < end[idx]]                                          # rows with `depth` real steps ahead
    print(f"{path}: {ck['counters']['env_steps']} env steps, {ck['counters']['updates']} updates, {len(idx)} rows")
    print("| k | slot MSE | copy-last MSE | reward MAE | mean-reward MAE | value gap |")
    print("|---|---|---|---|---|---|")
    state = net.initial_inference(obs[idx]).state                              # [B, K, D]
    for k in range(1, depth + 1):
        out = net.recurrent_inference(state, act[idx + k - 1])
        state, true = out.state, obs[idx + k]
        r = rew[idx + k - 1]
        gap = (out.value - net.initial_inference(true).value).abs().mean()
        print(f"| {k} | {((state - true) ** 2).mean():.4f} | {((obs[idx] - true) ** 2).mean():.4f} | "
              f"{(out.reward - r).abs().mean():.4f} | {(r - r.mean()).abs().mean():.4f} | {gap:.3f} |")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python benchmarks/probe_dynamics.py RUN_DIR/checkpoint.pt")
    main(sys.argv[1])
