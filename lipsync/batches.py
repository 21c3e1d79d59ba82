"""Split a sheet of many items (utterances) into batches that stay put when the sheet changes.

Per-utterance work is small (a fraction of a second), so running one workflow job per
utterance would spend most of the time starting interpreters. Jobs therefore take a
batch of utterances, and still write one output file per utterance.

Batches are *content-defined*: a batch ends after every id whose hash is divisible by
``size`` (so batches hold ``size`` ids on average), or when it reaches ``2 * size`` ids.
Where a batch ends depends on the ids near it, not on their position in the sheet, so
adding, removing or editing one line changes only the batch that holds it (and, rarely,
its neighbour), and a workflow reruns only that batch.
"""

import hashlib
import re

__all__ = ["batch_items", "batch_name"]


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
