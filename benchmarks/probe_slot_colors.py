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
from minizero.pretrain_slots import background_shares, iou_by_name, load_frames, object_names, slot_owners  # noqa: F401
from minizero.slots import load_checkpoint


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
