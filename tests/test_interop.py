"""The expectations `make interop` checks in Blender (lipsync.interop), on the fixture run."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pipeline_fixture import CHARACTER, pipeline_run  # noqa: F401

from lipsync.errors import InputError
from lipsync.interop import expectations, main, to_blender


def test_to_blender_turns_y_up_into_z_up():
    assert_allclose(to_blender([[1.0, 2.0, 3.0]], 0.01), [[0.01, -0.03, 0.02]])


def test_expectations_of_a_line(tmp_path, pipeline_run):  # noqa: F811
    from pxr import Usd

    from lipsync.usd_export import read_points

    exp = expectations(pipeline_run.results, CHARACTER, "grid_bbaf2n", tmp_path)
    assert exp["frames"] == exp["end"] - exp["start"] + 1 == 90 and exp["vertices"] == 468
    assert exp["shape_keys"] == [f"keyshape_{k:02d}" for k in range(len(exp["shape_keys"]))]
    a, b = np.array(exp["point_cache"]), np.array(exp["linear_blend"])
    assert a.shape == b.shape == (2, 64, 3)
    # the mouth moves between the two frames, in the point cache and in the linear blend alike
    moved = np.linalg.norm(a[1] - a[0], axis=1)
    assert moved.min() > 1e-3 and np.linalg.norm(b[1] - b[0], axis=1).mean() > 0.5 * moved.mean()
    points = read_points(pipeline_run.results / "usd" / CHARACTER / "grid_bbaf2n.usdc")
    assert_allclose(a, to_blender(points[[exp["frame_a"], exp["frame_b"]]][:, exp["mouth"]], 0.01), atol=1e-7)
    # the selector layer shows the blendShapes variant of the same file, with its time range
    stage = Usd.Stage.Open(exp["usd_blendshapes"])
    assert stage.GetPrimAtPath("/Character").GetVariantSets().GetVariantSelection("animation") == "blendShapes"
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (exp["start"], exp["end"])
    assert stage.GetPrimAtPath("/Character/FaceRig/Face").IsValid()
    assert "arkit_glb" not in exp  # not an ARKit character


def test_main_picks_the_first_line(tmp_path, pipeline_run, capsys):  # noqa: F811
    main([str(pipeline_run.results), "-o", str(tmp_path / "expect.json")])
    doc = json.loads((tmp_path / "expect.json").read_text())
    assert (doc["character"], doc["utterance"]) == (CHARACTER, "grid_bbaf2n")  # first by name
    assert "90 frames, 468 vertices" in capsys.readouterr().out


def test_error_no_run(tmp_path):
    with pytest.raises(InputError, match="no USD files: run the workflow first"):
        expectations(tmp_path, out_dir=tmp_path)


def test_error_line_incomplete(tmp_path, pipeline_run):  # noqa: F811
    with pytest.raises(InputError, match="line nope of actor is incomplete"):
        expectations(pipeline_run.results, CHARACTER, "nope", tmp_path)


def test_error_no_blendshapes_variant(tmp_path, pipeline_run):  # noqa: F811
    import shutil

    from lipsync.usd_export import read_points, write_animated_mesh

    results = tmp_path / "results"
    for sub in ("gltf", "trajectories", "manifests", "characters"):
        shutil.copytree(pipeline_run.results / sub, results / sub, symlinks=True)
    source = pipeline_run.results / "usd" / CHARACTER / "grid_bbaf2n.usdc"
    points = read_points(source)
    write_animated_mesh(results / "usd" / CHARACTER / "grid_bbaf2n.usdc", points, None,
                        np.array([[0, 1, 2]]), 30)
    with pytest.raises(InputError, match="no blendShapes variant"):
        expectations(results, CHARACTER, "grid_bbaf2n", tmp_path)
