import csv
import json

import numpy as np
import pytest
from conftest import REPO
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.errors import InputError
from lipsync.weights_export import (
    FORMAT,
    arkit_weights,
    read_weights_csv,
    read_weights_json,
    sculpt_names,
    write_arkit_csv,
    write_weights_csv,
    write_weights_json,
)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


@pytest.fixture
def traj(rng):
    return rng.uniform(0, 1, size=(40, 5))


def test_sculpt_names():
    assert sculpt_names(3) == ["keyshape_00", "keyshape_01", "keyshape_02"]


def test_csv_roundtrip(tmp_path, traj):
    path = tmp_path / "w.csv"
    names = sculpt_names(5)
    write_weights_csv(path, traj, names, fps=25, start_frame=10)
    lines = path.read_text().splitlines()
    assert lines[0] == "time,frame," + ",".join(names)
    assert len(lines) == 41
    times, frames, W, got_names = read_weights_csv(path)
    assert got_names == names
    assert_array_equal(frames, np.arange(10, 50))
    assert_allclose(times, np.arange(40) / 25, atol=1e-6)
    assert_allclose(W, traj, rtol=1e-6, atol=1e-12)


def test_csv_quotes_names(tmp_path):
    path = tmp_path / "w.csv"
    write_weights_csv(path, np.eye(2), ["a,b", 'say "hi"'], fps=30)
    with open(path, newline="") as fh:
        header = next(csv.reader(fh))
    assert header == ["time", "frame", "a,b", 'say "hi"']


def test_json_layout_and_roundtrip(tmp_path, traj):
    path = tmp_path / "w.json"
    names = [f"s{k}" for k in range(5)]
    write_weights_json(path, traj, names, fps=30.0)
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT and doc["fps"] == 30.0 and doc["names"] == names
    assert len(doc["frames"]) == 40
    f3 = doc["frames"][3]
    assert f3["frame"] == 3 and f3["time"] == pytest.approx(0.1)
    assert set(f3["weights"]) == set(names)
    assert f3["weights"]["s2"] == pytest.approx(traj[3, 2], rel=1e-6)
    W, got_names, fps, start = read_weights_json(path)
    assert got_names == names and fps == 30.0 and start == 0
    assert_allclose(W, traj, rtol=1e-6)


@pytest.mark.parametrize(
    "weights, names, fps, what",
    [
        (np.ones(5), sculpt_names(5), 25, "shape"),
        (np.ones((0, 5)), sculpt_names(5), 25, "shape"),
        (np.ones((4, 5)), sculpt_names(4), 25, "4 names for 5"),
        (np.ones((4, 2)), ["a", "a"], 25, "not unique"),
        (np.ones((4, 2)), ["a", " "], 25, "empty"),
        (np.ones((4, 2)), ["a", "time"], 25, "may not be"),
        (np.ones((4, 2)), ["a", "b"], 0, "fps"),
        (np.ones((4, 2)), ["a", "b"], float("nan"), "fps"),
    ],
)
@pytest.mark.parametrize("writer", [write_weights_csv, write_weights_json])
def test_write_errors(tmp_path, writer, weights, names, fps, what):
    path = tmp_path / "out" / "w.txt"
    with pytest.raises(InputError, match=what) as exc:
        writer(path, weights, names, fps)
    assert str(path) in str(exc.value)
    assert list(tmp_path.rglob("*")) == []


@pytest.mark.parametrize("writer", [write_weights_csv, write_weights_json])
def test_write_nan_weight(tmp_path, writer, traj):
    traj[7, 2] = np.nan
    path = tmp_path / "w.out"
    with pytest.raises(InputError, match="non-finite value .*frame 7, column 2"):
        writer(path, traj, sculpt_names(5), 25, source="utt01")
    assert not path.exists()


def test_read_csv_errors(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,f,a\n0,0,1\n")
    with pytest.raises(InputError, match="header"):
        read_weights_csv(bad)
    bad.write_text("time,frame,a\n0,0,1,2\n")
    with pytest.raises(InputError, match="line 2 has 4 fields"):
        read_weights_csv(bad)
    bad.write_text("time,frame,a\n0,0,x\n")
    with pytest.raises(InputError, match="not a number"):
        read_weights_csv(bad)


def test_read_json_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(InputError, match="not JSON"):
        read_weights_json(bad)
    bad.write_text('{"format": "other"}')
    with pytest.raises(InputError, match="not a lipsync.weights"):
        read_weights_json(bad)
    bad.write_text(json.dumps({"format": FORMAT, "names": ["a", "b"], "fps": 25, "start_frame": 0,
                               "frames": [{"weights": {"a": 1.0}}]}))
    with pytest.raises(InputError, match="lacks the weight 'b'"):
        read_weights_json(bad)


# --------------------------------------------------------------------------- ARKit


@pytest.fixture
def drafts(rng):
    A = rng.uniform(0, 0.6, size=(6, 9))
    A[2] = 0.0  # the neutral key-shape's draft is the rest mesh, as arkit drafting makes it
    return A


@pytest.mark.parametrize("neutral_index", [None, 2, 4])
def test_arkit_one_hot_gives_draft_weights_exactly(drafts, neutral_index):
    W = np.eye(6)[[3, 0, 5, 5, 2, 1, 4]]
    a = arkit_weights(W, drafts, neutral_index)
    assert a.shape == (7, 9)
    assert_array_equal(a, drafts[[3, 0, 5, 5, 2, 1, 4]])


def test_arkit_formula_and_linearity(rng, drafts):
    W = rng.dirichlet(np.ones(6), size=30) * rng.uniform(0.5, 1.2, size=(30, 1))
    n = 4
    expected = drafts[n] + (W[:, :, None] * (drafts[None] - drafts[n])).sum(1)
    a = arkit_weights(W, drafts, neutral_index=n)
    assert_allclose(a, np.clip(expected, 0, 1), atol=1e-12)
    # with a zero neutral draft, the neutral base and the rest base are the same map
    assert_allclose(arkit_weights(W, drafts, 2), arkit_weights(W, drafts, None), atol=1e-12)
    assert_allclose(arkit_weights(W, drafts, None), np.clip(W @ drafts, 0, 1), atol=1e-12)


def test_arkit_reproduces_linear_blend_of_drafts(rng, drafts):
    """Driving the rig with a_t gives the same mesh as blending the drafts with w_t."""
    n_vertices = 50
    rest = rng.normal(size=(n_vertices, 3))
    deltas = rng.normal(scale=0.1, size=(9, n_vertices, 3))
    draft_meshes = rest + np.einsum("kb,bvc->kvc", drafts, deltas)
    W = rng.dirichlet(np.ones(6), size=12) * 0.8
    n = 2
    blend = draft_meshes[n] + np.einsum("tk,kvc->tvc", W, draft_meshes - draft_meshes[n])
    a = arkit_weights(W, drafts, n)
    assert a.max() <= 1  # no clipping in this example, so the rig must match exactly
    rig = rest + np.einsum("tb,bvc->tvc", a, deltas)
    assert_allclose(rig, blend, atol=1e-12)


def test_arkit_clips_to_unit_range(drafts):
    W = np.array([[3.0, 0, 0, 0, 0, 0], [0, -2.0, 0, 0, 0, 0]])
    a = arkit_weights(W, drafts)
    assert a.min() >= 0 and a.max() <= 1
    assert_allclose(a[0], np.clip(3 * drafts[0], 0, 1))
    assert_array_equal(a[1], 0.0)


@pytest.mark.parametrize(
    "W, A, n, what",
    [
        (np.ones((4, 5)), np.ones((6, 9)), None, "5 key-shape weights per frame but draft weights for 6"),
        (np.ones(6), np.ones((6, 9)), None, r"\(T, K\)"),
        (np.ones((4, 6)), np.ones(6), None, r"\(K, B\)"),
        (np.ones((4, 6)), np.ones((6, 9)), 6, "neutral_index 6 outside"),
        (np.ones((4, 6)), np.ones((6, 9)), -1, "neutral_index -1 outside"),
    ],
)
def test_arkit_shape_errors(W, A, n, what):
    with pytest.raises(InputError, match=what) as exc:
        arkit_weights(W, A, n, source="utt07")
    assert "utt07" in str(exc.value)


def test_arkit_nan_errors(drafts):
    W = np.full((3, 6), 1 / 6)
    W[1, 1] = np.nan
    with pytest.raises(InputError, match="key-shape weights hold a non-finite"):
        arkit_weights(W, drafts)
    A = drafts.copy()
    A[0, 0] = np.inf
    with pytest.raises(InputError, match="draft weights hold a non-finite"):
        arkit_weights(np.full((3, 6), 1 / 6), A)


def test_write_arkit_csv(tmp_path, rng, drafts):
    names = [f"mouth{b}" for b in range(9)]
    W = rng.dirichlet(np.ones(6), size=20)
    path = tmp_path / "arkit.csv"
    a = write_arkit_csv(path, W, drafts, names, fps=25, neutral_index=2)
    times, frames, got, got_names = read_weights_csv(path)
    assert got_names == names
    assert_allclose(got, a, rtol=1e-6, atol=1e-9)
    assert_allclose(a, arkit_weights(W, drafts, 2))


def test_write_arkit_csv_errors_leave_nothing(tmp_path, drafts):
    path = tmp_path / "arkit.csv"
    with pytest.raises(InputError, match="8 names for 9"):
        write_arkit_csv(path, np.eye(6), drafts, [f"n{b}" for b in range(8)], fps=25)
    with pytest.raises(InputError, match="draft weights for 6"):
        write_arkit_csv(path, np.ones((2, 5)), drafts, [f"n{b}" for b in range(9)], fps=25)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- Live Link Face CSV


def test_live_link_face_csv_layout(tmp_path):
    from lipsync.weights_export import (LIVE_LINK_FACE_COLUMNS, read_live_link_face_csv,
                                        write_live_link_face_csv)

    names = ["jawOpen", "mouthSmile_L", "mouthSmile_R", "mouthLeft", "cheekPuff_L", "cheekPuff_R"]
    A = np.random.default_rng(2).uniform(0, 1, (65, len(names)))
    path = tmp_path / "line.livelinkface.csv"
    written = write_live_link_face_csv(path, A, names, 30)
    header = path.read_text().splitlines()[0].split(",")
    assert header[:2] == ["Timecode", "BlendShapeCount"] and len(header) == 63 and header[-1] == "RightEyeRoll"
    timecodes, values, columns = read_live_link_face_csv(path)
    assert columns == list(LIVE_LINK_FACE_COLUMNS) and values.shape == (65, 61)
    assert timecodes[0] == (0, 0) and timecodes[29] == (0, 29) and timecodes[30] == (1, 0) and timecodes[64] == (2, 4)
    assert path.read_text().splitlines()[31].startswith("00:00:01:00.000,61,")
    col = {c: k for k, c in enumerate(columns)}
    assert_allclose(values[:, col["JawOpen"]], A[:, 0], rtol=1e-6)
    assert_allclose(values[:, col["MouthSmileRight"]], A[:, 2], rtol=1e-6)
    assert_allclose(values[:, col["MouthLeft"]], A[:, 3], rtol=1e-6)
    assert_allclose(values[:, col["CheekPuff"]], (A[:, 4] + A[:, 5]) / 2, rtol=1e-6)  # one cheek puff in ARKit
    assert_allclose(values[:, col["EyeBlinkLeft"]], 0)
    assert_allclose(written, values, rtol=1e-6)


def test_live_link_face_names_of_the_ict_rig():
    import yaml

    from lipsync.weights_export import live_link_face_name

    doc = yaml.safe_load((REPO / "characters" / "ict_facekit" / "character.yaml").read_text())
    columns = [live_link_face_name(n) for n in doc["drafting"]["names"]]
    assert None not in columns and len(set(columns)) == 28  # the two cheek puffs share one


def test_error_live_link_face_csv(tmp_path):
    from lipsync.weights_export import read_live_link_face_csv, write_live_link_face_csv

    with pytest.raises(InputError, match="no Live Link Face column for the blendshapes \\['smirk'\\]"):
        write_live_link_face_csv(tmp_path / "a.csv", np.ones((3, 2)), ["jawOpen", "smirk"], 30)
    with pytest.raises(InputError, match="not a whole number"):
        write_live_link_face_csv(tmp_path / "a.csv", np.ones((3, 1)), ["jawOpen"], 29.97)
    assert not (tmp_path / "a.csv").exists()
    (tmp_path / "b.csv").write_text("time,frame,jawOpen\n0,0,1\n")
    with pytest.raises(InputError, match="not a Live Link Face CSV"):
        read_live_link_face_csv(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("Timecode,BlendShapeCount,JawOpen\n00:00:00:00.000,61,0.5\n0.033,61,0.5\n")
    with pytest.raises(InputError, match="line 3 is not a Live Link Face row"):
        read_live_link_face_csv(tmp_path / "c.csv")
    (tmp_path / "d.csv").write_text("Timecode,BlendShapeCount,JawOpen\n00:00:00:00.000,61,0.5,0.1\n")
    with pytest.raises(InputError, match="line 2 has 4 fields, the header 3"):
        read_live_link_face_csv(tmp_path / "d.csv")
