"""Plumbing shared by every module: device choice, CPU settings, atomic file writes, and the edges of a run (refusals
before any work, orphan temp files, stop signals)."""
from __future__ import annotations

import contextlib
import hashlib
import os
import re
import signal
import tempfile
import threading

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


# ----------------------------------------------------------------------------------------------
# The edges of a run: refusals before any work, the temp files of killed writers, stop signals.
# ----------------------------------------------------------------------------------------------
TEMP_FILE = re.compile(r"^.+\.tmp(\d+)$")  # the atomic writes' temp files above, named by the writer's PID


class StartError(ValueError):
    """A run that cannot start as asked (its run dir, checkpoint or slots file), found before any work and with the
    disk left as it was. main prints it as one error line."""




def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_device(device: str):
    """auto, cpu, or a CUDA device that this torch can see."""
    if device == "auto":
        return
    try:
        d = torch.device(device)
    except (RuntimeError, ValueError):
        d = None
    if d is None or d.type not in ("cpu", "cuda"):
        raise ValueError(f"--device {device!r} is not known; choose auto, cpu or cuda (cuda:N)")
    if d.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: this torch ({torch.__version__}) sees no CUDA GPU; use --device cpu "
                         f"(or auto, which picks CUDA when there is one)")
    if d.type == "cuda" and d.index is not None and d.index >= torch.cuda.device_count():
        raise ValueError(f"--device {device}: there are {torch.cuda.device_count()} CUDA devices, numbered from 0")


def process_alive(pid: int) -> bool:
    if pid == os.getpid():  # this process has written nothing yet
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    except (OverflowError, OSError):
        return False
    return True


def remove_orphan_temp_files(run_dir: str) -> list[str]:
    """Delete the temp files that runs killed mid-write left in run_dir (a temp file of a process still running is
    kept). Returns their names."""
    orphans = [n for n in sorted(os.listdir(run_dir)) if (m := TEMP_FILE.match(n)) and not process_alive(int(m[1]))]
    for name in orphans:
        os.remove(os.path.join(run_dir, name))
    return orphans


def make_writable(run_dir: str):
    try:
        os.makedirs(run_dir, exist_ok=True)
        with tempfile.TemporaryFile(dir=run_dir):
            pass
    except OSError as e:
        raise StartError(f"--run-dir {run_dir!r} cannot be made or written ({e.strerror or e}); pass a folder this "
                         f"run can write") from e


class Interrupted(KeyboardInterrupt):
    """Ctrl-C's exception, raised for a stop signal (SIGINT, SIGTERM); signum gives the exit status 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def stop_like_ctrl_c(signum, frame):
    raise Interrupted(signum)


def signal_of(e: KeyboardInterrupt) -> int:
    return getattr(e, "signum", signal.SIGINT)  # a plain KeyboardInterrupt is Ctrl-C's


@contextlib.contextmanager
def signals_held():
    """Hold SIGINT and SIGTERM while the block runs (a checkpoint write): the block is never cut short, and the
    signals that came meanwhile are in the list it yields. Outside the main thread, where Python cannot set
    handlers, it holds nothing."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    before = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield caught
    finally:
        for s, handler in before.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)


def stop_if_signalled(caught: list[int]):
    if caught:
        raise Interrupted(caught[0])
