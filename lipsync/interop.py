"""What a line's files must look like in another tool: the expectations `make interop` checks in Blender.

:func:`expectations` reads one line of a finished run (its USD, ``.glb``, trajectory and the
character's sculpts) and states, in plain JSON that ``scripts/blender_interop.py`` reads inside
Blender's own Python (``bpy`` from PyPI, without lipsync or USD's Python), what an importer
must produce: the frame range, the vertex count, the shape key names, and where the mouth
vertices are at two frames of the line in Blender's world frame (metres, +Z up: glTF's and a
Y-up USD's +Y becomes +Z, +Z becomes -Y). The two frames are the first and the one whose mouth
is farthest from it in the point cache; the mouth vertices are the 64 that move most between
them. The point cache's positions come from the USD file, the blendshape variant's and the
``.glb``'s from the trajectory (the linear blend of the sculpts with its weights).

``python -m lipsync.interop RESULTS [--character C] [--utterance U] -o expect.json`` writes the
file (the first character and line of the run by default) and a ``.usda`` beside it that
selects the USD file's ``blendShapes`` variant (Blender imports the default selection).
"""

import json
from pathlib import Path

import numpy as np

from lipsync.errors import InputError

N_MOUTH = 64


def to_blender(points, meters_per_unit):
    """(..., 3) Y-up points in mesh units -> Blender's Z-up world frame in metres."""
    p = np.asarray(points, dtype=float) * meters_per_unit
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def expectations(results, character=None, utterance=None, out_dir="."):
    """The expectations of one line (module docstring) as a JSON-ready dict.

    Parameters
    ----------
    results : path
        A finished run's ``results`` folder.
    character, utterance : str, optional
        Default: the first of the run (by name).
    out_dir : path
        Where the ``.usda`` that selects the ``blendShapes`` variant is written.

    Raises
    ------
    InputError
        No such line in ``results``, or its USD has no blendShapes variant.
    """
    from pxr import Sdf, Usd

    from lipsync.gltf_export import read_glb
    from lipsync.sculpts import load_sculpts, sculpts_path
    from lipsync.usd_export import read_metadata, read_points

    results = Path(results)
    usd_root = results / "usd"
    if character is None:
        found = sorted(p.name for p in usd_root.iterdir() if p.is_dir()) if usd_root.is_dir() else []
        if not found:
            raise InputError("no USD files: run the workflow first (make run)", usd_root)
        character = found[0]
    if utterance is None:
        found = sorted(p.stem for p in (usd_root / character).glob("*.usd[acz]"))
        if not found:
            raise InputError(f"no USD files of {character}", usd_root / character)
        utterance = found[0]
    usd = next(iter(sorted((usd_root / character).glob(f"{utterance}.usd[acz]"))), None)
    glb = results / "gltf" / character / f"{utterance}.glb"
    trajectory = results / "trajectories" / character / f"{utterance}.npz"
    for path in (usd, glb, trajectory):
        if path is None or not Path(path).is_file():
            raise InputError(f"line {utterance} of {character} is incomplete", path or usd_root / character)
    meta = read_metadata(usd)
    if "blendShapes" not in meta["variants"]:
        raise InputError("the USD file has no blendShapes variant (export.blendshapes is off)", usd)
    sculpts = load_sculpts(sculpts_path(results / "manifests" / "sculpts" / f"{character}.tsv"))
    mpu = float(sculpts["meters_per_unit"])
    with np.load(trajectory) as npz:
        weights, fps = npz["weights"], float(npz["fps"])
    points = read_points(usd).astype(float)
    a = 0
    moved = np.linalg.norm(points - points[a], axis=2)
    b = int(np.argmax(moved.max(axis=1)))
    mouth = np.argsort(-moved[b], kind="stable")[:N_MOUTH]
    rest = sculpts["rest"]
    offsets = sculpts["sculpts"] - rest
    linear = rest[mouth] + np.einsum("tk,kvd->tvd", weights[[a, b]], offsets[:, mouth])
    start = int(meta["start"])

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    selector = out_dir / f"{utterance}.blendShapes.usda"
    layer = Sdf.Layer.CreateNew(str(selector))
    stage = Usd.Stage.Open(layer)
    stage.GetRootLayer().subLayerPaths.append(str(Path(usd).resolve()))
    source = Sdf.Layer.FindOrOpen(str(usd))
    for key in ("startTimeCode", "endTimeCode", "timeCodesPerSecond", "framesPerSecond", "upAxis",
                "metersPerUnit", "defaultPrim"):
        if source.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
    stage.OverridePrim("/Character").GetVariantSets().GetVariantSet("animation").SetVariantSelection("blendShapes")
    layer.Save()

    glb_doc = read_glb(glb)
    arkit = glb.with_name(f"{utterance}.arkit.glb")
    arkit_doc = {"arkit_glb": str(arkit.resolve()), "arkit_shape_keys": read_glb(arkit)["names"]} if arkit.is_file() else {}
    return {**arkit_doc,
        "character": character, "utterance": utterance, "usd": str(Path(usd).resolve()),
        "usd_blendshapes": str(selector.resolve()), "glb": str(glb.resolve()),
        "fps": fps, "frames": int(len(weights)), "start": start, "end": int(meta["end"]),
        "meters_per_unit": mpu, "vertices": int(len(rest)), "shape_keys": [str(n) for n in glb_doc["names"]],
        "frame_a": a, "frame_b": b, "mouth": mouth.tolist(),
        "point_cache": to_blender(points[[a, b]][:, mouth], mpu).tolist(),
        "linear_blend": to_blender(linear, mpu).tolist(),
        "weights": weights[[a, b]].tolist(),
    }


def main(argv=None):
    import argparse

    parser = argparse.ArgumentParser(prog="python -m lipsync.interop", description=__doc__.split("\n")[0])
    parser.add_argument("results")
    parser.add_argument("--character")
    parser.add_argument("--utterance")
    parser.add_argument("-o", "--output", required=True)
    args = parser.parse_args(argv)
    out = Path(args.output)
    doc = expectations(args.results, args.character, args.utterance, out.parent)
    out.write_text(json.dumps(doc, indent=1))
    print(f"{out}: {doc['character']} / {doc['utterance']}, {doc['frames']} frames, {doc['vertices']} vertices, "
          f"{len(doc['shape_keys'])} shape keys; mouth frames {doc['frame_a']} and {doc['frame_b']}")


if __name__ == "__main__":
    main()
