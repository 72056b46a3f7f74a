"""Plumbing shared by every module: device choice, CPU settings, atomic file writes, and the edges of a run (refusals
before any work, orphan temp files, stop signals)."""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import math
import os
import re
import signal
import sys
import tempfile
import threading
from dataclasses import dataclass

import numpy as np
import torch


def pick_device(device: str = "auto") -> torch.device:
    """'auto' = CUDA when present, else CPU; anything else is passed to torch.device."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else torch.device(device)


def configure_cpu(threads: int = 0) -> None:
    """torch CPU threads (0 = torch's default) and flush-to-zero for denormal floats.

    Adam with weight decay shrinks weights that get no gradient (dead ReLU units) towards zero through the
    denormal range, where CPU float maths is many times slower. A 17.5k-step ObjectReaching checkpoint held 4.5k
    such weights, and an update took 1.82 s with them against 0.20 s flushed.
    """
    if threads:
        torch.set_num_threads(threads)
    torch.set_flush_denormal(True)


def atomic_write(path: str, write) -> None:
    """write(tmp) to a temp file in the same folder (TEMP_FILE's name), then os.replace: a crash never leaves half
    a file; a write that raises removes its temp file, and those of killed writers go at a later start
    (remove_orphan_temp_files)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        write(tmp)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    os.replace(tmp, path)


def atomic_torch_save(obj, path: str) -> None:
    """torch.save, atomically (checkpoints)."""
    atomic_write(path, lambda tmp: torch.save(obj, tmp))


def atomic_write_text(text: str, path: str) -> None:
    """A text file (CSV logs, notes, JSON), atomically."""
    def write(tmp):
        with open(tmp, "w") as f:
            f.write(text)
    atomic_write(path, write)


def atomic_savez(path: str, arrays: dict) -> None:
    """np.savez_compressed, atomically (frame sets)."""
    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: savez would add ".npz" to a temp name
            np.savez_compressed(f, **arrays)
    atomic_write(path, write)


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

# ----------------------------------------------------------------------------------------------------------------
# Settings and run dirs: what train.py and baselines.py refuse before any work, and how a run dir is made ready
# ----------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Range:
    """The values a numeric setting may take: lo..hi (None = unbounded), lo itself excluded when lo_open. A float
    must also be finite."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False

    def __contains__(self, x) -> bool:
        if isinstance(x, float) and not math.isfinite(x):
            return False
        above = self.lo is None or (x > self.lo if self.lo_open else x >= self.lo)
        return above and (self.hi is None or x <= self.hi)

    def __str__(self) -> str:
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {self.lo}"
        return f"in {'(' if self.lo_open else '['}{self.lo}, {self.hi}]"


AT_LEAST_0, AT_LEAST_1, ABOVE_0, SHARE = Range(0), Range(1), Range(0, lo_open=True), Range(0, 1)
# The settings every runner has (train.py, baselines.py), with one meaning.
SHARED_RANGES = {
    "seed": (Range(0, 2**32 - 1), "numpy's seeds are 32-bit, not negative"),
    "env_steps": (AT_LEAST_1, "env steps of the whole run"),
    "lr": (ABOVE_0, "the learning rate"),
    "max_grad_norm": (ABOVE_0, "the gradient-norm clip; 0 would stop all learning"),
    "eval_interval": (AT_LEAST_1, "env steps between evaluations"),
    "eval_episodes": (AT_LEAST_1, "episodes per evaluation"),
    "max_episode_steps": (AT_LEAST_0, "0 = the env's own time limit"),
    "threads": (AT_LEAST_0, "0 = torch's default"),
}


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def check_ranges(cfg, ranges: dict):
    """Every setting named in ranges ({name: (Range, its meaning in words)}, e.g. train.RANGES) lies in its range;
    cfg is a runner's dataclass config."""
    for name, (allowed, meaning) in ranges.items():
        v = getattr(cfg, name)
        if v not in allowed:
            raise ValueError(f"{flag(name)} must be {allowed} ({meaning}), got {v!r}")


def check_resume_config(cfg, saved: dict, may_change: set):
    """--resume takes its settings from the command line: refuse one that differs from the run's own (saved, a
    config dict), except those in may_change. cfg is a runner's dataclass config."""
    now = dataclasses.asdict(cfg)
    diff = [k for k, v in saved.items() if k in now and k not in may_change and now[k] != v]
    if diff:
        flags = ", ".join(f"--{k.replace('_', '-')} {saved[k]!r} (given: {now[k]!r})" for k in diff)
        raise ValueError(f"--resume: {cfg.run_dir} was trained with other settings: {flags}. Repeat the run's own "
                         f"flags (only {', '.join(sorted(may_change))} may change)")


RUN_FILES = ("checkpoint.pt", "progress.csv")  # a run dir holding either holds a run


def check_run_dir(cfg, run_files: tuple[str, ...] = RUN_FILES):
    """run_dir is a folder (or not there yet) and holds no run (none of run_files), unless --resume continues it or
    --overwrite replaces it. cfg is a runner's dataclass config."""
    d = cfg.run_dir
    if os.path.exists(d) and not os.path.isdir(d):
        raise StartError(f"--run-dir {d!r} is a file, not a folder; pass a folder (it is made if missing)")
    held = [f for f in run_files if os.path.exists(os.path.join(d, f))]
    if held and not (cfg.resume or cfg.overwrite):
        raise StartError(f"--run-dir {d!r} already holds a run ({' and '.join(held)}); continue it with --resume "
                         f"(and the run's own flags), replace it with --overwrite, or pass another --run-dir")


def prepare_run_dir(cfg, run_files: tuple[str, ...] = RUN_FILES):
    """Once nothing refuses the run: run_dir made and writable, the temp files of killed runs removed, and with
    --overwrite the earlier run's run_files deleted. cfg is a runner's dataclass config."""
    make_writable(cfg.run_dir)
    orphans = remove_orphan_temp_files(cfg.run_dir)
    if orphans:
        print(f"removed {len(orphans)} temp files of killed runs from {cfg.run_dir}: {', '.join(orphans)}",
              file=sys.stderr)
    replaced = [f for f in run_files if cfg.overwrite and os.path.exists(os.path.join(cfg.run_dir, f))]
    for f in replaced:
        os.remove(os.path.join(cfg.run_dir, f))
    if replaced:
        print(f"--overwrite: deleted the earlier run's {' and '.join(replaced)} in {cfg.run_dir}", file=sys.stderr)


class Interrupted(KeyboardInterrupt):
    """Ctrl-C's exception, raised for a stop signal (SIGINT, SIGTERM); signum gives the exit status 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


LAST_STOP_SIGNAL = [signal.SIGINT]


def stop_like_ctrl_c(signum, frame):
    LAST_STOP_SIGNAL[0] = signum
    raise Interrupted(signum)


def signal_of(e: KeyboardInterrupt) -> int:
    """The signal behind e. A library call that was waiting (Ray's ray.wait) may turn our exception into a plain
    KeyboardInterrupt, so the handler's last signal decides; Ctrl-C's own KeyboardInterrupt counts as SIGINT."""
    return getattr(e, "signum", LAST_STOP_SIGNAL[0])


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


def run_command(configure, run) -> dict:
    """The command-line edges every runner shares (train.py, baselines.py, roca.py). `kill` (SIGTERM) saves a
    checkpoint and exits as Ctrl-C does, and a job started in the background (`nohup ... &`), which inherits an
    ignored SIGINT, gets Ctrl-C's meaning back. configure() -> cfg (a ValueError is a refused setting), run(cfg) ->
    result with `interrupted`. Exit status: 1 with one `error:` line for a refused setting or a StartError (nothing
    changed on disk), 128 + the signal's number (130 SIGINT, 143 SIGTERM) for a run stopped by a signal after saving,
    or before it began (nothing saved); the result of a finished run is returned."""
    signal.signal(signal.SIGINT, stop_like_ctrl_c)
    signal.signal(signal.SIGTERM, stop_like_ctrl_c)
    try:
        cfg = configure()
    except ValueError as e:
        raise SystemExit(f"error: {e}")
    try:
        result = run(cfg)
    except StartError as e:
        raise SystemExit(f"error: {e}")
    except KeyboardInterrupt as e:  # before the run began (or an evaluation-only run): nothing to save
        print(f"\ninterrupted ({signal.Signals(signal_of(e)).name}); nothing was saved", file=sys.stderr)
        raise SystemExit(128 + signal_of(e))
    if result["interrupted"]:
        raise SystemExit(128 + result["interrupted"])
    return result
