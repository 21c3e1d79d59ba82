"""The training split, and the clips a mouth model learns from.

**Split** (:func:`split_clips`): every ``every``-th training clip id in sorted order, starting
with the first, is held out (GRID s1's 200 clips with ``every=10``: 20 held out, 180 to
train on). The rule does not depend on the order of the training sheet. Held-out clips are
never shown to a model: the workflow's models are fitted on the training part only, so the
evaluation and the previews beside the real video of held-out lines show a model that has
not seen them.

**Training clips** (:func:`training_data`): per clip a :class:`lipsync.models.Line` (its
phone TextGrid and its 16 kHz audio) and the target ``(frame times, weights)`` — the
cross-mapped MeshIK weights of one character (:mod:`lipsync.crossmap`), with NaN rows for
the frames without tracking. Clips with fewer than two valid frames are left out.
"""

import numpy as np

from lipsync.errors import InputError


def split_clips(clips, every=10):
    """(training ids, held-out ids) of a list of clip ids (module docstring).

    Parameters
    ----------
    clips : sequence of str
    every : int
        Hold out clip i of the sorted ids when i % every == 0; at least 2.

    Returns
    -------
    train, held_out : list of str
        Both sorted.

    Raises
    ------
    InputError
        ``every`` below 2.
    """
    every = int(every)
    if every < 2:
        raise InputError(f"hold_out_every must be at least 2, got {every}")
    ids = sorted(clips)
    return [c for i, c in enumerate(ids) if i % every], [c for i, c in enumerate(ids) if i % every == 0]


def clip_target(crossmap, clip):
    """``(times (T,), weights (T, K))`` of one clip of a loaded cross-mapping (NaN rows: invalid)."""
    frames = crossmap[clip]
    weights = np.where(frames["valid"][:, None], frames["weights"], np.nan)
    return np.asarray(frames["time"], dtype=float), weights


def training_data(clips, crossmap, textgrids, audio):
    """Lines and targets of training clips.

    Parameters
    ----------
    clips : sequence of str
        The clip ids to use (e.g. the training part of :func:`split_clips`).
    crossmap : mapping
        :func:`lipsync.crossmap.load_crossmap` of the character.
    textgrids, audio : mapping
        Clip id -> phone TextGrid path, and -> audio path (the clip's 16 kHz WAV).

    Returns
    -------
    lines : list of lipsync.models.Line
    targets : list of (times, weights)
        Clips with fewer than two valid frames are left out.

    Raises
    ------
    InputError
        A clip missing from the cross-mapping, or fewer than two usable clips.
    """
    from lipsync.models import load_line

    lines, targets = [], []
    for clip in clips:
        if clip not in crossmap:
            raise InputError(f"clip {clip!r} is not in the cross-mapping")
        if int(np.sum(crossmap[clip]["valid"])) < 2:
            continue
        lines.append(load_line(clip, textgrids[clip], audio[clip]))
        targets.append(clip_target(crossmap, clip))
    if len(lines) < 2:
        raise InputError(f"only {len(lines)} training clips with at least 2 valid frames; a mouth model needs 2")
    return lines, targets
