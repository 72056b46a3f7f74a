"""Can the agent's heads read where the fingertip and the target cube are from a slot model's slots? (Object Reaching)

Touching the target takes knowing both positions to a few pixels. This probe fits two readouts from the slots, as
the agent's extractor gives them through each episode, to the fingertip's and the target cube's pixel positions on
random-policy frames (`--frames`, collection seed 777) and scores them on the held-out frames that
`pretrain_slots.py evaluate` uses (2000 frames, seed 12345):
- ridge: one linear map of all K slots side by side (it may use the slots' order, which a model with learned
  starting slots keeps);
- GNN head: the agent's own head (`gnn.GNNHead`, hidden 128, sum over slots, so blind to the slots' order), trained
  with Adam on the positions directly; its error after a third, two thirds and all of `--steps` updates.
Both beside the error of always guessing the mean position. A head that reads the positions here, trained on dense
labels, shows what the agent's value and reward heads could learn from the slots; the agent has to find the same
readout from its rewards.

    python benchmarks/probe_positions.py --checkpoint data/slots/ObjectReaching_slate_k7.pt
"""
import argparse
import time

import numpy as np
import torch

from minizero.pretrain_slots import carried_slots, linear_probe, load_frames, probe_points
from minizero.slots import SlotsExtractor


def slots_and_points(checkpoint: str, frames: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Carried slots [N, K, D] of random-policy frames and the fingertip's and target's pixels [N, 4]."""
    data = load_frames("ObjectReaching", frames, seed, need_state=True)
    torch.manual_seed(seed)                                                    # sampled starting slots, if any
    x = carried_slots(SlotsExtractor.from_checkpoint(checkpoint, "cpu"), data["frames"], data["episode"])
    points = probe_points(data["state"], data["frames"].shape[1])
    return x.astype(np.float32), np.concatenate([points["fingertip"], points["target"]], 1).astype(np.float32)


def errors(pred: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    """Mean pixel distance of the fingertip (columns 0-1) and of the target (2-3)."""
    return tuple(float(np.linalg.norm(pred[:, i:i + 2] - true[:, i:i + 2], axis=1).mean()) for i in (0, 2))


def fit_gnn_head(x: np.ndarray, y: np.ndarray, x_test: np.ndarray, steps: int, seed: int = 0) -> list:
    """GNNHead(D, 128, 4) on standardised slots and positions (smooth L1, Adam 1e-3, batch 128); held-out pixel
    errors (tip, target) after steps/3, 2 steps/3 and steps updates."""
    from minizero.gnn import GNNHead
    torch.manual_seed(seed)
    mu, sd = x.mean((0, 1)), x.std((0, 1)) + 1e-6
    X, X_test = torch.as_tensor((x - mu) / sd), torch.as_tensor((x_test - mu) / sd)
    y_mu, y_sd = y.mean(0), y.std(0) + 1e-6
    Y = torch.as_tensor((y - y_mu) / y_sd)
    head = GNNHead(x.shape[-1], 128, 4, zero_init=False)
    opt = torch.optim.Adam(head.parameters(), 1e-3)
    out = []
    for step in range(1, steps + 1):
        i = torch.randint(len(X), (128,))
        loss = torch.nn.functional.smooth_l1_loss(head(X[i]), Y[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step in (steps // 3, 2 * steps // 3, steps):
            with torch.no_grad():
                out.append((step, head(X_test).numpy() * y_sd + y_mu))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default="data/slots/ObjectReaching_slate_k7.pt", help="an ObjectReaching slots checkpoint")
    p.add_argument("--frames", type=int, default=8000, help="random-policy frames to fit on (seed 777)")
    p.add_argument("--heldout", type=int, default=2000, help="held-out frames (seed 12345, as `evaluate`)")
    p.add_argument("--steps", type=int, default=6000, help="Adam updates of the GNN head")
    a = p.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    x, y = slots_and_points(a.checkpoint, a.frames, 777)
    x_test, y_test = slots_and_points(a.checkpoint, a.heldout, 12345)
    print(f"{a.checkpoint}: slots {tuple(x.shape[1:])}, {len(x)} frames to fit, {len(x_test)} held out "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)
    print("| readout | fingertip px | target px |\n|---|---|---|")
    print("| mean position | %.2f | %.2f |" % errors(np.repeat(y.mean(0, keepdims=True), len(y_test), 0), y_test))
    both = np.r_[x.reshape(len(x), -1), x_test.reshape(len(x_test), -1)]
    fit = np.r_[np.ones(len(x), bool), np.zeros(len(x_test), bool)]
    print("| ridge over the K slots side by side | %.2f | %.2f |" % errors(linear_probe(both, np.r_[y, y_test], fit)[~fit], y_test))
    for step, pred in fit_gnn_head(x, y, x_test, a.steps):
        print(f"| GNN head, {step} updates | %.2f | %.2f |" % errors(pred, y_test), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
