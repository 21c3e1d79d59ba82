"""Landmark index sets and the iBUG-68 table, checked on a real tracked GRID clip."""

import numpy as np
import pytest
from mediapipe.python.solutions import face_mesh_connections as fmc
from numpy.testing import assert_array_equal

from lipsync import landmarks as lm
from lipsync.tracking import track_video

IB = lm.MEDIAPIPE_TO_IBUG68


@pytest.fixture(scope="module")
def tracked(grid_dir):
    return track_video(grid_dir / "video" / "bbaf2n.mpg")


@pytest.fixture(scope="module")
def frame(tracked):
    # the most open mouth of the clip (pixels, x right, y down)
    return tracked["landmarks"][np.argmax(lm.mouth_opening(tracked["canonical"]))].astype(np.float64)


@pytest.fixture(scope="module")
def perm(tracked):
    return lm.symmetry_permutation(tracked["template"])


def _nodes(edges):
    return {i for e in edges for i in e}


SETS = ["LIPS_OUTER", "LIPS_INNER", "LIPS", "JAW", "MOUTH_AND_JAW", "STABLE"]


@pytest.mark.parametrize("name", SETS)
def test_sets_in_range_and_unique(name):
    idx = getattr(lm, name)
    assert idx.dtype.kind == "i" and idx.ndim == 1
    assert ((0 <= idx) & (idx < lm.N_LANDMARKS)).all()
    assert len(np.unique(idx)) == len(idx)


def test_sets_derived_from_mediapipe_contours():
    assert set(lm.LIPS.tolist()) == _nodes(fmc.FACEMESH_LIPS)
    assert set(lm.JAW.tolist()) <= _nodes(fmc.FACEMESH_FACE_OVAL)
    assert len(lm.LIPS_OUTER) == len(lm.LIPS_INNER) == 20
    assert {61, 291, 0, 17} <= set(lm.LIPS_OUTER.tolist()) and {13, 14, 78, 308} <= set(lm.LIPS_INNER.tolist())
    # each loop is walked along mesh edges
    edges = {frozenset(e) for e in fmc.FACEMESH_LIPS}
    for loop in (lm.LIPS_OUTER, lm.LIPS_INNER):
        assert all(frozenset((int(a), int(b))) in edges for a, b in zip(loop, np.roll(loop, -1)))


def test_sets_disjoint():
    assert not set(lm.LIPS_OUTER.tolist()) & set(lm.LIPS_INNER.tolist())
    assert not set(lm.LIPS.tolist()) & set(lm.JAW.tolist())
    assert_array_equal(lm.MOUTH_AND_JAW, np.concatenate([lm.LIPS, lm.JAW]))
    moving = set(lm.MOUTH_AND_JAW.tolist())
    eyelids = (_nodes(fmc.FACEMESH_LEFT_EYE) | _nodes(fmc.FACEMESH_RIGHT_EYE)) - set(lm.EYE_OUTER_CORNERS) - set(
        lm.EYE_INNER_CORNERS
    )
    brows = _nodes(fmc.FACEMESH_LEFT_EYEBROW) | _nodes(fmc.FACEMESH_RIGHT_EYEBROW)
    assert not set(lm.STABLE.tolist()) & (moving | eyelids | brows)
    assert set(lm.EYE_OUTER_CORNERS.tolist()) <= set(lm.STABLE.tolist())


def test_stable_set_is_mirror_symmetric(perm):
    assert set(perm[lm.STABLE].tolist()) == set(lm.STABLE.tolist())


def test_symmetry_permutation(perm):
    assert_array_equal(perm[perm], np.arange(lm.N_LANDMARKS))
    assert perm[61] == 291 and perm[33] == 263 and perm[133] == 362 and perm[234] == 454
    assert perm[468] == 473  # iris centres
    for midline in (0, 13, 14, 17, 152, 10, 168, 1):
        assert perm[midline] == midline
    assert set(perm[lm.LIPS_OUTER].tolist()) == set(lm.LIPS_OUTER.tolist())
    assert_array_equal(perm[lm.JAW], lm.JAW[::-1])


def test_named_points_on_a_real_frame(frame):
    outer = frame[lm.LIPS_OUTER]
    assert set(lm.LIPS_OUTER[[outer[:, 0].argmin(), outer[:, 0].argmax()]].tolist()) == set(lm.MOUTH_CORNERS.tolist())
    eyes = list(_nodes(fmc.FACEMESH_LEFT_EYE) | _nodes(fmc.FACEMESH_RIGHT_EYE))
    ex = frame[eyes, 0]
    assert {eyes[ex.argmin()], eyes[ex.argmax()]} == set(lm.EYE_OUTER_CORNERS.tolist())
    assert frame[lm.UPPER_LIP_MID, 1] + 5 < frame[lm.LOWER_LIP_MID, 1]
    assert frame[lm.JAW, 1].argmax() == list(lm.JAW).index(152)  # the chin is the lowest jaw point
    assert (np.diff(frame[lm.JAW, 0]) > 0).all()  # image-left to image-right


def test_ibug_table_entries():
    assert IB.shape == (68,) and len(np.unique(IB)) == 68
    assert ((0 <= IB) & (IB < 468)).all()
    assert_array_equal(lm.IBUG68_MIRROR[lm.IBUG68_MIRROR], np.arange(68))


def test_ibug_table_geometry(frame):
    p = frame[IB]
    x, y = p[:, 0], p[:, 1]
    face_width = x[16] - x[0]
    assert face_width > 80
    # jaw 0..16 left to right (tolerance 2 % of the face width: 0/1 sit nearly on one vertical), chin lowest
    assert (np.diff(x[:17]) > -0.02 * face_width).all() and x[0] < x[8] < x[16]
    assert y[:17].argmax() == 8
    # mouth corners 48/54 are the extreme lip points, outer eye corners 36/45 the extreme eye points
    assert x[48] == x[48:68].min() and x[54] == x[48:68].max()
    assert x[36] == x[36:48].min() and x[45] == x[36:48].max()
    assert_array_equal(IB[[48, 54]], lm.MOUTH_CORNERS)
    assert_array_equal(IB[[36, 45]], lm.EYE_OUTER_CORNERS)
    # vertical order: brows above eyes above nose tip above mouth above chin
    assert y[17:27].mean() < y[36:48].mean() < y[30] < y[48:68].mean() < y[8]
    assert (np.diff(y[27:31]) > 0).all()  # nose bridge runs down
    assert y[51] < y[62] < y[66] < y[57]  # upper lip, opening, lower lip


def test_ibug_table_respects_symmetry(perm):
    """Mirror partners in iBUG order map to mirror partners on the mediapipe mesh."""
    assert_array_equal(perm[IB], IB[lm.IBUG68_MIRROR])


def test_ict_landmark_table_has_68(ict_dir):
    import json

    table = json.loads((ict_dir / "FaceXModel" / "vertex_indices.json").read_text())["idx_to_landmark_verts"]
    assert len(table) == len(IB)


def test_mouth_opening(tracked):
    op = lm.mouth_opening(tracked["canonical"])
    assert op.shape == (75,)
    assert (op >= 0).all()
    # GRID clips start and end with the mouth closed and open it while speaking
    assert op[:5].max() < 0.2 and op[-5:].max() < 0.2 and op.max() > 0.8
    assert lm.mouth_opening(tracked["canonical"][10]).shape == ()
