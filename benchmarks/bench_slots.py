"""Speed of the slots extractor (paper §4.1): SlotsExtractor.step images/s at batch 1 and 16, and SLATE
pretraining steps/s at the shipped CPU preset. Not a test; prints a markdown table.

    python benchmarks/bench_slots.py [--checkpoint data/slots/ObjectReaching_slate.pt] [--threads 1]
"""
import argparse
import os
import time

import numpy as np
import torch

from minizero.common import pick_device
from minizero.slots import SLATE, SlateConfig, SlotsExtractor, load_checkpoint, to_image


def rate(fn, items: int, seconds: float = 3.0) -> float:
    fn()                                                                   # warm-up
    n, start = 0, time.time()
    while time.time() - start < seconds:
        fn()
        n += 1
    return n * items / (time.time() - start)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--checkpoint", default="data/slots/ObjectReaching_slate.pt")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if os.path.isfile(args.checkpoint):
        model, _ = load_checkpoint(args.checkpoint, device=args.device)
        name = args.checkpoint
    else:
        model, name = SLATE(SlateConfig()), "untrained SlateConfig() (no checkpoint found)"
    size = model.cfg.image_size
    extractor = SlotsExtractor(model, device=args.device)
    rows = []
    for batch in (1, 16):
        obs = np.random.default_rng(0).integers(0, 256, (batch, size, size, 3), dtype=np.uint8)
        extractor.reset()
        rows.append((f"SlotsExtractor.step, batch {batch}", rate(lambda: extractor.step(obs), batch), "images/s"))
        extractor.reset()
        rows.append((f"step(return_masks=True), batch {batch}",
                     rate(lambda: extractor.step(obs, return_masks=True), batch), "images/s"))
    train_model = SLATE(SlateConfig(**vars(model.cfg))).to(pick_device(args.device)).train()
    opt = torch.optim.Adam(train_model.parameters(), lr=1e-4)
    for batch in (16, 32):
        x = to_image(np.random.default_rng(0).integers(0, 256, (batch, size, size, 3), dtype=np.uint8)).to(opt.param_groups[0]["params"][0].device)

        def train_step():
            loss = train_model(x, tau=0.5)["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
        rows.append((f"SLATE pretraining, batch {batch}", rate(train_step, 1, 6.0), "steps/s"))
    print(f"model: {name}; torch threads {torch.get_num_threads()}; device {args.device}")
    print("| what | rate | unit |\n|---|---|---|")
    for what, value, unit in rows:
        print(f"| {what} | {value:.1f} | {unit} |")


if __name__ == "__main__":
    main()
