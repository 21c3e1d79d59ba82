"""Characters: YAML loading and its errors, the performer character, mediapipe face-mesh topology."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from character_fixtures import ict, keyshapes, performer, plain_character, write_yaml  # noqa: F401
from lipsync import characters as ch
from lipsync import mediapipe_mesh as mm
from lipsync.errors import InputError


# --------------------------------------------------------------------------- performer
def test_mediapipe_triangles_form_a_manifold_face():
    F = mm.mediapipe_triangles()
    assert F.shape == (852, 3)
    edges = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, uses = np.unique(edges, axis=0, return_counts=True)
    assert uses.max() == 2  # manifold
    assert (uses == 1).sum() == 88  # outer contour, lips and the two eyes
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)  # consistently oriented
    # Euler characteristic of a sphere with 4 holes
    assert 468 - len(np.unique(edges, axis=0)) + len(F) == -2


def test_midpoint_subdivision_is_linear_and_keeps_original_vertices():
    rng = np.random.default_rng(0)
    F = mm.mediapipe_triangles()
    V = rng.normal(size=(468, 3))
    F2, S = mm.midpoint_subdivision(F, 468, steps=2)
    assert F2.shape == (852 * 16, 3)
    X = S @ V
    assert_allclose(X[:468], V)
    F1, S1 = mm.midpoint_subdivision(F, 468, steps=1)
    X1 = S1 @ V
    # every new vertex is the midpoint of an edge of the coarse mesh
    child = F1[3 * len(F):]  # the middle triangles: (ab, bc, ca)
    a, b, c = F.T
    assert_allclose(X1[child[:, 0]], (V[a] + V[b]) / 2)
    assert_allclose(X1[child[:, 1]], (V[b] + V[c]) / 2)
    # orientation kept: normals of corner children parallel to their parent's
    n_parent = np.cross(V[b] - V[a], V[c] - V[a])
    corner = F1[: len(F)]
    n_child = np.cross(X1[corner[:, 1]] - X1[corner[:, 0]], X1[corner[:, 2]] - X1[corner[:, 0]])
    assert_allclose(n_child, n_parent / 4, atol=1e-12)


def test_performer_yaml_and_builtin_name(tmp_path, keyshapes, performer):
    path = write_yaml(tmp_path, {"name": "actor", "drafting": {"method": "performer"}})
    c = ch.load_character(path, keyshapes)
    assert c.name == "actor" and c.source == path
    assert_array_equal(c.rest_V, performer.rest_V)
    assert_array_equal(ch.load_character("performer", keyshapes).faces, performer.faces)


# --------------------------------------------------------------------------- ICT
def test_ict_character_loads(ict):
    assert ict.n_vertices == 26719
    assert ict.faces.shape == (548 + 2 * 25836, 3)  # quads triangulated
    assert np.bincount(ict.face_vertex_counts).tolist()[3:] == [548, 25836]  # quads kept
    assert ict.meters_per_unit == 0.01
    assert len(ict.landmarks) == 68 and len(ict.anchors) == 1487 and len(ict.controls) == 29
    assert ict.drafting["method"] == "arkit" and len(ict.drafting["names"]) == 29
    # mouth corners about 5.1 cm apart (PROVENANCE / DESIGN)
    assert_allclose(np.linalg.norm(np.subtract(*ict.rest_V[ict.landmarks[[48, 54]]])), 5.07,
                    atol=0.05)


# --------------------------------------------------------------------------- errors
def test_error_control_ids_out_of_range(plain_character):
    folder, doc = plain_character
    doc["controls"] = [0, 1, 468]
    with pytest.raises(InputError, match=r"character\.yaml: controls: vertex ids out of range "
                                         r"\(mesh has 468 vertices\): \[468\]"):
        ch.load_character(write_yaml(folder, doc))


def test_error_anchor_is_control(plain_character):
    folder, doc = plain_character
    doc["anchors"] = doc["anchors"] + [doc["controls"][0]]
    with pytest.raises(InputError, match="both anchors and controls"):
        ch.load_character(write_yaml(folder, doc))


@pytest.mark.parametrize("change, key", [
    ({"meters_per_unit": "cm"}, "meters_per_unit"),
    ({"colour": "red"}, "colour"),
    ({"landmarks": list(range(68)), "drafting": {"method": "arkit", "names": ["jawOpen"]}},
     "folder"),
    ({"controls": {"ibug68": [70]}}, "controls"),
    ({"sculpts": {"first": "a.obj"}}, "sculpts"),
    ({"landmarks": list(range(68)),
      "drafting": {"method": "arkit", "folder": ".", "names": ["jawOpen"], "jaw_line_weight": -1}},
     "jaw_line_weight"),
])
def test_error_schema(plain_character, change, key):
    folder, doc = plain_character
    doc.update(change)
    with pytest.raises(InputError,
                       match=rf"character\.yaml: character file breaks its schema.*{key}"):
        ch.load_character(write_yaml(folder, doc))


def test_error_schema_missing_key(plain_character):
    folder, doc = plain_character
    del doc["anchors"]
    with pytest.raises(InputError, match="'anchors' is a required property"):
        ch.load_character(write_yaml(folder, doc))


def test_error_lipsync_data_unset(plain_character, monkeypatch):
    folder, doc = plain_character
    monkeypatch.delenv("LIPSYNC_DATA", raising=False)
    doc["rest_mesh"] = "${LIPSYNC_DATA}/rest.obj"
    with pytest.raises(InputError,
                       match="set the LIPSYNC_DATA environment variable or a data_root"):
        ch.load_character(write_yaml(folder, doc))
    doc["data_root"] = "."
    assert ch.load_character(write_yaml(folder, doc)).n_vertices == 468
    monkeypatch.setenv("LIPSYNC_DATA", str(folder))
    doc["data_root"] = "/nonexistent"
    assert ch.load_character(write_yaml(folder, doc)).n_vertices == 468


def test_error_missing_files(tmp_path, plain_character):
    with pytest.raises(InputError, match="character file not found"):
        ch.load_character(tmp_path / "nope.yaml")
    folder, doc = plain_character
    doc["rest_mesh"] = "missing.obj"
    with pytest.raises(InputError, match=r"rest_mesh not found: .*missing\.obj"):
        ch.load_character(write_yaml(folder, doc))


def test_error_performer_needs_keyshapes(tmp_path):
    with pytest.raises(InputError, match="needs the key-shapes"):
        ch.load_character("performer")
