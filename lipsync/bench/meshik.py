"""Benchmark MeshIK on the ICT-FaceKit head: ``python -m lipsync.bench meshik [options]``.

Rest = generic_neutral_mesh.obj, K = 15 examples (the rest and 14 mouth/jaw shapes), anchors =
the kit's rigid vertices that no example moves by 1e-3 cm or more
(face area: all such vertices), ~31 control vertices (iBUG lip and jaw
landmarks). Seeded convex weight trajectories (smooth, a few shapes active at a time) drive
(a) the blend-only Poisson solve, (b) full MeshIK on targets taken from that blend (so the
recovered weights can be compared with the true ones), (c) linear blendshapes; for the full
head and for the face area (vertices 0..9408). Times are wall-clock times of whole batches
divided by the frame count, measured after a warm-up call (numba compilation excluded); CPU
times, the load average and the share of the machine's CPU time the hypervisor stole during
the timed blend and MeshIK calls are recorded too (the machine is shared).

MeshIK runs three ways on the same targets: the fast default (``sequence=True``: frames in
segments, each frame starting from the previous solution moved as the warm start moved, with a
reused and BFGS-updated Schur complement), the reference path (``sequence=False,
secant=False``: every frame on its own, the older implementation's path) and a tight
reference (reference path with ``tol=1e-9``) on the first ``--reference-frames`` frames; the
weight and mesh differences to the tight reference say how well each converged.
``meshik_per_frame_counts`` (all frames; the reference path's: its frames) per frame: columns
of the first half-solves (3 an energy, 3K a Schur complement), Schur complements, energy
evaluations (a pass over the active triangles and the first half of a 3-column solve) and
gradient evaluations (for the evaluated points that are kept: the second half of the solve, the
mesh, and a second pass over the active triangles). ``components``: the parts of an evaluation
and the ``chunk`` settings (:func:`component_costs`); ``machine``: the CPUs and their caches.
"""

import argparse
import cProfile
import io
import json
import os
import pstats
import time
from pathlib import Path

import numpy as np

SHAPES = ("jawOpen", "jawForward", "jawLeft", "mouthClose", "mouthFunnel", "mouthPucker",
          "mouthLeft", "mouthRight", "mouthSmile_L", "mouthSmile_R", "mouthStretch_R",
          "mouthUpperUp_R", "mouthRollLower", "mouthLowerDown_L")
FACE_VERTICES = 9409
GOALS = {"blend_fps": 300.0, "meshik_fps": 50.0}


def load_ict(ict_dir):
    """Rest (n,3), faces (m,3), examples (15,n,3) [rest first], rigid ids, landmark ids."""
    from lipsync.meshes import read_examples

    d = Path(ict_dir) / "FaceXModel"
    V, F, X = read_examples(d / "generic_neutral_mesh.obj", [d / f"{s}.obj" for s in SHAPES])
    ids = json.loads((d / "vertex_indices.json").read_text())
    X = np.concatenate([V[None], X])
    return V, F, X, np.array(ids["idx_to_rigid_verts"]), np.array(ids["idx_to_landmark_verts"])


def face_area(V, F, X, keep=FACE_VERTICES):
    """Sub-mesh of vertices 0..keep-1 (the kit's face area): faces inside it only."""
    F = F[(F < keep).all(axis=1)]
    return V[:keep], F, X[:, :keep]


def weight_trajectories(T, K, seed=0):
    """Smooth convex weights (T, K): a few shapes at a time, the rest takes what is left."""
    rng = np.random.default_rng(seed)
    raw = rng.uniform(-1.0, 1.0, size=(T + 20, K - 1))
    kernel = np.hanning(9)
    smooth = np.stack([np.convolve(raw[:, k], kernel / kernel.sum(), mode="same") for k in range(K - 1)], 1)
    w = np.clip(smooth[10:T + 10] * 3.0 - 0.5, 0, None)
    w *= 0.9 / np.maximum(1.0, w.sum(axis=1, keepdims=True))
    return np.concatenate([1 - w.sum(axis=1, keepdims=True), w], axis=1)


def machine_jiffies(stat="/proc/stat"):
    """The machine's CPU time so far, ``(stolen, total)`` in clock ticks (Linux), or None.

    ``stolen`` is the time the hypervisor ran something else while this machine's CPUs had work
    ("steal" in ``/proc/stat``), which wall-clock rates include: the JSON records its share
    during the timed calls (``*_cpu_stolen_share``).
    """
    try:
        fields = Path(stat).read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal
    return ticks[7], sum(ticks)


def _timed(fn, *args, **kw):
    t, c, j = time.perf_counter(), time.process_time(), machine_jiffies()
    out = fn(*args, **kw)
    _CPU[0] = time.process_time() - c  # CPU seconds of all threads of the last call
    j2 = machine_jiffies()
    _STEAL[0] = (j2[0] - j[0]) / max(j2[1] - j[1], 1) if j and j2 else None
    return out, time.perf_counter() - t


_CPU = [0.0]
_STEAL = [None]  # the share of the machine's CPU time stolen by the hypervisor during the last call


def _profile(fn, top=10):
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    s = io.StringIO()
    st = pstats.Stats(prof, stream=s)
    total = st.total_tt
    rows = []
    for (file, line, name), (cc, nc, tt, ct, _) in sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:top]:
        rows.append({"function": f"{Path(file).name}:{name}", "tottime_s": round(tt, 4),
                     "share": round(tt / total, 3)})
    return rows


def _solver_counts(fn):
    """Run fn counting half-solve columns, Schur complements, energy and gradient evaluations."""
    from lipsync.meshik import energy as meshik
    from lipsync.meshik.sparse_cholesky import SparseCholesky

    counts = {"half_solve_columns": 0, "schur_complements": 0, "evaluations": 0, "gradient_evaluations": 0}
    originals = SparseCholesky.lower_rows, meshik.MeshIK._hessian, meshik.MeshIK._energies, meshik.MeshIK._gradients
    lower, hessian, energies, gradients = originals

    def counting_lower(self, src, *args, **kw):
        counts["half_solve_columns"] += src.shape[1]
        return lower(self, src, *args, **kw)

    def counting_hessian(self, system, W, *args):
        counts["schur_complements"] += len(W)
        return hessian(self, system, W, *args)

    def counting_energies(self, system, W, *args):
        counts["evaluations"] += len(W)
        return energies(self, system, W, *args)

    def counting_gradients(self, system, state, frames, *args):
        counts["gradient_evaluations"] += len(frames)
        return gradients(self, system, state, frames, *args)

    SparseCholesky.lower_rows, meshik.MeshIK._hessian = counting_lower, counting_hessian
    meshik.MeshIK._energies, meshik.MeshIK._gradients = counting_energies, counting_gradients
    try:
        fn()
    finally:
        SparseCholesky.lower_rows, meshik.MeshIK._hessian, meshik.MeshIK._energies, meshik.MeshIK._gradients = originals
    return counts


def _difference(res, ref):
    return {"weights_max": float(np.abs(res.weights - ref.weights).max()),
            "weights_median_of_frame_max": float(np.median(np.abs(res.weights - ref.weights).max(axis=1))),
            "mesh_max": float(np.linalg.norm(res.points - ref.points, axis=2).max()),
            "energy_max_relative_to_median": float(np.abs(res.energy - ref.energy).max() / np.median(ref.energy))}


def machine(cpuinfo="/proc/cpuinfo", caches="/sys/devices/system/cpu/cpu0/cache"):
    """CPU count, model and the first CPU's cache sizes (Linux; what is unreadable is left out)."""
    info = {"cpus": os.cpu_count()}
    try:
        model = [ln for ln in Path(cpuinfo).read_text().splitlines() if ln.startswith("model name")]
        info["model"] = model[0].split(":", 1)[1].strip() if model else None
    except OSError:
        pass
    for index in sorted(Path(caches).glob("index*")):
        try:
            level, kind = (index / "level").read_text().strip(), (index / "type").read_text().strip()
            info[f"cache_L{level}_{kind.lower()}"] = (index / "size").read_text().strip()
        except OSError:
            continue
    return info


def _best_of(fn, repeat=5):
    """Least wall time of ``repeat`` calls, s."""
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def component_costs(mk, weights, points, controls, targets, frames=120):
    """What the parts of an evaluation cost, and the effect of the ``chunk`` settings.

    ``kernel_ms_per_frame``: the two passes over the active triangles (:func:`blend_rhs` and
    :func:`residual`) at 8 and 16 frames a call; ``poisson_ms_per_column``: the blend system's
    solve at 24, 48 and 180 right-hand sides; ``blend_fps_by_chunk`` and ``meshik_by_chunk``:
    :meth:`MeshIK.blend` and :meth:`MeshIK.solve` (two threads, the first ``frames`` frames)
    at several ``chunk`` values. Least of 5 (kernels, solves) or of 2 (whole calls) wall times.
    """
    from lipsync.meshik import kernels as kern

    out = {"examples_block_mb": mk._E2.nbytes / 1e6, "kernel_ms_per_frame": {}, "poisson_ms_per_column": {}}
    for t in (8, 16):
        W = np.ascontiguousarray(weights[:t])
        x = np.ascontiguousarray(points[:t].transpose(1, 2, 0))
        both = lambda: (mk._rhs(W), kern.residual(mk._E2, W, x, mk._tri, mk._g, mk._area))  # noqa: E731
        both()
        out["kernel_ms_per_frame"][t] = 1e3 * _best_of(both) / t
    system, n = mk._blend_system, mk.n_vertices
    rng = np.random.default_rng(0)
    for cols in (24, 48, 180):
        src, dst = rng.standard_normal((n, cols)), np.empty((n, cols))
        solve = lambda: system.factor.solve_rows(src, system.free, dst)  # noqa: E731
        out["poisson_ms_per_column"][cols] = 1e3 * _best_of(solve) / cols
    W = weights[:frames]
    out["blend_fps_by_chunk"] = {c: len(W) / _best_of(lambda: mk.blend(W, chunk=c), 2) for c in (4, 8, 16, 48)}
    out["meshik_by_chunk"] = {}
    for c in (8, 16, 24):
        runs = [(*_timed(mk.solve, controls, targets[:frames], chunk=c), _CPU[0]) for _ in range(2)]
        res, wall, cpu = min(runs, key=lambda r: r[1])  # the first may compile kernels for new widths
        n_frames = len(res.weights)
        out["meshik_by_chunk"][c] = {"fps": n_frames / wall, "cpu_ms_per_frame": 1e3 * cpu / n_frames,
                                     "iterations_mean": float(res.iterations.mean())}
    return out


def run_case(label, V, F, X, rigid, controls, weights, solve_frames, ref_frames=30):
    from lipsync.meshik import MeshIK

    moved = np.abs(X - V).max(axis=(0, 2))
    # anchors follow the linear blend; take the (nearly) unmoved ones so they do not bias IK
    still = np.nonzero(moved < 1e-3)[0]
    anchors = np.intersect1d(rigid, still)
    if len(anchors) == 0:  # the face area has no unmoved rigid vertex
        anchors = still
    mk, t_pre = _timed(MeshIK, V, F, X, anchors=anchors)
    controls = np.setdiff1d(controls, mk.anchors_)
    T = len(weights)
    mk.blend(weights[:2])  # warm-up (numba)
    pts, t_blend = _timed(mk.blend, weights)
    c_blend, steal_blend = _CPU[0], _STEAL[0]
    _, t_lin = _timed(mk.linear_blend, weights)
    targets = pts[:solve_frames, controls]
    _, t_factor = _timed(mk.solve, controls, targets[:1])  # warm-up + control-set factorisation
    res, t_solve = _timed(mk.solve, controls, targets)
    c_solve, steal_solve = _CPU[0], _STEAL[0]
    res_1, t_solve_1 = _timed(mk.solve, controls, targets, threads=1)
    n_gn = min(30, solve_frames)
    res_gn, t_gn = _timed(mk.solve, controls, targets[:n_gn], refresh=1)
    n_ref = min(ref_frames, solve_frames)
    res_ref, t_ref = _timed(mk.solve, controls, targets[:n_ref], sequence=False, secant=False)
    c_ref = _CPU[0]
    tight, _ = _timed(mk.solve, controls, targets[:n_ref], sequence=False, secant=False, tol=1e-9,
                      max_iter=100)
    fast_sub = mk.solve(controls, targets[:n_ref])
    per_frame = lambda c, frames: {k: v / frames for k, v in c.items()}  # noqa: E731
    counts_fast = per_frame(_solver_counts(lambda: mk.solve(controls, targets, threads=1)), solve_frames)
    counts_ref = per_frame(_solver_counts(lambda: mk.solve(controls, targets[:n_ref], sequence=False,
                                                           secant=False, threads=1)), n_ref)
    werr = np.abs(res.weights - weights[:solve_frames]).max(axis=1)
    perr = np.linalg.norm(res.points - pts[:solve_frames], axis=2).max(axis=1)
    w_lin = mk.linear_weights(controls, targets)
    prof_frames = min(64, solve_frames)
    profile = _profile(lambda: mk.solve(controls, targets[:prof_frames], threads=1))  # cProfile sees one thread
    profile_blend = _profile(lambda: mk.blend(weights[:64]), top=6)
    out = {
        "vertices": len(V), "triangles": len(F), "active_triangles": int(len(mk.active_)),
        "examples": int(mk.n_examples), "anchors": int(len(mk.anchors_)),
        "auto_anchors": int(len(mk.auto_anchors_)), "components": int(mk.n_components_),
        "control_vertices": int(len(controls)), "frames_blend": T, "frames_meshik": solve_frames,
        "precompute_s": t_pre,
        "blend_ms_per_frame": 1e3 * t_blend / T, "blend_fps": T / t_blend,
        "blend_cpu_ms_per_frame": 1e3 * c_blend / T,
        "blend_cpu_stolen_share": steal_blend,
        "linear_blend_ms_per_frame": 1e3 * t_lin / T,
        "meshik_first_call_s (factorisation + 1 frame)": t_factor,
        "meshik_ms_per_frame": 1e3 * t_solve / solve_frames, "meshik_fps": solve_frames / t_solve,
        "meshik_cpu_ms_per_frame": 1e3 * c_solve / solve_frames,
        "meshik_cpu_stolen_share": steal_solve,
        "meshik_settings": "defaults: tol=1e-4, chunk=16 (lanes a thread), sequence=True, secant=True, refresh=10, threads=2",
        "meshik_1_thread": {"ms_per_frame": 1e3 * t_solve_1 / solve_frames, "fps": solve_frames / t_solve_1,
                            "max_weight_difference_to_2_threads": float(np.abs(res_1.weights - res.weights).max())},
        "meshik_per_frame_counts": counts_fast,
        "reference_path": {
            "settings": "sequence=False, secant=False, refresh=5 (the previous implementation), first frames",
            "frames": n_ref, "ms_per_frame": 1e3 * t_ref / n_ref, "fps": n_ref / t_ref,
            "cpu_ms_per_frame": 1e3 * c_ref / n_ref,
            "iterations_mean": float(res_ref.iterations.mean()),
            "per_frame_counts": counts_ref},
        "vs_tight_reference (tol=1e-9, same frames)": {
            "tight_iterations_mean": float(tight.iterations.mean()),
            "fast_default": _difference(fast_sub, tight),
            "reference_default": _difference(res_ref, tight)},
        "gauss_newton_iterations": {"median": float(np.median(res.iterations)),
                                    "mean": float(res.iterations.mean()),
                                    "max": int(res.iterations.max()),
                                    "converged": int(res.converged.sum())},
        "plain_gauss_newton_refresh1": {
            "frames": n_gn, "ms_per_frame": 1e3 * t_gn / n_gn,
            "iterations_median": float(np.median(res_gn.iterations)),
            "max_weight_difference_to_default": float(np.abs(res_gn.weights - res.weights[:n_gn]).max())},
        "control_error_max": float(res.control_error.max()),
        "weight_error_max": {"median": float(np.median(werr)), "max": float(werr.max())},
        "linear_lsq_start_weight_error_median": float(np.median(np.abs(w_lin - weights[:solve_frames]).max(1))),
        "mesh_error_vs_true_blend_max": {"median": float(np.median(perr)), "max": float(perr.max())},
        "component_costs": component_costs(mk, weights, pts, controls, targets, min(120, solve_frames)),
        "profile_meshik_top": profile,
        "profile_blend_top": profile_blend,
    }
    out["goal_ratio"] = {"blend": out["blend_fps"] / GOALS["blend_fps"],
                         "meshik": out["meshik_fps"] / GOALS["meshik_fps"]}
    print(f"[{label}] {json.dumps({k: v for k, v in out.items() if not k.startswith('profile')}, default=float)}",
          flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m lipsync.bench meshik", description=__doc__)
    ap.add_argument("--ict-dir", default=str(Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ict_facekit"))
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--meshik-frames", type=int, default=300)
    ap.add_argument("--part", choices=("full", "face", "both"), default="both")
    ap.add_argument("--reference-frames", type=int, default=30)
    args = ap.parse_args(argv)
    V, F, X, rigid, landmarks = load_ict(args.ict_dir)
    controls = np.unique(np.concatenate([landmarks[48:68], landmarks[3:14]]))
    weights = weight_trajectories(args.frames, len(X))
    result = {"goals": GOALS, "note": "2-core machine shared with other jobs: numbers measured under load",
              "machine": machine(),
              "load_average_start": list(os.getloadavg()), "shapes": ["neutral", *SHAPES]}
    n_solve = min(args.meshik_frames, args.frames)
    if args.part in ("full", "both"):
        result["full_head"] = run_case("full", V, F, X, rigid, controls, weights, n_solve,
                                       args.reference_frames)
    if args.part in ("face", "both"):
        Vf, Ff, Xf = face_area(V, F, X)
        result["face_area"] = run_case("face", Vf, Ff, Xf, rigid, controls[controls < FACE_VERTICES],
                                       weights, n_solve, args.reference_frames)
    result["load_average_end"] = list(os.getloadavg())
    return result
