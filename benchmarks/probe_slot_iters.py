"""Do more Slot Attention iterations at test time segment better? A probe (no training).

Slot Attention is trained with 3 iterations (paper appendix A). The Slot Attention paper reports that more
iterations at test time can sharpen the masks, so this re-scores shipped checkpoints on the held-out frames of
`slots.py evaluate` (2000 frames, seed 12345) with 3, 5 and 7 iterations: FG-ARI, mBO and the best IoU per
object id (1 = the finger).

    python benchmarks/probe_slot_iters.py data/slots/ObjectReaching-causalworld_slate.pt [more checkpoints]
"""
import sys

import torch

from minizero.common import configure_cpu
from minizero.pretrain_slots import discovery_metrics, load_frames
from minizero.slots import load_checkpoint


def scores(path: str, iterations=(3, 5, 7)) -> list[dict]:
    """FG-ARI, mBO and best IoU per object id of checkpoint `path` on evaluate's held-out frames, per iteration count."""
    model, meta = load_checkpoint(path)
    data = load_frames(meta.get("env", "ObjectReaching"), 2000, 12345, "")         # evaluate's held-out frames
    out = []
    for iters in iterations:
        model.slot_attention.iters = iters
        torch.manual_seed(12345)                                                     # evaluate's slot samples
        out.append(dict(iters=iters, **discovery_metrics(model, data["frames"], data["masks"])))
    return out


def main(paths: list[str]) -> None:
    configure_cpu(1)
    for path in paths:
        for m in scores(path):
            print(f"{path} iters {m['iters']}: FG-ARI {m['fg_ari']:.3f} mBO {m['mbo']:.3f} "
                  f"best IoU per id {m['best_iou_by_id']}", flush=True)


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    main(sys.argv[1:])
