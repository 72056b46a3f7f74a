"""Do frozen slots say where the target is? A probe, and a diagnostic for issues 3 and 6.

It collects random-policy ObjectReaching frames, encodes them with a slots checkpoint, and trains two probes
to regress the target cube's pixel centroid (from the simulator's mask): a DeepSets MLP over the slots,
which is order-invariant, and an MLP over the 16x16 downsampled image for reference. Slots an agent can
plan with should bring the error well below "predict the mean".

    python benchmarks/probe_slots.py data/slots/ObjectReaching-causalworld_slate.pt
"""
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from minizero.envs import make_env
from minizero.slots import SlotsExtractor


def collect(num=3000):
    env, frames, pos, ep = make_env("ObjectReaching"), [], [], 0
    while len(frames) < num:
        obs, info = env.reset(seed=500 + ep)
        ep += 1
        for _ in range(8):  # a few random steps per episode: varied layouts and finger poses
            ys, xs = np.nonzero(info["segmentation"] == info["target_id"])
            if len(xs) > 3:
                frames.append(obs)
                pos.append([xs.mean() / 64, ys.mean() / 64])
            obs, _, term, trunc, info = env.step(env.action_space.sample())
            if term or trunc:
                break
    return np.stack(frames), torch.tensor(pos, dtype=torch.float32)


class DeepSets(nn.Module):
    def __init__(self, d):
        super().__init__()
        self.phi = nn.Sequential(nn.Linear(d, 256), nn.ReLU(), nn.Linear(256, 256))
        self.rho = nn.Sequential(nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 2))

    def forward(self, x):  # [B, K, D] -> [B, 2]
        return self.rho(self.phi(x).sum(1))


def probe_error(model, x, y, train=2400, steps=2000):
    """Mean absolute error in pixels on the held-out frames, and that of predicting the training mean."""
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    for _ in range(steps):
        b = torch.randint(0, train, (128,))
        loss = F.mse_loss(model(x[b]), y[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        err = (model(x[train:]) - y[train:]).abs().mean().item() * 64
    return err, (y[train:] - y[:train].mean(0)).abs().mean().item() * 64


def main(ckpt):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    frames, y = collect()
    ex = SlotsExtractor.from_checkpoint(ckpt, "cpu")
    slots = []
    for i in range(0, len(frames), 250):
        ex.reset()
        slots.append(ex.step(frames[i:i + 250]))
    s = torch.cat(slots)
    s = (s - s.mean((0, 1))) / (s.std((0, 1)) + 1e-6)  # slot features have a tiny spread
    err, base = probe_error(DeepSets(s.shape[2]), s, y)
    print(f"slots ({ckpt}): target position error {err:.1f} px (predicting the mean: {base:.1f} px)")
    img = F.avg_pool2d(torch.tensor(frames).float().permute(0, 3, 1, 2) / 255, 4).flatten(1)
    mlp = nn.Sequential(nn.Linear(img.shape[1], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 2))
    err, base = probe_error(mlp, img, y)
    print(f"pixels 16x16: target position error {err:.1f} px (predicting the mean: {base:.1f} px)")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "data/slots/ObjectReaching-causalworld_slate.pt")
