"""Fixtures shared by the test files."""
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="session")
def slots_ckpt(tmp_path_factory):
    """get(env) -> the shipped slots checkpoint of an env, or (if none is shipped) a tiny SLATE pretrained here
    with the real pretraining command (a few seconds)."""
    made = {}

    def get(env):
        path = os.path.join(ROOT, "data", "slots", f"{env}_slate.pt")
        if os.path.exists(path):
            return path
        if env not in made:
            d = tmp_path_factory.mktemp(f"slots_{env}")
            subprocess.run([sys.executable, os.path.join(ROOT, "minizero", "slots.py"), "pretrain", "--env", env,
                            "--frames", "64", "--steps", "4", "--eval-every", "4", "--threads", "1",
                            "--out", str(d / "slate.pt"), "--frames-path", str(d / "frames.npz")],
                           cwd=ROOT, check=True, capture_output=True, timeout=300)
            made[env] = str(d / "slate.pt")
        return made[env]
    return get
