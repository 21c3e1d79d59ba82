"""Headless shaded renders of an animated mesh (OpenGL through EGL, no display needed).

:class:`MeshRenderer` draws a triangle mesh with a two-light Lambert shader and per-vertex
normals recomputed from the positions of each frame. It runs on any OpenGL 3.3 driver that EGL
can open without a window system; on a machine without a GPU that is Mesa's software
rasteriser (llvmpipe). On Debian/Ubuntu the libraries come from the packages
``libgl1 libegl1`` (glvnd ``libGL.so.1``, ``libEGL.so.1``), ``libegl-mesa0`` (Mesa's EGL
vendor, pulls in ``libgbm1``) and ``libgl1-mesa-dri`` (``swrast_dri.so``: llvmpipe); they are
present on a stock machine of this kind (Debian 12, Mesa 22.3.6).

Conventions: +Y is up and the character looks down +Z (ICT-FaceKit); ``view="front"`` puts
the camera on +Z looking back at the face. The camera is framed once, on a bounding box (from
:meth:`MeshRenderer.fit` or the ``bbox`` argument), and then stays put, so an animation does
not jitter; framing the bounding box of a subset of vertices (``vertex_ids``) zooms on, e.g.,
the mouth while still drawing the whole mesh.
"""

import numpy as np

INSTALL_HINT = (
    "install Mesa's EGL/OpenGL libraries (Debian/Ubuntu: "
    "apt-get install libgl1 libegl1 libegl-mesa0 libgl1-mesa-dri)"
)

# (azimuth, elevation) in degrees of the camera around the framed box; azimuth 0 is +Z
# (in front of the face), positive towards +X (the character's left).
VIEWS = {
    "front": (0.0, 0.0),
    "left": (90.0, 0.0),
    "right": (-90.0, 0.0),
    "three_quarter": (35.0, 10.0),
}

_VERTEX_SHADER = """
#version 330
uniform mat4 view;
uniform mat4 projection;
in vec3 in_position;
in vec3 in_normal;
out vec3 v_normal;
void main() {
    v_normal = mat3(view) * in_normal;
    gl_Position = projection * view * vec4(in_position, 1.0);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec3 albedo;
in vec3 v_normal;
out vec4 color;
void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;  // open meshes: light the inside of the mouth as well
    const vec3 key = normalize(vec3(-0.6, 0.6, 0.7));
    const vec3 fill = normalize(vec3(0.8, -0.1, 0.5));
    float light = 0.08 + 0.8 * max(dot(n, key), 0.0) + 0.22 * max(dot(n, fill), 0.0);
    color = vec4(pow(albedo * light, vec3(1.0 / 2.2)), 1.0);
}
"""


class GLUnavailableError(RuntimeError):
    """No headless OpenGL context could be created; the message says what to install."""


def triangulate(face_vertex_counts, face_vertex_indices):
    """Fan-triangulate polygons.

    Parameters
    ----------
    face_vertex_counts : (m,) array_like of int
        Vertices per face (>= 3).
    face_vertex_indices : (sum(counts),) array_like of int
        Concatenated face vertex ids.

    Returns
    -------
    (sum(counts - 2), 3) ndarray of int64
        Triangles, same orientation as the polygons.
    """
    counts = np.asarray(face_vertex_counts, dtype=np.int64)
    indices = np.asarray(face_vertex_indices, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_tri = counts - 2
    face = np.repeat(np.arange(counts.size), n_tri)
    k = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
    first = starts[face]
    return np.stack([indices[first], indices[first + k + 1], indices[first + k + 2]], axis=1)


def vertex_normals(points, triangles):
    """Area-weighted unit vertex normals.

    Parameters
    ----------
    points : (n, 3) array_like of float
    triangles : (m, 3) array_like of int

    Returns
    -------
    (n, 3) ndarray of float32
        Unit normals; zero for vertices in no (or only degenerate) triangles.
    """
    points = np.asarray(points, dtype=np.float32)
    return NormalOperator(triangles, len(points))(points)


class NormalOperator:
    """Vertex normals of a fixed triangulation, as sparse products reused frame after frame.

    Parameters
    ----------
    triangles : (m, 3) array_like of int
    n : int
        Number of vertices.
    """

    def __init__(self, triangles, n):
        from scipy import sparse

        triangles = np.asarray(triangles, dtype=np.int64)
        m = len(triangles)
        rows = np.r_[np.arange(m), np.arange(m)]
        signs = np.r_[np.ones(m), -np.ones(m)].astype(np.float32)
        # edge vectors b - a and c - a of every triangle, as (m, n) difference operators
        self.edge1 = sparse.csr_matrix((signs, (rows, np.r_[triangles[:, 1], triangles[:, 0]])),
                                       shape=(m, n))
        self.edge2 = sparse.csr_matrix((signs, (rows, np.r_[triangles[:, 2], triangles[:, 0]])),
                                       shape=(m, n))
        self.incidence = sparse.csr_matrix(
            (np.ones(3 * m, dtype=np.float32), (triangles.ravel(), np.repeat(np.arange(m), 3))),
            shape=(n, m),
        )

    def __call__(self, points):
        """(n, 3) float points -> (n, 3) float32 unit normals."""
        points = np.asarray(points, dtype=np.float32)
        e1, e2 = self.edge1 @ points, self.edge2 @ points
        face = np.empty_like(e1)  # cross product; its length 2 x area weights the faces
        face[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
        face[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
        face[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        normals = np.asarray(self.incidence @ face, dtype=np.float32)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        return normals / np.maximum(length, np.float32(1e-30))


def _look_at(eye, target, up):
    forward = target - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = right, true_up, -forward
    view[:3, 3] = -view[:3, :3] @ eye
    return view


def _perspective(fov_y, aspect, near, far):
    f = 1.0 / np.tan(np.radians(fov_y) / 2)
    proj = np.zeros((4, 4))
    proj[0, 0], proj[1, 1] = f / aspect, f
    proj[2, 2], proj[2, 3] = (far + near) / (near - far), 2 * far * near / (near - far)
    proj[3, 2] = -1.0
    return proj


class MeshRenderer:
    """Render a mesh of fixed topology, frame after frame, to RGB images.

    Parameters
    ----------
    faces : (m, 3) or (m, k) array_like of int
        Triangles, or polygons with k vertices each (fan-triangulated); for mixed polygons
        pass :func:`triangulate` output.
    width, height : int
        Image size in pixels.
    view : str or (float, float)
        One of ``VIEWS`` (``"front"``, ``"left"``, ``"right"``, ``"three_quarter"``) or
        (azimuth, elevation) in degrees.
    bbox : (2, 3) array_like, optional
        Box to frame (min and max corner); otherwise call :meth:`fit` (or the first
        :meth:`render` frames itself on its points).
    fov : float
        Vertical field of view, degrees.
    margin : float
        Free border around the framed box, as a fraction of the image half-size.
    background, albedo : (3,) float in [0, 1]
        Background and surface colour (linear RGB for ``albedo``).
    samples : int
        Multisampling (0: none; 4 smooths edges at some cost on software GL).
    egl_library : str, optional
        Path of the libEGL to load (default: the system's).

    Attributes
    ----------
    bbox_ : (2, 3) ndarray or None
        The framed box.
    view_matrix_, projection_ : (4, 4) ndarray
        Camera once framed.

    Raises
    ------
    GLUnavailableError
        When no OpenGL context can be created; says which packages to install.
    """

    def __init__(self, faces, width=512, height=512, *, view="front", bbox=None, fov=25.0,
                 margin=0.05, background=(0.1, 0.1, 0.12), albedo=(0.8, 0.62, 0.52),
                 samples=0, egl_library=None):
        faces = np.asarray(faces)
        if faces.ndim != 2 or faces.shape[1] < 3 or not np.issubdtype(faces.dtype, np.integer):
            raise ValueError(f"faces must be an (m, k>=3) integer array, got {faces.shape}")
        if faces.shape[1] > 3:
            faces = triangulate(np.full(len(faces), faces.shape[1]), faces.ravel())
        self.triangles = np.ascontiguousarray(faces, dtype=np.int64)
        self.n_vertices = int(self.triangles.max()) + 1
        self.width, self.height = int(width), int(height)
        if isinstance(view, str):
            if view not in VIEWS:
                raise ValueError(f"view must be one of {sorted(VIEWS)} or (azimuth, elevation)")
            view = VIEWS[view]
        self.view = tuple(float(v) for v in view)
        self.fov, self.margin = float(fov), float(margin)
        self.background = tuple(float(c) for c in background)
        self.samples = int(samples)
        self._normals = NormalOperator(self.triangles, self.n_vertices)
        self._ctx = _create_context(egl_library)
        with self._ctx:
            self._setup_gl(albedo)
        self.bbox_ = None
        if bbox is not None:
            self._frame(np.asarray(bbox, dtype=np.float64))

    # ------------------------------------------------------------------ camera

    def fit(self, points, vertex_ids=None):
        """Frame the camera on the bounding box of ``points`` (all frames), once.

        Parameters
        ----------
        points : (n, 3) or (T, n, 3) array_like of float
            One mesh or a whole animation (the box covers every frame).
        vertex_ids : array_like of int, optional
            Frame only these vertices (e.g. the mouth region); the whole mesh is still drawn.

        Returns
        -------
        self
        """
        points = np.asarray(points, dtype=np.float64)
        if vertex_ids is not None:
            points = points[..., np.asarray(vertex_ids), :]
        flat = points.reshape(-1, 3)
        self._frame(np.stack([flat.min(axis=0), flat.max(axis=0)]))
        return self

    def _frame(self, bbox):
        if bbox.shape != (2, 3) or not np.isfinite(bbox).all():
            raise ValueError(f"bbox must be a finite (2, 3) array, got {bbox.shape}")
        center = bbox.mean(axis=0)
        azimuth, elevation = np.radians(self.view)
        direction = np.array([np.cos(elevation) * np.sin(azimuth), np.sin(elevation),
                              np.cos(elevation) * np.cos(azimuth)])
        view = _look_at(center + direction, center, np.array([0.0, 1.0, 0.0]))
        corners = np.array([[bbox[i, 0], bbox[j, 1], bbox[k, 2]]
                            for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        cam = (corners - center) @ view[:3, :3].T  # box corners in camera axes
        tan_y = np.tan(np.radians(self.fov) / 2) / (1 + self.margin)
        tan_x = tan_y * self.width / self.height
        # distance at which every corner projects inside the image
        distance = max(np.max(cam[:, 2] + np.abs(cam[:, 0]) / tan_x),
                       np.max(cam[:, 2] + np.abs(cam[:, 1]) / tan_y),
                       1e-6 + np.max(cam[:, 2]))
        radius = np.linalg.norm(bbox[1] - bbox[0]) / 2 or 1.0
        self.bbox_ = bbox
        self.view_matrix_ = _look_at(center + distance * direction, center,
                                     np.array([0.0, 1.0, 0.0]))
        self.projection_ = _perspective(self.fov, self.width / self.height,
                                        0.02 * distance, distance + 50 * radius)
        with self._ctx:  # another renderer's context may be current
            self._program["view"].write(self.view_matrix_.T.astype("f4").tobytes())
            self._program["projection"].write(self.projection_.T.astype("f4").tobytes())

    # ------------------------------------------------------------------ drawing

    def _setup_gl(self, albedo):
        ctx = self._ctx
        self._program = ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self._program["albedo"].value = tuple(float(c) for c in albedo)
        self._vbo = ctx.buffer(reserve=self.n_vertices * 6 * 4, dynamic=True)
        self._ibo = ctx.buffer(self.triangles.astype("u4").tobytes())
        self._vao = ctx.vertex_array(
            self._program, [(self._vbo, "3f 3f", "in_position", "in_normal")],
            index_buffer=self._ibo, index_element_size=4,
        )
        size = (self.width, self.height)
        self._fbo = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer(size, 4, samples=self.samples)],
            depth_attachment=ctx.depth_renderbuffer(size, samples=self.samples),
        )
        self._resolve = self._fbo if self.samples == 0 else ctx.framebuffer(
            color_attachments=[ctx.renderbuffer(size, 4)]
        )
        self._interleaved = np.empty((self.n_vertices, 6), dtype=np.float32)

    def render(self, points):
        """Render one mesh.

        Parameters
        ----------
        points : (n, 3) array_like of float
            Vertex positions (same ids as ``faces``).

        Returns
        -------
        (height, width, 3) ndarray of uint8
            RGB image, top row first.
        """
        points = np.asarray(points, dtype=np.float32)
        if points.shape != (self.n_vertices, 3):
            raise ValueError(f"points must have shape ({self.n_vertices}, 3), got {points.shape}")
        if self.bbox_ is None:
            self.fit(points)
        self._interleaved[:, :3] = points
        self._interleaved[:, 3:] = self._normals(points)
        ctx = self._ctx
        with ctx:  # make this renderer's context current (several may exist)
            self._vbo.write(self._interleaved)
            self._fbo.use()
            self._fbo.clear(*self.background, 1.0)
            ctx.enable(ctx.DEPTH_TEST)
            self._vao.render()
            if self._resolve is not self._fbo:
                ctx.copy_framebuffer(self._resolve, self._fbo)
            data = self._resolve.read(components=3, alignment=1)
        image = np.frombuffer(data, dtype=np.uint8).reshape(self.height, self.width, 3)
        return image[::-1].copy()  # GL rows run bottom-up

    def iter_render(self, points):
        """Yield :meth:`render` of each frame of ``points`` (T, n, 3)."""
        for frame in points:
            yield self.render(frame)

    def render_many(self, points):
        """Render every frame: (T, n, 3) -> (T, height, width, 3) uint8."""
        points = np.asarray(points)
        out = np.empty((len(points), self.height, self.width, 3), dtype=np.uint8)
        for t, image in enumerate(self.iter_render(points)):
            out[t] = image
        return out

    @property
    def gl_info(self):
        """The OpenGL driver in use: GL_RENDERER, GL_VERSION, GL_VENDOR."""
        with self._ctx:
            info = self._ctx.info
            return {key: info[key] for key in ("GL_RENDERER", "GL_VERSION", "GL_VENDOR")}

    def release(self):
        """Free the GL context (also done when the renderer is garbage-collected)."""
        if getattr(self, "_ctx", None) is not None:
            self._ctx.release()
            self._ctx = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _create_context(egl_library=None):
    try:
        import moderngl
    except ImportError as exc:
        raise GLUnavailableError(f"moderngl is not importable ({exc}); {INSTALL_HINT}") from None
    kwargs = {"standalone": True, "backend": "egl"}
    if egl_library is not None:
        kwargs["libegl"] = str(egl_library)
    try:
        ctx = moderngl.create_context(require=330, **kwargs)
    except Exception as exc:
        raise GLUnavailableError(
            f"no headless OpenGL 3.3 context through EGL ({type(exc).__name__}: {exc}); "
            f"{INSTALL_HINT}"
        ) from None
    return ctx
