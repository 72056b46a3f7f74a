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
def iou_by_name(path: str, batch: int = 64) -> dict[str, tuple[float, int]]:
    """Mean best IoU and count per object name of checkpoint `path` on evaluate's held-out frames."""
    model, meta = load_checkpoint(path)
    model.eval()
    data = load_frames(meta.get("env", "ObjectReaching"), 2000, 12345, "")
    torch.manual_seed(12345)                                                         # evaluate's slot samples
    found: dict[str, list[float]] = {}
    for i in range(0, len(data["frames"]), batch):
        frames, masks = data["frames"][i:i + batch], data["masks"][i:i + batch]
        image = to_image(frames)
        best, present = best_overlaps(torch.as_tensor(masks), grid_masks(model.encode(image)[1], image.shape[-1]))
        for j in range(len(frames)):
            for obj, name in object_names(frames[j], masks[j]).items():
                if present[j, obj - 1]:
                    found.setdefault(name, []).append(float(best[j, obj - 1]))
    return {name: (float(np.mean(v)), len(v)) for name, v in sorted(found.items())}


def main(paths: list[str]) -> None:
    configure_cpu(1)
    for path in paths:
        scores = iou_by_name(path)
        print(f"{path}: best IoU " + ", ".join(f"{k} {v:.3f} ({n})" for k, (v, n) in scores.items()), flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
