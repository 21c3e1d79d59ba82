"""Benchmark of the output side: USD export, rendering, preview encoding on the ICT head.

``python -m lipsync.bench usd [--frames 300] [--repeats 3] [--size 512] [--data DIR]``

Animates the ICT-FaceKit head (26,719 vertices) with the linear blend of its mouth/jaw/cheek
shapes under smooth random weights, then measures (medians over repeats):

- ``.usdc`` write time per frame and file size per second of animation, point cache only and
  with the UsdSkel blendshape variant; a ``.usdz`` with blendshapes and audio; read-back time;
- :class:`lipsync.render.MeshRenderer` ms per frame at ``size``² with new points every frame
  (and the share spent on vertex normals);
- :func:`lipsync.preview.write_preview` encode time for all frames with the audio muxed.
"""

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from lipsync.bench import data_dir
from lipsync.meshes import read_polygon_mesh

FPS = 25


def _animation(folder, frames, seed=0):
    rest, _, counts, indices = read_polygon_mesh(folder / "generic_neutral_mesh.obj")
    sculpts = {p.stem: read_polygon_mesh(p)[0] for p in sorted(folder.glob("*.obj"))
               if p.stem != "generic_neutral_mesh"}
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None] / FPS
    freq, phase = rng.uniform(0.3, 2.0, len(sculpts)), rng.uniform(0, 2 * np.pi, len(sculpts))
    weights = np.clip(0.5 + 0.6 * np.sin(2 * np.pi * freq * t + phase), 0, 1) * 0.6
    offsets = np.stack([s - rest for s in sculpts.values()]).reshape(len(sculpts), -1)
    points = (rest.ravel() + weights @ offsets).reshape(frames, -1, 3)
    return rest, counts, indices, sculpts, weights, points


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m lipsync.bench usd", description=__doc__)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--data", type=Path, default=data_dir())
    args = parser.parse_args(argv)

    import soundfile

    from lipsync.preview import write_preview
    from lipsync.render import MeshRenderer, NormalOperator, triangulate
    from lipsync.usd_export import read_points, write_animated_mesh

    folder = args.data / "ict_facekit" / "FaceXModel"
    rest, counts, indices, sculpts, weights, points = _animation(folder, args.frames)
    T, n = points.shape[:2]
    seconds = T / FPS
    result = {"frames": T, "vertices": n, "blendshapes": len(sculpts), "fps": FPS,
              "note": "measured on a shared 2-core machine under load from other jobs"}

    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        audio = scratch / "line.wav"
        rng = np.random.default_rng(1)
        soundfile.write(audio, 0.05 * rng.standard_normal(int(seconds * 16000)), 16000)
        skel = dict(rest_points=rest, blendshapes=sculpts, weights=weights)
        cases = {
            "usdc_point_cache": (scratch / "a.usdc", {}),
            "usdc_with_blendshapes": (scratch / "b.usdc", skel),
            "usdz_with_blendshapes_audio": (scratch / "c.usdz", {**skel, "audio_path": audio}),
        }
        for name, (path, kwargs) in cases.items():
            seconds_taken = _median_time(
                lambda: write_animated_mesh(path, points, counts, indices, FPS, **kwargs),
                args.repeats,
            )
            size = path.stat().st_size
            result[name] = {"write_s": seconds_taken, "write_ms_per_frame": 1e3 * seconds_taken / T,
                            "file_MB": size / 1e6, "MB_per_second_of_animation": size / 1e6 / seconds}
        path = cases["usdc_point_cache"][0]
        result["usdc_point_cache"]["read_points_s"] = _median_time(lambda: read_points(path),
                                                                   args.repeats)

        triangles = triangulate(counts, indices)
        renderer = MeshRenderer(triangles, args.size, args.size).fit(points)
        renderer.render(points[0])  # warm-up: shader compilation
        start = time.perf_counter()
        frames = renderer.render_many(points)
        render_s = time.perf_counter() - start
        normals = NormalOperator(renderer.triangles, n)
        normals_s = _median_time(lambda: normals(points[0]), 5)
        result["render"] = {"size": [args.size, args.size], "ms_per_frame": 1e3 * render_s / T,
                            "normals_ms_per_frame": 1e3 * normals_s,
                            "gl": renderer.gl_info}
        renderer.release()

        video = scratch / "p.mp4"
        start = time.perf_counter()
        write_preview(video, frames, FPS, audio)
        encode_s = time.perf_counter() - start
        result["preview"] = {"encode_s": encode_s, "encode_ms_per_frame": 1e3 * encode_s / T,
                             "file_MB": video.stat().st_size / 1e6}
    return result
