"""Per-frame blend weights as CSV / JSON, and ARKit weights for characters drafted from a rig.

The synthesized trajectory (T, K) holds one weight per key-shape sculpt per frame. These
files hand it to tools that do not read USD (game engines, DCC scripts, spreadsheets).
Frame t stands for the time t/fps (the convention of :mod:`lipsync.synthesis`); its frame
number is ``start_frame + t`` (the USD time code of :mod:`lipsync.usd_export`).

CSV (:func:`write_weights_csv`, :func:`write_arkit_csv`), UTF-8, comma-separated, one header
line, then one row per frame::

    time,frame,keyshape_00,keyshape_01,...
    0.000000,0,0.9731,0.0125,...

``time`` in seconds (6 decimals), ``frame`` an integer, then one column per name in the given
order; weights with 7 significant digits. Names are quoted by the ``csv`` module if needed.

JSON (:func:`write_weights_json`), one frame per entry, keyed by name::

    {"format": "lipsync.weights", "version": 1, "fps": 25.0, "start_frame": 0,
     "names": ["keyshape_00", ...],
     "frames": [{"frame": 0, "time": 0.0, "weights": {"keyshape_00": 0.9731, ...}}, ...]}

``names`` repeats the key order, since not every JSON reader keeps object key order.

ARKit weights (:func:`arkit_weights`). A character drafted with ``drafting: {method: arkit}``
(:mod:`lipsync.drafting`) has, for every key-shape k, the ARKit blendshape weights a_k (B,)
its draft was made from: draft_k = rest + Σ_b a_kb (shape_b − rest). Blending the drafts
linearly with the synthesized weights w_t, relative to the neutral key-shape n,

    mesh_t = draft_n + Σ_k w_tk (draft_k − draft_n)
           = rest + Σ_b [a_nb + Σ_k w_tk (a_kb − a_nb)] (shape_b − rest),

is the ARKit rig driven by

    a_t = a_n + Σ_k w_tk (a_k − a_n),   clipped to [0, 1] (the range of an ARKit rig).

So the rig reproduces, blendshape for blendshape, the linear blend of the drafts that the
sculpts were made from, and any ARKit-compatible character (or a live ARKit avatar) can be
driven with it. One-hot weights on key-shape k give exactly a_k. With ``neutral_index=None``
the base is the rest mesh (a_n = 0) and a_t = Σ_k w_tk a_k, which is
:meth:`lipsync.meshik.MeshIK.linear_blend` of the drafts; the arkit drafting fits the neutral
key-shape to a zero displacement, so its a_n is 0 and the two agree in practice. Key-shapes
with an artist-refined sculpt no longer match their a_k; for them the ARKit weights are the
draft's, not the refined sculpt's.
"""

import csv
import io
import json

import numpy as np

from lipsync.atomic import write_text
from lipsync.errors import InputError

FORMAT = "lipsync.weights"
VERSION = 1


def sculpt_names(n_keyshapes):
    """Column names of the key-shape sculpts, ``keyshape_00`` ... (the sculpt request's file stems)."""
    return [f"keyshape_{k:02d}" for k in range(int(n_keyshapes))]


def _check_weights(weights, names, fps, source):
    W = np.asarray(weights, dtype=float)
    if W.ndim != 2 or W.shape[0] == 0 or W.shape[1] == 0:
        raise InputError(f"weights must be a (T, K) array with T, K >= 1, got shape {W.shape}", source)
    if not np.isfinite(W).all():
        bad = np.argwhere(~np.isfinite(W))[0]
        raise InputError(f"weights hold a non-finite value (first at frame {bad[0]}, column {bad[1]})", source)
    names = [str(n) for n in names]
    if len(names) != W.shape[1]:
        raise InputError(f"{len(names)} names for {W.shape[1]} weight columns", source)
    if any(not n.strip() for n in names):
        raise InputError("a weight name is empty", source)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"weight names are not unique: {dup}", source)
    if names_clash := {"time", "frame"} & set(names):
        raise InputError(f"weight names may not be {sorted(names_clash)} (CSV columns of their own)", source)
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"fps must be a number, got {fps!r}", source) from None
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be positive and finite, got {fps}", source)
    return W, names, fps


def write_weights_csv(path, weights, names, fps, start_frame=0, source=None):
    """Write per-frame weights as CSV (format in the module docstring), atomically.

    Parameters
    ----------
    path : str or os.PathLike
    weights : (T, K) array_like of float
        Weight of each name at each frame.
    names : sequence of str, (K,)
        Unique column names (e.g. :func:`sculpt_names` or ARKit blendshape names).
    fps : float
        Frames per second; row t has time t / fps.
    start_frame : int
        Frame number of row 0.
    source : str, optional
        Utterance id named in error messages (defaults to ``path``).

    Raises
    ------
    InputError
        Weights not 2-D or empty, a NaN/inf weight, a name count other than K, empty or
        duplicate names, a name ``time``/``frame``, or fps not positive. Nothing is written.
    """
    W, names, fps = _check_weights(weights, names, fps, path if source is None else source)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["time", "frame", *names])
    for t, row in enumerate(W):
        writer.writerow([f"{t / fps:.6f}", int(start_frame) + t, *(f"{v:.7g}" for v in row)])
    write_text(path, buf.getvalue())


def read_weights_csv(path):
    """Read a file of :func:`write_weights_csv`.

    Returns
    -------
    times : (T,) float
        Seconds.
    frames : (T,) int
    weights : (T, K) float
    names : list of str, (K,)

    Raises
    ------
    InputError
        The header does not start with ``time,frame``, a row has the wrong length or a value
        is not a number.
    """
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or rows[0][:2] != ["time", "frame"] or len(rows[0]) < 3:
        raise InputError("not a weights CSV: the header must be time,frame,<name>,...", path)
    names = rows[0][2:]
    body = rows[1:]
    for n, row in enumerate(body, start=2):
        if len(row) != len(names) + 2:
            raise InputError(f"line {n} has {len(row)} fields, the header {len(names) + 2}", path)
    try:
        data = np.array(body, dtype=float).reshape(len(body), len(names) + 2)
    except ValueError as exc:
        raise InputError(f"a value is not a number ({exc})", path) from None
    return data[:, 0], data[:, 1].astype(int), data[:, 2:], names


def write_weights_json(path, weights, names, fps, start_frame=0, source=None):
    """Write per-frame weights as JSON keyed by name (format in the module docstring), atomically.

    Parameters and errors as :func:`write_weights_csv`.
    """
    W, names, fps = _check_weights(weights, names, fps, path if source is None else source)
    frames = [
        {"frame": int(start_frame) + t, "time": round(t / fps, 6),
         "weights": {n: float(f"{v:.7g}") for n, v in zip(names, row)}}
        for t, row in enumerate(W)
    ]
    doc = {"format": FORMAT, "version": VERSION, "fps": fps, "start_frame": int(start_frame),
           "names": names, "frames": frames}
    write_text(path, json.dumps(doc, separators=(",", ":")) + "\n")


def read_weights_json(path):
    """Read a file of :func:`write_weights_json`.

    Returns
    -------
    weights : (T, K) float
    names : list of str, (K,)
    fps : float
    start_frame : int

    Raises
    ------
    InputError
        Not JSON, not this format, or a frame lacks a named weight.
    """
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except json.JSONDecodeError as exc:
        raise InputError(f"not JSON ({exc})", path) from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"not a {FORMAT} file", path)
    names = list(doc["names"])
    try:
        W = np.array([[f["weights"][n] for n in names] for f in doc["frames"]], dtype=float)
    except (KeyError, TypeError) as exc:
        raise InputError(f"a frame lacks the weight {exc}", path) from None
    return W.reshape(len(doc["frames"]), len(names)), names, float(doc["fps"]), int(doc["start_frame"])


def arkit_weights(keyshape_weights, draft_weights, neutral_index=None, source=None):
    """ARKit blendshape weights per frame from key-shape weights (formula in the module docstring).

    Parameters
    ----------
    keyshape_weights : (T, K) array_like of float
        Synthesized key-shape weights per frame.
    draft_weights : (K, B) array_like of float
        ARKit weights each key-shape's draft was made from (the sculpts file's ``weights``).
    neutral_index : int, optional
        The neutral key-shape n, whose draft weights are the base; None: the rest mesh
        (all-zero weights) is the base.
    source : str, optional
        Utterance id or file named in error messages.

    Returns
    -------
    (T, B) float
        a_t = a_n + Σ_k w_tk (a_k − a_n), clipped to [0, 1].

    Raises
    ------
    InputError
        Either array not 2-D or empty, a NaN/inf value, K differing between the two, or
        ``neutral_index`` outside [0, K).
    """
    W = np.asarray(keyshape_weights, dtype=float)
    A = np.asarray(draft_weights, dtype=float)
    if W.ndim != 2 or W.size == 0:
        raise InputError(f"key-shape weights must be a (T, K) array, got shape {W.shape}", source)
    if A.ndim != 2 or A.size == 0:
        raise InputError(f"draft weights must be a (K, B) array, got shape {A.shape}", source)
    if W.shape[1] != A.shape[0]:
        raise InputError(f"{W.shape[1]} key-shape weights per frame but draft weights for "
                         f"{A.shape[0]} key-shapes", source)
    if not np.isfinite(W).all():
        raise InputError("key-shape weights hold a non-finite value", source)
    if not np.isfinite(A).all():
        raise InputError("draft weights hold a non-finite value", source)
    out = W @ A
    if neutral_index is not None:
        n = int(neutral_index)
        if not 0 <= n < A.shape[0]:
            raise InputError(f"neutral_index {neutral_index} outside [0, {A.shape[0]})", source)
        # a_n + Σ w (a_k − a_n) written as Σ w a_k + (1 − Σ w) a_n: one-hot rows give a_k exactly
        out += (1.0 - W.sum(axis=1))[:, None] * A[n]
    return np.clip(out, 0.0, 1.0)


def write_arkit_csv(path, keyshape_weights, draft_weights, arkit_names, fps, neutral_index=None,
                    start_frame=0, source=None):
    """Write :func:`arkit_weights` as a weights CSV with one column per ARKit name.

    Parameters
    ----------
    path : str or os.PathLike
    keyshape_weights, draft_weights, neutral_index
        As :func:`arkit_weights`.
    arkit_names : sequence of str, (B,)
        Blendshape names (the sculpts file's ``weight_names``).
    fps, start_frame, source
        As :func:`write_weights_csv`.

    Returns
    -------
    (T, B) float
        The weights written.

    Raises
    ------
    InputError
        As :func:`arkit_weights` and :func:`write_weights_csv`.
    """
    where = path if source is None else source
    a = arkit_weights(keyshape_weights, draft_weights, neutral_index, where)
    write_weights_csv(path, a, arkit_names, fps, start_frame, where)
    return a


# ---------------------------------------------------------------- Live Link Face CSV
#: The columns of a take's CSV as Epic's Live Link Face app (iOS, ARKit) records it: Timecode,
#: BlendShapeCount, the 52 ARKit blendshapes in PascalCase with Left/Right spelled out, then 9
#: head and eye rotations. Epic's documentation names the file ("the raw data captured by ARKit")
#: but gives no layout; the layout here is the one the readers of those files expect, e.g.
#: nmfisher/blender_livelinkface (livelinkface/blender_livelinkface.py, LIVE_LINK_FACE_HEADER)
#: and aronamao/Maya-Live-Link-CSV-Import (csvImport.cpp: Timecode HH:MM:SS:FF.fff, frame FF).
LIVE_LINK_FACE_COLUMNS = (
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft", "EyeSquintLeft",
    "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight", "JawForward", "JawRight", "JawLeft", "JawOpen", "MouthClose", "MouthFunnel",
    "MouthPucker", "MouthRight", "MouthLeft", "MouthSmileLeft", "MouthSmileRight", "MouthFrownLeft",
    "MouthFrownRight", "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft", "MouthStretchRight",
    "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper", "MouthPressLeft", "MouthPressRight",
    "MouthLowerDownLeft", "MouthLowerDownRight", "MouthUpperUpLeft", "MouthUpperUpRight", "BrowDownLeft",
    "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft", "BrowOuterUpRight", "CheekPuff", "CheekSquintLeft",
    "CheekSquintRight", "NoseSneerLeft", "NoseSneerRight", "TongueOut", "HeadYaw", "HeadPitch", "HeadRoll",
    "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll", "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)


def live_link_face_name(name):
    """The Live Link Face column of an ARKit blendshape name (``mouthSmile_L`` -> ``MouthSmileLeft``,
    ``cheekPuff_L`` -> ``CheekPuff``: the app has one cheek puff), or None if it has none."""
    base = str(name)
    for suffix, side in (("_L", "Left"), ("_R", "Right"), ("Left", "Left"), ("Right", "Right")):
        if base.endswith(suffix):
            base, sided = base[: -len(suffix)], side
            break
    else:
        sided = ""
    column = base[:1].upper() + base[1:] + sided
    if column in LIVE_LINK_FACE_COLUMNS:
        return column
    column = base[:1].upper() + base[1:]
    return column if column in LIVE_LINK_FACE_COLUMNS else None


def write_live_link_face_csv(path, arkit, names, fps, source=None):
    """Write ARKit weights as a Live Link Face take CSV (:data:`LIVE_LINK_FACE_COLUMNS`), atomically.

    Row t is frame t at ``fps`` from timecode 00:00:00:00: ``Timecode`` is ``HH:MM:SS:FF.000``
    (FF the frame within the second), ``BlendShapeCount`` 61. Each ARKit name goes to its
    column (:func:`live_link_face_name`; names sharing a column, e.g. ``cheekPuff_L`` and
    ``cheekPuff_R``, are averaged); columns the rig lacks (eyes, brows, head) are 0.

    Parameters
    ----------
    path : str or os.PathLike
    arkit : (T, B) array_like of float
        ARKit weights (:func:`arkit_weights`).
    names : sequence of str, (B,)
    fps : float
        A whole number of frames per second (the timecode counts frames).
    source : str, optional
        Named in error messages.

    Returns
    -------
    (T, 61) ndarray
        The values written.

    Raises
    ------
    InputError
        As :func:`write_weights_csv`, fps not a whole number, or a name with no column.
    """
    where = path if source is None else source
    A, names, fps = _check_weights(arkit, names, fps, where)
    if fps != round(fps):
        raise InputError(f"a Live Link Face timecode counts whole frames; fps {fps} is not a whole number", where)
    unknown = [n for n in names if live_link_face_name(n) is None]
    if unknown:
        raise InputError(f"no Live Link Face column for the blendshapes {unknown}", where)
    out = np.zeros((len(A), len(LIVE_LINK_FACE_COLUMNS)))
    counts = np.zeros(len(LIVE_LINK_FACE_COLUMNS))
    for b, name in enumerate(names):
        c = LIVE_LINK_FACE_COLUMNS.index(live_link_face_name(name))
        out[:, c] += A[:, b]
        counts[c] += 1
    out /= np.maximum(counts, 1)
    rate = int(round(fps))
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["Timecode", "BlendShapeCount", *LIVE_LINK_FACE_COLUMNS])
    for t, row in enumerate(out):
        seconds, frame = divmod(t, rate)
        timecode = f"{seconds // 3600:02d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}:{frame:02d}.000"
        writer.writerow([timecode, len(LIVE_LINK_FACE_COLUMNS), *(f"{v:.7g}" for v in row)])
    write_text(path, buf.getvalue())
    return out


def read_live_link_face_csv(path):
    """Read a Live Link Face take CSV (the file does not state its frame rate).

    Returns
    -------
    timecodes : list of (int, int)
        (seconds since 00:00:00, frame within the second) per row.
    values : (T, C) float
    columns : list of str

    Raises
    ------
    InputError
        The header does not start with ``Timecode,BlendShapeCount`` or a row is malformed.
    """
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    if not rows or rows[0][:2] != ["Timecode", "BlendShapeCount"]:
        raise InputError("not a Live Link Face CSV: the header must start with Timecode,BlendShapeCount", path)
    columns = rows[0][2:]
    timecodes, values = [], []
    for n, row in enumerate(rows[1:], start=2):
        try:
            hh, mm, ss, ff = row[0].split(":")
            timecodes.append((int(hh) * 3600 + int(mm) * 60 + int(ss), int(float(ff))))
            values.append([float(v) for v in row[2:]])
        except ValueError:
            raise InputError(f"line {n} is not a Live Link Face row", path) from None
        if len(values[-1]) != len(columns):
            raise InputError(f"line {n} has {len(row)} fields, the header {len(columns) + 2}", path)
    return timecodes, np.array(values, dtype=float).reshape(len(values), len(columns)), columns
