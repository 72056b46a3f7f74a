"""Which objects does a slot model leave in the background's slot? Best IoU per cube colour, a probe for issue 3.

On ObjectReaching the target cube is blue in every scene and the finger is in every frame; the other cubes'
colours and counts vary. `slots.py evaluate` gives the best IoU per object *id*, and the ids are cube indices, so
it cannot say whether the blue cube is the one a model misses. This probe re-scores checkpoints on evaluate's
held-out frames (2000 frames, seed 12345, its slot samples) and groups each object's best IoU (over slots, hard
masks) by what it is: the finger, or the cube colour of envs.COLORS nearest (by cosine) to its mean pixel colour.

    python benchmarks/probe_slot_colors.py data/slots/ObjectReaching_slate.pt [more checkpoints]
"""
import sys

import numpy as np
import torch

from minizero.common import configure_cpu
from minizero.envs import COLORS
from minizero.pretrain_slots import load_frames
from minizero.slots import best_overlaps, grid_masks, load_checkpoint, to_image


def object_names(frame: np.ndarray, mask: np.ndarray) -> dict[int, str]:
    """Object id -> 'finger' (id 1) or the name of the COLORS entry nearest to the mean colour under its mask."""
    names = np.array(list(COLORS))
    ref = np.array(list(COLORS.values()))
    ref = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    out = {}
    for i in np.unique(mask):
        if i == 1:
            out[1] = "finger"
        elif i > 1:
            rgb = frame[mask == i].astype(float).mean(0)
            out[int(i)] = str(names[np.argmax(ref @ (rgb / (np.linalg.norm(rgb) + 1e-8)))])
    return out


@torch.no_grad()
def iou_by_name(model, frames: np.ndarray, masks: np.ndarray, batch: int = 64) -> dict[str, tuple[float, int]]:
    """Mean best IoU and count per object name (finger, blue, green, ...) of a slot model on these frames."""
    model.eval()
    found: dict[str, list[float]] = {}
    for i in range(0, len(frames), batch):
        f, m = frames[i:i + batch], masks[i:i + batch]
        image = to_image(f)
        best, present = best_overlaps(torch.as_tensor(m), grid_masks(model.encode(image)[1], image.shape[-1]))
        for j in range(len(f)):
            for obj, name in object_names(f[j], m[j]).items():
                if present[j, obj - 1]:
                    found.setdefault(name, []).append(float(best[j, obj - 1]))
    return {name: (float(np.mean(v)), len(v)) for name, v in sorted(found.items())}


def heldout_iou_by_name(path: str) -> dict[str, tuple[float, int]]:
    """iou_by_name of checkpoint `path` on evaluate's held-out frames, with evaluate's slot samples."""
    model, meta = load_checkpoint(path)
    data = load_frames(meta.get("env", "ObjectReaching"), 2000, 12345, "")
    torch.manual_seed(12345)
    return iou_by_name(model, data["frames"], data["masks"])


def main(paths: list[str]) -> None:
    configure_cpu(1)
    for path in paths:
        scores = heldout_iou_by_name(path)
        print(f"{path}: best IoU " + ", ".join(f"{k} {v:.3f} ({n})" for k, (v, n) in scores.items()), flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
