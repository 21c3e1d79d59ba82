"""Face tracking of a training clip: landmarks, head pose, pose-free landmarks, mouth crops.

:func:`track_video` runs mediapipe FaceMesh in video (tracking) mode with
``refine_landmarks=True`` (478 points) on every frame, fills short tracking gaps,
fits a similarity head pose per frame on skull-fixed landmarks, removes it, and cuts
a pose-aligned grayscale mouth image. Its result is the frame NPZ written by the
``extract_frames`` rule (:func:`save_frames` / :func:`load_frames`).

Canonical frame
---------------
mediapipe's canonical face model (``canonical_face_model.obj`` / the geometry
pipeline ``.binarypb``) is **not** inside the mediapipe 0.10.21 wheel (only its
proto definitions are), so this module uses a documented fallback: a per-clip
*template* face built by generalised Procrustes analysis (similarity, STABLE
landmarks, 4 rounds) of the clip's own tracked frames, put into an anatomical gauge:

- origin: centroid of the ``STABLE`` landmarks (a mirror-symmetric set, so it lies on
  the face's midline plane);
- +x: from the subject's right outer eye corner (33) to the left one (263), i.e.
  image-left to image-right; +y: down the face (forehead 10 to nose bridge 195,
  made orthogonal to x), as image y; +z = x × y: away from the camera, as mediapipe z;
- scale: the template's outer-eye-corner distance is ``CANONICAL_INTEROCULAR_CM``
  = 9.0, a typical adult exocanthion width, so canonical units are "cm of a face
  with 9 cm outer eye corners".

All clips of one actor thus share one frame up to template noise (the gauge is fixed
by 26 skull points; see the tests), not bit for bit; pass ``template=`` (e.g. the
``template`` of a reference clip) to put several clips into exactly one frame.
To reach a character in +Y-up / +Z-towards-viewer conventions (ICT-FaceKit), rotate
by 180° about x: (x, y, z) -> (x, -y, -z).

Frame NPZ fields (T frames)
---------------------------
``time`` (T,) float64
    Frame presentation time, s.
``fps`` () float64
    Frame rate of the video.
``image_size`` (2,) int64
    (width, height) in pixels.
``landmarks`` (T, 478, 3) float32
    mediapipe landmarks in pixels: x right, y down, z = mediapipe z × width (depth
    relative to the face centre, larger is farther). NaN where not ``valid``.
``tracked`` (T,) bool
    mediapipe found a face in that frame.
``valid`` (T,) bool
    ``tracked``, or inside a gap of at most ``max_gap`` untracked frames between two
    tracked frames (those are linearly interpolated; gaps at the clip's start/end
    and longer gaps stay invalid).
``n_interpolated``, ``n_invalid`` () int64
    Number of interpolated frames, of invalid frames.
``pose_scale`` (T,) float64, ``pose_rotation`` (T, 3, 3) float64, ``pose_translation`` (T, 3) float64
    Head pose as a similarity from canonical to image:
    ``landmarks[t] ≈ pose_scale[t] * canonical[t] @ pose_rotation[t].T + pose_translation[t]``
    (scale in pixels per canonical cm; proper rotation). NaN where not ``valid``.
``canonical`` (T, 478, 3) float32
    Landmarks with head pose removed, in the canonical frame (cm). NaN where not ``valid``.
``template`` (478, 3) float32
    The canonical reference face (mean pose-free face of the clip, or the one passed in).
``interocular`` () float64
    Mean outer-eye-corner (33-263) distance over valid frames in the canonical frame, cm
    (close to ``CANONICAL_INTEROCULAR_CM`` by construction of the fallback gauge;
    it differs from it only by tracking noise, or when a ``template`` is passed).
``mouth_crop`` (T, H, W) uint8
    Grayscale mouth image, pose-aligned: crop pixel (row v, column u) shows the
    canonical point ``crop_center + ((u - (W-1)/2) * crop_pixel_size,
    (v - (H-1)/2) * crop_pixel_size, 0)`` projected through that frame's pose (so
    out-of-plane rotation is undone to first order, not only in-plane pose).
    Zeros where not ``valid``.
``crop_center`` (3,) float64, ``crop_pixel_size`` () float64
    Canonical position (cm) of the crop centre, canonical cm per crop pixel.
``max_gap`` () int64
    The gap length used.

Errors (:class:`lipsync.errors.InputError`, naming the file): unreadable, missing or
truncated video (see :mod:`lipsync.video`); no face found in any frame; more than
``max_invalid_share`` of the frames invalid.
"""

import numpy as np

from lipsync import landmarks as lm
from lipsync.errors import InputError

__all__ = [
    "CANONICAL_INTEROCULAR_CM",
    "FRAME_FIELDS",
    "track_video",
    "track_frames",
    "interpolate_gaps",
    "short_gap_mask",
    "umeyama",
    "apply_similarity",
    "invert_similarity",
    "fit_template",
    "mouth_crops",
    "save_frames",
    "load_frames",
]

CANONICAL_INTEROCULAR_CM = 9.0

FRAME_FIELDS = (
    "time",
    "fps",
    "image_size",
    "landmarks",
    "tracked",
    "valid",
    "n_interpolated",
    "n_invalid",
    "pose_scale",
    "pose_rotation",
    "pose_translation",
    "canonical",
    "template",
    "interocular",
    "mouth_crop",
    "crop_center",
    "crop_pixel_size",
    "max_gap",
)

_LANDMARK_RECORD = np.dtype(
    [("tag", "u1"), ("len", "u1"), ("tx", "u1"), ("x", "<f4"), ("ty", "u1"), ("y", "<f4"), ("tz", "u1"), ("z", "<f4")]
)


# --------------------------------------------------------------------- gaps


def short_gap_mask(tracked, max_gap):
    """Untracked frames that lie in a short gap between two tracked frames.

    Parameters
    ----------
    tracked : ndarray, shape (T,), bool
    max_gap : int
        Longest run of untracked frames that is filled.

    Returns
    -------
    ndarray, shape (T,), bool
        True for frames of interior runs of at most ``max_gap`` untracked frames.
    """
    tracked = np.asarray(tracked, dtype=bool)
    T = len(tracked)
    idx = np.arange(T)
    prev = np.maximum.accumulate(np.where(tracked, idx, -1))
    nxt = np.minimum.accumulate(np.where(tracked, idx, T)[::-1])[::-1]
    interior = (~tracked) & (prev >= 0) & (nxt < T)
    return interior & (nxt - prev - 1 <= max_gap)


def interpolate_gaps(values, tracked, max_gap):
    """Fill short interior tracking gaps linearly; leave everything else NaN.

    Parameters
    ----------
    values : ndarray, shape (T, ...)
        Per-frame values; rows of untracked frames are ignored.
    tracked : ndarray, shape (T,), bool
    max_gap : int

    Returns
    -------
    filled : ndarray, shape (T, ...), float
        ``values`` on tracked frames, linear interpolation between the neighbouring
        tracked frames on short gaps, NaN elsewhere.
    valid : ndarray, shape (T,), bool
        ``tracked | short_gap_mask(tracked, max_gap)``.
    """
    values = np.asarray(values)
    tracked = np.asarray(tracked, dtype=bool)
    T = len(tracked)
    fill = short_gap_mask(tracked, max_gap)
    out = np.full(values.shape, np.nan, dtype=np.result_type(values.dtype, np.float32))
    out[tracked] = values[tracked]
    if fill.any():
        idx = np.arange(T)
        prev = np.maximum.accumulate(np.where(tracked, idx, -1))[fill]
        nxt = np.minimum.accumulate(np.where(tracked, idx, T)[::-1])[::-1][fill]
        w = ((idx[fill] - prev) / (nxt - prev)).reshape((-1,) + (1,) * (values.ndim - 1))
        out[fill] = (1 - w) * values[prev] + w * values[nxt]
    return out, tracked | fill


# --------------------------------------------------------------------- similarity


def umeyama(src, dst):
    """Least-squares similarity ``dst ≈ s R src + t`` (Umeyama 1991), batched over frames.

    Parameters
    ----------
    src : ndarray, shape (n, d) or (T, n, d)
    dst : ndarray, shape (T, n, d)

    Returns
    -------
    s : ndarray, shape (T,)
    R : ndarray, shape (T, d, d)
        Proper rotations (det +1).
    t : ndarray, shape (T, d)
    """
    dst = np.asarray(dst, dtype=np.float64)
    src = np.broadcast_to(np.asarray(src, dtype=np.float64), dst.shape)
    mu_s, mu_d = src.mean(axis=1), dst.mean(axis=1)
    xs, xd = src - mu_s[:, None], dst - mu_d[:, None]
    cov = np.einsum("tni,tnj->tij", xd, xs) / src.shape[1]
    U, S, Vt = np.linalg.svd(cov)
    d = np.ones(S.shape)
    d[:, -1] = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    R = np.einsum("tij,tj,tjk->tik", U, d, Vt)
    var_s = (xs**2).sum(axis=(1, 2)) / src.shape[1]
    s = (S * d).sum(axis=1) / var_s
    t = mu_d - s[:, None] * np.einsum("tij,tj->ti", R, mu_s)
    return s, R, t


def apply_similarity(points, s, R, t):
    """``s R p + t`` for points (T, n, 3) with per-frame s (T,), R (T,3,3), t (T,3)."""
    return s[:, None, None] * (points @ np.swapaxes(R, 1, 2)) + t[:, None, :]


def invert_similarity(points, s, R, t):
    """``R^T (p - t) / s`` for points (T, n, 3): image back to canonical."""
    return ((points - t[:, None, :]) @ R) / s[:, None, None]


def _gauge(face):
    """Move a face (478, 3) into the anatomical canonical gauge (see module docstring)."""
    right, left = face[lm.EYE_OUTER_CORNERS]
    x = left - right
    x /= np.linalg.norm(x)
    y = face[195] - face[10]
    y -= (y @ x) * x
    y /= np.linalg.norm(y)
    axes = np.stack([x, y, np.cross(x, y)])
    scale = CANONICAL_INTEROCULAR_CM / np.linalg.norm(left - right)
    return (face - face[lm.STABLE].mean(axis=0)) @ axes.T * scale


def fit_template(landmarks, n_iter=4):
    """Mean pose-free face of a clip (generalised Procrustes on STABLE), in the canonical gauge.

    Parameters
    ----------
    landmarks : ndarray, shape (N, 478, 3)
        Valid frames only, pixels.
    n_iter : int

    Returns
    -------
    ndarray, shape (478, 3), float64
        Canonical cm.
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    template = _gauge(landmarks[0])
    stable = landmarks[:, lm.STABLE]
    for _ in range(n_iter):
        pose = umeyama(template[lm.STABLE], stable)
        template[lm.STABLE] = invert_similarity(stable, *pose).mean(axis=0)
        # re-gauge with the stable points only (the gauge's points are all in STABLE)
        template = _gauge(template)
    pose = umeyama(template[lm.STABLE], stable)
    return _gauge(invert_similarity(landmarks, *pose).mean(axis=0))


# --------------------------------------------------------------------- crops


def _crop_geometry(template, crop_size, width_factor):
    H, W = crop_size
    lips = template[lm.LIPS]
    center = lips.mean(axis=0)
    mouth_width = np.linalg.norm(template[lm.MOUTH_CORNERS[1]] - template[lm.MOUTH_CORNERS[0]])
    return center, width_factor * mouth_width / W


def mouth_crops(gray, valid, s, R, t, center, pixel_size, crop_size):
    """Warp each frame's mouth region into a fixed, head-pose-free crop.

    Parameters
    ----------
    gray : ndarray, shape (T, h, w), uint8
    valid : ndarray, shape (T,), bool
    s, R, t : ndarray, shapes (T,), (T, 3, 3), (T, 3)
        Pose canonical -> image (pixels).
    center : ndarray, shape (3,)
        Canonical crop centre, cm.
    pixel_size : float
        Canonical cm per crop pixel.
    crop_size : (int, int)
        (H, W).

    Returns
    -------
    ndarray, shape (T, H, W), uint8
        Zeros where not ``valid``.
    """
    import cv2

    H, W = crop_size
    out = np.zeros((len(gray), H, W), dtype=np.uint8)
    corner = np.asarray(center, dtype=np.float64) - pixel_size * np.array([(W - 1) / 2, (H - 1) / 2, 0.0])
    for i in np.nonzero(valid)[0]:
        A = s[i] * R[i, :2]  # (2, 3): canonical -> image x, y
        M = np.column_stack([A[:, 0] * pixel_size, A[:, 1] * pixel_size, A @ corner + t[i, :2]])
        cv2.warpAffine(
            gray[i], M, (W, H), dst=out[i], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE
        )
    return out


# --------------------------------------------------------------------- tracking


def _landmark_array(face, width, height):
    """mediapipe NormalizedLandmarkList -> (478, 3) pixels (fast path via its wire format)."""
    buf = face.SerializeToString()
    rec = np.frombuffer(buf, dtype=_LANDMARK_RECORD) if len(buf) % _LANDMARK_RECORD.itemsize == 0 else None
    if (
        rec is not None
        and np.all(rec["tag"] == 0x0A)
        and np.all(rec["len"] == 15)
        and np.all(rec["tx"] == 0x0D)
        and np.all(rec["ty"] == 0x15)
        and np.all(rec["tz"] == 0x1D)
    ):
        xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    else:  # some field absent: slow but general
        xyz = np.array([(p.x, p.y, p.z) for p in face.landmark], dtype=np.float32)
    return xyz * np.array([width, height, width], dtype=np.float32)


def track_frames(frames, *, min_detection_confidence=0.5, min_tracking_confidence=0.5):
    """Run mediapipe FaceMesh (video mode, refined, one face) over RGB frames.

    Parameters
    ----------
    frames : iterable of ndarray, shape (h, w, 3), uint8
        RGB, in time order.

    Returns
    -------
    landmarks : ndarray, shape (T, 478, 3), float32
        Pixels (z = mediapipe z × width); NaN where no face.
    tracked : ndarray, shape (T,), bool
    gray : ndarray, shape (T, h, w), uint8
        The frames in grayscale (for the mouth crops).
    """
    import cv2
    from mediapipe.python.solutions import face_mesh

    out, tracked, gray = [], [], []
    nan = np.full((lm.N_LANDMARKS, 3), np.nan, dtype=np.float32)
    with face_mesh.FaceMesh(
        static_image_mode=False,
        refine_landmarks=True,
        max_num_faces=1,
        min_detection_confidence=min_detection_confidence,
        min_tracking_confidence=min_tracking_confidence,
    ) as mesh:
        for frame in frames:
            h, w = frame.shape[:2]
            result = mesh.process(frame)
            faces = result.multi_face_landmarks
            tracked.append(bool(faces))
            out.append(_landmark_array(faces[0], w, h) if faces else nan)
            gray.append(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))
    if not out:
        return np.empty((0, lm.N_LANDMARKS, 3), np.float32), np.empty(0, bool), np.empty((0, 0, 0), np.uint8)
    return np.stack(out), np.array(tracked), np.stack(gray)


def track_video(
    path,
    *,
    max_gap=3,
    max_invalid_share=0.05,
    crop_size=(48, 96),
    crop_width_factor=1.8,
    template=None,
    min_detection_confidence=0.5,
    min_tracking_confidence=0.5,
):
    """Track the face in a video: the frame NPZ of the ``extract_frames`` rule.

    Parameters
    ----------
    path : str or os.PathLike
        Video file.
    max_gap : int
        Longest run of untracked frames (between two tracked ones) to interpolate.
    max_invalid_share : float
        Largest tolerated share of invalid frames.
    crop_size : (int, int)
        Mouth crop (H, W) in pixels.
    crop_width_factor : float
        Crop width as a multiple of the template's mouth-corner distance.
    template : ndarray, shape (478, 3), optional
        Canonical reference face (cm, canonical gauge), e.g. another clip's
        ``template``; default: fitted on this clip (:func:`fit_template`).
    min_detection_confidence, min_tracking_confidence : float
        mediapipe FaceMesh settings.

    Returns
    -------
    dict
        The fields listed in the module docstring (``FRAME_FIELDS``).

    Raises
    ------
    InputError
        Unreadable/missing/truncated video, no face found, or too many invalid frames.
    """
    from lipsync.video import iter_frames, probe

    info = probe(path)
    times = []

    def frames():
        for t, frame in iter_frames(path):
            times.append(t)
            yield frame

    raw, tracked, gray = track_frames(
        frames(), min_detection_confidence=min_detection_confidence, min_tracking_confidence=min_tracking_confidence
    )
    if not tracked.any():
        raise InputError(f"no face found in any of its {len(tracked)} frames", path)
    landmarks, valid = interpolate_gaps(raw, tracked, max_gap)
    T = len(valid)
    n_invalid = int((~valid).sum())
    if n_invalid > max_invalid_share * T:
        raise InputError(
            f"face landmarks invalid in {n_invalid} of {T} frames ({n_invalid / T:.1%} > max_invalid_share "
            f"{max_invalid_share:.1%}; gaps longer than max_gap={max_gap} frames are not filled)",
            path,
        )

    template = fit_template(landmarks[valid]) if template is None else np.asarray(template, dtype=np.float64)
    s = np.full(T, np.nan)
    R = np.full((T, 3, 3), np.nan)
    t = np.full((T, 3), np.nan)
    s[valid], R[valid], t[valid] = umeyama(template[lm.STABLE], landmarks[valid][:, lm.STABLE])
    canonical = np.full(landmarks.shape, np.nan, dtype=np.float32)
    canonical[valid] = invert_similarity(landmarks[valid].astype(np.float64), s[valid], R[valid], t[valid])
    eyes = canonical[valid][:, lm.EYE_OUTER_CORNERS]
    center, pixel_size = _crop_geometry(template, crop_size, crop_width_factor)
    crops = mouth_crops(gray, valid, s, R, t, center, pixel_size, crop_size)

    return {
        "time": np.asarray(times, dtype=np.float64),
        "fps": np.float64(info.fps),
        "image_size": np.array([info.width, info.height], dtype=np.int64),
        "landmarks": landmarks.astype(np.float32),
        "tracked": tracked,
        "valid": valid,
        "n_interpolated": np.int64((valid & ~tracked).sum()),
        "n_invalid": np.int64(n_invalid),
        "pose_scale": s,
        "pose_rotation": R,
        "pose_translation": t,
        "canonical": canonical,
        "template": template.astype(np.float32),
        "interocular": np.float64(np.linalg.norm(eyes[:, 1] - eyes[:, 0], axis=-1).mean()),
        "mouth_crop": crops,
        "crop_center": center,
        "crop_pixel_size": np.float64(pixel_size),
        "max_gap": np.int64(max_gap),
    }


def save_frames(path, data):
    """Write a :func:`track_video` result as a compressed NPZ, atomically.

    Raises
    ------
    ValueError
        If a field of ``FRAME_FIELDS`` is missing (a programming error, not user input).
    """
    from lipsync.atomic import save_npz

    missing = [k for k in FRAME_FIELDS if k not in data]
    if missing:
        raise ValueError(f"frame data lacks fields {missing}")
    save_npz(path, **{k: np.asarray(v) for k, v in data.items()})


def load_frames(path, fields=None):
    """Read a frame NPZ written by :func:`save_frames`.

    Parameters
    ----------
    path : str or os.PathLike
    fields : sequence of str, optional
        Read only these fields (the others are not decompressed); default all of the file's.

    Returns
    -------
    dict
        Arrays; 0-d fields as numpy scalars.

    Raises
    ------
    InputError
        Missing file, not an NPZ, or a field of ``FRAME_FIELDS`` (or of ``fields``) missing.
    """
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as npz:
            names = npz.files if fields is None else [k for k in fields if k in npz.files]
            data = {k: (npz[k][()] if npz[k].ndim == 0 else npz[k]) for k in names}
    except FileNotFoundError as exc:
        raise InputError("frame file not found", path) from exc
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise InputError(f"not a frame NPZ ({exc})", path) from exc
    missing = [k for k in (FRAME_FIELDS if fields is None else fields) if k not in data]
    if missing:
        raise InputError(f"frame NPZ lacks fields {missing}", path)
    return data
