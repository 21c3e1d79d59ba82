"""Split a sheet of many items (utterances) into batches that stay put when the sheet changes.

Per-utterance work is small (a fraction of a second), so running one workflow job per
utterance would spend most of the time starting interpreters. Jobs therefore take a
batch of utterances, and still write one output file per utterance.

Batches are *content-defined*: a batch ends after every id whose hash is divisible by
``size`` (so batches hold ``size`` ids on average), or when it reaches ``2 * size`` ids.
Where a batch ends depends on the ids near it, not on their position in the sheet, so
adding, removing or editing one line changes only the batch that holds it (and, rarely,
its neighbour), and a workflow reruns only that batch.

A batch job also writes a *manifest*: a TSV with one row per utterance naming the files it
wrote and their SHA-256 digests (columns ``id``, then ``<kind>`` and ``<kind>_sha256`` for each
kind of file, e.g. ``textgrid``, ``wav``). The next batch job takes the manifest as its input
instead of every file of the batch. Snakemake records, for every output of a job, the
checksum of every input; with a batch's files as inputs that bookkeeping grows with the
square of the batch size, with the manifest it stays linear. :func:`read_manifest` checks
that each listed file is still what the manifest says.
"""

import hashlib
import re
from pathlib import Path

from lipsync.errors import InputError

__all__ = ["batch_items", "batch_name", "read_manifest", "write_manifest"]


def _ends_batch(item_id, size):
    digest = hashlib.sha256(item_id.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") % size == 0


def batch_name(first_id, taken=()):
    """A name for the batch that starts with ``first_id``, usable as a rule name.

    Characters that are not letters, digits or ``_`` become ``_``; a numeric suffix
    keeps the name distinct from the names in ``taken``.
    """
    base = re.sub(r"\W", "_", first_id)
    name, k = base, 1
    while name in taken:
        k += 1
        name = f"{base}_{k}"
    return name


def batch_items(ids, size):
    """Group ``ids`` (in sheet order) into content-defined batches.

    Parameters
    ----------
    ids : sequence of str
        Item ids, unique, in the order of the sheet.
    size : int
        Average batch size, at least 1. ``1`` puts every id in a batch of its own.

    Returns
    -------
    dict of str to list of str
        Batch name (from :func:`batch_name`, after the batch's first id) to the ids it holds,
        in sheet order. Every id is in exactly one batch.
    """
    if int(size) != size or size < 1:
        raise ValueError(f"batch size must be a positive integer, got {size!r}")
    size = int(size)
    batches, current = {}, []
    for item_id in ids:
        current.append(item_id)
        if _ends_batch(item_id, size) or len(current) >= 2 * size:
            batches[batch_name(current[0], batches)] = current
            current = []
    if current:
        batches[batch_name(current[0], batches)] = current
    return batches


def write_manifest(path, ids, files):
    """Write a batch manifest (module docstring) listing ``files`` with their digests.

    Parameters
    ----------
    path : str or os.PathLike
        The manifest TSV, written atomically.
    ids : sequence of str
        Utterance ids, one row each.
    files : dict of str to sequence of path
        Kind of file (a column name, e.g. ``"wav"``) to one path per id. They are written
        relative to the manifest's folder, so the manifest reads the same from any
        working directory.
    """
    import os

    from lipsync.atomic import write_text
    from lipsync.provenance import file_hash

    folder = Path(path).parent
    kinds = list(files)
    for kind in kinds:
        if len(files[kind]) != len(ids):
            raise ValueError(f"{len(files[kind])} {kind} files for {len(ids)} ids")
    lines = ["\t".join(["id"] + [c for kind in kinds for c in (kind, f"{kind}_sha256")])]
    for k, item_id in enumerate(ids):
        cells = [item_id]
        for kind in kinds:
            cells += [Path(os.path.relpath(files[kind][k], folder)).as_posix(), file_hash(files[kind][k])]
        lines.append("\t".join(cells))
    write_text(path, "\n".join(lines) + "\n")


def read_manifest(path, check=True):
    """Read a batch manifest.

    Parameters
    ----------
    path : str or os.PathLike
        Written by :func:`write_manifest`.
    check : bool
        Check that every listed file exists and has the listed digest.

    Returns
    -------
    dict of str to dict of str to str
        Utterance id to {kind: path}, in the manifest's order; paths as the manifest's
        folder joined with the listed relative path.

    Raises
    ------
    lipsync.errors.InputError
        A listed file is missing, or its content is not what the manifest lists (it was
        changed after the batch that wrote it).
    """
    import os

    from lipsync.provenance import file_hash

    folder = Path(path).parent
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    header = lines[0].split("\t")
    kinds = header[1::2]
    rows = {}
    for line in lines[1:]:
        cells = line.split("\t")
        entry = {}
        for j, kind in enumerate(kinds):
            file, digest = os.path.normpath(folder / cells[1 + 2 * j]), cells[2 + 2 * j]
            if check:
                if not Path(file).is_file():
                    raise InputError(f"{file} is missing (listed in the batch manifest)", path)
                if file_hash(file) != digest:
                    raise InputError(f"{file} changed after the batch that wrote it", path)
            entry[kind] = file
        rows[cells[0]] = entry
    return rows
