"""The talking photo: a real face photo, its mediapipe landmarks, and a mouth rig.

The photo is ``grace_hopper.jpg`` from matplotlib's bundled sample data (a frontal
portrait with a closed mouth, already installed with matplotlib: no download). Mediapipe
face mesh (refined, 478 landmarks) is run once on it; :class:`FaceRig` then moves the
lower-face landmarks as a function of the five articulatory parameters of
:mod:`lipsync.demo.articulation`, and :meth:`FaceRig.render` warps the photo piecewise
affinely (Delaunay triangles of the landmarks plus photo border points, triangles in
the mouth opening removed) to each frame's landmarks, fills the mouth interior (dark
cavity, upper teeth fixed to the skull, lower teeth moving with the jaw, tongue) and
applies an optional small similarity transform (head motion).

Coordinates: pixels, x to the right, y down. ``photo`` coordinates index the photo;
``frame`` coordinates index the square output frame (``size`` x ``size``).
"""

import functools
from pathlib import Path

import numpy as np

from lipsync.errors import InputError

# Mediapipe face-mesh lip contours, corner to corner (subject's right to left).
UPPER_OUTER = (61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291)
LOWER_OUTER = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291)
UPPER_INNER = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308)
LOWER_INNER = (78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308)
_CORNERS = (61, 291, 78, 308)
N_LANDMARKS = 478
# Landmarks that enter the warp mesh (the refined iris points sit inside the eye contour
# and never move relative to it).
_N_MESH = 468

# Rig amplitudes, in units of the mouth half-width W (see FaceRig.landmarks).
JAW_DROP = 0.85  # chin and lower-lip drop at jaw_open = 1
_UPPER_LIP_JAW = 0.06  # the upper lip follows a wide-open jaw a little
_CORNER_IN_JAW = 0.08
_SPREAD_OUT, _SPREAD_UP, _SPREAD_THIN = 0.22, 0.05, 0.04
_ROUND_IN, _ROUND_PURSE, _ROUND_GAP = 0.50, 0.08, 0.02
_PRESS = 0.04
_LABIO_UPPER_UP, _LABIO_LOWER, _LABIO_ROLL = 0.12, 0.04, 0.05


@functools.lru_cache(maxsize=1)
def load_photo():
    """The demo face photo.

    Returns
    -------
    numpy.ndarray, shape (600, 512, 3), uint8
        BGR image (matplotlib's ``grace_hopper.jpg`` sample).
    """
    import importlib.util

    import cv2

    # Found through the package's location: importing matplotlib would cost a second.
    spec = importlib.util.find_spec("matplotlib")
    path = Path(spec.submodule_search_locations[0]) / "mpl-data" / "sample_data" / "grace_hopper.jpg"
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise RuntimeError(f"cannot read matplotlib's sample photo {path} (matplotlib install broken?)")
    return image


@functools.lru_cache(maxsize=1)
def photo_landmarks():
    """Mediapipe face-mesh landmarks of :func:`load_photo`, in photo pixels.

    Returns
    -------
    numpy.ndarray, shape (478, 2), float64
        Rounded to 1/64 pixel so that tiny floating-point differences between
        machines do not change the corpus.
    """
    import cv2
    import mediapipe as mp

    image = load_photo()
    with mp.solutions.face_mesh.FaceMesh(
        static_image_mode=True, max_num_faces=1, refine_landmarks=True
    ) as mesh:
        result = mesh.process(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    if not result.multi_face_landmarks:
        raise RuntimeError("mediapipe found no face in the demo photo")
    h, w = image.shape[:2]
    pts = np.array([(p.x * w, p.y * h) for p in result.multi_face_landmarks[0].landmark])
    return np.round(pts * 64.0) / 64.0


def _face_oval():
    """Indices of mediapipe's face-oval landmarks (FACEMESH_FACE_OVAL)."""
    from mediapipe.python.solutions.face_mesh_connections import FACEMESH_FACE_OVAL

    return sorted({i for edge in FACEMESH_FACE_OVAL for i in edge})


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class FaceRig:
    """Moves the photo's mouth landmarks and renders frames.

    Parameters
    ----------
    size : int
        Output frame side in pixels (square, face-centred crop).
    face_fraction : float
        Height of the landmark box (brow to chin) as a fraction of the frame side.

    Attributes
    ----------
    rest_ : numpy.ndarray, shape (478, 2)
        Photo landmarks (photo pixels).
    width_ : float
        Mouth half-width W in photo pixels (half the outer corner distance).
    border_ : numpy.ndarray, shape (b, 2)
        Fixed warp vertices (photo pixels): a ring around the face oval and the photo border.
    triangles_ : numpy.ndarray, shape (m, 3), int
        Warp mesh over the 468 mesh landmarks followed by ``border_``.
    photo_per_pixel_ : float
        Photo pixels per frame pixel (the crop scale).
    """

    def __init__(self, size=360, face_fraction=0.58):
        if not (isinstance(size, (int, np.integer)) and 64 <= size <= 2048):
            raise InputError(f"frame size must be an integer in [64, 2048], got {size!r}")
        self.size = int(size)
        self.face_fraction = float(face_fraction)
        self.photo_ = load_photo()
        self.rest_ = photo_landmarks()
        self._build()

    # ---------------------------------------------------------------- geometry set-up
    def _build(self):
        import cv2

        P = self.rest_
        left, right = P[61], P[291]
        self.centre_ = (left + right) / 2.0
        self.width_ = float(np.linalg.norm(right - left) / 2.0)
        W = self.width_
        u = (P[:, 0] - self.centre_[0]) / W
        self._u = u

        # The closed mouth line of the photo: the inner upper-lip contour, as y(x).
        line = P[list(UPPER_INNER)]
        order = np.argsort(line[:, 0])
        y_line = np.interp(P[:, 0], line[order, 0], line[order, 1])
        below = (P[:, 1] - y_line) / W
        hard = np.where(P[:, 1] > y_line, 1.0, 0.0)
        hard[list(LOWER_INNER)] = 1.0
        hard[list(UPPER_INNER)] = 0.0
        hard[list(_CORNERS)] = 0.5
        soft = _smoothstep(below / 0.6 + 0.5)
        inside = _smoothstep((1.1 - np.abs(u)) / 0.2)
        # side: 0 for points that stay with the skull, 1 for points carried by the mandible.
        self._side = inside * hard + (1.0 - inside) * soft
        # Mandible motion falls off towards the jaw angles.
        self._jaw_x = np.exp(-0.5 * np.maximum(np.abs(u) - 1.0, 0.0) ** 2 / 1.2**2)

        outer = np.concatenate([P[list(UPPER_OUTER)], P[list(LOWER_OUTER[::-1])]]).astype(np.float32)
        dist = np.array([-cv2.pointPolygonTest(outer, (float(x), float(y)), True) for x, y in P])
        dist = np.maximum(dist, 0.0) / W
        self._lip = np.exp(-((dist / 0.25) ** 2))  # 1 on the lips, 0 on the skin around
        self._near = np.exp(-((dist / 0.9) ** 2))  # skin dragged along by the lips
        self._lens = np.sqrt(np.clip(1.0 - 0.9 * u**2, 0.0, 1.0))
        self._outer_weight = np.zeros(len(P))
        self._outer_weight[list(UPPER_OUTER) + list(LOWER_OUTER)] = 1.0
        self._inner_weight = np.zeros(len(P))
        self._inner_weight[list(UPPER_INNER) + list(LOWER_INNER)] = 1.0

        # Frame crop: a square centred on the landmark box.
        lo, hi = P[:_N_MESH].min(axis=0), P[:_N_MESH].max(axis=0)
        self.photo_per_pixel_ = float((hi[1] - lo[1]) / self.face_fraction / self.size)
        self.crop_centre_ = (lo + hi) / 2.0

        # Warp mesh: Delaunay of the landmarks with the mouth wide open (so no triangle
        # bridges the lips) plus border points, triangles inside the opening removed.
        from scipy.spatial import Delaunay

        h, w = self.photo_.shape[:2]
        xs, ys = np.linspace(0, w - 1, 6), np.linspace(0, h - 1, 7)
        frame_border = np.concatenate(
            [
                np.stack([xs, np.zeros_like(xs)], 1),
                np.stack([xs, np.full_like(xs, h - 1)], 1),
                np.stack([np.zeros_like(ys), ys], 1),
                np.stack([np.full_like(ys, w - 1), ys], 1),
            ]
        )
        # A fixed ring around the face oval bounds the region that moves (and so the
        # pixels to warp per frame); below the chin it leaves room for the jaw drop.
        oval = P[_face_oval()]
        centre = oval.mean(axis=0)
        rel_oval = oval - centre
        stretch = np.where(rel_oval[:, 1:2] > 0, np.array([[1.3, 1.7]]), np.array([[1.3, 1.3]]))
        ring = np.clip(centre + rel_oval * stretch, [0, 0], [w - 1, h - 1])
        border = np.unique(np.concatenate([ring, frame_border]), axis=0)
        self.border_ = border
        opened = self.landmarks(np.array([[1.0, 0.0, 0.0, 0.0, 0.0]]))[0]
        verts = np.concatenate([opened[:_N_MESH], border])
        tri = Delaunay(verts).simplices
        mouth = self._inner_polygon(opened).astype(np.float32)
        cent = verts[tri].mean(axis=1)
        keep = np.array([cv2.pointPolygonTest(mouth, (float(x), float(y)), False) < 0 for x, y in cent])
        tri = tri[keep]
        # Orient every triangle counter-clockwise in the opened configuration.
        a, b, c = (verts[tri[:, k]] for k in range(3))
        cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
        tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
        self.triangles_ = tri
        # Only triangles with a vertex that can move need re-rasterising per frame.
        movable = np.zeros(len(verts), bool)
        extreme = self.landmarks(np.vstack([np.eye(5), np.ones((1, 5))]))
        for frame in extreme:
            # Displacements under 1/20 pixel are invisible; dropping them keeps the set small.
            movable[:_N_MESH] |= np.linalg.norm(frame[:_N_MESH] - P[:_N_MESH], axis=1) > 0.05
        self._active = tri[movable[tri].any(axis=1)]

    @staticmethod
    def _inner_polygon(points):
        return np.concatenate([points[list(UPPER_INNER)], points[list(LOWER_INNER[-2:0:-1])]])

    # ------------------------------------------------------------------ the mouth rig
    def landmarks(self, params):
        """Landmarks of the posed face in photo pixels.

        Parameters
        ----------
        params : array_like, shape (T, 5)
            Articulatory parameters (columns as :data:`~lipsync.demo.articulation.PARAMS`).

        Returns
        -------
        numpy.ndarray, shape (T, 478, 2)
            Photo-pixel landmark positions; params all zero gives the photo's own.
        """
        q = np.asarray(params, dtype=float)
        jaw, spread, rnd, close, labio = (q[:, k : k + 1] for k in range(5))
        W, u = self.width_, self._u[None, :]
        side, lip, near, lens = self._side, self._lip, self._near, self._lens
        upper = 1.0 - side
        sgn_u = np.clip(u, -1.0, 1.0)
        outer, inner = self._outer_weight, self._inner_weight

        # Mandible: the chin and the skin below the mouth drop fully; the lower lip drops
        # in a lens shape (the corners stay) unless closure presses it to the upper lip
        # or the labiodental gesture parks it just under the upper teeth' edge.
        lip_drop = (1.0 - labio) * (1.0 - close) * JAW_DROP * jaw + labio * _LABIO_LOWER
        dy = side * self._jaw_x * ((1.0 - lip) * JAW_DROP * jaw + lip * lens * lip_drop)
        dy = dy + _UPPER_LIP_JAW * jaw * upper * lip * lens * (1.0 - close)
        dx = -_CORNER_IN_JAW * jaw * sgn_u * near

        # Spreading: corners out and a little up, lips thinner.
        dx = dx + _SPREAD_OUT * spread * sgn_u * np.abs(sgn_u) * near
        dy = dy - _SPREAD_UP * spread * np.minimum(u**2, 1.0) * near
        dy = dy + _SPREAD_THIN * spread * lens * outer * (upper - side)

        # Rounding: corners in, lips pursed (outer contours away from the mouth line),
        # a small round opening unless the lips are pressed.
        dx = dx - _ROUND_IN * rnd * sgn_u * near
        dy = dy - _ROUND_PURSE * rnd * lens * lip * (upper - side) * (1.0 - inner)
        dy = dy - _ROUND_GAP * rnd * np.sqrt(lens) * lip * (upper - side) * (1.0 - close)

        # Closure presses the lips: the red of the lips rolls in a little.
        dy = dy + _PRESS * close * lens * outer * (upper - side)

        # Labiodental: the upper lip lifts off the teeth, the lower lip rolls in.
        dy = dy - _LABIO_UPPER_UP * labio * lens * lip * upper
        dy = dy - _LABIO_ROLL * labio * lens * outer * side

        disp = np.stack([dx, dy], axis=-1) * W
        return self.rest_[None] + disp

    # ---------------------------------------------------------------- frame geometry
    def frame_transform(self, head=None):
        """Affine map from frame pixels to photo pixels.

        Parameters
        ----------
        head : array_like, shape (4,), optional
            Head motion ``(rotation_rad, log_scale, dx_frame_px, dy_frame_px)`` about the
            mouth centre; ``None`` for none.

        Returns
        -------
        numpy.ndarray, shape (2, 3)
            ``photo = A[:, :2] @ frame + A[:, 2]``.
        """
        rot, logs, tx, ty = (0.0, 0.0, 0.0, 0.0) if head is None else map(float, head)
        k = self.photo_per_pixel_
        # Similarity about the mouth centre: the head turns about a point near the jaw.
        pivot_photo = self.centre_
        c, s = np.cos(rot) * np.exp(logs), np.sin(rot) * np.exp(logs)
        R = np.array([[c, -s], [s, c]]) * k
        mid = np.array([self.size / 2.0, self.size / 2.0])
        pivot_frame = mid + (pivot_photo - self.crop_centre_) / k
        offset = pivot_photo - R @ pivot_frame - k * np.array([tx, ty])
        return np.concatenate([R, offset[:, None]], axis=1)

    def to_frame(self, photo_points, A):
        """Photo pixels -> frame pixels for the frame map ``A`` (shape (..., 2))."""
        M = A[:, :2]
        return (np.asarray(photo_points) - A[:, 2]) @ np.linalg.inv(M).T

    # ---------------------------------------------------------------------- rendering
    def render(self, posed, params, head=None):
        """Render one frame.

        Parameters
        ----------
        posed : numpy.ndarray, shape (478, 2)
            Posed landmarks in photo pixels (from :meth:`landmarks`).
        params : numpy.ndarray, shape (5,)
            The parameters that posed them (the teeth and tongue follow the jaw).
        head : array_like, shape (4,), optional
            Head motion, as in :meth:`frame_transform`.

        Returns
        -------
        frame : numpy.ndarray, shape (size, size, 3), uint8
            BGR frame.
        landmarks : numpy.ndarray, shape (478, 2)
            The posed landmarks in frame pixels.
        """
        import cv2

        A = self.frame_transform(head)
        n = self.size
        # Everything outside the moving region is the plain crop / head-motion affine map.
        frame = cv2.warpAffine(
            self.photo_, A, (n, n), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT_101
        )

        # Piecewise-affine inverse warp of the moving triangles, in photo space.
        verts_dst = np.concatenate([posed[:_N_MESH], self.border_])
        verts_src = np.concatenate([self.rest_[:_N_MESH], self.border_])
        tri = self._active
        D, S = verts_dst[tri], verts_src[tri]
        lo = np.floor(D.reshape(-1, 2).min(axis=0)).astype(int) - 1
        hi = np.ceil(D.reshape(-1, 2).max(axis=0)).astype(int) + 2
        ids = np.full((hi[1] - lo[1], hi[0] - lo[0]), -1, np.int32)
        Dh = np.concatenate([D, np.ones(D.shape[:2] + (1,))], axis=2)  # (m, 3, 3)
        ok = np.abs(np.linalg.det(Dh)) > 1e-9
        # Affine dst -> src per triangle: S^T = M Dh^T.
        M = np.zeros((len(tri), 2, 3))
        M[ok] = np.einsum("mki,mkj->mij", S[ok], np.linalg.inv(Dh[ok]).transpose(0, 2, 1))
        shift = 4  # sub-pixel vertex precision for the rasteriser
        pts = np.round((D - lo) * (1 << shift)).astype(np.int32)
        for i in np.flatnonzero(ok).tolist():
            cv2.fillConvexPoly(ids, pts[i], i, lineType=cv2.LINE_8, shift=shift)
        # Only frame pixels that land in the rasterised box need the per-triangle maps.
        box = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [lo[0], hi[1]], [hi[0], hi[1]]], float)
        fb = self.to_frame(box, A)
        c0, r0 = np.clip(np.floor(fb.min(axis=0)).astype(int) - 1, 0, n)
        c1, r1 = np.clip(np.ceil(fb.max(axis=0)).astype(int) + 2, 0, n)
        if c1 > c0 and r1 > r0:
            gy, gx = np.mgrid[r0:r1, c0:c1].astype(np.float64)
            qx = A[0, 0] * gx + A[0, 1] * gy + A[0, 2]
            qy = A[1, 0] * gx + A[1, 1] * gy + A[1, 2]
            ix = np.round(qx).astype(np.int64) - lo[0]
            iy = np.round(qy).astype(np.int64) - lo[1]
            inside = (ix >= 0) & (iy >= 0) & (ix < ids.shape[1]) & (iy < ids.shape[0])
            t = np.full(qx.shape, -1, np.int32)
            t[inside] = ids[iy[inside], ix[inside]]
            hit = t >= 0
            Mt = M[t[hit]]
            sx, sy = qx.copy(), qy.copy()
            sx[hit] = Mt[:, 0, 0] * qx[hit] + Mt[:, 0, 1] * qy[hit] + Mt[:, 0, 2]
            sy[hit] = Mt[:, 1, 0] * qx[hit] + Mt[:, 1, 1] * qy[hit] + Mt[:, 1, 2]
            frame[r0:r1, c0:c1] = cv2.remap(
                self.photo_,
                sx.astype(np.float32),
                sy.astype(np.float32),
                interpolation=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REFLECT_101,
            )
        lm = self.to_frame(posed, A)
        self._paint_mouth(frame, lm, np.asarray(params, float), A)
        return frame, lm

    def _paint_mouth(self, frame, lm, params, A):
        """Fill the inner-lip polygon: cavity, tongue, lower and upper teeth."""
        import cv2

        jaw = params[0]
        W = self.width_ / self.photo_per_pixel_  # mouth half-width in frame pixels
        upper, lower = lm[list(UPPER_INNER)].copy(), lm[list(LOWER_INNER)].copy()
        gap = lower[:, 1] - upper[:, 1]
        if gap.max() < 1.0:
            return  # lips together: nothing of the inside shows
        # Pull the contours half a pixel in so anti-aliasing draws no seam on touching lips.
        pull = np.clip(gap / 2.0, 0.0, 0.5)
        upper[:, 1] += pull
        lower[:, 1] -= pull
        poly = np.concatenate([upper, lower[-2:0:-1]])
        lo = np.floor(poly.min(axis=0)).astype(int) - 3
        hi = np.ceil(poly.max(axis=0)).astype(int) + 4
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, self.size)
        if np.any(hi - lo < 2):
            return
        shift = 4
        scale = 1 << shift

        def pts(p):
            return np.round((np.asarray(p) - lo) * scale).astype(np.int32)

        hh, ww = hi[1] - lo[1], hi[0] - lo[0]
        mask = np.zeros((hh, ww), np.uint8)
        cv2.fillPoly(mask, [pts(poly)], 255, lineType=cv2.LINE_AA, shift=shift)
        if mask.max() == 0:
            return

        # Cavity: dark red, darker towards the throat.
        inner = np.empty((hh, ww, 3), np.float32)
        yy = (np.arange(hh)[:, None] + lo[1] - poly[:, 1].mean()) / max(W, 1.0)
        depth = np.clip(1.0 - np.abs(yy) * 2.0, 0.0, 1.0)
        base = np.array([28.0, 22.0, 62.0], np.float32)  # BGR
        inner[:] = base * (1.0 - 0.55 * depth)[..., None]

        # Tongue: a dull pink mound on the floor of the mouth, carried by the jaw.
        mid_low = lm[14]
        tongue_c = mid_low + np.array([0.0, -0.05 * W])
        cv2.ellipse(
            inner,
            (pts(tongue_c)[0], pts(tongue_c)[1]),
            (int(0.62 * W * scale), int((0.10 + 0.25 * jaw) * W * scale)),
            0.0, 180.0, 360.0, (70.0, 70.0, 150.0), -1, cv2.LINE_AA, shift,
        )  # fmt: skip

        # Lower teeth: carried by the mandible, just behind the lower lip.
        rest_frame = self.to_frame(self.rest_, A)
        drop = JAW_DROP * jaw * self.width_ / self.photo_per_pixel_
        self._teeth(inner, rest_frame, +1, drop - 0.05 * W, 0.16 * W, (165.0, 180.0, 190.0), lo, W)
        # Upper teeth: fixed to the skull, their edge a little below the closed lip line.
        self._teeth(inner, rest_frame, -1, 0.12 * W, 0.5 * W, (200.0, 218.0, 228.0), lo, W)

        inner = cv2.GaussianBlur(inner, (3, 3), 0.7)
        roi = frame[lo[1] : hi[1], lo[0] : hi[0]].astype(np.float32)
        alpha = (mask.astype(np.float32) / 255.0)[..., None]
        frame[lo[1] : hi[1], lo[0] : hi[0]] = np.round(roi * (1 - alpha) + inner * alpha).astype(np.uint8)

    def _teeth(self, img, rest_frame, direction, edge_offset, height, colour, lo, W):
        """Draw a band of teeth along the closed-mouth lip line.

        ``direction`` -1 draws the upper teeth (edge ``edge_offset`` below the line, body
        above), +1 the lower teeth (edge ``edge_offset`` below the line minus nothing, body below).
        """
        import cv2

        line = rest_frame[list(UPPER_INNER)]
        centre = (rest_frame[61] + rest_frame[291]) / 2.0
        x = np.linspace(centre[0] - 0.78 * W, centre[0] + 0.78 * W, 17)
        order = np.argsort(line[:, 0])
        y = np.interp(x, line[order, 0], line[order, 1])
        # The dental arch curves back towards the sides: edges recede from the lip line.
        curve = 0.10 * W * ((x - centre[0]) / (0.78 * W)) ** 2
        if direction < 0:
            edge = y + edge_offset - curve
            far = edge - height
        else:
            edge = y + edge_offset + curve
            far = edge + height
        poly = np.concatenate([np.stack([x, edge], 1), np.stack([x[::-1], far[::-1]], 1)])
        scale = 16
        p = np.round((poly - lo) * scale).astype(np.int32)
        cv2.fillPoly(img, [p], colour, lineType=cv2.LINE_AA, shift=4)
        # Gaps between the teeth: short faint lines up from the edge.
        for xg in centre[0] + W * np.array([-0.56, -0.34, -0.14, 0.14, 0.34, 0.56]):
            yg = np.interp(xg, x, edge)
            a = np.round((np.array([xg, yg]) - lo) * scale).astype(np.int32)
            b = np.round((np.array([xg, yg + direction * 0.22 * W]) - lo) * scale).astype(np.int32)
            dark = tuple(0.85 * c for c in colour)
            cv2.line(img, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), dark, 1, cv2.LINE_AA, 4)
