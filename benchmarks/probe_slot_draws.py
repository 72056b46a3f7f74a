"""How far do a slots checkpoint's slots of one image move with the draw of the starting slots? Issues 3 and 6.

Slot Attention with sampled starting slots (slots.py, init "sampled") begins each episode from mu + sigma * N(0, 1);
with learned ones (BO-QSA, init "learned") from the same K queries every time. This encodes held-out frames of the
`slots.py evaluate` set (2000 frames, seed 12345; collected in ~15 s if data/frames/ lacks them) several times,
each time from a fresh draw (torch seeds 0, 1, ...), and prints:
- FG-ARI against the simulator's masks, per draw;
- how well two draws' segmentations agree (ARI over all pixels, draw 0 against each other draw);
- how far a slot moves between two draws (mean L2, slots matched by mask IoU), beside how far it is from the matched
  slot of another image (same draw) and the mean slot norm.

    python benchmarks/probe_slot_draws.py data/slots/ObjectReaching_slate.pt
"""
import argparse
import itertools

import numpy as np
import torch

from minizero.pretrain_slots import load_frames
from minizero.slots import SlotsExtractor, fg_ari, load_checkpoint


def matched_distance(sa, ma, sb, mb) -> float:
    """Mean L2 between the slots sa [B, K, D] and sb, slot k of a paired with slot perm[k] of b, where perm is the
    one-to-one pairing of greatest total IoU of the masks ma, mb [B, K, H, W] (all K! pairings tried; K <= 8)."""
    K = sa.shape[1]
    perms = torch.tensor(list(itertools.permutations(range(K))))                  # [K!, K]
    out = []
    for A, B, xa, xb in zip(ma.flatten(2), mb.flatten(2), sa, sb):
        inter = A @ B.T
        iou = inter / (A.sum(1, keepdim=True) + B.sum(1)[None] - inter + 1e-6)    # [K, K]
        best = perms[iou[torch.arange(K), perms].sum(1).argmax()]
        out.append(float((xa - xb[best]).norm(dim=-1).mean()))
    return float(np.mean(out))


@torch.no_grad()
def draws(model: torch.nn.Module, frames: np.ndarray, masks: np.ndarray, n: int = 4) -> dict:
    """The printed numbers for a slot model (slots.load_checkpoint's) on frames uint8 [B, H, W, 3], masks [B, H, W]."""
    ex = SlotsExtractor(model, "cpu")
    runs = []
    for seed in range(n):
        torch.manual_seed(seed)
        ex.reset()
        runs.append(ex.step(frames, return_masks=True))
    gt = torch.as_tensor(masks).long()
    (s0, m0), other = runs[0], torch.roll(torch.arange(len(frames)), 1)
    return dict(fg_ari=[float(fg_ari(gt, m).nanmean()) for _, m in runs],
                agreement=[float(fg_ari(m0.argmax(1) + 1, m).nanmean()) for _, m in runs[1:]],
                draw_distance=[matched_distance(s0, m0, s, m) for s, m in runs[1:]],
                image_distance=matched_distance(s0, m0, s0[other], m0[other]),
                slot_norm=float(s0.norm(dim=-1).mean()))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", default="data/slots/ObjectReaching_slate.pt")
    p.add_argument("--images", type=int, default=100, help="every 20th held-out frame, this many")
    p.add_argument("--draws", type=int, default=4)
    a = p.parse_args()
    torch.set_num_threads(1)
    model, meta = load_checkpoint(a.checkpoint)
    d = load_frames(meta.get("env", "ObjectReaching"), 2000, 12345, "")  # evaluate's held-out frames
    idx = np.arange(0, len(d["frames"]), 20)[:a.images]
    r = draws(model, d["frames"][idx], d["masks"][idx], a.draws)
    print(f"{a.checkpoint}: {len(idx)} images, {a.draws} draws of the starting slots")
    print("FG-ARI per draw: " + ", ".join(f"{x:.3f}" for x in r["fg_ari"]))
    print("draw 0 against the others, segmentation ARI: " + ", ".join(f"{x:.3f}" for x in r["agreement"]))
    print("a slot's move between two draws (L2): " + ", ".join(f"{x:.2f}" for x in r["draw_distance"]))
    print(f"between two images, same draw: {r['image_distance']:.2f}; mean slot norm {r['slot_norm']:.2f}")


if __name__ == "__main__":
    main()
