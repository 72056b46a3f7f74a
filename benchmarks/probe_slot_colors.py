"""Which objects does a slot model leave in the background's slot? Best IoU per cube colour and per finger.

On ObjectReaching the target cube is blue in every scene and the fingers are in every frame; the other cubes'
colours and counts vary. `slots.py evaluate` gives the best IoU per object *id*, and the cube ids are cube indices,
so it cannot say whether the blue cube is the one a model misses. This probe re-scores checkpoints on evaluate's
held-out frames (2000 frames, seed 12345, its slot samples) and groups each object's best IoU (over slots, hard
masks) by what it is: the moving finger (id 1), a fixed finger (ids 6, 7), or the cube colour of envs.COLORS
nearest (by cosine) to its mean pixel colour. A second line says how much of each part the background's slot (in
each frame, the slot owning most stage pixels) takes: the stage, the moving finger, the fixed fingers, the cubes.

    python benchmarks/probe_slot_colors.py data/slots/ObjectReaching-causalworld_slate.pt [more checkpoints]
"""
import sys

import numpy as np
import torch

from minizero.common import configure_cpu
from minizero.envs import COLORS, SEG_FINGER, SEG_FIXED
from minizero.pretrain_slots import load_frames
from minizero.slots import best_overlaps, grid_masks, load_checkpoint, to_image


def object_names(frame: np.ndarray, mask: np.ndarray) -> dict[int, str]:
    """Object id -> 'finger' (id 1, the moving finger), 'fixed finger' (6, 7) or, for a cube, the name of the COLORS
    entry nearest to the mean colour under its mask."""
    names = np.array(list(COLORS))
    ref = np.array(list(COLORS.values()))
    ref = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    out = {}
    for i in np.unique(mask):
        if i == SEG_FINGER:
            out[int(i)] = "finger"
        elif i in SEG_FIXED.values():
            out[int(i)] = "fixed finger"
        elif i > 1:
            rgb = frame[mask == i].astype(float).mean(0)
            out[int(i)] = str(names[np.argmax(ref @ (rgb / (np.linalg.norm(rgb) + 1e-8)))])
    return out


@torch.no_grad()
def slot_owners(model, frames: np.ndarray, batch: int = 64) -> np.ndarray:
    """Each pixel's argmax slot (its hard mask) under a slot model: int [N, H, W]."""
    model.eval()
    return np.concatenate([grid_masks(model.encode(to_image(frames[i:i + batch]))[1], frames.shape[1]).argmax(1)
                           .numpy() for i in range(0, len(frames), batch)])


def iou_by_name(owners: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> dict[str, tuple[float, int]]:
    """Mean best IoU and count per object name (finger, fixed finger, blue, ...) of the slots' hard masks `owners`."""
    best, present = best_overlaps(torch.as_tensor(masks), torch.as_tensor(owners))
    found: dict[str, list[float]] = {}
    for j in range(len(frames)):
        for obj, name in object_names(frames[j], masks[j]).items():
            if present[j, obj - 1]:
                found.setdefault(name, []).append(float(best[j, obj - 1]))
    return {name: (float(np.mean(v)), len(v)) for name, v in sorted(found.items())}


def background_shares(owners: np.ndarray, frames: np.ndarray, masks: np.ndarray) -> dict[str, float]:
    """Fraction of each part's pixels (stage, moving finger, fixed fingers, cubes) whose slot in `owners` is the
    frame's background slot: the one owning most of its stage pixels."""
    slots = int(owners.max()) + 1
    stage_counts = np.stack([np.bincount(o[m == 0], minlength=slots) for o, m in zip(owners, masks)])
    in_background = owners == stage_counts.argmax(1)[:, None, None]                   # [N, H, W]
    fixed = np.isin(masks, list(SEG_FIXED.values()))
    parts = {"stage": masks == 0, "finger": masks == SEG_FINGER, "fixed fingers": fixed,
             "cubes": (masks >= 2) & ~fixed}
    return {k: float(in_background[sel].mean()) for k, sel in parts.items()}


def heldout_owners(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """slot_owners of checkpoint `path` on evaluate's held-out frames, with evaluate's slot samples; and the frames
    and masks."""
    model, meta = load_checkpoint(path)
    data = load_frames(meta.get("env", "ObjectReaching"), 2000, 12345, "")
    torch.manual_seed(12345)
    return slot_owners(model, data["frames"]), data["frames"], data["masks"]


def main(paths: list[str]) -> None:
    configure_cpu(1)
    for path in paths:
        owners, frames, masks = heldout_owners(path)
        scores = iou_by_name(owners, frames, masks)
        print(f"{path}: best IoU " + ", ".join(f"{k} {v:.3f} ({n})" for k, (v, n) in scores.items()), flush=True)
        shares = background_shares(owners, frames, masks)
        print("  share in the background's slot: " + ", ".join(f"{k} {v:.2f}" for k, v in shares.items()), flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
