"""Notebooks run top to bottom at a tiny size (MINIZERO_TINY=1), executed in memory: the committed files are
never overwritten by the tests. Add a notebook by appending it to NOTEBOOKS.

To re-execute a notebook at its normal size and save it with outputs (what gets committed):
    python tests/test_notebooks.py --write notebooks/01_pretrain_slate.ipynb
"""
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = [
    "notebooks/01_pretrain_slate.ipynb",
    "notebooks/02_train_objectzero.ipynb",
    "notebooks/03_plot_results.ipynb",
]


def execute(path: str, tiny: bool, timeout: int = 600):
    """Run every cell with the repo root as working directory; returns the executed notebook node."""
    import nbformat
    from nbclient import NotebookClient
    nb = nbformat.read(ROOT / path, as_version=4)
    old = os.environ.get("MINIZERO_TINY")
    os.environ["MINIZERO_TINY"] = "1" if tiny else "0"
    try:
        NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    finally:
        if old is None:
            os.environ.pop("MINIZERO_TINY")
        else:
            os.environ["MINIZERO_TINY"] = old
    return nb


@pytest.mark.parametrize("path", NOTEBOOKS)
def test_notebook_runs_tiny(path):
    pytest.importorskip("nbclient")
    nb = execute(path, tiny=True)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "--write":
        sys.exit(__doc__)
    import nbformat
    nbformat.write(execute(sys.argv[2], tiny=False), ROOT / sys.argv[2])
    print("wrote", sys.argv[2])
