"""glTF export: round trips, the Khronos validator, sparse and quantised targets on the ICT head,
the ARKit file, the script twin, errors."""

import json
import shutil
import subprocess

import numpy as np
import pytest
import soundfile
from character_fixtures import REPO, ict, keyshapes  # noqa: F401
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.errors import InputError
from lipsync.gltf_export import (QUANTIZATION, read_glb, vertex_normals, write_arkit_glb, write_glb,
                                 write_sculpts_glb)
from lipsync.player import twin_path, write_glb_script

VALIDATOR = REPO / "scripts" / "validate_gltf.mjs"


def validate(*paths):
    """The Khronos validator's reports (node scripts/validate_gltf.mjs), one per file."""
    if shutil.which("node") is None or not (REPO / "node_modules" / "gltf-validator").is_dir():
        pytest.skip("the glTF validator is not installed (make env: npm ci)")
    out = subprocess.run(["node", str(VALIDATOR), *map(str, paths)], capture_output=True, text=True, timeout=300)
    reports = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert len(reports) == len(paths), out.stderr[-2000:]
    return reports


def _clean(report):
    issues = report["issues"]
    return issues["numErrors"] == 0 and issues["numWarnings"] == 0, [
        (m["code"], m.get("pointer"), m["message"]) for m in issues["messages"]]


@pytest.fixture
def anim():
    """A tetrahedron pair (8 vertices) with two shapes, one of which leaves half the vertices alone."""
    rest = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    rest = np.vstack([rest, rest + [3.0, 0, 0]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    faces = np.vstack([faces, faces + 4])
    lift = rest + [0, 0.5, 0]
    wide = rest.copy()
    wide[4:] *= [1.2, 1.0, 1.0]
    weights = np.random.default_rng(5).uniform(-0.2, 1.2, (11, 2))
    return {"rest": rest, "faces": faces, "shapes": {"lift": lift, "wide": wide}, "weights": weights}


@pytest.fixture
def wav(tmp_path):
    path = tmp_path / "src" / "line.wav"
    path.parent.mkdir()
    soundfile.write(path, 0.1 * np.random.default_rng(3).standard_normal(8000), 16000)
    return path


def _write(path, a, **kwargs):
    return write_glb(path, a["rest"], a["faces"], a["shapes"], a["weights"], 25.0, **kwargs)


@pytest.mark.parametrize("quantize", [True, False])
def test_round_trip(tmp_path, anim, quantize):
    path = _write(tmp_path / "line.glb", anim, quantize=quantize, meters_per_unit=0.01)
    back = read_glb(path)
    step = 0.01 * 3.5 / 32767 if quantize else 1e-7  # metres: half-extent 3.5 units in 16 bits
    assert_allclose(back["rest"], anim["rest"] * 0.01, atol=step)
    offsets = np.stack([s - anim["rest"] for s in anim["shapes"].values()]) * 0.01
    assert_allclose(back["offsets"], offsets, atol=step)
    assert_array_equal(back["faces"], anim["faces"])
    assert back["names"] == ["lift", "wide"]
    assert_allclose(back["times"], np.arange(11) / 25.0, atol=1e-7)
    assert_allclose(back["weights"], anim["weights"], atol=1e-6)  # float32, negative and > 1 kept
    assert (QUANTIZATION in back["extensions"]) == quantize
    assert back["extras"]["fps"] == 25.0 and back["extras"]["frames"] == 11


def test_sparse_targets_hold_the_moving_vertices_only(tmp_path, anim):
    gltf = read_glb(_write(tmp_path / "line.glb", anim))["gltf"]
    targets = gltf.meshes[0].primitives[0].targets
    counts = [gltf.accessors[t["POSITION"]].sparse.count for t in targets]
    assert counts == [8, 4]  # "wide" leaves the first tetrahedron alone
    assert all(gltf.accessors[t["POSITION"]].bufferView is None for t in targets)


def test_validator_clean(tmp_path, anim, wav):
    paths = [_write(tmp_path / "q.glb", anim, audio_path=wav), _write(tmp_path / "f.glb", anim, quantize=False),
             _write(tmp_path / "z.glb", anim, up_axis="Z", custom_data={"utterance": "bbaf2n", "n": [1, 2]})]
    for report in validate(*paths):
        ok, messages = _clean(report)
        assert ok, messages
        assert report["info"]["hasMorphTargets"] and report["info"]["animationCount"] == 1


def test_validator_finds_a_broken_file(tmp_path, anim):
    """The validator check can fail: a file whose animation reads past its buffer."""
    path = _write(tmp_path / "line.glb", anim, quantize=False)
    data = bytearray(path.read_bytes())
    json_len = int.from_bytes(data[12:16], "little")
    doc = json.loads(data[20:20 + json_len])
    doc["accessors"][doc["animations"][0]["samplers"][0]["output"]]["count"] *= 50
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    broken = tmp_path / "broken.glb"
    rest = bytes(data[20 + json_len:])
    body = len(text).to_bytes(4, "little") + b"JSON" + text + rest
    broken.write_bytes(bytes(data[:8]) + (12 + len(body)).to_bytes(4, "little") + body)
    (report,) = validate(broken)
    assert report["issues"]["numErrors"] > 0


def test_audio_beside_and_named(tmp_path, anim, wav):
    path = _write(tmp_path / "out" / "line.glb", anim, audio_path=wav)
    assert read_glb(path)["extras"]["audio"] == "line.wav"
    assert (tmp_path / "out" / "line.wav").read_bytes() == wav.read_bytes()
    _write(tmp_path / "out" / "line.arkit.glb", anim, audio_path=wav, audio_name="line.wav")
    assert read_glb(tmp_path / "out" / "line.arkit.glb")["extras"]["audio"] == "line.wav"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["line.arkit.glb", "line.glb", "line.wav"]


@pytest.mark.parametrize("quantize", [True, False])
def test_up_axis_z_is_rotated_to_y(tmp_path, anim, quantize):
    back = read_glb(_write(tmp_path / "line.glb", anim, up_axis="Z", quantize=quantize))
    gltf = back["gltf"]
    q = np.array(gltf.nodes[0].rotation)  # x, y, z, w: -90 degrees about X takes +Z to +Y
    x, y, z, w = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    assert_allclose(R @ [0, 0, 1], [0, 1, 0], atol=1e-12)
    # where a viewer puts the vertices: translation + rotation (scale (v)), read_glb's rest being
    # translation + scale (v)
    shift = np.array(gltf.nodes[0].translation or [0.0, 0.0, 0.0])
    world = (back["rest"] - shift) @ R.T + shift
    assert_allclose(world, anim["rest"] * 0.01 @ R.T, atol=2e-6)


def test_vertex_normals_of_a_cube_corner_point_outwards():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    N = vertex_normals(V, F)
    assert_allclose(np.linalg.norm(N, axis=1), 1.0)
    assert_allclose(N[0], -np.ones(3) / np.sqrt(3))  # the corner at the origin faces away from the body
    assert (np.einsum("vd,vd->v", N, V - V.mean(axis=0)) > 0).all()  # every normal points outwards


def test_script_twin_holds_the_same_bytes(tmp_path, anim):
    import base64

    path = _write(tmp_path / "line.glb", anim)
    twin = write_glb_script(path)
    assert twin == twin_path(path) == tmp_path / "line.glb.js"
    text = twin.read_text()
    assert text.startswith("window.lipsyncGlbLoaded(document.currentScript, \"") and text.endswith("\");\n")
    assert base64.b64decode(text.split('"')[1]) == path.read_bytes()


# --------------------------------------------------------------------------- the ICT head


@pytest.fixture(scope="module")
def ict_sculpts(ict, keyshapes, tmp_path_factory):  # noqa: F811
    """The ICT head's sculpts file as the workflow writes it (ARKit drafts of the GRID key-shapes)."""
    from lipsync.drafting import draft_sculpts
    from lipsync.sculpts import load_sculpts, save_sculpts

    drafts, weights, names = draft_sculpts(ict, keyshapes)
    path = tmp_path_factory.mktemp("ict") / "sculpts.npz"
    save_sculpts(path, ict, drafts, np.zeros(len(drafts), bool), keyshapes.neutral_index_, weights, names)
    return load_sculpts(path)


def _trajectory(K, T=75, seed=0):
    rng = np.random.default_rng(seed)
    return np.clip(rng.normal(0.1, 0.25, (T, K)), 0, None)


def test_ict_glb_small_valid_and_exact(tmp_path, ict_sculpts, wav):
    K = len(ict_sculpts["sculpts"])
    W = _trajectory(K)
    path = write_sculpts_glb(tmp_path / "line.glb", ict_sculpts, W, 25.0, audio_path=wav)
    (report,) = validate(path)
    ok, messages = _clean(report)
    assert ok, messages
    assert report["info"]["totalVertexCount"] == 26719
    back = read_glb(path)
    rest, mpu = ict_sculpts["rest"], float(ict_sculpts["meters_per_unit"])
    linear = rest + np.einsum("k,knd->nd", W[40], ict_sculpts["sculpts"] - rest)
    shown = back["rest"] + np.einsum("k,knd->nd", back["weights"][40], back["offsets"])
    # 16-bit positions on the 34 cm tall head: 5 micrometres a step, a few steps summed over K targets
    assert np.abs(shown / mpu - linear).max() < 0.002  # cm
    # sparse targets: a vertex the sculpts do not move is in no target
    still = np.all(np.abs(ict_sculpts["sculpts"] - rest).max(axis=2) < 1e-9, axis=0)
    gltf = back["gltf"]
    stored = set()
    for t in gltf.meshes[0].primitives[0].targets:
        sp = gltf.accessors[t["POSITION"]].sparse
        view = gltf.bufferViews[sp.indices.bufferView]
        stored |= set(np.frombuffer(gltf.binary_blob(), np.uint16, sp.count, view.byteOffset).tolist())
    assert not stored & set(np.flatnonzero(still).tolist())
    # smaller than a fifth of the float32 USD point cache of the same 3 s (12 bytes a point a frame)
    assert path.stat().st_size < 26719 * 12 * 75 / 5


def test_ict_arkit_glb(tmp_path, ict, ict_sculpts):  # noqa: F811
    from lipsync.drafting import load_rig
    from lipsync.weights_export import arkit_weights

    rig = load_rig(ict)
    W = _trajectory(len(ict_sculpts["sculpts"]), T=30)
    a = write_arkit_glb(tmp_path / "line.arkit.glb", ict_sculpts, rig, W, 30.0)
    (report,) = validate(tmp_path / "line.arkit.glb")
    assert _clean(report)[0], _clean(report)[1]
    back = read_glb(tmp_path / "line.arkit.glb")
    assert back["names"] == list(rig[0]) and len(back["names"]) == 29 and "jawOpen" in back["names"]
    expected = arkit_weights(W, ict_sculpts["weights"], int(ict_sculpts["neutral_index"]))
    assert_allclose(a, expected)
    assert_allclose(back["weights"], expected, atol=1e-6)
    assert back["gltf"].animations[0].name == "arkit"
    # the file shows the rig driven by those weights: rest + sum_b a_b (shape_b - rest)
    shown = back["rest"] + np.einsum("b,bnd->nd", back["weights"][10], back["offsets"])
    assert np.abs(shown / 0.01 - (ict_sculpts["rest"] + np.einsum("b,bnd->nd", expected[10], rig[1]))).max() < 0.002


# --------------------------------------------------------------------------- errors


def test_error_not_glb(tmp_path, anim):
    with pytest.raises(InputError, match="must end in .glb"):
        _write(tmp_path / "line.gltf", anim)


@pytest.mark.parametrize("change, message", [
    (lambda a: a.update(weights=a["weights"][:, :1]), r"weights must have shape \(T, 2\)"),
    (lambda a: a.update(weights=np.full((3, 2), np.nan)), "weights contain NaN"),
    (lambda a: a.update(faces=a["faces"] + 5), "faces hold vertex ids outside"),
    (lambda a: a.update(faces=a["faces"][:, :2]), r"faces must be an \(m, 3\)"),
    (lambda a: a.update(rest=a["rest"][:, :2]), r"rest_points must be finite with shape \(n, 3\)"),
    (lambda a: a.update(shapes={"lift": a["rest"][:3]}), "blendshape 'lift' must be finite"),
    (lambda a: a.update(shapes={}), "non-empty dict"),
])
def test_error_bad_arrays(tmp_path, anim, change, message):
    change(anim)
    with pytest.raises(InputError, match=message):
        _write(tmp_path / "line.glb", anim)
    assert not list(tmp_path.iterdir())


def test_error_bad_settings(tmp_path, anim, wav):
    with pytest.raises(InputError, match="fps must be positive"):
        write_glb(tmp_path / "a.glb", anim["rest"], anim["faces"], anim["shapes"], anim["weights"], 0)
    with pytest.raises(InputError, match="up_axis"):
        _write(tmp_path / "a.glb", anim, up_axis="X")
    with pytest.raises(InputError, match="custom_data may not set"):
        _write(tmp_path / "a.glb", anim, custom_data={"fps": 3})
    with pytest.raises(InputError, match="not JSON-serialisable"):
        _write(tmp_path / "a.glb", anim, custom_data={"x": object()})
    with pytest.raises(InputError, match="audio_name must be a file name"):
        _write(tmp_path / "a.glb", anim, audio_path=wav, audio_name="../x.wav")
    with pytest.raises(InputError, match="audio file not found"):
        _write(tmp_path / "a.glb", anim, audio_path=tmp_path / "none.wav")
    assert not (tmp_path / "a.glb").exists()


def test_error_rig_not_the_sculpts_rig(tmp_path, anim):
    sculpts = {"rest": anim["rest"], "faces": anim["faces"], "sculpts": np.stack(list(anim["shapes"].values())),
               "weights": np.eye(2), "weight_names": np.array(["jawOpen", "mouthClose"]), "neutral_index": 0,
               "meters_per_unit": 0.01}
    rig = (("jawOpen", "mouthFunnel"), np.zeros((2, 8, 3)))
    with pytest.raises(InputError, match="not the ones the sculpts were drafted from"):
        write_arkit_glb(tmp_path / "a.glb", sculpts, rig, anim["weights"], 25.0)


def test_error_read_not_glb(tmp_path):
    (tmp_path / "x.glb").write_text("{}")
    with pytest.raises(InputError, match="not a binary glTF"):
        read_glb(tmp_path / "x.glb")
    with pytest.raises(InputError, match="not a binary glTF"):
        write_glb_script(tmp_path / "x.glb")
    with pytest.raises(InputError, match="cannot read"):
        read_glb(tmp_path / "none.glb")
    with pytest.raises(InputError, match="cannot read"):
        write_glb_script(tmp_path / "none.glb")
    (tmp_path / "still.glb").write_bytes(_glb_without_targets())
    with pytest.raises(InputError, match="no mesh with morph targets"):
        read_glb(tmp_path / "still.glb")


def _glb_without_targets():
    import pygltflib

    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"), meshes=[pygltflib.Mesh(primitives=[
        pygltflib.Primitive(attributes=pygltflib.Attributes(POSITION=0))])])
    return b"".join(gltf.save_to_bytes())
