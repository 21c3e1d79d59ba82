"""Tests for lipsync.meshes: OBJ/PLY reading (vertex order, quads), writing, validation."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.errors import InputError
from lipsync.meshes import read_examples, read_mesh, validate_mesh, write_obj

QUAD_OBJ = """# two quads and a triangle, vertex order deliberately not spatial
v 1 1 0
v 0 0 0
v 1 0 0
v 0 1 0
v 2 0 0
v 2 1 0
v 1 2 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 2/1 3/2 1/3 4/4
f 3 5 6 1
f 4 1 7
"""


def write(path, text):
    path.write_text(text)
    return path


def test_read_obj_keeps_vertex_order_and_triangulates_quads(tmp_path):
    V, F = read_mesh(write(tmp_path / "q.obj", QUAD_OBJ))
    assert_allclose(V, [[1, 1, 0], [0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0], [1, 2, 0]])
    assert V.dtype == np.float64 and F.dtype == np.int64
    assert F.shape == (5, 3)
    # every quad becomes two triangles covering it: total area 2 + 0.5
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    assert_allclose(0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).sum(), 2.5)
    assert (0, 3, 6) in set(map(tuple, np.sort(F, axis=1)))  # the file's triangle


def test_write_obj_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    V = rng.normal(size=(30, 3))
    F = np.array([[i, (i + 1) % 30, (i + 7) % 30] for i in range(30)])
    path = tmp_path / "out" / "m.obj"
    write_obj(path, V, F)
    V2, F2 = read_mesh(path)
    assert_allclose(V2, V, rtol=1e-8, atol=1e-8)
    assert_array_equal(F2, F)
    assert [p.name for p in path.parent.iterdir()] == ["m.obj"]  # no temporary left


def test_read_ply(tmp_path):
    import pymeshlab

    V, F = read_mesh(write(tmp_path / "q.obj", QUAD_OBJ))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.save_current_mesh(str(tmp_path / "q.ply"))
    V2, F2 = read_mesh(tmp_path / "q.ply")
    assert_allclose(V2, V)
    assert_array_equal(F2, F)


def test_read_ict_head_vertex_order(ict_dir):
    V, F = read_mesh(ict_dir / "FaceXModel" / "generic_neutral_mesh.obj")
    assert V.shape == (26719, 3)
    assert F.shape[1] == 3 and F.max() == 26718
    first = [line for line in (ict_dir / "FaceXModel" / "generic_neutral_mesh.obj").open()
             if line.startswith("v ")][:3]
    assert_allclose(V[:3], [[float(t) for t in line.split()[1:4]] for line in first])


def test_error_missing_file(tmp_path):
    with pytest.raises(InputError, match="nothere.obj: mesh file not found"):
        read_mesh(tmp_path / "nothere.obj")


def test_error_unsupported_format(tmp_path):
    with pytest.raises(InputError, match="unsupported mesh format"):
        read_mesh(write(tmp_path / "m.stl", "solid x\nendsolid x\n"))


def test_error_no_faces(tmp_path):
    with pytest.raises(InputError, match="no faces"):
        read_mesh(write(tmp_path / "p.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"))


def test_error_nan_in_file(tmp_path):
    with pytest.raises(InputError, match="NaN"):
        read_mesh(write(tmp_path / "n.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n"))


def test_error_example_vertex_count_differs(tmp_path):
    rest = write(tmp_path / "rest.obj", QUAD_OBJ)
    other = write(tmp_path / "ex.obj", QUAD_OBJ.replace("f 4 1 7\n", "f 4 1 7\nv 5 5 5\n"))
    with pytest.raises(InputError, match="ex.obj: has 8 vertices, the rest mesh .* has 7"):
        read_examples(rest, [rest, other])


def test_error_example_faces_differ(tmp_path):
    rest = write(tmp_path / "rest.obj", QUAD_OBJ)
    other = write(tmp_path / "ex.obj", QUAD_OBJ.replace("f 4 1 7", "f 4 7 1"))
    with pytest.raises(InputError, match="ex.obj: faces differ"):
        read_examples(rest, [other])


def test_read_examples_stacks_positions(tmp_path):
    rest = write(tmp_path / "rest.obj", QUAD_OBJ)
    moved = write(tmp_path / "ex.obj", QUAD_OBJ.replace("v 2 1 0", "v 2 1 0.5"))
    V, F, X = read_examples(rest, [rest, moved])
    assert X.shape == (2, 7, 3)
    assert_allclose(X[0], V)
    assert_allclose(X[1, 5], [2, 1, 0.5])


def test_error_degenerate_rest_triangle(tmp_path):
    rest = write(tmp_path / "rest.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 4\nf 1 2 3\n")
    with pytest.raises(InputError, match="rest.obj: 1 degenerate"):
        read_examples(rest, [])


def test_validate_mesh_errors():
    V = np.eye(3)
    with pytest.raises(InputError, match="vertices must have shape"):
        validate_mesh(V[:, :2], [[0, 1, 2]])
    with pytest.raises(InputError, match="face vertex ids outside"):
        validate_mesh(V, [[0, 1, 3]])
    with pytest.raises(InputError, match="NaN"):
        validate_mesh(np.where(V == 1, np.nan, 0), [[0, 1, 2]])
    validate_mesh(V, [[0, 1, 2]])
