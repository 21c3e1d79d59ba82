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


# ------------------------------------------------------------------ after a kill -9


def _killed_writer(target, kind):
    """Start a process that is writing ``target`` (file or folder) and SIGKILL it."""
    import signal
    import subprocess
    import sys

    code = (
        "import sys, time\n"
        "from lipsync.atomic import atomic_path, temporary_dir\n"
        f"target = {str(target)!r}\n"
        + ("with atomic_path(target) as tmp:\n    tmp.write_text('partial')\n    print(tmp, flush=True)\n    time.sleep(60)\n"
           if kind == "file" else "print(temporary_dir(target), flush=True)\ntime.sleep(60)\n")
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    tmp = proc.stdout.readline().strip()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return tmp


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_temporaries_of_a_killed_writer_are_removed_and_only_those(tmp_path, kind):
    from pathlib import Path

    from lipsync.atomic import remove_stale_temporaries, temporary_writer

    target = tmp_path / "sub" / "out.mp4"
    left = Path(_killed_writer(target, kind))
    assert left.exists() and left.parent == target.parent and left.name.startswith(".out.mp4.")
    assert temporary_writer(left.name) is not None
    with atomic_path(tmp_path / "sub" / "live.txt") as live:  # a live writer's (this process)
        live.write_text("in progress")
        (tmp_path / "sub" / ".hidden").write_text("a user's dotfile")
        removed = remove_stale_temporaries(tmp_path)
        assert removed == [left] and not left.exists()
        assert live.exists() and (tmp_path / "sub" / ".hidden").exists()


def test_temporaries_of_other_hosts_are_left_alone(tmp_path):
    from lipsync.atomic import remove_stale_temporaries

    other = tmp_path / ".out.npz.~another-node~1~abcdefgh.npz"
    other.write_bytes(b"partial")
    assert remove_stale_temporaries(tmp_path) == [] and other.exists()
