"""Frame-level phone context: which phone sounds at and around each frame, and where in it.

The context model (:mod:`lipsync.models.context`) predicts a frame's mouth from the phones
of a window of time around it: lips shape for a coming /uw/ or close for a coming /m/ well
before the sound (anticipation), and a phone's mouth depends on its neighbours
(coarticulation). Sliding windows over phone labels are the input of Taylor et al. 2017;
the frame's position inside its phone and the phone's duration are Thangthai et al. 2016's
frame-level features.

:func:`phones_at` is the one place where a time is given its phone (the phone ``[start,
end)`` that contains it; silence before, between and after the phones).

:func:`phone_context` describes each frame time t by, for every offset o of a window, the
phone at t + o as its one-hot identity (40 phones) and its phonetic features (27: place,
manner, voicing, vowel height/backness, rounding; table ``lipsync/data/phone_features.tsv``),
and, for the phone at t itself, the position of t inside it (0 at its start, 1 at its end),
that position squared, and its duration in seconds (capped at ``MAX_DURATION``).
"""

from functools import lru_cache
from importlib import resources

import numpy as np

from lipsync.arpabet import PHONES, SILENCE, normalize_phone
from lipsync.errors import InputError

# Longer phones are pauses in practice; their length says nothing more about the mouth.
MAX_DURATION = 0.5
_INDEX = {p: i for i, p in enumerate(PHONES)}


@lru_cache(maxsize=1)
def phonetic_table():
    """The phonetic feature table.

    Returns
    -------
    names : tuple of str, (P,)
        Feature names.
    table : ndarray, (40, P) float
        Row i: the features of ``PHONES[i]`` (0/1).
    """
    text = (resources.files("lipsync") / "data" / "phone_features.tsv").read_text(encoding="utf-8")
    rows = [line.split("\t") for line in text.splitlines() if line.strip() and not line.startswith("#")]
    header, body = rows[0], rows[1:]
    table = np.zeros((len(PHONES), len(header) - 1))
    seen = set()
    for row in body:
        table[_INDEX[row[0]]] = [float(v) for v in row[1:]]
        seen.add(row[0])
    if seen != set(PHONES):
        raise InputError(f"phone feature table covers {sorted(set(PHONES) ^ seen)} wrongly",
                         "lipsync/data/phone_features.tsv")
    return tuple(header[1:]), table


def _table(phones):
    """(starts, ends, phone indices) of the phones of positive length."""
    items = [(float(s), float(e), _INDEX[normalize_phone(str(p))]) for s, e, p in getattr(phones, "phones", phones)]
    items = [it for it in items if it[1] > it[0]]
    return (np.array([it[0] for it in items]), np.array([it[1] for it in items]),
            np.array([it[2] for it in items], dtype=int))


def _at(table, times):
    starts, ends, labels = table
    if not len(starts):
        n = len(times)
        return np.full(n, _INDEX[SILENCE]), np.zeros(n), np.zeros(n)
    k = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(starts) - 1)
    inside = (times >= starts[k]) & (times < ends[k])
    length = ends[k] - starts[k]
    index = np.where(inside, labels[k], _INDEX[SILENCE])
    position = np.where(inside, (times - starts[k]) / length, 0.0)
    duration = np.where(inside, length, 0.0)
    return index, position, duration


def phones_at(phones, times):
    """The phone sounding at each time, its index and where the time lies inside it.

    Parameters
    ----------
    phones : sequence of (start_s, end_s, label)
        In time order, not overlapping; labels in any spelling :func:`normalize_phone` takes.
    times : array_like, (T,) float
        Seconds. A phone ``[start, end)`` contains ``start`` but not ``end``.

    Returns
    -------
    index : ndarray of int, (T,)
        Index into :data:`lipsync.arpabet.PHONES` (silence outside every phone).
    position : ndarray, (T,)
        (t − start) / (end − start) inside a phone, 0 in silence that no phone covers.
    duration : ndarray, (T,)
        The phone's length in seconds, 0 in uncovered silence.
    """
    return _at(_table(phones), np.asarray(times, dtype=float))


def phone_labels_at(phones, times):
    """The phone label (a member of :data:`lipsync.arpabet.PHONES`) at each time; see :func:`phones_at`."""
    return np.asarray(PHONES)[phones_at(phones, times)[0]]


def phone_context(phones, times, offsets):
    """Phone context features of each frame (module docstring).

    Parameters
    ----------
    phones : sequence of (start_s, end_s, label)
    times : array_like, (T,) float
        Frame times in seconds.
    offsets : array_like, (O,) float
        Window offsets in seconds (negative: the past, positive: the future).

    Returns
    -------
    ndarray, (T, O × (40 + P) + 3)
        For each offset in order: the one-hot phone, then its P phonetic features; then
        position, position², duration of the phone at t.
    """
    times = np.asarray(times, dtype=float)
    _, features = phonetic_table()
    eye = np.eye(len(PHONES))
    table = _table(phones)
    blocks = []
    for o in np.asarray(offsets, dtype=float):
        index = _at(table, times + o)[0]
        blocks += [eye[index], features[index]]
    _, position, duration = _at(table, times)
    blocks.append(np.column_stack([position, position**2, np.minimum(duration, MAX_DURATION)]))
    return np.hstack(blocks)


def context_size(n_offsets):
    """Columns of :func:`phone_context` for ``n_offsets`` offsets."""
    return int(n_offsets) * (len(PHONES) + len(phonetic_table()[0])) + 3
