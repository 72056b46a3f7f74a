"""common.py's atomic writers: a failed write leaves the file that was there, and no temp file beside it."""
import os

import numpy as np
import pytest
import torch

from minizero.common import atomic_savez, atomic_torch_save, atomic_write, atomic_write_text


def test_each_writer_writes_the_named_file_and_nothing_else(tmp_path):
    atomic_savez(str(tmp_path / "frames.npz"), {"a": np.arange(3)})
    atomic_torch_save({"w": torch.ones(2)}, str(tmp_path / "sub" / "ck.pt"))  # makes the folder
    atomic_write_text("x,y\n1,2\n", str(tmp_path / "log.csv"))
    assert sorted(os.listdir(tmp_path)) == ["frames.npz", "log.csv", "sub"]
    np.testing.assert_array_equal(np.load(tmp_path / "frames.npz")["a"], np.arange(3))
    assert torch.load(tmp_path / "sub" / "ck.pt", weights_only=True)["w"].sum() == 2
    assert (tmp_path / "log.csv").read_text() == "x,y\n1,2\n"


def test_a_write_that_fails_halfway_keeps_the_old_file(tmp_path):
    path = str(tmp_path / "log.csv")
    atomic_write_text("old\n", path)

    def half(tmp):
        with open(tmp, "w") as f:
            f.write("ne")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, half)
    assert open(path).read() == "old\n" and os.listdir(tmp_path) == ["log.csv"]
