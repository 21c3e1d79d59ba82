"""MeshIK (Sumner, Zwicker, Gotsman & Popović 2005): nonlinear blends of example meshes.

:class:`MeshIK` holds a rest mesh and K example meshes of the same topology and offers

- :meth:`MeshIK.blend` -- weights (T, K) to meshes (T, n, 3): per triangle the nonlinear blend
  ``M(w) = exp(sum_k w_k log R_k) sum_k w_k S_k`` of the examples' polar-decomposed deformation
  gradients, then one Poisson solve ``x = argmin sum_t a_t ||D_t(x) - M_t(w) B_t||^2`` with the
  anchor vertices fixed (``a_t`` rest areas, ``D_t`` see :mod:`lipsync.meshik.deformation`);
- :meth:`MeshIK.solve` -- MeshIK proper: control vertex targets (T, c, 3) to weights and meshes,
  minimising the same energy over ``w`` and ``x`` with the control vertices held exactly at
  their targets (hard constraints, by elimination), by Gauss-Newton on ``w`` with the K x K
  Schur complement of the prefactored ``G^T A G``;
- :meth:`MeshIK.linear_blend` -- the linear blendshape baseline ``rest + sum_k w_k (X_k - rest)``.

Anchors. Anchor vertices follow the linear blend, ``x_a(w) = rest_a + sum_k w_k (X_k,a - rest_a)``
(for anchors the examples do not move, which is the usual case, that is the rest position).
Every connected component needs one fixed vertex to pin its translation: with
``auto_anchor=True`` (default) each component without an anchor gets its lowest-index vertex as
an anchor (listed in ``auto_anchors_``); with ``auto_anchor=False`` such a component is an error.

Static triangles. Triangles that no example deforms (all ``T_k = I`` within ``static_tol``) have
``M(w) = (sum_k w_k) I``; their contribution is precomputed, so per-frame work runs only over the
deformed ("active") triangles. (On the ICT head the examples really deform most of the head:
40,676 of 52,220 triangles at 1e-9, still 38,113 at 1e-4 and 31,661 at 1e-2, so a looser
tolerance buys little and is not used.)

Speed. Each evaluation of a frame (energy, exact gradient and mesh at some ``w``) is one pass
of :func:`lipsync.meshik.kernels.blend_rhs` over the active triangles (blend, Rodrigues,
right-hand side), one Poisson solve of 3 columns
(:class:`lipsync.meshik.sparse_cholesky.SparseCholesky`, cheaper a column when many columns are
solved together) and one pass of :func:`lipsync.meshik.kernels.residual` (the blend again,
energy and gradient from the per-triangle residual; the sums over the examples are matrix
products per block of triangles, cheaper a frame when more frames share a call). ``python -m
lipsync.bench meshik`` records what each costs on the ICT head. A Gauss-Newton iteration needs
one evaluation. The energy alone needs only the first pass and the first half of the solve
(:meth:`MeshIK._energies`), so of a new frame's two candidate starts only the better one is
evaluated in full. A Schur complement needs one pass of
:func:`lipsync.meshik.kernels.schur_terms` and a lower-triangular solve of 3K columns (its
projection term is the Gram matrix of that half solve). :meth:`MeshIK.solve` with
``sequence=True`` (default) treats the frames as a clip: each frame starts from the better of
``w0`` and the previous frame's solution moved as ``w0`` moved between the two frames (a
first-order prediction: on the ICT bench 2.2x closer to the solution than the previous solution
or ``w0`` at the median; ``w0`` stays a candidate because the energy of real heads has several
minima) and reuses the previous frame's model, which BFGS updates keep close to the true
Hessian, so few Schur complements are computed (the iteration over lanes of frames:
:mod:`lipsync.meshik.gauss_newton`). The chunks (blend) or lanes (solve) are shared out over
``threads`` threads: the kernels, the solves and the BLAS products run without the GIL (the
bench records the rates with one and two threads). Per-frame vertex arrays are vertex-major
``(n, 3, T)``, the solver's right-hand-side layout. Large work arrays are kept per thread and
reused (fresh ones cost page faults), so one MeshIK must not run two calls at once in one
thread (it never does by itself); BLAS runs on one thread during :meth:`MeshIK.blend` and
:meth:`MeshIK.solve` (process-wide setting, restored after the call).
"""

import contextlib
import threading
import warnings

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from lipsync.errors import ConvergenceError, InputError
from lipsync.meshik import deformation as dg
from lipsync.meshik import kernels as kern
from lipsync.meshik.gauss_newton import solve_lanes
from lipsync.meshik.sparse_cholesky import COLUMN_BLOCK, SparseCholesky

# numba probes TBB first and warns where the installed TBB is too old, then uses OpenMP
warnings.filterwarnings("ignore", message="The TBB threading layer requires")


class MeshIKResult:
    """Output of :meth:`MeshIK.solve`.

    Attributes
    ----------
    weights : (T, K) float
    points : (T, n, 3) float or None
        Solved meshes (None if ``return_points=False``).
    iterations : (T,) int
        Gauss-Newton iterations per frame.
    converged : (T,) bool
    energy : (T,) float
        Final area-weighted gradient residual ``sum_t a_t ||D_t(x) - M_t B_t||^2``.
    control_error : (T,) float
        Largest distance of a control vertex from its target (units of the mesh); the
        constraints are hard, so this is round-off (0 when the targets are copied exactly).
    """

    def __init__(self, weights, points, iterations, converged, energy, control_error):
        self.weights = weights
        self.points = points
        self.iterations = iterations
        self.converged = converged
        self.energy = energy
        self.control_error = control_error


class _System:
    """The Poisson system with a fixed vertex set, factored once."""

    def __init__(self, L, fixed, n):
        self.fixed = np.asarray(fixed)
        self.free = np.setdiff1d(np.arange(n), self.fixed)
        Lr = L[self.free]
        self.L_fC = Lr[:, self.fixed].tocsr()
        self.L_C = L[self.fixed].tocsr()
        self.L_CC = self.L_C[:, self.fixed].tocsr()
        self.factor = SparseCholesky(Lr[:, self.free])


_BLAS = []


def _single_threaded_blas():
    """Context: BLAS on one thread. Its matrix products here are thin (K = 15 inner) and
    memory-bound; more BLAS threads, beside the worker threads of :meth:`MeshIK.blend` and
    :meth:`MeshIK.solve`, were slower than one."""
    if not _BLAS:
        try:  # installed with scikit-learn (uv.lock); without it BLAS keeps its threads
            from threadpoolctl import ThreadpoolController

            _BLAS.append(ThreadpoolController())
        except ImportError:  # pragma: no cover
            _BLAS.append(None)
    return contextlib.nullcontext() if _BLAS[0] is None else _BLAS[0].limit(limits=1, user_api="blas")


def _run_shared(run, parts):
    """``run(part)`` for every part, the first in this thread (which keeps its work arrays), the
    others in worker threads; the parts must write disjoint outputs."""
    if len(parts) == 1:
        run(parts[0])
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(len(parts) - 1) as pool:
        pending = [pool.submit(run, part) for part in parts[1:]]
        run(parts[0])
        for done in pending:
            done.result()


def _check_finite(a, what, path=None):
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what} contains NaN or infinite values", path)


def with_ridge(energies, gradients, model, prior, rho):
    """The evaluations of :func:`lipsync.meshik.gauss_newton.solve_lanes` for the energy plus
    the ridge ``rho ||w - prior[frame]||^2``.

    The ridge adds ``rho |w - p|^2`` to the energy, ``-rho (w - p)`` to the negative
    half-gradient and ``rho I`` to the Gauss-Newton model (half the Hessian): all exact, so the
    line search and the BFGS pairs see the regularised energy throughout.

    Parameters
    ----------
    energies, gradients, model : callable
        As for :func:`~lipsync.meshik.gauss_newton.solve_lanes`.
    prior : (T, K) float
        Every frame's prior weights.
    rho : float
        The ridge's curvature (energy units per squared weight).

    Returns
    -------
    (energies, gradients, model)
    """
    K = prior.shape[1]

    def ridge_energies(W, frames):
        E, state = energies(W, frames)
        R = W - prior[frames]
        return E + rho * np.einsum("tk,tk->t", R, R), (state, R)

    def ridge_gradients(state, rows):
        state, R = state
        E, g, x = gradients(state, rows)
        return E + rho * np.einsum("tk,tk->t", R[rows], R[rows]), g - rho * R[rows], x

    def ridge_model(W):
        return model(W) + rho * np.eye(K)

    return ridge_energies, ridge_gradients, ridge_model


class MeshIK:
    """Nonlinear blends of example meshes and MeshIK.

    Parameters
    ----------
    rest_V : (n, 3) float
        Rest mesh vertices.
    F : (m, 3) int
        Triangles (triangulate quads first, e.g. with :func:`lipsync.meshes.read_mesh`).
    examples : (K, n, 3) float
        Example meshes, same topology as the rest; include the rest itself if it is a shape.
    anchors : (a,) int
        Vertex ids held fixed (at the linear blend of the examples).
    area_weighted : bool
        Weight each triangle's energy by its rest area (the proper discretisation; without it
        sliver triangles dominate).
    auto_anchor : bool
        Anchor one vertex of every connected component that has no anchor (else an error).
    static_tol : float
        Triangles whose example gradients are all within this of identity are static.
    name : str, optional
        Name used in error messages (e.g. the character file).
    """

    def __init__(self, rest_V, F, examples, anchors, area_weighted=True, auto_anchor=True,
                 static_tol=1e-9, name=None):
        V = np.asarray(rest_V, dtype=np.float64)
        F = np.asarray(F)
        X = np.asarray(examples, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != 3:
            raise InputError(f"rest vertices must have shape (n, 3), got {V.shape}", name)
        if F.ndim != 2 or F.shape[1] != 3 or not np.issubdtype(F.dtype, np.integer):
            raise InputError(f"faces must be an (m, 3) integer array, got {F.shape} {F.dtype}", name)
        n = len(V)
        if F.size and (F.min() < 0 or F.max() >= n):
            raise InputError(f"face vertex ids must be in 0..{n - 1}", name)
        if X.ndim != 3 or X.shape[2] != 3:
            raise InputError(f"examples must have shape (K, n, 3), got {X.shape}", name)
        if X.shape[1] != n:
            raise InputError(f"examples have {X.shape[1]} vertices, the rest mesh has {n}", name)
        _check_finite(V, "rest mesh", name)
        for k in range(len(X)):
            _check_finite(X[k], f"example {k}", name)
        F = F.astype(np.int64)
        B, N, Einv, area = dg.triangle_frames(V, F)
        edge2 = max(float(np.max(np.ptp(V, axis=0))) ** 2, 1e-300)
        bad = np.nonzero(~(area > 1e-14 * edge2))[0]
        if len(bad):
            raise InputError(f"rest mesh has {len(bad)} degenerate (zero-area) triangles, "
                             f"e.g. {bad[:5].tolist()}", name)
        anchors = np.unique(np.asarray(anchors if anchors is not None else [], dtype=np.int64))
        if len(anchors) == 0:
            raise InputError("no anchor vertex: give at least one anchor to pin the translation", name)
        if anchors.min() < 0 or anchors.max() >= n:
            raise InputError(f"anchor vertex ids must be in 0..{n - 1}", name)

        self.rest_V, self.F, self.examples = V, F, X
        self.n_vertices, self.n_examples, self.name = n, len(X), name
        self.area_weighted = area_weighted
        g = dg.gradient_coefficients(Einv)
        self.G = dg.gradient_operator(F, g, n)
        self.B = B
        w = area if area_weighted else np.ones(len(F))
        self.tri_weight = w
        self.L = (self.G.T @ sp.diags(np.repeat(w, 2)) @ self.G).tocsr()

        ncomp, label = connected_components(self.L, directed=False)
        lonely = np.setdiff1d(np.arange(ncomp), label[anchors])
        firsts = np.array([np.argmax(label == c) for c in lonely], dtype=np.int64)
        if len(lonely) and not auto_anchor:
            raise InputError(f"{len(lonely)} connected components have no anchor (e.g. the one with "
                             f"vertex {firsts[0]}); add anchors or use auto_anchor=True", name)
        self.auto_anchors_ = firsts
        self.anchors_ = np.union1d(anchors, firsts)
        self._user_anchors = anchors
        self._label = label
        self.n_components_ = ncomp

        T = dg.example_gradients(X, F, B, N, Einv)
        dev = np.abs(T - np.eye(3)).max(axis=(0, 2, 3))
        active = np.nonzero(dev > static_tol)[0]
        static = np.setdiff1d(np.arange(len(F)), active)
        self.active_ = active
        R, S = dg.polar(T[:, active])
        logs = dg.consistent_logs(dg.rotation_log(R))
        Ba = B[active]
        P = S @ Ba  # (K, ma, 3, 2)
        self.logs_, self.stretch_ = logs, S
        # per active triangle, example and component: log R_k (3), S_k B (3x2), in the kernels'
        # blocks; the per-triangle arrays zero-padded to whole blocks
        Et = np.concatenate([logs, P.reshape(len(X), len(active), 6)], axis=2)  # (K, ma, 9)
        self._E2 = kern.example_blocks(Et.transpose(1, 0, 2))
        self._E2_columns = None  # the Schur complements' layout, made on first use
        self._tri = kern.triangle_blocks(F[active])
        self._coef = kern.triangle_blocks(g[active] * w[active, None, None])
        self._g = kern.triangle_blocks(g[active])
        self._area = kern.triangle_blocks(w[active])
        # static triangles: target s B_t with s = sum(w)
        self._s_tri = np.ascontiguousarray(F[static])
        self._s_g = np.ascontiguousarray(g[static])
        self._s_area = np.ascontiguousarray(w[static])
        self._s_B = np.ascontiguousarray(B[static])
        Bs = np.zeros((len(F), 3, 2))
        Bs[static] = B[static]
        self._g0 = np.ascontiguousarray(self.G.T @ (np.repeat(w, 2)[:, None] * Bs.transpose(0, 2, 1).reshape(-1, 3)))
        self._c_static = 2.0 * float(w[static].sum())
        self._systems = {}
        self._ridge_scales = {}  # fixed vertex set -> the ridge's unit (solve's strength)
        self._blend_system = self._system(self.anchors_)
        self._local = threading.local()

    # -- helpers -------------------------------------------------------------------------
    def _system(self, fixed):
        key = tuple(fixed.tolist())
        if key not in self._systems:
            if len(self._systems) > 4:
                self._systems.pop(next(iter(self._systems)))
            self._systems[key] = _System(self.L, fixed, self.n_vertices)
        return self._systems[key]

    def _buffer(self, name, shape):
        """A reused work array (per thread): fresh arrays of tens of MB cost page faults per call."""
        bufs = self._local.__dict__.setdefault("bufs", {})
        size = int(np.prod(shape))
        a = bufs.get(name)
        if a is None or a.size < size:
            a = bufs[name] = np.empty(size)
        return a[:size].reshape(shape)

    def _check_weights(self, weights):
        W = np.atleast_2d(np.asarray(weights, dtype=np.float64))
        if W.ndim != 2 or W.shape[1] != self.n_examples:
            raise InputError(f"weights must have shape (T, {self.n_examples}), got {W.shape}", self.name)
        _check_finite(W, "weights", self.name)
        return W

    def _anchor_delta(self, a=None):
        a = self.anchors_ if a is None else a
        return self.examples[:, a] - self.rest_V[a]  # (K, a, 3)

    # Per-frame vertex arrays are vertex-major (n, 3, T): the layout the solver takes as
    # right-hand sides (n, 3T), so no transposes between the kernels and the solves.
    def _rhs(self, W):
        """G^T A M(w) B over all vertices (n, 3, T), and sum_t a_t |M_t B_t|^2 (T,) over the
        active triangles."""
        return kern.blend_rhs(self._E2, W, self._tri, self._coef, self._area, self._g0,
                              self._buffer("rhs", (self.n_vertices, 3, len(W))))

    def _poisson(self, system, rhs, fixed_pos, x=None):
        """Solve the system for frames: rhs (n, 3, T), fixed_pos (|C|, 3, T) -> x (n, 3, T)."""
        T = rhs.shape[2]
        n, n_free, n_fixed = self.n_vertices, len(system.free), len(system.fixed)
        x = np.empty((n, 3, T)) if x is None else x
        system.factor.solve_rows(rhs.reshape(n, 3 * T), system.free, x.reshape(n, 3 * T),
                                 minus=system.L_fC @ fixed_pos.reshape(n_fixed, 3 * T),
                                 work=self._buffer("solve", (n_free * min(3 * T, COLUMN_BLOCK),)))
        x[system.fixed] = fixed_pos
        return x

    def _fixed_positions(self, W, D, base=None):
        """Fixed vertices (|C|, 3, T): ``base`` (T, |C|, 3) (default rest anchors) + sum_k w_k D_k."""
        lin = np.einsum("kac,tk->act", D, W)
        return lin + (self.rest_V[self.anchors_][:, :, None] if base is None else base.transpose(1, 2, 0))

    # -- public API ----------------------------------------------------------------------
    def blend(self, weights, chunk=16, threads=2):
        """Nonlinear blend with given weights: one Poisson solve per frame.

        Parameters
        ----------
        weights : (T, K) or (K,) float
        chunk : int
            Frames solved together (memory ~ chunk * n * 100 bytes a thread); fewer frames a
            call cost more a frame (the bench's ``blend_fps_by_chunk``).
        threads : int
            Threads that share the chunks out (the kernels and the solver run without the
            GIL). The results are identical.

        Returns
        -------
        (T, n, 3) float
        """
        with _single_threaded_blas():
            return self._blend(weights, chunk, threads)

    def _blend(self, weights, chunk, threads):
        W = self._check_weights(weights)
        out = np.empty((len(W), self.n_vertices, 3))
        D = self._anchor_delta()
        starts = list(range(0, len(W), chunk))

        def run(my_starts):
            for i in my_starts:
                Wc = W[i:i + chunk]
                rhs, _ = self._rhs(Wc)
                x = self._poisson(self._blend_system, rhs, self._fixed_positions(Wc, D),
                                  self._buffer("x", (self.n_vertices, 3, len(Wc))))
                out[i:i + chunk] = x.transpose(2, 0, 1)

        _run_shared(run, [starts[i::threads] for i in range(min(max(1, int(threads)), len(starts)))])
        return out

    def linear_blend(self, weights):
        """Linear blendshapes ``rest + sum_k w_k (X_k - rest)``.

        Parameters
        ----------
        weights : (T, K) or (K,) float

        Returns
        -------
        (T, n, 3) float
        """
        W = self._check_weights(weights)
        delta = (self.examples - self.rest_V).reshape(self.n_examples, -1)
        return (self.rest_V.reshape(-1) + W @ delta).reshape(len(W), self.n_vertices, 3)

    def linear_weights(self, control_ids, targets):
        """Least-squares weights of the examples for control vertex targets (no constraint).

        Parameters
        ----------
        control_ids : (c,) int
            Control vertices.
        targets : (T, c, 3) float
            Their positions per frame.

        Returns
        -------
        (T, K) float
            ``w`` minimising ``||sum_k w_k X_k[control_ids] - targets||^2`` per frame.
        """
        A = self.examples[:, control_ids].reshape(self.n_examples, -1).T
        Y = targets.reshape(len(targets), -1).T
        return np.linalg.lstsq(A, Y, rcond=None)[0].T

    def solve(self, control_ids, targets, w0=None, tol=1e-4, max_iter=30, refresh=None, chunk=16,
              return_points=True, raise_on_failure=False, sequence=True, secant=True, threads=2,
              prior=None, strength=0.0):
        """MeshIK: weights and meshes whose control vertices sit exactly on the targets.

        Minimises ``sum_t a_t ||D_t(x) - M_t(w) B_t||^2 + strength * h * ||w - prior||^2`` over
        ``x`` and ``w`` with ``x[control_ids] = targets`` (hard) and the anchors fixed (the
        second term, a ridge toward a per-frame prior, only with ``strength > 0``: see
        ``strength``); Gauss-Newton on ``w``,
        each step eliminating ``x`` through the factored system (a K x K Schur complement),
        with step halving when the energy would rise (:mod:`lipsync.meshik.gauss_newton`). A
        frame stops when its step satisfies ``max|dw| <= tol * max(1, max|w|)``, or (after at
        least one step) when the next step its model predicts is below
        :data:`~lipsync.meshik.gauss_newton.PREDICTED_STOP` times that bound; that saves the
        evaluation of a step too small to matter (the result is the evaluated state).

        Parameters
        ----------
        control_ids : (c,) int
            Control vertices. A control that is also an anchor is a control here, and the
            auto-anchor of a component holding a control is released.
        targets : (T, c, 3) float
            Their positions per frame.
        w0 : (T, K) float, optional
            Warm start (e.g. NNLS weights); default: :meth:`linear_weights`.
        tol : float
            Relative step tolerance.
        max_iter : int
            Gauss-Newton iterations per frame at most.
        refresh : int, optional
            Recompute the K x K Schur complement every ``refresh`` iterations and after any
            shortened step (1: plain Gauss-Newton; larger: cheaper iterations that reuse it
            with the exact gradient; 0: only at the start and after shortened steps).
            Default: 10 with ``sequence=True`` (the BFGS-updated model rarely needs it), else 5.
        chunk : int
            Lanes of frames a thread evaluates together (memory ~ chunk * (n + 6 m) * K * 16
            bytes a thread): a lane solves its frames one after another and starts its next
            frame as soon as one is done, so the batches stay full. With ``sequence=True`` the
            lanes are ``chunk * threads`` contiguous segments; else a thread's frames dealt out
            over ``chunk`` lanes. More lanes fill the batches better but, with ``sequence``,
            cut the frames into shorter segments (more iterations a frame); the bench's
            ``meshik_by_chunk`` records both.
        return_points : bool
            Also return the meshes.
        raise_on_failure : bool
            Raise :class:`~lipsync.errors.ConvergenceError` if a frame hits ``max_iter``.
        sequence : bool
            The frames are a sequence (consecutive frames of a clip). The frames are split
            into ``chunk`` contiguous segments solved side by side; within a segment each
            frame starts from ``w0`` or from the previous frame's solution plus the change of
            ``w0`` between the two frames, whichever has the lower energy, and takes the
            previous frame's Schur complement as its first Gauss-Newton model (refreshed
            after ``refresh`` iterations or a shortened step). The gradient is exact, so this
            changes the path, not the minimum (where the energy has several minima, a frame
            can settle in another one than from ``w0`` alone); it needs far fewer Poisson
            solves. False: every frame on its own from ``w0`` with a fresh Schur complement
            (the reference path).
        secant : bool
            BFGS-update the Gauss-Newton model between Schur complements with the exact
            gradients' change along each step taken: that adds the curvature Gauss-Newton leaves
            out (the blend's second derivatives against the residual), so a reused model
            improves instead of going stale. False: the model is only ever a Schur complement.
        threads : int
            Threads that share the lanes out; the kernels, solves and matrix products run
            without the GIL (the bookkeeping between them holds it). Each frame follows the
            same path whatever the number of threads and lanes: the results agree to
            round-off (matrix products of other widths).
        prior : (T, K) float, optional
            The weights the ridge pulls toward (e.g. the NNLS weights that made the targets);
            default ``w0`` (or, without ``w0``, the linear least-squares start).
        strength : float
            Ridge strength (>= 0, dimensionless). The ridge's curvature is ``strength`` times
            ``h``, the mean curvature of the Gauss-Newton model (the K x K Schur complement,
            half the Hessian of the eliminated energy) at equal weights ``1/K`` for this control
            set over the directions that change the shape, not the weights' sum
            (:meth:`ridge_scale`): at 1 the ridge is as stiff as an average shape direction of
            the mesh energy, so a strength far below 1 leaves well-determined directions nearly
            as they are and pins the flat ones (several examples that move the controls alike).
            The scale depends on the mesh, examples and controls only, so a frame's solution
            does not depend on the frames solved with it. 0 (default): the plain MeshIK energy,
            evaluated exactly as without a prior.

        Returns
        -------
        MeshIKResult
            Its ``energy`` is the energy minimised (with the ridge term when ``strength > 0``).
        """
        strength = float(strength)
        if not (np.isfinite(strength) and strength >= 0):
            raise InputError(f"strength must be a finite number >= 0, got {strength}", self.name)
        with _single_threaded_blas():
            return self._solve(control_ids, targets, w0, tol, max_iter, refresh, chunk, return_points,
                               raise_on_failure, sequence, secant, threads, prior, strength)

    def _control_setup(self, control_ids):
        """What the solves of one control set share: ``(ids, anchors, fixed_ids, system, D,
        schur_init, DLD)`` (:meth:`_hessian` for the last three)."""
        n, K = self.n_vertices, self.n_examples
        ids = np.asarray(control_ids)
        if ids.ndim != 1 or len(ids) == 0 or not np.issubdtype(ids.dtype, np.integer):
            raise InputError("control_ids must be a non-empty 1-D integer array", self.name)
        if ids.min() < 0 or ids.max() >= n:
            raise InputError(f"control vertex ids must be in 0..{n - 1}, got {ids.min()}..{ids.max()}",
                             self.name)
        if len(np.unique(ids)) != len(ids):
            raise InputError("control_ids contains duplicates", self.name)
        # controls take precedence over anchors; an auto-anchor is dropped where its
        # component holds a control vertex (the control pins it)
        anchors = np.setdiff1d(self._user_anchors, ids)
        auto = self.auto_anchors_[~np.isin(self._label[self.auto_anchors_], self._label[ids])]
        anchors = np.union1d(anchors, auto)
        fixed_ids = np.concatenate([anchors, ids])
        system = self._system(fixed_ids)
        D = np.zeros((K, len(fixed_ids), 3))
        D[:, :len(anchors)] = self._anchor_delta(anchors)
        DCf = D.transpose(1, 2, 0).reshape(len(fixed_ids), 3 * K)
        # every frame's Schur right-hand sides start from the static triangles' part, less the
        # fixed vertices' pull on the free ones (their rows only)
        schur_init = np.repeat(self._g0[:, :, None], K, axis=2)
        schur_init[system.free] -= (system.L_fC @ DCf).reshape(len(system.free), 3, K)
        LCC = self.L[fixed_ids][:, fixed_ids]
        DLD = np.einsum("ack,acl->kl", DCf.reshape(-1, 3, K), (LCC @ DCf).reshape(-1, 3, K))
        return ids, anchors, fixed_ids, system, D, schur_init, DLD

    def ridge_scale(self, control_ids):
        """The unit of :meth:`solve`'s ridge ``strength``: the mean curvature of the Gauss-Newton
        model (the K x K Schur complement) at equal weights ``1/K`` with these controls, over
        the directions that keep the weights' sum (``trace(P H P) / (K - 1)``, ``P = I - 1
        1^T / K``; with one example, ``H`` itself).

        The direction that scales all weights together scales the whole mesh's deformation
        gradients, static triangles included, and on a head is orders of magnitude stiffer than
        the directions that change the shape (on the ICT head with 20 sculpts about 20 times
        the mean diagonal): a unit that included it would make any useful strength pin the
        shape directions to the prior.

        Parameters
        ----------
        control_ids : (c,) int

        Returns
        -------
        float
            Energy units (mesh units squared times area) per squared weight.
        """
        with _single_threaded_blas():
            return self._ridge_scale(self._control_setup(control_ids))

    def _ridge_scale(self, setup):
        ids, anchors, fixed_ids, system, D, schur_init, DLD = setup
        key = tuple(fixed_ids.tolist())
        if key not in self._ridge_scales:
            K = self.n_examples
            H = self._hessian(system, np.full((1, K), 1.0 / K), D, schur_init, DLD, fixed_ids)[0]
            if K == 1:
                self._ridge_scales[key] = float(H[0, 0])
            else:
                P = np.eye(K) - 1.0 / K
                self._ridge_scales[key] = float(np.trace(P @ H @ P) / (K - 1))
        return self._ridge_scales[key]

    def _solve(self, control_ids, targets, w0, tol, max_iter, refresh, chunk, return_points,
               raise_on_failure, sequence, secant, threads, prior, strength):
        n, K = self.n_vertices, self.n_examples
        if refresh is None:
            refresh = 10 if sequence else 5
        ids, anchors, fixed_ids, system, D, schur_init, DLD = self._control_setup(control_ids)
        Yt = np.asarray(targets, dtype=np.float64)
        if Yt.ndim == 2:
            Yt = Yt[None]
        if Yt.shape[1:] != (len(ids), 3):
            raise InputError(f"targets must have shape (T, {len(ids)}, 3), got {Yt.shape}", self.name)
        _check_finite(Yt, "targets", self.name)
        T = len(Yt)
        W = self.linear_weights(ids, Yt) if w0 is None else self._check_weights(w0).copy()
        if len(W) != T:
            raise InputError(f"w0 has {len(W)} frames, targets have {T}", self.name)
        if strength > 0:
            P = W.copy() if prior is None else self._check_weights(prior)
            if len(P) != T:
                raise InputError(f"prior has {len(P)} frames, targets have {T}", self.name)
        base = np.concatenate([self.rest_V[anchors][None].repeat(T, 0), Yt], axis=1)

        iters = np.zeros(T, dtype=np.int64)
        conv = np.zeros(T, dtype=bool)
        energy = np.zeros(T)
        points = np.empty((T, n, 3)) if return_points else None
        err = np.zeros(T)
        threads = max(1, int(threads))
        if sequence:
            # the frames in contiguous segments, chunk a thread; a lane solves one segment in order,
            # carrying each frame's solution and Schur complement to the next; the threads
            # share the segments out
            nseg = max(1, min(chunk * threads, T))
            bounds = np.linspace(0, T, nseg + 1).astype(np.int64)
            segments = [np.arange(bounds[i], bounds[i + 1]) for i in range(nseg)]
            work = [[segments[i] for i in group] for group in np.array_split(np.arange(nseg), min(threads, nseg))]
        else:  # every frame on its own: a thread's frames dealt out over chunk lanes
            mine = [np.arange(i, T, threads) for i in range(min(threads, T))]
            work = [[f[i::chunk] for i in range(min(chunk, len(f)))] for f in mine]

        def finish(f, w, x, n_iter, ok, e):
            W[f], iters[f], conv[f], energy[f] = w, n_iter, ok, e
            err[f] = np.linalg.norm(x[ids] - Yt[f], axis=1).max()
            if return_points:
                points[f] = x

        W0 = W.copy()

        def energies(Wn, frames):
            return self._energies(system, Wn, base[frames], D, fixed_ids)

        def gradients(state, rows):
            return self._gradients(system, state, rows, D, fixed_ids)

        def model(Wn):
            return self._hessian(system, Wn, D, schur_init, DLD, fixed_ids)

        if strength > 0:
            rho = strength * self._ridge_scale((ids, anchors, fixed_ids, system, D, schur_init, DLD))
            energies, gradients, model = with_ridge(energies, gradients, model, P, rho)

        def run(lanes):
            solve_lanes(lanes, W0, energies, gradients, model, tol, max_iter, refresh, secant, sequence, finish)

        _run_shared(run, work)
        if raise_on_failure and not conv.all():
            raise ConvergenceError(f"MeshIK did not converge in {max_iter} iterations for "
                                   f"{int((~conv).sum())} of {T} frames; raise max_iter or tol")
        return MeshIKResult(W, points, iters, conv, energy, err)

    def _energies(self, system, W, base, D, fixed_ids):
        """Energies (T,) at W from the first half of the Poisson solve, and the state from which
        one call of :meth:`_gradients` finishes the frames it is asked for (in this thread's work
        arrays: valid until its next evaluation).

        With ``b`` the right-hand side and ``x_C`` the fixed vertices, the minimum over the free
        vertices is ``E = c + x_C^T A_CC x_C - 2 x_C . b_C - |y|^2`` with ``y = L^-1 P (b_f -
        A_fC x_C)`` and ``c = sum_t a_t |M_t B_t|^2``: the losing one of two candidate starts
        costs no second half-solve and no residual pass. (``c`` and ``|y|^2`` nearly cancel: on
        the ICT head ``c`` is 2-5e4 times ``E``, and this energy was within 6e-9 of the
        residual's, relative. Enough to choose between starts, where a closer call means
        equally good starts; the line search takes the residual's energy.)
        """
        n, T, n_fixed = self.n_vertices, len(W), len(fixed_ids)
        rhs, fwf = self._rhs(W)
        xC = self._fixed_positions(W, D, base)
        xCf = xC.reshape(n_fixed, 3 * T)
        y, sq = system.factor.lower_rows(rhs.reshape(n, 3 * T), system.free, minus=system.L_fC @ xCf,
                                         out=self._buffer("lower", system.factor.lower_shape(3 * T)))
        fixed_term = ((system.L_CC @ xCf - 2.0 * rhs[fixed_ids].reshape(n_fixed, 3 * T)) * xCf).sum(axis=0)
        s = W.sum(axis=1)
        E = fwf + self._c_static * s * s + (fixed_term - sq).reshape(3, T).sum(axis=0)
        return E, (W, rhs, xC, y)

    def _gradients(self, system, state, frames, D, fixed_ids):
        """Energy (t,), negative half-gradient psi^T A e (t, K) and mesh x (n, 3, t) of the
        ``frames`` (t,) of an :meth:`_energies` state: the second half of their solves and the
        residual pass."""
        W, rhs, xC, y = state
        n, T, t = self.n_vertices, len(W), len(frames)
        columns = (np.arange(3)[:, None] * T + np.asarray(frames)[None, :]).reshape(-1)
        x = np.empty((n, 3, t))
        system.factor.upper_rows(y, 3 * T, columns, system.free, x.reshape(n, 3 * t))
        x[system.fixed] = xC[:, :, frames]
        Wt = np.ascontiguousarray(W[frames])
        E, grad = kern.residual(self._E2, Wt, x, self._tri, self._g, self._area)
        Es, gs = kern.static_residual(x, Wt.sum(axis=1), self._s_tri, self._s_g, self._s_area, self._s_B)
        # the fixed vertices move with w (anchors follow the linear blend): their residual force
        gtwe_C = (system.L_C @ x.reshape(n, -1)).reshape(len(fixed_ids), 3, -1) - rhs[fixed_ids][:, :, frames]
        return E + Es, grad + gs[:, None] - np.einsum("kac,act->tk", D, gtwe_C), x

    def _hessian(self, system, W, D, schur_init, DLD, fixed_ids):
        """Gauss-Newton K x K Schur complement psi^T A (I - P) psi for frames (t, K, K)."""
        n, K, nt = self.n_vertices, self.n_examples, len(W)
        if self._E2_columns is None:
            self._E2_columns = kern.example_columns(self._E2)
        jtwj, gtwj = kern.schur_terms(self._E2_columns, np.ascontiguousarray(W), self._tri, self._coef,
                                      self._area, schur_init)  # gtwj (n, t, 3, K)
        Dflat = D.transpose(1, 2, 0).reshape(-1, K)  # (|C|*3, K)
        gC = gtwj[fixed_ids].transpose(1, 0, 2, 3).reshape(nt, -1, K)  # (t, |C|*3, K)
        cross = np.matmul(Dflat.T[None], gC)
        H = jtwj + self._c_static - cross - cross.transpose(0, 2, 1) + DLD
        # gf^T A_ff^-1 gf = Y^T Y with Y = L^-1 P gf: half a solve, a frame's columns a block
        Y, _ = system.factor.lower_rows(gtwj.reshape(n, nt * 3 * K), system.free, block=3 * K)
        Y = Y.reshape(nt, -1, K)
        H -= np.matmul(Y.transpose(0, 2, 1), Y)
        H = 0.5 * (H + H.transpose(0, 2, 1))
        return H + 1e-10 * np.trace(H, axis1=1, axis2=2)[:, None, None] * np.eye(K)
