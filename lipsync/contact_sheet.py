"""Contact sheet of the key-shapes for the artist who sculpts one model per key-shape.

One tile per key-shape, in index order, ``columns`` tiles a row: the aligned mouth crop
enlarged ``scale`` times (grayscale), the outer (green) and inner (yellow) lip contours of
its canonical landmarks drawn on it, and a label strip ``#index  clip  f<frame>`` with the
number of training frames nearest to it; the neutral key-shape (smallest mouth opening)
is framed in red and labelled ``neutral``. Landmarks go onto the crop through the crop
geometry of the frame NPZ (``crop_center``, ``crop_pixel_size``); when those are unknown
the lip contour is fitted into the crop's box instead (and the tile says ``fit``).
"""

import numpy as np

from lipsync.errors import InputError

LABEL_HEIGHT = 36
PAD = 6


def crop_pixels(canonical, crop_center, crop_pixel_size, crop_shape=(48, 96)):
    """Crop pixel coordinates (u, v) of canonical points (see :mod:`lipsync.tracking`).

    Parameters
    ----------
    canonical : (n, 3) float
        Canonical cm.
    crop_center : (3,) float
    crop_pixel_size : float
        Canonical cm per crop pixel.
    crop_shape : (int, int)
        (H, W).

    Returns
    -------
    (n, 2) float
        Column u and row v.
    """
    H, W = crop_shape
    canonical = np.asarray(canonical, dtype=float)
    u = (canonical[:, 0] - crop_center[0]) / crop_pixel_size + (W - 1) / 2
    v = (canonical[:, 1] - crop_center[1]) / crop_pixel_size + (H - 1) / 2
    return np.column_stack([u, v])


def _fitted_pixels(points, crop_shape):
    H, W = crop_shape
    lo, hi = points[:, :2].min(0), points[:, :2].max(0)
    s = 0.8 * min(W / max(hi[0] - lo[0], 1e-9), H / max(hi[1] - lo[1], 1e-9))
    return (points[:, :2] - (lo + hi) / 2) * s + np.array([(W - 1) / 2, (H - 1) / 2])


def render_tile(crop, canonical, index, clip, frame, cluster_size=None, neutral=False,
                crop_center=None, crop_pixel_size=None, scale=3):
    """One key-shape tile (BGR uint8, ``(48*scale + LABEL_HEIGHT, 96*scale, 3)``)."""
    import cv2

    from lipsync import landmarks as lm

    crop = np.asarray(crop, dtype=np.uint8)
    H, W = crop.shape
    big = cv2.resize(crop, (W * scale, H * scale), interpolation=cv2.INTER_CUBIC)
    tile = np.full((H * scale + LABEL_HEIGHT, W * scale, 3), 255, np.uint8)
    tile[: H * scale] = cv2.cvtColor(big, cv2.COLOR_GRAY2BGR)
    known = (crop_center is not None and crop_pixel_size is not None
             and np.all(np.isfinite(crop_center)) and np.isfinite(crop_pixel_size))
    lips = np.concatenate([lm.LIPS_OUTER, lm.LIPS_INNER])
    if known:
        uv = crop_pixels(canonical[lips], crop_center, crop_pixel_size, (H, W))
    else:
        uv = _fitted_pixels(np.asarray(canonical)[lips], (H, W))
    uv = np.round((uv + 0.5) * scale - 0.5).astype(np.int32)
    n_outer = len(lm.LIPS_OUTER)
    cv2.polylines(tile, [uv[:n_outer]], True, (0, 200, 0), 1, cv2.LINE_AA)
    cv2.polylines(tile, [uv[n_outer:]], True, (0, 220, 255), 1, cv2.LINE_AA)
    for x, y in uv:
        cv2.circle(tile, (int(x), int(y)), 2, (0, 160, 0), -1, cv2.LINE_AA)
    font = cv2.FONT_HERSHEY_SIMPLEX
    y0 = H * scale
    head = f"#{index}" + ("  neutral" if neutral else "") + ("" if known else "  fit")
    cv2.putText(tile, head, (4, y0 + 15), font, 0.5, (0, 0, 200) if neutral else (0, 0, 0), 1,
                cv2.LINE_AA)
    sub = f"{clip} f{int(frame)}" + ("" if cluster_size is None else f" n={int(cluster_size)}")
    cv2.putText(tile, sub, (4, y0 + 31), font, 0.42, (60, 60, 60), 1, cv2.LINE_AA)
    if neutral:
        cv2.rectangle(tile, (0, 0), (tile.shape[1] - 1, tile.shape[0] - 1), (0, 0, 220), 3)
    return tile


def contact_sheet(keyshapes, path=None, columns=6, scale=3):
    """Grid image of all key-shapes; written as PNG to ``path`` (atomically) if given.

    Parameters
    ----------
    keyshapes : lipsync.keyshapes.KeyShapes
        Fitted or loaded key-shapes.
    path : str or os.PathLike, optional
    columns : int
    scale : int
        Crop enlargement.

    Returns
    -------
    (H, W, 3) uint8
        The sheet, BGR.
    """
    import cv2

    ks = keyshapes
    K = ks.n_keyshapes_
    if K == 0:
        raise InputError("no key-shapes to draw", "key-shapes")
    tiles = [render_tile(ks.mouth_crop_[i], ks.canonical_[i], i, ks.clip_[i], ks.frame_[i],
                         ks.cluster_size_[i], i == ks.neutral_index_, ks.crop_center_[i],
                         ks.crop_pixel_size_[i], scale) for i in range(K)]
    th, tw = tiles[0].shape[:2]
    columns = min(columns, K)
    rows = -(-K // columns)
    sheet = np.full((rows * (th + PAD) + PAD, columns * (tw + PAD) + PAD, 3), 235, np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        y, x = PAD + r * (th + PAD), PAD + c * (tw + PAD)
        sheet[y:y + th, x:x + tw] = tile
    if path is not None:
        write_png(path, sheet)
    return sheet


def write_png(path, image):
    """Write a BGR uint8 image as PNG, atomically."""
    import cv2

    from lipsync.atomic import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise InputError("could not write the PNG", path)
