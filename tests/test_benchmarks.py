"""Benchmark scripts that need optional packages refuse clearly without them."""
import importlib.util
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.skipif(importlib.util.find_spec("sheeprl") is not None, reason="sheeprl is installed")
def test_bench_dreamerv3_names_the_missing_package():
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "bench_dreamerv3.py"), "--steps", "1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "pip install sheeprl" in proc.stderr
