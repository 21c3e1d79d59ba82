"""The sculpts file, control targets, and the artist's sculpt request folder and sheet."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from character_fixtures import ict, ict_drafts, keyshapes, performer  # noqa: F401
from lipsync import sculpt_request as sr
from lipsync import sculpts as sc
from lipsync.characters import read_sculpt
from lipsync.drafting import draft_sculpts
from lipsync.errors import InputError


# --------------------------------------------------------------------------- control targets
def test_control_targets():
    rng = np.random.default_rng(1)
    K, n, T = 5, 40, 7
    sculpts = rng.normal(size=(K, n, 3))
    ids = np.array([3, 7, 11])
    W = rng.uniform(0, 1, size=(T, K))
    plain = sc.control_targets(W, sculpts, ids)
    assert_allclose(plain, np.einsum("tk,kcd->tcd", W, sculpts[:, ids]))
    affine = sc.control_targets(W, sculpts, ids, neutral_index=2)
    # shortfall from one goes to the neutral sculpt
    W2 = W.copy()
    W2[:, 2] += 1 - W.sum(1)
    assert_allclose(affine, np.einsum("tk,kcd->tcd", W2, sculpts[:, ids]))
    # zero weights give the neutral face; weights summing to one agree with the plain sum
    assert_allclose(sc.control_targets(np.zeros((1, K)), sculpts, ids, 2)[0], sculpts[2, ids])
    Wn = W / W.sum(1, keepdims=True)
    assert_allclose(sc.control_targets(Wn, sculpts, ids, 2), sc.control_targets(Wn, sculpts, ids))
    # translation of the model moves the targets with it (affine), unlike the plain sum
    shift = np.array([0.0, 0.0, 10.0])
    assert_allclose(sc.control_targets(W, sculpts + shift, ids, 2), affine + shift)


# --------------------------------------------------------------------------- sculpts file
def test_save_load_sculpts(tmp_path, keyshapes, performer):
    drafts, _, _ = draft_sculpts(performer, keyshapes)
    refined = np.zeros(len(drafts), dtype=bool)
    sc.save_sculpts(tmp_path / "s.npz", performer, drafts, refined, keyshapes.neutral_index_)
    back = sc.load_sculpts(tmp_path / "s.npz")
    assert_array_equal(back["sculpts"], drafts)
    assert_array_equal(back["controls"], performer.controls)
    assert int(back["neutral_index"]) == keyshapes.neutral_index_
    with pytest.raises(InputError, match="not a readable sculpts file"):
        sc.load_sculpts(tmp_path / "nope.npz")


# --------------------------------------------------------------------------- sculpt request
def test_sculpt_request_folder(tmp_path, ict, keyshapes, ict_drafts):
    drafts, weights, names = ict_drafts
    sheet = tmp_path / "sheet.png"
    sheet.write_bytes(b"\x89PNG placeholder")
    folder = sr.write_sculpt_request(tmp_path / "request", ict, keyshapes, drafts[:2],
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
    V = read_sculpt(folder / "keyshape_01.obj", ict)
    assert_allclose(V, drafts[1], atol=1e-5)


def test_sculpt_sheet(tmp_path, keyshapes, performer):
    import cv2

    from lipsync.render import GLUnavailableError

    drafts, _, _ = draft_sculpts(performer, keyshapes)
    try:
        sr.sculpt_sheet(tmp_path / "sheet.png", keyshapes, drafts, performer.faces,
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


def _manifest(tmp_path, n_rows=1, kind="sculpts"):
    from lipsync.batches import write_manifest

    files = []
    for k in range(n_rows):
        files.append(tmp_path / f"c{k}.npz")
        files[-1].write_bytes(bytes([k]))
    write_manifest(tmp_path / "sculpts.tsv", [f"c{k}" for k in range(n_rows)], {kind: files})
    return tmp_path / "sculpts.tsv", files


def test_sculpts_path_reads_the_one_row(tmp_path):
    manifest, files = _manifest(tmp_path)
    assert sc.sculpts_path(manifest) == str(files[0])


def test_sculpts_path_needs_one_row(tmp_path):
    manifest, _ = _manifest(tmp_path, n_rows=2)
    with pytest.raises(InputError, match=r"sculpts\.tsv: a sculpt manifest lists one character's sculpts, "
                                         r"this one 2 rows"):
        sc.sculpts_path(manifest)


def test_sculpts_path_needs_the_sculpts_column(tmp_path):
    manifest, _ = _manifest(tmp_path, kind="usd")
    with pytest.raises(InputError, match=r"no 'sculpts' column \(it lists usd\)"):
        sc.sculpts_path(manifest)
