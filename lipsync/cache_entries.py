"""Entries of a between-workflow output cache, each with the checksums recorded when stored.

An entry is a set of files in the cache folder, ``<key><ext>`` for each output of one job
(Snakemake's naming), and one checksum file ``checksums/<key>.sha256`` in the format of
``sha256sum`` (``<hex digest>  <file name>`` per line; ``cd <cache> && sha256sum -c
checksums/<key>.sha256`` checks an entry by hand). The checksum file is written last: an
entry without one was never completely stored.

- :func:`store_entry` copies outputs into the cache (read-only, 0444) and records their
  SHA-256.
- :func:`restore_entry` copies an entry back to the outputs, checking every byte against
  the recorded digests on the way; a mismatch raises :class:`CorruptEntry` (naming the
  output and the cache file) and writes nothing. Restored outputs are copies, not links:
  editing or overwriting them never reaches the cache.
- :func:`discard_entry` removes an entry; :func:`entry_exists` tells whether one is
  complete.

All writes go through :mod:`lipsync.atomic` (a killed process leaves only temporary files,
which :func:`lipsync.atomic.remove_stale_temporaries` removes).
"""

import contextlib
import hashlib
from pathlib import Path

from lipsync.atomic import atomic_path

CHECKSUMS = "checksums"
#: Mode of the files in the cache: readable by all, writable by none.
ENTRY_MODE = 0o444
_CHUNK = 1 << 20


class EntryMissing(Exception):
    """The entry, or one of its files, or its checksum file, is not in the cache."""


class CorruptEntry(Exception):
    """A file of the entry differs from the digest recorded when it was stored.

    Attributes
    ----------
    output : pathlib.Path
        The output the file was being restored to.
    entry : pathlib.Path
        The cache file.
    """

    def __init__(self, output, entry, found, recorded):
        self.output, self.entry = Path(output), Path(entry)
        super().__init__(
            f"corrupt cache entry {self.entry} (for {self.output}): its SHA-256 is {found}, "
            f"but {recorded} was recorded when it was stored"
        )


def checksum_path(cache_dir, key):
    """The checksum file of entry ``key`` in ``cache_dir``."""
    return Path(cache_dir) / CHECKSUMS / f"{key}.sha256"


def read_checksums(path):
    """``{file name: hex digest}`` from a ``sha256sum``-format file.

    Raises
    ------
    EntryMissing
        No such file.
    ValueError
        A line is not ``<64 hex digits>  <name>``.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise EntryMissing(f"no checksum file {path}") from None
    digests = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        digest, sep, name = line[:64], line[64:66], line[66:]
        if sep != "  " or not name or len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise ValueError(f"{path}: line {lineno} is not '<sha256>  <file>': {line!r}")
        digests[name] = digest
    return digests


def _copy(src, dst):
    """Copy the bytes of ``src`` to ``dst``; return their SHA-256 (one read of ``src``)."""
    digest = hashlib.sha256()
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        while block := fin.read(_CHUNK):
            digest.update(block)
            fout.write(block)
    return digest.hexdigest()


def store_entry(cache_dir, key, files):
    """Copy the outputs of a job into the cache as entry ``key``, with their checksums.

    Parameters
    ----------
    cache_dir : str or os.PathLike
    key : str
        The entry's name (Snakemake's provenance hash).
    files : sequence of (output, cache file)
        Each output (a file) and its place in the cache (``<cache_dir>/<key><ext>``).

    Raises
    ------
    IsADirectoryError, FileNotFoundError
        An output is a folder (only files are stored) or missing.
    """
    digests = {}
    for output, entry in files:
        output, entry = Path(output), Path(entry)
        if output.is_dir():
            raise IsADirectoryError(f"{output}: a folder; the cache stores files only")
        if not output.is_file():
            raise FileNotFoundError(f"{output}: the job did not write it, so it cannot be cached")
        with atomic_path(entry, mode=ENTRY_MODE) as tmp:
            digests[entry.name] = _copy(output, tmp)
    text = "".join(f"{digest}  {name}\n" for name, digest in digests.items())
    with atomic_path(checksum_path(cache_dir, key), mode=ENTRY_MODE) as tmp:
        tmp.write_text(text, encoding="utf-8")


def restore_entry(cache_dir, key, files):
    """Copy entry ``key`` to the outputs, verifying each file against its recorded digest.

    All or nothing: the outputs are written only when every file has been copied and
    checked.

    Parameters
    ----------
    cache_dir : str or os.PathLike
    key : str
    files : sequence of (output, cache file)
        As for :func:`store_entry`.

    Raises
    ------
    EntryMissing
        The checksum file or a cache file is missing (an entry never completely stored).
    CorruptEntry
        A cache file's bytes, or the checksum file, differ from what was stored.
    """
    path = checksum_path(cache_dir, key)
    try:
        recorded = read_checksums(path)
    except ValueError as exc:
        output, entry = files[0]
        raise CorruptEntry(output, path, "unreadable", f"a checksum file ({exc})") from None
    with contextlib.ExitStack() as stack:
        for output, entry in files:
            entry = Path(entry)
            if entry.name not in recorded:
                raise EntryMissing(f"{entry.name} is not listed in {path}")
            if not entry.is_file():
                raise EntryMissing(f"no cache file {entry}")
            found = _copy(entry, stack.enter_context(atomic_path(output)))
            if found != recorded[entry.name]:
                raise CorruptEntry(output, entry, found, recorded[entry.name])


def discard_entry(cache_dir, key, files):
    """Remove entry ``key`` (its files and checksum file) from the cache; missing parts are fine."""
    for _, entry in files:
        Path(entry).unlink(missing_ok=True)
    checksum_path(cache_dir, key).unlink(missing_ok=True)


def entry_exists(cache_dir, key, files):
    """Whether entry ``key`` was completely stored (checksum file and every file present)."""
    return checksum_path(cache_dir, key).is_file() and all(Path(entry).is_file() for _, entry in files)
