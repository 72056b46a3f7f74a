"""How ObjectZeroNet.recurrent_inference scales with the number of slots K (gnn.py, paper §4.2-4.3).

Fully connected message passing has K(K-1) edges, so for large K the edge MLPs dominate and the
cost should grow like K^2; edges="knn" keeps k edges per slot, so it should grow like K. For each K
a fresh subprocess builds the net and times one batched call (B = 256, no grad, as in the search);
its time is the median over repeated calls, its peak memory the rise of ru_maxrss over the call (tracemalloc cannot see torch's allocator).
The growth exponent is the least-squares slope of log(cost) against log(K).

`--as-written` instead times one GNN layer's fast forward against eq. 4 as written (GNN.forward_as_written), forward
and backward, at each K: the speed-up that GNN.forward's docstring cites.

Run: python benchmarks/bench_gnn.py                       (CPU sizes D=64, H=128; full and knn edges)
     python benchmarks/bench_gnn.py --slot-dim 192 --hidden 512 --ks 4 10 16   (the paper's sizes)
     python benchmarks/bench_gnn.py --as-written --ks 10 --batch 32 320
"""

import json
import os
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import tyro

from minizero.gnn import GNN, NetConfig, ObjectZeroNet


@dataclass
class Args:
    """Benchmark settings."""

    ks: list[int] = field(default_factory=lambda: [4, 8, 16, 32, 64])
    """numbers of slots K to time"""
    edges: list[str] = field(default_factory=lambda: ["full", "knn"])
    """edge sets to compare"""
    knn_k: int = 4
    """neighbours per slot for edges='knn'"""
    batch: list[int] = field(default_factory=lambda: [256])
    """batch sizes B (EZ-V2 batch 256); the K scan uses the first"""
    slot_dim: int = 64
    """slot size D (CPU preset; paper 192)"""
    hidden: int = 128
    """GNN width H (CPU preset; paper 512)"""
    action_dim: int = 3
    """continuous action size"""
    threads: int = 1
    """torch threads; 1 by default because on a shared 2-core machine 2 threads stall on each other"""
    min_time: float = 2.0
    """repeat the call until this many seconds have passed (at least 2 calls after a warm-up)"""
    as_written: bool = False
    """time GNN.forward against GNN.forward_as_written (forward + backward) instead of the K scan"""
    one: bool = False
    """internal: run a single measurement in this process and print it as JSON"""
    k: int = 4
    """internal: K for --one"""
    edge: str = "full"
    """internal: edge set for --one"""


def measure(args: Args) -> dict:
    """Time and peak memory of recurrent_inference for one (K, edges) setting, in this process."""
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    cfg = NetConfig(num_slots=args.k, slot_dim=args.slot_dim, hidden=args.hidden, action_dim=args.action_dim,
                    edges=args.edge, knn_k=args.knn_k)
    net = ObjectZeroNet(cfg).eval()
    slots = torch.randn(args.batch[0], args.k, args.slot_dim)  # [B, K, D]
    action = torch.rand(args.batch[0], args.action_dim) * 2 - 1
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    times = []
    with torch.no_grad():
        net.recurrent_inference(slots, action)  # warm-up
        start = time.perf_counter()
        while len(times) < 2 or time.perf_counter() - start < args.min_time:
            t0 = time.perf_counter()
            net.recurrent_inference(slots, action)
            times.append(time.perf_counter() - t0)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return dict(k=args.k, edges=args.edge, ms=1e3 * float(np.median(times)), min_ms=1e3 * min(times), reps=len(times),
                peak_mib=(after - before) / 1024, rss_mib=after / 1024)


def slope(ks, ys) -> float:
    """Least-squares growth exponent of y ~ K^p."""
    return float(np.polyfit(np.log(ks), np.log(ys), 1)[0])


def as_written(args: Args):
    """Best-of-5 ms of one GNN layer (the dynamics' shape: out = D, with the action), forward + backward."""
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    print(f"GNN layer forward + backward, D={args.slot_dim}, H={args.hidden}, full edges, {args.threads} thread(s)")
    for k in args.ks:
        gnn = GNN(args.slot_dim, args.hidden, args.slot_dim, args.action_dim)
        for b in args.batch:
            slots, action = torch.randn(b, k, args.slot_dim), torch.rand(b, args.action_dim) * 2 - 1
            best = {}
            for name, f in (("as written", gnn.forward_as_written), ("fast", gnn.forward)):
                reps, times = max(2, 1280 // b), []
                for _ in range(5):
                    t0 = time.perf_counter()
                    for _ in range(reps):
                        f(slots, action).sum().backward()
                    times.append((time.perf_counter() - t0) / reps)
                best[name] = 1e3 * min(times)
            print(f"K={k} B={b}: as written {best['as written']:.1f} ms, fast {best['fast']:.1f} ms, "
                  f"{best['as written'] / best['fast']:.2f}x")


def main(args: Args):
    if args.as_written:
        as_written(args)
        return
    if args.one:
        print(json.dumps(measure(args)))
        return
    print(f"recurrent_inference, B={args.batch[0]}, D={args.slot_dim}, H={args.hidden}, knn k={args.knn_k}, "
          f"{args.threads} torch thread(s); load average before: {os.getloadavg()[0]:.2f}")
    print(f"{'edges':>5} {'K':>4} {'ms/call':>9} {'min ms':>8} {'reps':>5} {'peak MiB':>9} {'RSS MiB':>8}")
    for edge in args.edges:
        rows = []
        for k in args.ks:
            cmd = [sys.executable, __file__, "--one", "--k", str(k), "--edge", edge, "--knn-k", str(args.knn_k),
                   "--batch", str(args.batch[0]), "--slot-dim", str(args.slot_dim), "--hidden", str(args.hidden),
                   "--action-dim", str(args.action_dim), "--threads", str(args.threads), "--min-time", str(args.min_time)]
            row = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
            rows.append(row)
            print(f"{edge:>5} {k:>4} {row['ms']:9.1f} {row['min_ms']:8.1f} {row['reps']:5d} {row['peak_mib']:9.1f} {row['rss_mib']:8.1f}",
                  flush=True)
        ks = [r["k"] for r in rows]
        mem = [max(r["peak_mib"], 1.0) for r in rows]  # small rises hide under the allocator's slack
        big = [i for i, k in enumerate(ks) if k >= 16]
        msg = f"{edge:>5} growth exponent: time K^{slope(ks, [r['ms'] for r in rows]):.2f}"
        if len(big) >= 2:
            msg += f" (K>=16: K^{slope([ks[i] for i in big], [rows[i]['ms'] for i in big]):.2f})"
            msg += f", peak memory (K>=16) K^{slope([ks[i] for i in big], [mem[i] for i in big]):.2f}"
        print(msg)
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main(tyro.cli(Args))
