"""Atomic file writes: a failed or interrupted write leaves no partial output.

Each helper writes to a temporary file in the destination's folder and renames it
into place (``os.replace`` is atomic on POSIX within one file system).
"""

import contextlib
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path, suffix=None):
    """Yield a temporary path next to ``path``; move it to ``path`` on success.

    Parameters
    ----------
    path : str or os.PathLike
        Final destination. Its parent folder is created if missing.
    suffix : str, optional
        Suffix of the temporary file (some writers pick the format from it);
        defaults to the suffix of ``path``.

    Yields
    ------
    pathlib.Path
        Where the caller writes. Removed if the body raises.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=path.suffix if suffix is None else suffix, dir=path.parent
    )
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp makes the file private (0600); give it the mode a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        if tmp.exists():
            os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def save_npz(path, **arrays):
    """Write ``arrays`` to a compressed NPZ at ``path`` atomically and reproducibly.

    ``numpy.savez_compressed`` stamps each zip entry with the current time; here every
    entry carries the fixed DOS date 1980-01-01, so equal arrays give equal bytes (and
    dataset builds can be compared by hash). ``numpy.load`` reads the result as usual.
    """
    import io
    import zipfile

    import numpy as np

    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh, zipfile.ZipFile(fh, mode="w") as zf:
            for name, value in arrays.items():
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=False)
                zf.writestr(info, buf.getvalue(), compresslevel=6)


def write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
