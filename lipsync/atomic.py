"""Atomic file writes: a failed or interrupted write leaves no partial output.

Each helper writes to a temporary file in the destination's folder and renames it
into place (``os.replace`` is atomic on POSIX within one file system).

A process killed outright (``kill -9``, out of memory, a cluster's time limit) cannot remove
its temporary files, so their names say who wrote them: ``.<name>.~<host>~<pid>~<random>``
(plus the destination's suffix, which some writers read the format from).
:func:`remove_stale_temporaries` removes those whose writer, on this host, is no longer
running; the workflow calls it after a crash (``workflow/rules/recovery.smk``).
"""

import contextlib
import os
import re
import shutil
import socket
import tempfile
from pathlib import Path

_TEMPORARY = re.compile(r"^\..+\.~(?P<host>[^~/]+)~(?P<pid>[0-9]+)~[^/]*$")


def host_name():
    """This host's name as temporary names carry it."""
    # '~' separates the fields of a temporary name; no host name contains it, but be sure
    return socket.gethostname().replace("~", "-") or "localhost"


def _prefix(path):
    return f".{path.name}.~{host_name()}~{os.getpid()}~"


def temporary_writer(name):
    """``(host, pid)`` of the process that made the temporary file or folder ``name``, or
    None if ``name`` is not a temporary name of this module."""
    match = _TEMPORARY.match(Path(name).name)
    return None if match is None else (match["host"], int(match["pid"]))


def writer_running(host, pid):
    """Whether process ``pid`` of ``host`` may still run: False only for a process of this
    host that has ended (another host's processes cannot be checked from here)."""
    if host != host_name():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_temporaries(root):
    """Remove the temporary files and folders under ``root`` whose writer has died.

    Only names made by this module count, and only those written on this host by a process
    that no longer runs (a live writer's files are left alone, and so are other hosts').

    Parameters
    ----------
    root : str or os.PathLike
        Folder searched recursively; a missing folder is fine.

    Returns
    -------
    list of pathlib.Path
        What was removed.
    """
    removed = []
    for folder, dirs, files in os.walk(root):
        for name in [*dirs, *files]:
            writer = temporary_writer(name)
            if writer is None or writer_running(*writer):
                continue
            path = Path(folder) / name
            if name in dirs:
                shutil.rmtree(path, ignore_errors=True)
                dirs.remove(name)  # not descended into
            else:
                path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def temporary_dir(path):
    """Make and return a fresh temporary folder beside ``path`` (named as the module says).

    The caller renames it into place or removes it; if the process dies first,
    :func:`remove_stale_temporaries` removes it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=_prefix(path), dir=path.parent))


@contextlib.contextmanager
def atomic_path(path, suffix=None, mode=None):
    """Yield a temporary path next to ``path``; move it to ``path`` on success.

    Parameters
    ----------
    path : str or os.PathLike
        Final destination. Its parent folder is created if missing.
    suffix : str, optional
        Suffix of the temporary file (some writers pick the format from it);
        defaults to the suffix of ``path``.
    mode : int, optional
        Permission bits of the result; default those a plain ``open()`` gives (0666
        less the umask).

    Yields
    ------
    pathlib.Path
        Where the caller writes. Removed if the body raises.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_prefix(path), suffix=path.suffix if suffix is None else suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if mode is None:
            # mkstemp makes the file private (0600); give it the mode a plain open() would.
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        if tmp.exists():
            os.chmod(tmp, mode)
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
