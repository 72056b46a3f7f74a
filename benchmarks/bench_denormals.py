"""Seconds per learner update with and without flushing denormal floats, on a training checkpoint.

Adam with weight decay shrinks weights that get no gradient towards zero through the float32 denormal range
(below ~1.2e-38), where CPU arithmetic is many times slower; `minizero.common.configure_cpu` flushes them.
This loads a train.py checkpoint (net, target net, optimizer, replay), counts denormal weights and times the
same updates both ways on one thread.

    python benchmarks/bench_denormals.py runs/OR_oz_oracle_nz_s0/checkpoint.pt
"""
import sys
import time

import torch

from minizero import gnn, train


def main(path: str, updates: int = 5):
    torch.set_num_threads(1)
    ck = train.load_checkpoint(path)
    cfg, device = train.saved_config(ck["config"]), torch.device("cpu")
    net, target_net = gnn.make_net(ck["net_config"]), gnn.make_net(ck["net_config"])
    net.load_state_dict(ck["net"]), target_net.load_state_dict(ck["target_net"])
    replay = train.make_replay(cfg, net.config, ck["replay"]["obs"].shape[1:])
    replay.load_state_dict(ck["replay"])
    opt = train.make_optimizer(net, cfg)
    opt.load_state_dict(ck["optimizer"])
    denormal = lambda t: int(((t.abs() < torch.finfo(torch.float32).tiny) & (t != 0)).sum())
    print(f"{path}: {ck['counters']['updates']} updates; denormal weights "
          f"{sum(denormal(p) for p in net.parameters())} of {sum(p.numel() for p in net.parameters())}")
    gen = torch.Generator().manual_seed(0)
    for flush in (False, True):
        torch.set_flush_denormal(flush)
        t = time.perf_counter()
        for _ in range(updates):
            idx, w = replay.sample(cfg.batch_size, cfg.priority_alpha, cfg.priority_beta, gen)
            tg = train.make_targets(replay, idx, target_net, cfg, 0, gen, device)
            total, _, _ = train.unroll_loss(net, replay, idx, w, tg, cfg, device)
            opt.zero_grad()
            total.backward()
            opt.step()
        print(f"flush_denormal={flush}: {(time.perf_counter() - t) / updates:.3f} s per update (batch {cfg.batch_size})")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: python benchmarks/bench_denormals.py RUN_DIR/checkpoint.pt")
    main(sys.argv[1])
