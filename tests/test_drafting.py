"""Sculpt drafting (performer and ARKit rig) and the choice of refined sculpt or draft."""

import shutil

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from character_fixtures import (  # noqa: F401
    ict, ict_drafts, keyshapes, performer, performer_yaml, plain_character, write_yaml,
)
from lipsync import characters as ch
from lipsync import drafting as dr
from lipsync import mediapipe_mesh as mm
from lipsync.errors import InputError
from lipsync.sculpt_request import write_obj


# --------------------------------------------------------------------------- performer
def test_performer_reproduces_every_keyshape(keyshapes, performer):
    drafts, weights, names = dr.draft_sculpts(performer, keyshapes)
    expected = keyshapes.canonical_[:, :468] @ mm.PERFORMER_AXES.T
    assert_array_equal(drafts, expected)
    assert weights is None and names == []
    assert_array_equal(performer.rest_V, expected[keyshapes.neutral_index_])
    sculpts, refined = dr.character_sculpts(performer, keyshapes)
    assert_array_equal(sculpts, expected)
    assert not refined.any()
    # the face looks down +Z with +Y up: forehead above chin, nose tip in front of the cheeks
    V = performer.rest_V
    assert V[10, 1] > V[152, 1]
    assert V[1, 2] > V[[234, 454], 2].max()
    normals = np.cross(V[performer.faces[:, 1]] - V[performer.faces[:, 0]],
                       V[performer.faces[:, 2]] - V[performer.faces[:, 0]])
    assert (normals[:, 2] > 0).mean() > 0.9


def test_subdivided_performer_keeps_landmarks(keyshapes):
    p = ch.performer_character(keyshapes, subdivisions=1)
    assert p.faces.shape == (4 * 852, 3)
    drafts, _, _ = dr.draft_sculpts(p, keyshapes)
    assert_allclose(drafts[:, :468], keyshapes.canonical_[:, :468] @ mm.PERFORMER_AXES.T)
    assert p.controls.max() < 468 and p.anchors.max() < 468


# --------------------------------------------------------------------------- ARKit
def test_ict_drafts(ict, keyshapes, ict_drafts):
    drafts, weights, names = ict_drafts
    K = keyshapes.n_keyshapes_
    assert weights.shape == (K, 29) and drafts.shape == (K, 26719, 3)
    assert weights.min() >= 0 and weights.max() <= 1
    _, deltas = dr.load_rig(ict)
    assert_allclose(drafts, ict.rest_V + np.einsum("kb,bnd->knd", weights, deltas))
    assert_allclose(weights[keyshapes.neutral_index_], 0, atol=1e-6)
    from scipy.stats import spearmanr

    # jawOpen follows the mouth opening, and the widest-open key-shape gets the largest
    jaw = weights[:, names.index("jawOpen")]
    widest = np.argmax(keyshapes.mouth_opening_)
    assert np.argmax(jaw) == widest and jaw[widest] > 0.2
    assert spearmanr(jaw, keyshapes.mouth_opening_)[0] > 0.6


def test_ict_drafting_recovers_a_pure_jaw_opening(ict, keyshapes):
    """Key-shapes made of the rig's own jawOpen, carried into the canonical frame."""
    from lipsync import landmarks as lm
    from lipsync.keyshapes import KeyShapes

    names, deltas = dr.load_rig(ict)
    fit = np.asarray(ict.drafting["fit_points"])
    align = np.asarray(dr.ALIGN_POINTS)
    neutral = keyshapes.canonical_[keyshapes.neutral_index_].astype(float)
    ibug = mm.performer_points(neutral)[lm.MEDIAPIPE_TO_IBUG68]
    s, R, _ = dr._similarity(ibug[align], ict.rest_V[ict.landmarks[align]])
    jaw_canonical = (deltas[names.index("jawOpen")][ict.landmarks[fit]] @ R / s) @ mm.PERFORMER_AXES
    amounts = np.array([0.0, 0.6, 0.2, 0.9, 0.4])
    synthetic = KeyShapes()
    synthetic.canonical_ = np.repeat(neutral[None], len(amounts), axis=0)
    synthetic.canonical_[:, lm.MEDIAPIPE_TO_IBUG68[fit]] += amounts[:, None, None] * jaw_canonical
    synthetic.neutral_index_ = 0
    weights, residual = dr.arkit_weights(ict, synthetic)
    assert_allclose(weights[:, names.index("jawOpen")], amounts, atol=0.02)
    others = np.delete(weights, names.index("jawOpen"), axis=1)
    assert others.max() < 0.05


def test_ict_jaw_line_weight(ict, keyshapes):
    """A key-shape that moves only the jaw line: matched at weight 1, ignored at weight 0."""
    import copy

    from lipsync import landmarks as lm
    from lipsync.keyshapes import KeyShapes

    names, deltas = dr.load_rig(ict)
    neutral = keyshapes.canonical_[keyshapes.neutral_index_].astype(float)
    synthetic = KeyShapes()
    synthetic.canonical_ = np.repeat(neutral[None], 2, axis=0)
    jaw_line = lm.MEDIAPIPE_TO_IBUG68[np.arange(4, 13)]
    synthetic.canonical_[1, jaw_line, 1] += 0.05 * np.ptp(neutral[:, 1])  # the chin drops
    synthetic.neutral_index_ = 0
    fitted = {}
    for weight in (0.0, 1.0):
        character = copy.copy(ict)
        character.drafting = {**ict.drafting, "jaw_line_weight": weight}
        fitted[weight] = dr.arkit_weights(character, synthetic)[0][1]
    assert_allclose(fitted[0.0], 0, atol=1e-9)
    assert fitted[1.0][names.index("jawOpen")] > 0.05


# --------------------------------------------------------------------------- refined sculpts
def test_refined_sculpt_replaces_draft(tmp_path, keyshapes, performer):
    drafts, _, _ = dr.draft_sculpts(performer, keyshapes)
    k = (keyshapes.neutral_index_ + 1) % keyshapes.n_keyshapes_
    refined = drafts[k].copy()
    refined[performer.controls] += [0.0, -0.3, 0.1]  # the artist drops the lips
    write_obj(tmp_path / "refined" / f"keyshape_{k:02d}.obj", refined, performer)
    path = write_yaml(tmp_path, {"name": "actor", "drafting": {"method": "performer"},
                                  "sculpts": {k: f"refined/keyshape_{k:02d}.obj"}})
    character = ch.load_character(path, keyshapes)
    sculpts, is_refined = dr.character_sculpts(character, keyshapes)
    assert_allclose(sculpts[k], refined, atol=1e-5)  # OBJ keeps 6 decimals
    others = np.arange(len(drafts)) != k
    assert_array_equal(sculpts[others], drafts[others])
    assert is_refined.tolist() == [i == k for i in range(len(drafts))]
    # a template naming only existing files behaves the same
    path = write_yaml(tmp_path, {"name": "actor", "drafting": {"method": "performer"},
                                  "sculpts": "refined/keyshape_{index:02d}.obj"})
    sculpts2, refined2 = dr.character_sculpts(ch.load_character(path, keyshapes), keyshapes)
    assert_array_equal(sculpts2, sculpts) and refined2[k] and refined2.sum() == 1


def test_all_sculpts_given_without_drafting(plain_character, keyshapes):
    folder, doc = plain_character
    canon = keyshapes.canonical_[:, :468] @ mm.PERFORMER_AXES.T
    character = ch.load_character(write_yaml(folder, doc))
    for k, V in enumerate(canon):
        write_obj(folder / f"s{k}.obj", V, character)
    doc["sculpts"] = [f"s{k}.obj" for k in range(len(canon))]
    sculpts, refined = dr.character_sculpts(ch.load_character(write_yaml(folder, doc)),
                                            keyshapes)
    assert refined.all()
    assert_allclose(sculpts, canon, atol=1e-5)


# --------------------------------------------------------------------------- errors
def test_error_sculpt_with_wrong_topology(tmp_path, keyshapes, performer):
    from lipsync.meshes import write_obj

    F = performer.faces.copy()
    F[0] = F[0, [0, 2, 1]]  # one flipped triangle: not the rest mesh's faces
    write_obj(tmp_path / "bad.obj", performer.rest_V, F)
    write_obj(tmp_path / "short.obj", performer.rest_V[:400], F[F.max(1) < 400])
    character = ch.load_character(performer_yaml(tmp_path, {0: "bad.obj"}), keyshapes)
    with pytest.raises(InputError, match=r"bad\.obj: sculpt faces differ .* face 0"):
        dr.character_sculpts(character, keyshapes)
    character = ch.load_character(performer_yaml(tmp_path, {0: "short.obj"}), keyshapes)
    with pytest.raises(InputError,
                       match=r"short\.obj: sculpt has 400 vertices, the rest mesh has 468"):
        dr.character_sculpts(character, keyshapes)


def test_error_degenerate_sculpt(tmp_path, keyshapes, performer):
    V = performer.rest_V.copy()
    a, b, c = performer.faces[10]
    V[c] = V[a]  # collapse a triangle
    write_obj(tmp_path / "flat.obj", V, performer)
    character = ch.load_character(performer_yaml(tmp_path, {0: "flat.obj"}), keyshapes)
    with pytest.raises(InputError, match=r"flat\.obj: .*degenerate"):
        dr.character_sculpts(character, keyshapes)


def test_error_missing_sculpt_for_keyshape(plain_character, keyshapes):
    folder, doc = plain_character
    shutil.copy(folder / "rest.obj", folder / "s0.obj")
    doc["sculpts"] = {0: "s0.obj"}
    with pytest.raises(InputError, match=r"character\.yaml: sculpts: no sculpt for key-shape "
                                         r"indices \[1, 2"):
        dr.character_sculpts(ch.load_character(write_yaml(folder, doc)), keyshapes)
    doc["sculpts"] = {0: "s0.obj", 1: "gone.obj"}
    with pytest.raises(InputError, match=r"the sculpt for key-shape 1 is missing: .*gone\.obj"):
        dr.character_sculpts(ch.load_character(write_yaml(folder, doc)), keyshapes)
    doc["sculpts"] = {0: "s0.obj", 99: "s0.obj"}
    with pytest.raises(InputError, match=r"key-shape indices \[99\] out of range"):
        dr.character_sculpts(ch.load_character(write_yaml(folder, doc)), keyshapes)


def test_error_fewer_sculpts_than_keyshapes(plain_character, keyshapes):
    folder, doc = plain_character
    K = keyshapes.n_keyshapes_
    doc["sculpts"] = ["rest.obj"] * (K - 1)
    with pytest.raises(InputError, match=rf"{K - 1} sculpts listed for {K} key-shapes"):
        dr.character_sculpts(ch.load_character(write_yaml(folder, doc)), keyshapes)


def test_error_no_drafting_and_no_sculpts(plain_character, keyshapes):
    folder, doc = plain_character
    with pytest.raises(InputError, match="no drafting method"):
        dr.character_sculpts(ch.load_character(write_yaml(folder, doc)), keyshapes)
