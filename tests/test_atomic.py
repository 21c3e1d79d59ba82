"""Atomic, reproducible writes."""

import os
import zipfile

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from lipsync.atomic import atomic_path, save_npz, write_text


def test_npz_bytes_depend_only_on_the_arrays(tmp_path):
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    save_npz(a, x=np.arange(5), s=np.array("text"))
    os.utime(tmp_path, (0, 0))
    save_npz(b, x=np.arange(5), s=np.array("text"))
    assert a.read_bytes() == b.read_bytes()
    with zipfile.ZipFile(a) as zf:
        assert {info.date_time for info in zf.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    with np.load(a) as z:
        assert_array_equal(z["x"], np.arange(5))
        assert str(z["s"]) == "text"


def test_failed_write_leaves_nothing(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_written_file_has_the_umask_mode(tmp_path):
    umask = os.umask(0o022)
    try:
        write_text(tmp_path / "x.txt", "hello")
    finally:
        os.umask(umask)
    assert (tmp_path / "x.txt").stat().st_mode & 0o777 == 0o644
