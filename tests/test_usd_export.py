"""USD export: round trips, metadata, audio, UsdSkel blendshapes, validation, errors."""

import os
import zipfile

import numpy as np
import pytest
import soundfile
from numpy.testing import assert_allclose, assert_array_equal

import lipsync
from lipsync.errors import InputError
from lipsync.meshes import read_polygon_mesh
from lipsync.usd_export import check_usd, read_metadata, read_points, write_animated_mesh

SUFFIXES = (".usda", ".usdc", ".usdz")
ICT_SHAPES = ("jawOpen", "mouthSmile_L", "mouthPucker")


@pytest.fixture(scope="module")
def ict(ict_dir):
    folder = ict_dir / "FaceXModel"
    rest, _, counts, indices = read_polygon_mesh(folder / "generic_neutral_mesh.obj")
    sculpts = {name: read_polygon_mesh(folder / f"{name}.obj")[0] for name in ICT_SHAPES}
    return rest, counts, indices, sculpts


def _grid(nx=4, ny=3):
    """A flat quad grid: points (n, 3), counts, indices."""
    x, y = np.meshgrid(np.arange(nx + 1.0), np.arange(ny + 1.0))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    ids = np.arange(points.shape[0]).reshape(ny + 1, nx + 1)
    quads = np.stack([ids[:-1, :-1], ids[:-1, 1:], ids[1:, 1:], ids[1:, :-1]], axis=-1)
    return points, np.full(nx * ny, 4), quads.reshape(-1)


@pytest.fixture
def anim():
    rng = np.random.default_rng(7)
    rest, counts, indices = _grid()
    shapes = {"lift": rest + [0.0, 0.0, 1.0], "wide": rest * [1.5, 1.0, 1.0]}
    shapes["wide"][:5] = rest[:5]  # a shape that leaves some vertices alone (sparse offsets)
    weights = rng.uniform(0, 1, size=(12, 2))
    offsets = np.stack([s - rest for s in shapes.values()])
    points = rest + np.einsum("tk,knd->tnd", weights, offsets)
    return dict(points=points, counts=counts, indices=indices, rest=rest, shapes=shapes,
                weights=weights)


@pytest.fixture
def wav(tmp_path):
    path = tmp_path / "src" / "line.wav"
    path.parent.mkdir()
    rng = np.random.default_rng(3)
    soundfile.write(path, 0.1 * rng.standard_normal(8000), 16000)
    return path


def _write(path, a, **kwargs):
    return write_animated_mesh(path, a["points"], a["counts"], a["indices"], 25, **kwargs)


def _write_all(path, a, audio):
    return _write(path, a, rest_points=a["rest"], blendshapes=a["shapes"], weights=a["weights"],
                  audio_path=audio, custom_data={"utterance": "bbaf2n"})


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_round_trip_points(tmp_path, anim, suffix):
    path = _write(tmp_path / f"anim{suffix}", anim)
    back = read_points(path)
    assert back.shape == anim["points"].shape
    assert_allclose(back, anim["points"], rtol=1e-7, atol=1e-6)


def test_round_trip_ict_head(tmp_path, ict):
    rest, counts, indices, sculpts = ict
    weights = np.linspace(0, 1, 4)[:, None] * [1.0, 0.5, 0.2]
    offsets = np.stack([s - rest for s in sculpts.values()])
    points = rest + np.einsum("tk,knd->tnd", weights, offsets)
    path = write_animated_mesh(tmp_path / "head.usdc", points, counts, indices, 25)
    assert_allclose(read_points(path), points.astype(np.float32), rtol=0, atol=0)
    assert check_usd(path) == []


def test_triangles_as_faces_array(tmp_path, anim):
    from pxr import Usd

    faces = np.array([[0, 1, 6], [0, 6, 5]])
    path = write_animated_mesh(tmp_path / "t.usda", anim["points"], None, faces, 24)
    stage = Usd.Stage.Open(str(path))
    mesh = stage.GetPrimAtPath("/Character/Face")
    assert list(mesh.GetAttribute("faceVertexCounts").Get()) == [3, 3]
    assert list(mesh.GetAttribute("faceVertexIndices").Get()) == [0, 1, 6, 0, 6, 5]


def test_stage_metadata_and_provenance(tmp_path, anim):
    custom = {"model_hash": "ab12", "text": "bin blue at f two now", "frames": 12,
              "hashes": {"character": "cd34"}}
    path = _write(tmp_path / "a.usda", anim, up_axis="Z", meters_per_unit=1.0, start_frame=101,
                  custom_data=custom)
    meta = read_metadata(path)
    assert meta["fps"] == meta["frames_per_second"] == 25
    assert (meta["start"], meta["end"]) == (101, 101 + 12 - 1)
    assert (meta["up_axis"], meta["meters_per_unit"]) == ("Z", 1.0)
    assert meta["default_prim"] == "/Character"
    assert meta["custom"] == {"lipsyncVersion": lipsync.__version__, **custom}
    assert meta["variants"] == [] and meta["audio"] is None


def test_one_time_sample_per_frame(tmp_path, anim):
    from pxr import Usd

    path = _write(tmp_path / "a.usdc", anim, start_frame=5)
    stage = Usd.Stage.Open(str(path))
    mesh = stage.GetPrimAtPath("/Character/Face")
    assert mesh.GetAttribute("points").GetTimeSamples() == list(range(5, 5 + 12))
    extent = mesh.GetAttribute("extent")
    assert extent.GetNumTimeSamples() == 12
    assert_allclose(np.asarray(extent.Get(9)), [anim["points"][4].min(0), anim["points"][4].max(0)],
                    rtol=1e-6)
    # topology is authored once, not per frame
    assert mesh.GetAttribute("faceVertexIndices").GetNumTimeSamples() == 0
    assert_array_equal(np.asarray(mesh.GetAttribute("faceVertexIndices").Get()), anim["indices"])


@pytest.mark.parametrize("suffix", (".usda", ".usdc"))
def test_audio_next_to_usd(tmp_path, anim, wav, suffix):
    from pxr import Usd

    out = tmp_path / "out"
    path = _write(out / f"bbaf2n{suffix}", anim, audio_path=wav, start_frame=3)
    assert read_metadata(path)["audio"] == "./bbaf2n.wav"
    copy = out / "bbaf2n.wav"
    assert copy.read_bytes() == wav.read_bytes()
    stage = Usd.Stage.Open(str(path))
    audio = stage.GetPrimAtPath("/Character/Audio")
    assert audio.GetTypeName() == "SpatialAudio"
    assert audio.GetAttribute("auralMode").Get() == "nonSpatial"
    assert audio.GetAttribute("startTime").Get() == 3
    assert os.path.samefile(audio.GetAttribute("filePath").Get().resolvedPath, copy)


def test_audio_packaged_in_usdz(tmp_path, anim, wav):
    from pxr import Usd

    path = _write(tmp_path / "line.usdz", anim, audio_path=wav)
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        assert names[0] == "line.usdc"  # the root layer comes first in a usdz
        assert zf.read("line.wav") == wav.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["line.usdz", "src"]
    stage = Usd.Stage.Open(str(path))
    audio = stage.GetPrimAtPath("/Character/Audio")
    assert audio.GetAttribute("filePath").Get().resolvedPath.endswith("line.usdz[line.wav]")


def test_usdz_transcodes_flac_to_wav(tmp_path, anim):
    flac = tmp_path / "line.flac"
    samples = np.random.default_rng(0).uniform(-0.5, 0.5, 4000)
    soundfile.write(flac, samples, 16000)
    path = _write(tmp_path / "o" / "line.usdz", anim, audio_path=flac)
    assert read_metadata(path)["audio"] == "./line.wav"
    with zipfile.ZipFile(path) as zf:
        (tmp_path / "x.wav").write_bytes(zf.read("line.wav"))
    back, rate = soundfile.read(tmp_path / "x.wav")
    assert rate == 16000
    assert_allclose(back, samples, atol=1e-4)  # 16-bit PCM
    assert check_usd(path) == []


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_blendshape_weights_time_sampled(tmp_path, anim, suffix):
    from pxr import Usd

    path = _write(tmp_path / f"a{suffix}", anim, rest_points=anim["rest"],
                  blendshapes=anim["shapes"], weights=anim["weights"], start_frame=10)
    stage = Usd.Stage.Open(str(path))
    vset = stage.GetPrimAtPath("/Character").GetVariantSets().GetVariantSet("animation")
    assert vset.GetVariantSelection() == "pointCache"
    assert not stage.GetPrimAtPath("/Character/FaceRig")  # no double deformation
    vset.SetVariantSelection("blendShapes")
    assert not stage.GetPrimAtPath("/Character/Face")
    attr = stage.GetPrimAtPath("/Character/FaceRig/Anim").GetAttribute("blendShapeWeights")
    assert attr.GetTimeSamples() == list(range(10, 22))
    got = np.stack([np.asarray(attr.Get(t)) for t in attr.GetTimeSamples()])
    assert_allclose(got, anim["weights"], rtol=1e-6)
    wide = stage.GetPrimAtPath("/Character/FaceRig/Face/wide")
    moving = np.flatnonzero(np.linalg.norm(anim["shapes"]["wide"] - anim["rest"], axis=1) > 0)
    assert 0 < len(moving) < len(anim["rest"])
    assert_array_equal(np.asarray(wide.GetAttribute("pointIndices").Get()), moving)


def _skinned_points(path, time):
    """Evaluate the blendShapes variant with UsdSkel's own queries."""
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Character").GetVariantSets().SetSelection("animation", "blendShapes")
    root = UsdSkel.Root(stage.GetPrimAtPath("/Character/FaceRig"))
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.PrimDefaultPredicate)
    (binding,) = cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
    anim = cache.GetSkelQuery(binding.GetSkeleton()).GetAnimQuery()
    (target,) = binding.GetSkinningTargets()
    weights = target.GetBlendShapeMapper().Remap(anim.ComputeBlendShapeWeights(time))
    query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(target.GetPrim()))
    sub_weights, shape_ids, sub_ids = query.ComputeSubShapeWeights(weights)
    points = target.GetPrim().GetAttribute("points").Get()
    assert query.ComputeDeformedPoints(sub_weights, shape_ids, sub_ids,
                                       query.ComputeBlendShapePointIndices(),
                                       query.ComputeSubShapePointOffsets(), points)
    return np.asarray(points)


def test_skel_blendshapes_reproduce_linear_blend_on_ict(tmp_path, ict):
    rest, counts, indices, sculpts = ict
    rng = np.random.default_rng(1)
    weights = rng.uniform(0, 1, size=(3, len(sculpts)))
    offsets = np.stack([s - rest for s in sculpts.values()])
    points = rest + np.einsum("tk,knd->tnd", weights, offsets)
    path = write_animated_mesh(tmp_path / "head.usdc", points, counts, indices, 30,
                               rest_points=rest, blendshapes=sculpts, weights=weights)
    for t in range(3):
        assert_allclose(_skinned_points(path, t), points[t], atol=1e-4)
    # sparse: a jaw shape moves only part of the head
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Character").GetVariantSets().SetSelection("animation", "blendShapes")
    jaw = stage.GetPrimAtPath("/Character/FaceRig/Face/jawOpen").GetAttribute("pointIndices").Get()
    moving = np.flatnonzero(np.abs(sculpts["jawOpen"] - rest).max(axis=1) > 0)
    assert 0 < len(jaw) < len(rest)
    assert set(jaw) <= set(moving)


def test_offsets_equal_sculpts(tmp_path, anim):
    offsets = {k: v - anim["rest"] for k, v in anim["shapes"].items()}
    a = _write(tmp_path / "a.usdc", anim, rest_points=anim["rest"], blendshapes=anim["shapes"],
               weights=anim["weights"])
    b = _write(tmp_path / "b.usdc", anim, rest_points=anim["rest"], blendshapes=offsets,
               weights=anim["weights"], blendshapes_are_offsets=True)
    assert_allclose(_skinned_points(a, 4), _skinned_points(b, 4), atol=1e-6)
    assert_allclose(_skinned_points(a, 4), anim["points"][4], atol=1e-5)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_validators_clean(tmp_path, anim, wav, suffix):
    path = _write_all(tmp_path / f"line{suffix}", anim, wav)
    assert check_usd(path) == []


def test_validators_report_missing_audio(tmp_path, anim, wav):
    path = _write_all(tmp_path / "line.usda", anim, wav)
    (tmp_path / "line.wav").unlink()
    problems = check_usd(path)
    assert any("line.wav" in p for p in problems), problems


def test_output_file_replaced_whole(tmp_path, anim):
    path = _write(tmp_path / "a.usdc", anim)
    anim["points"] = anim["points"][:3] + 1.0
    _write(path, anim)
    assert_allclose(read_points(path), anim["points"], rtol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == ["a.usdc"]


# ----------------------------------------------------------------------------- errors


def _assert_nothing_written(folder, keep=()):
    assert sorted(p.name for p in folder.iterdir() if p.name not in keep) == []


def test_error_output_folder_not_writable(tmp_path, anim):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    with pytest.raises(InputError, match="not writable") as err:
        _write(blocker / "sub" / "a.usdc", anim)
    assert err.value.path == str(blocker / "sub")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into read-only folders")
def test_error_output_folder_read_only(tmp_path, anim):
    folder = tmp_path / "ro"
    folder.mkdir(mode=0o500)
    with pytest.raises(InputError, match="not writable"):
        _write(folder / "a.usdc", anim)


def test_error_audio_unreadable(tmp_path, anim):
    bad = tmp_path / "noise.wav"
    bad.write_bytes(b"RIFF but not really a wave file" * 10)
    with pytest.raises(InputError, match="unreadable") as err:
        _write(tmp_path / "out" / "a.usdc", anim, audio_path=bad)
    assert err.value.path == str(bad)
    _assert_nothing_written(tmp_path, keep=("noise.wav",))


def test_error_audio_missing(tmp_path, anim):
    with pytest.raises(InputError, match="not found"):
        _write(tmp_path / "a.usdc", anim, audio_path=tmp_path / "missing.wav")
    _assert_nothing_written(tmp_path)


def test_error_nan_points(tmp_path, anim):
    anim["points"][7, 3, 1] = np.nan
    with pytest.raises(InputError, match=r"NaN.*frames \[7\]"):
        _write(tmp_path / "a.usdz", anim)
    _assert_nothing_written(tmp_path)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(points=a["points"][..., :2]), r"shape \(T, n, 3\)"),
        (lambda a: a.update(indices=a["indices"][:-1]), "sum to"),
        (lambda a: a.update(indices=a["indices"] + 100), "out of range"),
        (lambda a: a.update(counts=np.full(len(a["counts"]) * 2, 2)), "at least 3"),
    ],
)
def test_error_topology_and_points_shape(tmp_path, anim, change, message):
    change(anim)
    with pytest.raises(InputError, match=message):
        _write(tmp_path / "a.usdc", anim)
    _assert_nothing_written(tmp_path)


def test_error_weights_shape(tmp_path, anim):
    with pytest.raises(InputError, match=r"weights must have shape \(T, K\) = \(12, 2\)"):
        _write(tmp_path / "a.usdc", anim, rest_points=anim["rest"], blendshapes=anim["shapes"],
               weights=anim["weights"][:, :1])


def test_error_blendshape_shape(tmp_path, anim):
    anim["shapes"]["wide"] = anim["shapes"]["wide"][:-1]
    with pytest.raises(InputError, match="blendshape 'wide'"):
        _write(tmp_path / "a.usdc", anim, rest_points=anim["rest"], blendshapes=anim["shapes"],
               weights=anim["weights"])


def test_error_blendshapes_without_rest_or_weights(tmp_path, anim):
    with pytest.raises(InputError, match="rest_points"):
        _write(tmp_path / "a.usdc", anim, blendshapes=anim["shapes"], weights=anim["weights"])
    with pytest.raises(InputError, match="without weights"):
        _write(tmp_path / "a.usdc", anim, rest_points=anim["rest"], blendshapes=anim["shapes"])
    with pytest.raises(InputError, match="without blendshapes"):
        _write(tmp_path / "a.usdc", anim, weights=anim["weights"])


def test_error_bad_settings(tmp_path, anim):
    with pytest.raises(InputError, match=r"\.usda, \.usdc or \.usdz"):
        _write(tmp_path / "a.abc", anim)
    with pytest.raises(InputError, match="up_axis"):
        _write(tmp_path / "a.usdc", anim, up_axis="X")
    with pytest.raises(InputError, match="custom_data"):
        _write(tmp_path / "a.usdc", anim, custom_data={"when": object()})
    with pytest.raises(InputError, match="fps"):
        write_animated_mesh(tmp_path / "a.usdc", anim["points"], anim["counts"], anim["indices"], 0)
    _assert_nothing_written(tmp_path)


def test_skel_root_bounds_follow_the_blend(tmp_path, anim):
    from pxr import Usd

    path = _write(tmp_path / "a.usdc", anim, rest_points=anim["rest"], blendshapes=anim["shapes"],
                  weights=anim["weights"])
    stage = Usd.Stage.Open(str(path))
    stage.GetPrimAtPath("/Character").GetVariantSets().SetSelection("animation", "blendShapes")
    hint = stage.GetPrimAtPath("/Character/FaceRig").GetAttribute("extent")
    for t in (0, 6, 11):
        frame = anim["points"][t]
        assert_allclose(np.asarray(hint.Get(t)), [frame.min(0), frame.max(0)], rtol=1e-6)


def test_video_sound_track_becomes_wav(tmp_path, anim, grid_dir):
    clip = grid_dir / "video" / "bbaf2n.mpg"
    path = _write(tmp_path / "bbaf2n.usdc", anim, audio_path=clip)
    assert read_metadata(path)["audio"] == "./bbaf2n.wav"
    info = soundfile.info(tmp_path / "bbaf2n.wav")
    assert abs(info.duration - 3.0) < 0.1
    assert check_usd(path) == []
