"""Import one line's USD (both variants) and .glb into Blender and check them (`make interop`).

Runs in the interop venv's Python with `bpy` (Blender 4.2 from PyPI), not in lipsync's:
    .venv-interop/bin/python scripts/blender_interop.py expect.json [PICTURES_DIR]
where expect.json comes from `python -m lipsync.interop` (lipsync/interop.py says what it holds).
Prints what Blender made of each file and exits 1 if a check fails; with PICTURES_DIR, also
renders the mouth at the two frames (Cycles on the CPU) from the point cache and the .glb.
"""

import json
import os
import sys

import bpy
import numpy as np
from mathutils import Vector

TOLERANCE_M = {"point cache": 2e-6, "blendShapes": 2e-5, "glTF": 2e-5}  # float32 USD; sparse/quantised glTF


def reset(fps):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.context.scene.render.fps = int(round(fps))
    bpy.context.scene.render.fps_base = round(fps) / fps


def the_mesh(before):
    meshes = [o for o in bpy.data.objects if o.type == "MESH" and o.name not in before]
    assert len(meshes) == 1, f"expected one mesh, Blender made {[o.name for o in meshes]}"
    return meshes[0]


def world_points(obj, frame, ids):
    scene = bpy.context.scene
    scene.frame_set(frame)
    graph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(graph)
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    n = len(mesh.vertices)
    evaluated.to_mesh_clear()
    local = co.reshape(-1, 3)[ids]
    m = np.array(obj.matrix_world)
    return local @ m[:3, :3].T + m[:3, 3], n


def check_motion(what, obj, exp, expected, frames, failures):
    """Mouth vertices at the two frames against the expectation; prints and collects failures.

    Blender clamps a shape key's value to its slider range, [0, 1] unless the importer widens it;
    a synthesised weight may stray a little outside. The error with the importer's ranges is
    printed; the check is made with the ranges widened (the file's animation, unclamped).
    """
    ids = exp["mouth"]
    want = np.array(expected)
    keys = obj.data.shape_keys.key_blocks[1:] if obj.data.shape_keys else []
    if keys:
        clamped = np.array([world_points(obj, frame, ids)[0] for frame in frames])
        ranges = sorted({(round(k.slider_min, 3), round(k.slider_max, 3)) for k in keys})
        print(f"  {what}: with Blender's slider ranges {ranges[:3]}{'...' if len(ranges) > 3 else ''} the "
              f"mouth vertices are off by {np.abs(clamped - want).max() * 1e3:.4f} mm (weights at those frames "
              f"{np.min(exp['weights']):.3f} to {np.max(exp['weights']):.3f})")
        for k in keys:
            k.slider_min, k.slider_max = -10.0, 10.0
    got = []
    for frame in frames:
        p, n = world_points(obj, frame, ids)
        got.append(p)
    got = np.array(got)
    err = np.abs(got - want).max()
    moved_got = np.linalg.norm(got[1] - got[0], axis=1)
    moved_want = np.linalg.norm(want[1] - want[0], axis=1)
    print(f"  {what}: {n} vertices; mouth vertices at frames {frames[0]} and {frames[1]}: max error "
          f"{err * 1e3:.4f} mm, moved {moved_got.mean() * 1e3:.2f} mm on average (expected "
          f"{moved_want.mean() * 1e3:.2f} mm)")
    if n != exp["vertices"]:
        failures.append(f"{what}: {n} vertices, expected {exp['vertices']}")
    if not err <= TOLERANCE_M[what]:
        failures.append(f"{what}: mouth vertices off by {err * 1e3:.4f} mm")
    if not moved_want.mean() > 1e-4 or not abs(moved_got.mean() - moved_want.mean()) < 1e-5:
        failures.append(f"{what}: the mouth moves {moved_got.mean() * 1e3:.3f} mm, expected {moved_want.mean() * 1e3:.3f}")


def render(obj, frames, exp, prefix):
    """Cycles (CPU) pictures of the mouth at ``frames``: ``<prefix>_<frame>.png``, 256 x 256."""
    import math

    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device, scene.cycles.samples = "CPU", 8
    scene.render.resolution_x = scene.render.resolution_y = 256
    centre = np.array(exp["point_cache"][0]).mean(axis=0)  # the mouth, in Blender's world frame
    corners = np.array([obj.matrix_world @ Vector(c) for c in obj.bound_box])
    width = float(np.ptp(corners[:, 0]))  # the head's, ear to ear
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    # in front (-Y), far enough for the 50 mm lens to show the face around the mouth
    camera.location = (centre[0], centre[1] - 1.4 * width, centre[2] + 0.15 * width)
    camera.rotation_euler = (math.radians(90), 0, 0)
    scene.camera = camera
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    scene.collection.objects.link(sun)
    sun.rotation_euler, sun.data.energy = (math.radians(60), 0, math.radians(20)), 3.0
    for frame in frames:
        scene.frame_set(frame)
        scene.render.filepath = f"{prefix}_{frame}.png"
        bpy.ops.render.render(write_still=True)
    print(f"  rendered {', '.join(f'{prefix}_{f}.png' for f in frames)}")


def frame_range():
    scene = bpy.context.scene
    return scene.frame_start, scene.frame_end


def main(path, pictures=None):
    exp = json.loads(open(path).read())
    failures = []
    first, last = exp["start"], exp["end"]
    print(f"Blender {bpy.app.version_string}: {exp['character']} / {exp['utterance']}, {exp['frames']} frames "
          f"at {exp['fps']:g} fps")

    for what, usd in (("point cache", exp["usd"]), ("blendShapes", exp["usd_blendshapes"])):
        reset(exp["fps"])
        before = set(bpy.data.objects.keys())
        # Blender 4.2 does not apply the stage's metersPerUnit: the import scale does
        bpy.ops.wm.usd_import(filepath=usd, set_frame_range=True, import_blendshapes=True, import_skeletons=True,
                              scale=exp["meters_per_unit"])
        obj = the_mesh(before)
        modifiers = [m.type for m in obj.modifiers]
        keys = obj.data.shape_keys.key_blocks[1:] if obj.data.shape_keys else []
        print(f"USD {what}: object {obj.name!r}, modifiers {modifiers}, {len(keys)} shape keys, frames "
              f"{frame_range()}")
        if frame_range() != (first, last):
            failures.append(f"USD {what}: frame range {frame_range()}, expected {(first, last)}")
        if what == "point cache":
            if "MESH_SEQUENCE_CACHE" not in modifiers:
                failures.append(f"USD point cache: no MeshSequenceCache modifier ({modifiers})")
            check_motion(what, obj, exp, exp["point_cache"], [first + exp["frame_a"], first + exp["frame_b"]],
                         failures)
            if pictures:
                render(obj, [first + exp["frame_a"], first + exp["frame_b"]], exp, f"{pictures}/usd_point_cache")
        else:
            if [k.name for k in keys] != exp["shape_keys"]:
                failures.append(f"USD blendShapes: shape keys {[k.name for k in keys][:3]}..., expected "
                                f"{exp['shape_keys'][:3]}... ({len(exp['shape_keys'])})")
            check_motion(what, obj, exp, exp["linear_blend"], [first + exp["frame_a"], first + exp["frame_b"]],
                         failures)

    reset(exp["fps"])
    before = set(bpy.data.objects.keys())
    bpy.ops.import_scene.gltf(filepath=exp["glb"])
    obj = the_mesh(before)
    keys = obj.data.shape_keys.key_blocks[1:] if obj.data.shape_keys else []
    action = obj.data.shape_keys.animation_data.action if obj.data.shape_keys and obj.data.shape_keys.animation_data else None
    keyed = action.frame_range[:] if action else None
    print(f"glTF: object {obj.name!r}, {len(keys)} shape keys, action {action.name if action else None!r} over frames "
          f"{keyed}, scene frames {frame_range()}")
    if [k.name for k in keys] != exp["shape_keys"]:
        failures.append(f"glTF: shape keys {[k.name for k in keys][:3]}..., expected {exp['shape_keys'][:3]}...")
    # Blender keys glTF seconds at the scene's fps from frame 0 (its importer's convention)
    if keyed is None or (round(keyed[0]), round(keyed[1])) != (0, exp["frames"] - 1):
        failures.append(f"glTF: keyframes over {keyed}, expected (0, {exp['frames'] - 1})")
    check_motion("glTF", obj, exp, exp["linear_blend"], [exp["frame_a"], exp["frame_b"]], failures)
    if pictures:
        render(obj, [exp["frame_a"], exp["frame_b"]], exp, f"{pictures}/gltf")

    if "arkit_glb" in exp:
        reset(exp["fps"])
        before = set(bpy.data.objects.keys())
        bpy.ops.import_scene.gltf(filepath=exp["arkit_glb"])
        obj = the_mesh(before)
        names = [k.name for k in obj.data.shape_keys.key_blocks[1:]] if obj.data.shape_keys else []
        action = obj.data.shape_keys.animation_data.action if names and obj.data.shape_keys.animation_data else None
        print(f"ARKit glTF: {len(names)} shape keys ({', '.join(names[:4])}, ...), action "
              f"{action.name if action else None!r} over frames {action.frame_range[:] if action else None}")
        if names != exp["arkit_shape_keys"]:
            failures.append(f"ARKit glTF: shape keys {names[:3]}..., expected {exp['arkit_shape_keys'][:3]}...")
        if action is None or (round(action.frame_range[0]), round(action.frame_range[1])) != (0, exp["frames"] - 1):
            failures.append(f"ARKit glTF: keyframes over {action.frame_range[:] if action else None}")

    for f in failures:
        print("FAIL:", f)
    print("interop:", "FAILED" if failures else "all checks passed")
    return 1 if failures else 0


if __name__ == "__main__":
    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    code = main(*args)
    sys.stdout.flush()
    os._exit(code)  # bpy 4.2 may crash while Python shuts down; the checks are done
