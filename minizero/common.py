"""Plumbing shared by every module: device choice, CPU settings and atomic file writes (one helper each)."""
from __future__ import annotations

import os

import torch


def pick_device(device: str = "auto") -> torch.device:
    """'auto' = CUDA when present, else CPU; anything else is passed to torch.device."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else torch.device(device)


def configure_cpu(threads: int = 0) -> None:
    """torch CPU threads (0 = torch's default) and flush-to-zero for denormal floats.

    Adam with weight decay shrinks weights that get no gradient (dead ReLU units) towards zero through the
    denormal range, where CPU float maths is many times slower. A 17.5k-step ObjectReaching checkpoint held 4.5k
    such weights, and an update took 1.82 s with them against 0.20 s flushed (benchmarks/bench_denormals.py).
    """
    if threads:
        torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


def atomic_torch_save(obj, path: str) -> None:
    """torch.save to a temp file in the same folder, then os.replace: a crash never leaves half a file."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    torch.save(obj, tmp)
    os.replace(tmp, path)


def atomic_write_text(text: str, path: str) -> None:
    """Write a text file (CSV logs, notes) atomically, the same way."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)
