"""Characters: YAML loading and errors, performer topology, ARKit drafting, sculpt requests."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose, assert_array_equal

from lipsync import characters as ch
from lipsync.errors import InputError

REPO = Path(__file__).resolve().parents[1]
ICT_YAML = REPO / "characters" / "ict_facekit" / "character.yaml"
# Real GRID s1 clips; bwbg8n holds a wide jaw-open frame (1.9 cm inner-lip opening). With
# only narrow openings the widest can come from a raised upper lip rather than the jaw
# (bbas3a: 1.1 cm, chin 0.1 cm lower than neutral), and jawOpen rightly stays small there.
CLIPS = ("bbaf2n", "bgat8n", "bwbg8n")


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def keyshapes(grid_dir):
    """Key-shapes of the first real GRID s1 clips (tracked here, a few seconds)."""
    from lipsync.keyshapes import KeyShapes
    from lipsync.tracking import track_video

    frames = {clip: track_video(grid_dir / "video" / f"{clip}.mpg") for clip in CLIPS}
    return KeyShapes(features="landmarks").fit(frames)


@pytest.fixture(scope="session")
def performer(keyshapes):
    return ch.performer_character(keyshapes)


@pytest.fixture(scope="session")
def ict(ict_dir):
    return ch.load_character(ICT_YAML)


@pytest.fixture(scope="session")
def ict_drafts(ict, keyshapes):
    return ch.draft_sculpts(ict, keyshapes)


@pytest.fixture()
def plain_character(tmp_path, performer):
    """A character folder with a rest mesh file and no drafting (the performer's face)."""
    rest = tmp_path / "rest.obj"
    ch.write_obj(rest, performer.rest_V, performer)
    doc = {"name": "face", "rest_mesh": "rest.obj", "meters_per_unit": 0.01,
           "anchors": performer.anchors.tolist(), "controls": performer.controls.tolist()}
    return tmp_path, doc


def _write_yaml(folder, doc):
    path = Path(folder) / "character.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- performer
def test_mediapipe_triangles_form_a_manifold_face():
    F = ch.mediapipe_triangles()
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
    F = ch.mediapipe_triangles()
    V = rng.normal(size=(468, 3))
    F2, S = ch.midpoint_subdivision(F, 468, steps=2)
    assert F2.shape == (852 * 16, 3)
    X = S @ V
    assert_allclose(X[:468], V)
    F1, S1 = ch.midpoint_subdivision(F, 468, steps=1)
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


def test_performer_reproduces_every_keyshape(keyshapes, performer):
    drafts, weights, names = ch.draft_sculpts(performer, keyshapes)
    expected = keyshapes.canonical_[:, :468] @ ch.PERFORMER_AXES.T
    assert_array_equal(drafts, expected)
    assert weights is None and names == []
    assert_array_equal(performer.rest_V, expected[keyshapes.neutral_index_])
    sculpts, refined = ch.character_sculpts(performer, keyshapes)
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
    drafts, _, _ = ch.draft_sculpts(p, keyshapes)
    assert_allclose(drafts[:, :468], keyshapes.canonical_[:, :468] @ ch.PERFORMER_AXES.T)
    assert p.controls.max() < 468 and p.anchors.max() < 468


def test_performer_yaml_and_builtin_name(tmp_path, keyshapes, performer):
    path = _write_yaml(tmp_path, {"name": "actor", "drafting": {"method": "performer"}})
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


def test_ict_drafts(ict, keyshapes, ict_drafts):
    drafts, weights, names = ict_drafts
    K = keyshapes.n_keyshapes_
    assert weights.shape == (K, 29) and drafts.shape == (K, 26719, 3)
    assert weights.min() >= 0 and weights.max() <= 1
    _, deltas = ch.load_rig(ict)
    assert_allclose(drafts, ict.rest_V + np.einsum("kb,bnd->knd", weights, deltas))
    assert_allclose(weights[keyshapes.neutral_index_], 0, atol=1e-6)
    from scipy.stats import spearmanr

    # jawOpen follows the mouth opening; the widest-open key-shape is among the two most
    # jaw-open ones (on these clips the widest opening has its lips apart more than the
    # key-shape with the largest chin drop; with 40 clips, K = 109, the widest opening also
    # gets the largest jawOpen)
    jaw = weights[:, names.index("jawOpen")]
    widest = np.argmax(keyshapes.mouth_opening_)
    assert (jaw > jaw[widest]).sum() <= 1
    assert spearmanr(jaw, keyshapes.mouth_opening_)[0] > 0.6


def test_ict_drafting_recovers_a_pure_jaw_opening(ict, keyshapes):
    """Key-shapes made of the rig's own jawOpen, carried into the canonical frame."""
    from lipsync import landmarks as lm
    from lipsync.keyshapes import KeyShapes

    names, deltas = ch.load_rig(ict)
    fit = np.asarray(ict.drafting["fit_points"])
    align = np.asarray(ch.ALIGN_POINTS)
    neutral = keyshapes.canonical_[keyshapes.neutral_index_].astype(float)
    ibug = ch._performer_points(neutral)[lm.MEDIAPIPE_TO_IBUG68]
    s, R, _ = ch._similarity(ibug[align], ict.rest_V[ict.landmarks[align]])
    jaw_canonical = (deltas[names.index("jawOpen")][ict.landmarks[fit]] @ R / s) @ ch.PERFORMER_AXES
    amounts = np.array([0.0, 0.6, 0.2, 0.9, 0.4])
    synthetic = KeyShapes()
    synthetic.canonical_ = np.repeat(neutral[None], len(amounts), axis=0)
    synthetic.canonical_[:, lm.MEDIAPIPE_TO_IBUG68[fit]] += amounts[:, None, None] * jaw_canonical
    synthetic.neutral_index_ = 0
    weights, residual = ch.arkit_weights(ict, synthetic)
    assert_allclose(weights[:, names.index("jawOpen")], amounts, atol=0.02)
    others = np.delete(weights, names.index("jawOpen"), axis=1)
    assert others.max() < 0.05


# --------------------------------------------------------------------------- refined sculpts
def test_refined_sculpt_replaces_draft(tmp_path, keyshapes, performer):
    drafts, _, _ = ch.draft_sculpts(performer, keyshapes)
    k = (keyshapes.neutral_index_ + 1) % keyshapes.n_keyshapes_
    refined = drafts[k].copy()
    refined[performer.controls] += [0.0, -0.3, 0.1]  # the artist drops the lips
    ch.write_obj(tmp_path / "refined" / f"keyshape_{k:02d}.obj", refined, performer)
    path = _write_yaml(tmp_path, {"name": "actor", "drafting": {"method": "performer"},
                                  "sculpts": {k: f"refined/keyshape_{k:02d}.obj"}})
    character = ch.load_character(path, keyshapes)
    sculpts, is_refined = ch.character_sculpts(character, keyshapes)
    assert_allclose(sculpts[k], refined, atol=1e-5)  # OBJ keeps 6 decimals
    others = np.arange(len(drafts)) != k
    assert_array_equal(sculpts[others], drafts[others])
    assert is_refined.tolist() == [i == k for i in range(len(drafts))]
    # a template naming only existing files behaves the same
    path = _write_yaml(tmp_path, {"name": "actor", "drafting": {"method": "performer"},
                                  "sculpts": "refined/keyshape_{index:02d}.obj"})
    sculpts2, refined2 = ch.character_sculpts(ch.load_character(path, keyshapes), keyshapes)
    assert_array_equal(sculpts2, sculpts) and refined2[k] and refined2.sum() == 1


def test_all_sculpts_given_without_drafting(plain_character, keyshapes):
    folder, doc = plain_character
    canon = keyshapes.canonical_[:, :468] @ ch.PERFORMER_AXES.T
    character = ch.load_character(_write_yaml(folder, doc))
    for k, V in enumerate(canon):
        ch.write_obj(folder / f"s{k}.obj", V, character)
    doc["sculpts"] = [f"s{k}.obj" for k in range(len(canon))]
    sculpts, refined = ch.character_sculpts(ch.load_character(_write_yaml(folder, doc)),
                                            keyshapes)
    assert refined.all()
    assert_allclose(sculpts, canon, atol=1e-5)


def test_sculpt_request_folder(tmp_path, ict, keyshapes, ict_drafts):
    drafts, weights, names = ict_drafts
    sheet = tmp_path / "sheet.png"
    sheet.write_bytes(b"\x89PNG placeholder")
    folder = ch.write_sculpt_request(tmp_path / "request", ict, keyshapes, drafts[:2],
                                     weights[:2], names, contact_sheet_png=sheet,
                                     sculpt_sheet_png=sheet)
    assert sorted(p.name for p in folder.iterdir()) == [
        "README.md", "character_sculpts.yaml", "contact_sheet.png", "keyshape_00.obj",
        "keyshape_01.obj", "sculpt_sheet.png", "weights.tsv"]
    assert (folder / "contact_sheet.png").read_bytes() == sheet.read_bytes()
    assert "vertex order" in (folder / "README.md").read_text()
    rows = (folder / "weights.tsv").read_text().splitlines()
    assert rows[0].split("\t") == ["keyshape", *names]
    assert_allclose([float(x) for x in rows[2].split("\t")[1:]], weights[1], atol=1e-4)
    # the draft reads back with the rest mesh's quads and UVs
    text = (folder / "keyshape_01.obj").read_text()
    assert text.count("\nvt ") == ict.rest_mesh_path.read_text().count("\nvt ")
    V = ch.read_sculpt(folder / "keyshape_01.obj", ict)
    assert_allclose(V, drafts[1], atol=1e-5)


# --------------------------------------------------------------------------- errors
def _performer_yaml(folder, sculpts):
    return _write_yaml(folder, {"name": "actor", "drafting": {"method": "performer"},
                                "sculpts": sculpts})


def test_error_sculpt_with_wrong_topology(tmp_path, keyshapes, performer):
    from lipsync.meshes import write_obj

    F = performer.faces.copy()
    F[0] = F[0, [0, 2, 1]]  # one flipped triangle: not the rest mesh's faces
    write_obj(tmp_path / "bad.obj", performer.rest_V, F)
    write_obj(tmp_path / "short.obj", performer.rest_V[:400], F[F.max(1) < 400])
    character = ch.load_character(_performer_yaml(tmp_path, {0: "bad.obj"}), keyshapes)
    with pytest.raises(InputError, match=r"bad\.obj: sculpt faces differ .* face 0"):
        ch.character_sculpts(character, keyshapes)
    character = ch.load_character(_performer_yaml(tmp_path, {0: "short.obj"}), keyshapes)
    with pytest.raises(InputError,
                       match=r"short\.obj: sculpt has 400 vertices, the rest mesh has 468"):
        ch.character_sculpts(character, keyshapes)


def test_error_degenerate_sculpt(tmp_path, keyshapes, performer):
    V = performer.rest_V.copy()
    a, b, c = performer.faces[10]
    V[c] = V[a]  # collapse a triangle
    ch.write_obj(tmp_path / "flat.obj", V, performer)
    character = ch.load_character(_performer_yaml(tmp_path, {0: "flat.obj"}), keyshapes)
    with pytest.raises(InputError, match=r"flat\.obj: .*degenerate"):
        ch.character_sculpts(character, keyshapes)


def test_error_missing_sculpt_for_keyshape(plain_character, keyshapes):
    folder, doc = plain_character
    shutil.copy(folder / "rest.obj", folder / "s0.obj")
    doc["sculpts"] = {0: "s0.obj"}
    with pytest.raises(InputError, match=r"character\.yaml: sculpts: no sculpt for key-shape "
                                         r"indices \[1, 2"):
        ch.character_sculpts(ch.load_character(_write_yaml(folder, doc)), keyshapes)
    doc["sculpts"] = {0: "s0.obj", 1: "gone.obj"}
    with pytest.raises(InputError, match=r"the sculpt for key-shape 1 is missing: .*gone\.obj"):
        ch.character_sculpts(ch.load_character(_write_yaml(folder, doc)), keyshapes)
    doc["sculpts"] = {0: "s0.obj", 99: "s0.obj"}
    with pytest.raises(InputError, match=r"key-shape indices \[99\] out of range"):
        ch.character_sculpts(ch.load_character(_write_yaml(folder, doc)), keyshapes)


def test_error_fewer_sculpts_than_keyshapes(plain_character, keyshapes):
    folder, doc = plain_character
    K = keyshapes.n_keyshapes_
    doc["sculpts"] = ["rest.obj"] * (K - 1)
    with pytest.raises(InputError, match=rf"{K - 1} sculpts listed for {K} key-shapes"):
        ch.character_sculpts(ch.load_character(_write_yaml(folder, doc)), keyshapes)


def test_error_no_drafting_and_no_sculpts(plain_character, keyshapes):
    folder, doc = plain_character
    with pytest.raises(InputError, match="no drafting method"):
        ch.character_sculpts(ch.load_character(_write_yaml(folder, doc)), keyshapes)


def test_error_control_ids_out_of_range(plain_character):
    folder, doc = plain_character
    doc["controls"] = [0, 1, 468]
    with pytest.raises(InputError, match=r"character\.yaml: controls: vertex ids out of range "
                                         r"\(mesh has 468 vertices\): \[468\]"):
        ch.load_character(_write_yaml(folder, doc))


def test_error_anchor_is_control(plain_character):
    folder, doc = plain_character
    doc["anchors"] = doc["anchors"] + [doc["controls"][0]]
    with pytest.raises(InputError, match="both anchors and controls"):
        ch.load_character(_write_yaml(folder, doc))


@pytest.mark.parametrize("change, key", [
    ({"meters_per_unit": "cm"}, "meters_per_unit"),
    ({"colour": "red"}, "colour"),
    ({"landmarks": list(range(68)), "drafting": {"method": "arkit", "names": ["jawOpen"]}},
     "folder"),
    ({"controls": {"ibug68": [70]}}, "controls"),
    ({"sculpts": {"first": "a.obj"}}, "sculpts"),
])
def test_error_schema(plain_character, change, key):
    folder, doc = plain_character
    doc.update(change)
    with pytest.raises(InputError,
                       match=rf"character\.yaml: character file breaks its schema.*{key}"):
        ch.load_character(_write_yaml(folder, doc))


def test_error_schema_missing_key(plain_character):
    folder, doc = plain_character
    del doc["anchors"]
    with pytest.raises(InputError, match="'anchors' is a required property"):
        ch.load_character(_write_yaml(folder, doc))


def test_error_lipsync_data_unset(plain_character, monkeypatch):
    folder, doc = plain_character
    monkeypatch.delenv("LIPSYNC_DATA", raising=False)
    doc["rest_mesh"] = "${LIPSYNC_DATA}/rest.obj"
    with pytest.raises(InputError,
                       match="set the LIPSYNC_DATA environment variable or a data_root"):
        ch.load_character(_write_yaml(folder, doc))
    doc["data_root"] = "."
    assert ch.load_character(_write_yaml(folder, doc)).n_vertices == 468
    monkeypatch.setenv("LIPSYNC_DATA", str(folder))
    doc["data_root"] = "/nonexistent"
    assert ch.load_character(_write_yaml(folder, doc)).n_vertices == 468


def test_error_missing_files(tmp_path, plain_character):
    with pytest.raises(InputError, match="character file not found"):
        ch.load_character(tmp_path / "nope.yaml")
    folder, doc = plain_character
    doc["rest_mesh"] = "missing.obj"
    with pytest.raises(InputError, match=r"rest_mesh not found: .*missing\.obj"):
        ch.load_character(_write_yaml(folder, doc))


def test_error_performer_needs_keyshapes(tmp_path):
    with pytest.raises(InputError, match="needs the key-shapes"):
        ch.load_character("performer")


# --------------------------------------------------------------------------- control targets
def test_control_targets():
    rng = np.random.default_rng(1)
    K, n, T = 5, 40, 7
    sculpts = rng.normal(size=(K, n, 3))
    ids = np.array([3, 7, 11])
    W = rng.uniform(0, 1, size=(T, K))
    plain = ch.control_targets(W, sculpts, ids)
    assert_allclose(plain, np.einsum("tk,kcd->tcd", W, sculpts[:, ids]))
    affine = ch.control_targets(W, sculpts, ids, neutral_index=2)
    # shortfall from one goes to the neutral sculpt
    W2 = W.copy()
    W2[:, 2] += 1 - W.sum(1)
    assert_allclose(affine, np.einsum("tk,kcd->tcd", W2, sculpts[:, ids]))
    # zero weights give the neutral face; weights summing to one agree with the plain sum
    assert_allclose(ch.control_targets(np.zeros((1, K)), sculpts, ids, 2)[0], sculpts[2, ids])
    Wn = W / W.sum(1, keepdims=True)
    assert_allclose(ch.control_targets(Wn, sculpts, ids, 2), ch.control_targets(Wn, sculpts, ids))
    # translation of the model moves the targets with it (affine), unlike the plain sum
    shift = np.array([0.0, 0.0, 10.0])
    assert_allclose(ch.control_targets(W, sculpts + shift, ids, 2), affine + shift)


# --------------------------------------------------------------------------- outputs
def test_save_load_sculpts(tmp_path, keyshapes, performer):
    drafts, _, _ = ch.draft_sculpts(performer, keyshapes)
    refined = np.zeros(len(drafts), dtype=bool)
    ch.save_sculpts(tmp_path / "s.npz", performer, drafts, refined, keyshapes.neutral_index_)
    back = ch.load_sculpts(tmp_path / "s.npz")
    assert_array_equal(back["sculpts"], drafts)
    assert_array_equal(back["controls"], performer.controls)
    assert int(back["neutral_index"]) == keyshapes.neutral_index_
    with pytest.raises(InputError, match="not a readable sculpts file"):
        ch.load_sculpts(tmp_path / "nope.npz")


def test_sculpt_sheet(tmp_path, keyshapes, performer):
    import cv2

    from lipsync.render import GLUnavailableError

    drafts, _, _ = ch.draft_sculpts(performer, keyshapes)
    try:
        ch.sculpt_sheet(tmp_path / "sheet.png", keyshapes, drafts, performer.faces,
                        vertex_ids=performer.controls, columns=4, cell=(96, 128))
    except GLUnavailableError as exc:
        pytest.skip(f"no OpenGL: {exc}")
    image = cv2.imread(str(tmp_path / "sheet.png"))
    K = keyshapes.n_keyshapes_
    assert image.shape == (int(np.ceil(K / 4)) * (96 + 22), 4 * 2 * 128, 3)
    # render panels of the most open and the neutral key-shape differ
    def panel(k):
        r, c = divmod(k, 4)
        return image[r * 118 + 22:(r + 1) * 118, c * 256 + 128:(c + 1) * 256].astype(float)

    open_k = int(np.argmax(keyshapes.mouth_opening_))
    assert np.abs(panel(open_k) - panel(keyshapes.neutral_index_)).mean() > 1.0
