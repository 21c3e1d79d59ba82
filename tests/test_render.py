"""Headless mesh renderer: framing, shading, deformation, region framing, GL errors."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.meshes import read_polygon_mesh
from lipsync.render import (VIEWS, GLUnavailableError, MeshRenderer, triangulate,
                            vertex_normals)

SIZE = 256


@pytest.fixture(scope="module")
def head(ict_dir):
    folder = ict_dir / "FaceXModel"
    rest, _, counts, indices = read_polygon_mesh(folder / "generic_neutral_mesh.obj")
    jaw = read_polygon_mesh(folder / "jawOpen.obj")[0]
    landmarks = json.loads((folder / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    return rest, jaw, triangulate(counts, indices), np.array(landmarks)


@pytest.fixture(scope="module")
def head_renderer(head):
    rest, jaw, triangles, _ = head
    with MeshRenderer(triangles, SIZE, SIZE).fit(np.stack([rest, jaw])) as renderer:
        yield renderer


def _foreground(image, renderer):
    background = np.round(np.array(renderer.background) * 255)
    return np.abs(image.astype(float) - background).max(axis=2) > 3


def _cube():
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4],
                      [1, 5, 7, 3]])
    return corners, quads


def test_triangulate_mixed_polygons():
    tris = triangulate([3, 4, 5], np.arange(12))
    assert_array_equal(tris, [[0, 1, 2], [3, 4, 5], [3, 5, 6], [7, 8, 9], [7, 9, 10],
                              [7, 10, 11]])


def test_vertex_normals_of_an_icosahedron_point_outwards():
    phi = (1 + 5 ** 0.5) / 2
    points = np.array([[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0], [0, -1, phi],
                       [0, 1, phi], [0, -1, -phi], [0, 1, -phi], [phi, 0, -1], [phi, 0, 1],
                       [-phi, 0, -1], [-phi, 0, 1]], float)
    tris = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9],
                     [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2],
                     [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
                     [8, 6, 7], [9, 8, 1]])
    rng = np.random.default_rng(0)
    rotation = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    points = 2.5 * points @ rotation.T + [1.0, -2.0, 3.0]
    normals = vertex_normals(points, tris)
    radial = points - points.mean(axis=0)
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert_allclose(normals, radial, atol=1e-5)  # by symmetry, exactly radial


def test_head_in_view_and_shaded(head, head_renderer):
    rest = head[0]
    image = head_renderer.render(rest)
    assert image.shape == (SIZE, SIZE, 3) and image.dtype == np.uint8
    mask = _foreground(image, head_renderer)
    assert 0.2 < mask.mean() < 0.8
    rows, cols = np.nonzero(mask)
    assert abs(cols.mean() - SIZE / 2) < 0.05 * SIZE  # the head is left-right symmetric
    assert abs(rows.mean() - SIZE / 2) < 0.15 * SIZE
    # framed with a margin: the blob touches no border
    assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    luminance = image[mask].mean(axis=1)
    assert luminance.std() > 8 and luminance.max() - luminance.min() > 60


def test_deformed_mesh_renders_differently_at_the_mouth(head, head_renderer):
    rest, jaw, _, landmarks = head
    neutral, open_jaw = head_renderer.render(rest), head_renderer.render(jaw)
    changed = np.abs(neutral.astype(int) - open_jaw.astype(int)).max(axis=2) > 20
    assert changed.mean() > 0.005
    rows, cols = np.nonzero(changed)
    # where the mouth projects in the image
    mouth = _project(head_renderer, rest[landmarks[48:68]])
    assert mouth[:, 1].min() - 0.1 * SIZE < np.median(rows) < mouth[:, 1].max() + 0.2 * SIZE
    assert abs(np.median(cols) - SIZE / 2) < 0.1 * SIZE
    assert_array_equal(head_renderer.render(rest), neutral)  # deterministic, fixed camera


def _project(renderer, points):
    """Pixel (x, y) of points through the renderer's camera."""
    homogeneous = np.c_[points, np.ones(len(points))]
    clip = homogeneous @ (renderer.projection_ @ renderer.view_matrix_).T
    ndc = clip[:, :3] / clip[:, 3:]
    return np.c_[(ndc[:, 0] + 1) / 2 * renderer.width, (1 - ndc[:, 1]) / 2 * renderer.height]


@pytest.mark.parametrize("view, tight", [("front", 0.8), ("three_quarter", 0.6)])
def test_mouth_region_framing(head, view, tight):
    rest, jaw, triangles, landmarks = head
    mouth = landmarks[48:68]
    with MeshRenderer(triangles, 160, 120, view=view) as renderer:
        renderer.fit(np.stack([rest, jaw]), vertex_ids=mouth)
        image = renderer.render(jaw)
        pixels = _project(renderer, np.r_[rest[mouth], jaw[mouth]])
    assert (pixels >= 0).all() and (pixels[:, 0] <= 160).all() and (pixels[:, 1] <= 120).all()
    spread = np.ptp(pixels, axis=0) / [160, 120]
    assert spread.max() > tight, spread  # tight on the mouth (a 3/4 view frames a box)
    assert _foreground(image, renderer).mean() > 0.6


@pytest.mark.parametrize("view", sorted(VIEWS) + [(20.0, -30.0)])
def test_framing_keeps_box_inside_image(view):
    rng = np.random.default_rng(5)
    corners, quads = _cube()
    low, size = rng.uniform(-5, 5, 3), rng.uniform(0.5, 4, 3)
    points = low + corners * size
    with MeshRenderer(quads, 96, 64, view=view, bbox=[low, low + size]) as renderer:
        pixels = _project(renderer, points)
        image = renderer.render(points)
    assert (pixels[:, 0] > 0).all() and (pixels[:, 0] < 96).all()
    assert (pixels[:, 1] > 0).all() and (pixels[:, 1] < 64).all()
    # tight: the box touches the margin on at least one side
    reach = np.abs(pixels - [48, 32]) / [48, 32]
    assert reach.max() > 0.85
    mask = _foreground(image, renderer)
    assert mask.any() and not mask[0].any() and not mask[-1].any()


def test_render_many_matches_render(head, head_renderer):
    rest, jaw, _, _ = head
    frames = head_renderer.render_many(np.stack([rest, jaw, rest]))
    assert frames.shape == (3, SIZE, SIZE, 3)
    assert_array_equal(frames[0], frames[2])
    assert_array_equal(frames[1], head_renderer.render(jaw))


def test_first_render_fits_camera_once():
    corners, quads = _cube()
    with MeshRenderer(quads, 64, 64) as renderer:
        renderer.render(corners)
        bbox = renderer.bbox_.copy()
        renderer.render(corners * 0.5)
        assert_array_equal(renderer.bbox_, bbox)


def test_gl_info_names_the_driver(head_renderer):
    info = head_renderer.gl_info
    assert info["GL_RENDERER"] and info["GL_VERSION"]


def test_bad_points_shape():
    corners, quads = _cube()
    with MeshRenderer(quads, 32, 32) as renderer, pytest.raises(ValueError, match=r"\(8, 3\)"):
        renderer.render(corners[:7])


def test_error_without_gl_names_packages():
    _, quads = _cube()
    with pytest.raises(GLUnavailableError, match="apt-get install libgl1 libegl1 libegl-mesa0"):
        MeshRenderer(quads, 32, 32, egl_library="/nonexistent/libEGL.so.1")


def test_error_without_egl_vendor_in_a_fresh_process():
    """With no EGL driver installed (glvnd finds no vendor), the error says what to install."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np\n"
            "from lipsync.render import MeshRenderer, GLUnavailableError\n"
            "try:\n    MeshRenderer(np.array([[0, 1, 2]]), 8, 8)\n"
            "except GLUnavailableError as exc:\n    print(exc)\n")
    env = {**os.environ, "__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/50_mesa.json"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "no headless OpenGL" in out.stdout and "libgl1-mesa-dri" in out.stdout
