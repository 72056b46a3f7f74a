"""Fixtures and helpers shared by the test files."""
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if os.environ.get("PYTEST_XDIST_WORKER"):  # `pytest -n 2`: one torch thread per worker, or they wait on each other
    torch.set_num_threads(1)


_MADE_SLOTS = {}  # env -> the tiny SLATE pretrained for it, made once per test process (each xdist worker)


@pytest.fixture
def slots_ckpt(tmp_path_factory):
    """get(env) -> the shipped slots checkpoint of an env, or (if none is shipped) a tiny SLATE pretrained here
    with the real pretraining command (a few seconds)."""
    def get(env):
        from minizero.train import SHIPPED_SLOTS
        path = os.path.join(ROOT, SHIPPED_SLOTS[env])
        if os.path.exists(path):
            return path
        if env not in _MADE_SLOTS:
            d = tmp_path_factory.mktemp(f"slots_{env}")
            subprocess.run([sys.executable, os.path.join(ROOT, "minizero", "pretrain_slots.py"), "pretrain", "--env", env,
                            "--frames", "64", "--steps", "4", "--eval-every", "4", "--threads", "1",
                            "--out", str(d / "slate.pt"), "--frames-path", str(d / "frames.npz")],
                           cwd=ROOT, check=True, capture_output=True, timeout=300)
            _MADE_SLOTS[env] = str(d / "slate.pt")
        return _MADE_SLOTS[env]
    return get


@pytest.fixture
def signal_handlers_kept():
    """train.main and baselines.main set SIGINT and SIGTERM handlers; pytest's come back afterwards."""
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in before.items():
        signal.signal(s, handler)


def disk_state(folder):
    """Every path under folder with its size and modification time: what a refused run must leave as it was."""
    return {str(p): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.rglob("*"))}


def interrupt_when(cmd: list[str], ready: str, sig: int) -> tuple[int, str]:
    """Start cmd as a background job is started (SIGINT ignored, as under `nohup ... &`), wait until the file
    `ready` exists (the run is under way), send it `sig` and return (exit code, stderr)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    deadline = time.time() + 300
    while not os.path.exists(ready) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.5)
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()  # the signal did not stop it: fail without leaving it running
        raise
    return proc.returncode, err


def refused_by(main, argv, capsys) -> str:
    """main(argv) (train.py's or baselines.py's) must exit with an error, not a traceback; the message it prints."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    code = e.value.code
    assert code not in (0, None), code
    if isinstance(code, str):  # SystemExit("error: ...") prints this one line and exits 1
        assert code.startswith("error: "), code
        return code
    return capsys.readouterr().err  # the argument parser's own usage error (status 2)


def small_slots_checkpoint(tmp_path) -> str:
    """A Shapes2D slots checkpoint pretrained (untrained here) on 32x32 images, where the env's are 64x64."""
    from minizero.slots import SLATE, SlateConfig, save_checkpoint
    path = str(tmp_path / "small.pt")
    save_checkpoint(path, SLATE(SlateConfig(image_size=32, vocab_size=16, num_slots=4, slot_dim=16, d_model=16)),
                    {"env": "Shapes2D"})
    return path
