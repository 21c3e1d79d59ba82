"""Gauss-Newton on the weights of many frames at once, in lanes (:meth:`lipsync.meshik.MeshIK.solve`).

A *lane* solves its frames one after another; the current frames of all lanes are evaluated
together, and a lane whose frame is done starts its next frame in the same evaluation, so the
batch stays full until the lanes run out. :class:`Lanes` holds the state of every lane, one
row a lane; :func:`solve_lanes` drives them. What an evaluation is (the MeshIK energy, its
gradient and Gauss-Newton model) comes in as three functions, so this module holds only the
iteration: model, step, step halving, stopping, and the hand-over from one frame to the next.
"""

import numpy as np

#: A frame also stops when its next (model) step is below this fraction of ``tol``. (The model's
#: step estimates the distance to the minimum but underestimates it where the convergence is
#: linear: at 1 the weights ended up to 1.02 tol from a tight reference, at 0.5 within tol.)
PREDICTED_STOP = 0.5

#: Steps are halved at most this many times while the energy would rise.
MAX_HALVINGS = 11

# what a lane does next
START, STEP, TRIAL, IDLE = 0, 1, 2, 3


def bfgs_update(H, s, y):
    """BFGS update of models H (t, K, K) with steps s (t, K) and gradient changes y (t, K).

    A model whose pair has no positive curvature (``s.y`` or ``s.H s`` not positive) is left
    as it is.
    """
    Hs = np.einsum("tkl,tl->tk", H, s)
    sHs = np.einsum("tk,tk->t", s, Hs)
    sy = np.einsum("tk,tk->t", s, y)
    ok = (sy > 1e-12 * np.linalg.norm(s, axis=1) * np.linalg.norm(y, axis=1)) & (sHs > 0)
    safe = lambda v: np.where(ok, v, 1.0)[:, None, None]  # noqa: E731
    upd = y[:, :, None] * y[:, None, :] / safe(sy) - Hs[:, :, None] * Hs[:, None, :] / safe(sHs)
    return H + np.where(ok[:, None, None], upd, 0.0)


class Lanes:
    """The Gauss-Newton state of ``l`` lanes over ``K`` weights, one row a lane.

    Parameters
    ----------
    frames : list of (f,) int
        The frame ids of each lane, in the order the lane solves them.
    K : int
        Number of weights.

    Attributes
    ----------
    frames : list of (f,) int
        The frame ids each lane solves, in order.
    position : (l,) int
        Index into its ``frames`` of the lane's current frame.
    phase : (l,) int
        ``START`` (a new frame: evaluate its start), ``STEP`` (at an iterate: model and step),
        ``TRIAL`` (a step to evaluate), ``IDLE`` (no frame left).
    frame : (l,) int
        The current frame (-1 when idle).
    w, energy, gradient : (l, K), (l,), (l, K) float
        The current iterate, its energy and negative half-gradient.
    mesh : list of (x, column) or None
        The evaluated batch ``x`` (n, 3, t) that holds the current iterate's mesh, and its
        column. (Not copied out of the batch: strided copies of every batch's columns cost a
        tenth of an evaluation.)
    iterations : (l,) int
        Gauss-Newton iterations of the current frame.
    model : (l, K, K) float
        The Gauss-Newton model (a Schur complement, BFGS-updated with ``secant``).
    stale : (l,) bool
        Compute a fresh model before the next step.
    step, scale, halvings : (l, K) float, (l,) float, (l,) int
        The step being tried, the fraction of it taken (halved while the energy would rise)
        and how often it was halved.
    step_gradient : (l, K) float
        The gradient where the current step started.
    last_step, last_gradient : (l, K) float
        The last step taken (scaled) and the gradient where it started: the BFGS pair.
    has_pair : (l,) bool
        ``last_step`` and ``last_gradient`` belong to the current frame and the step was taken.
    carries : (l,) bool
        The next frame starts from this lane's previous solution (and its model).
    carried_offset : (l, K) float
        The previous frame's solution less its ``w0``: the next frame's moved start is its own
        ``w0`` plus this.
    carried_model : (l, K, K) float
        The previous frame's model.
    """

    def __init__(self, frames, K):
        nl = len(frames)
        self.frames = frames
        self.position = np.zeros(nl, dtype=np.int64)
        self.phase = np.array([START if len(lane) else IDLE for lane in frames])
        self.frame = np.array([lane[0] if len(lane) else -1 for lane in frames], dtype=np.int64)
        self.w, self.gradient, self.energy = np.zeros((nl, K)), np.zeros((nl, K)), np.zeros(nl)
        self.mesh = [None] * nl
        self.iterations = np.zeros(nl, dtype=np.int64)
        self.model, self.stale = np.zeros((nl, K, K)), np.ones(nl, bool)
        self.step, self.scale, self.halvings = np.zeros((nl, K)), np.ones(nl), np.zeros(nl, dtype=np.int64)
        self.step_gradient = np.zeros((nl, K))
        self.last_step, self.last_gradient, self.has_pair = np.zeros((nl, K)), np.zeros((nl, K)), np.zeros(nl, bool)
        self.carries, self.carried_offset = np.zeros(nl, bool), np.zeros((nl, K))
        self.carried_model = np.zeros((nl, K, K))

    def in_phase(self, phase):
        """The lanes in ``phase``, (j,) int."""
        return np.nonzero(self.phase == phase)[0]

    def finish(self, lanes, converged, w0, carry, finish):
        """Hand the current frames of ``lanes`` to ``finish`` and move the lanes to their next frame.

        Parameters
        ----------
        lanes : (j,) int
        converged : bool
            Passed on to ``finish``.
        w0 : (T, K) float
            The frames' starts (the carried offset is taken against them).
        carry : bool
            The lanes' next frames may start from these solutions (:func:`solve_lanes`).
        finish : callable
            As in :func:`solve_lanes`.
        """
        for l in lanes:
            x, column = self.mesh[l]
            finish(self.frame[l], self.w[l].copy(), x[:, :, column], self.iterations[l], converged, self.energy[l])
            self.carried_offset[l] = self.w[l] - w0[self.frame[l]]
            self.carried_model[l], self.carries[l] = self.model[l], carry
            self.mesh[l] = None
            self.position[l] += 1
            if self.position[l] < len(self.frames[l]):
                self.frame[l], self.phase[l] = self.frames[l][self.position[l]], START
            else:
                self.frame[l], self.phase[l] = -1, IDLE


def solve_lanes(frames, w0, energies, gradients, model, tol, max_iter, refresh, secant, carry, finish):
    """Gauss-Newton for the frames of every lane, calling ``finish`` for each frame as it is done.

    Parameters
    ----------
    frames : list of (f,) int
        The frame ids of each lane, in the order the lane solves them.
    w0 : (T, K) float
        Every frame's start.
    energies : callable
        ``energies(W (b, K), frames (b,)) -> (E (b,), state)``: the energies of weights for
        these frames, and the state from which ``gradients`` finishes any of them.
    gradients : callable
        ``gradients(state, rows (t,)) -> (E (t,), g (t, K), x (n, 3, t))``: the energy,
        negative half-gradient and mesh of some rows of an ``energies`` call.
    model : callable
        ``model(W (t, K)) -> (t, K, K)``: fresh Gauss-Newton models (Schur complements).
    tol : float
        A frame stops when its step satisfies ``max|dw| <= tol * max(1, max|w|)``, or (after
        one step) when its model's next step is below ``PREDICTED_STOP`` times that bound.
    max_iter : int
        Iterations per frame at most (then it stops, not converged).
    refresh : int
        Fresh model every ``refresh`` iterations (0: only at a start and after shortened steps).
    secant : bool
        BFGS-update the model with the exact gradients' differences between iterates, which
        adds the curvature Gauss-Newton leaves out (the blend's second derivatives against the
        residual) and makes a reused model improve.
    carry : bool
        A lane's frame starts from whichever of ``w0[frame]`` and the lane's previous solution
        plus ``w0[frame] - w0[previous frame]`` has the lower energy, with the previous frame's
        model (else from ``w0`` with a fresh model). Each frame's path depends only on the frame
        and its lane's previous frame, not on the other lanes.
    finish : callable
        ``finish(frame, w (K,), x (n, 3), iterations, converged, energy)``.

    Notes
    -----
    Steps are halved (up to ``MAX_HALVINGS`` times) while the energy would rise; a step that
    still does not descend is rejected and the frame stops there.
    """
    lanes = Lanes(frames, w0.shape[1])
    while True:
        # lanes at a new iterate: model, step, and stop when the step it predicts is tiny
        at = lanes.in_phase(STEP)
        spent = at[lanes.iterations[at] >= max_iter]
        if len(spent):
            lanes.finish(spent, False, w0, carry, finish)
            at = lanes.in_phase(STEP)
        if len(at):
            if refresh:
                due = at[(lanes.iterations[at] > 0) & (lanes.iterations[at] % refresh == 0)]
                lanes.stale[due] = True
            redo = at[lanes.stale[at]]
            if len(redo):
                lanes.model[redo] = model(lanes.w[redo])
                lanes.stale[redo] = False
            if secant:
                upd = at[lanes.has_pair[at]]
                if len(upd):
                    lanes.model[upd] = bfgs_update(lanes.model[upd], lanes.last_step[upd],
                                                   lanes.last_gradient[upd] - lanes.gradient[upd])
            steps = np.linalg.solve(lanes.model[at], lanes.gradient[at][..., None])[..., 0]
            tiny = (lanes.iterations[at] > 0) & (np.abs(steps).max(axis=1) <= PREDICTED_STOP * tol * np.maximum(
                1, np.abs(lanes.w[at]).max(axis=1)))
            lanes.finish(at[tiny], True, w0, carry, finish)
            go = at[~tiny]
            lanes.step[go], lanes.scale[go], lanes.halvings[go] = steps[~tiny], 1.0, 0
            lanes.step_gradient[go] = lanes.gradient[go]
            lanes.phase[go] = TRIAL
        starts, trials = lanes.in_phase(START), lanes.in_phase(TRIAL)
        if len(starts) == 0 and len(trials) == 0:
            return
        # one evaluation, in rows: the new frames' w0, the carried ones' moved starts, the trial
        # steps; a carried frame starts from the better of its two, with the previous frame's model
        carried = starts[lanes.carries[starts]]
        moved = w0[lanes.frame[carried]] + lanes.carried_offset[carried]
        trial_w = lanes.w[trials] + lanes.scale[trials, None] * lanes.step[trials]
        rows_w = np.concatenate([w0[lanes.frame[starts]], moved, trial_w])
        rows_frame = np.concatenate([lanes.frame[starts], lanes.frame[carried], lanes.frame[trials]])
        rows_e, state = energies(rows_w, rows_frame)
        n_starts, n_carried = len(starts), len(carried)
        chosen = np.arange(n_starts)  # the row each start goes on from
        if n_carried:
            start_of = np.searchsorted(starts, carried)
            better = rows_e[n_starts:n_starts + n_carried] < rows_e[start_of]
            chosen[start_of[better]] = n_starts + np.nonzero(better)[0]
        # only the chosen starts and the trials go on to gradients: in the results, the starts
        # and then the trials
        rows = np.concatenate([chosen, n_starts + n_carried + np.arange(len(trials))])
        rows_w = rows_w[rows]
        E, G, x = gradients(state, rows)
        lanes.w[starts], lanes.energy[starts], lanes.gradient[starts] = rows_w[:n_starts], E[:n_starts], G[:n_starts]
        for l, j in zip(starts, range(n_starts)):
            lanes.mesh[l] = (x, j)
        lanes.model[carried] = lanes.carried_model[carried]
        lanes.stale[starts] = ~lanes.carries[starts]
        lanes.iterations[starts], lanes.has_pair[starts], lanes.phase[starts] = 0, False, STEP
        # trial steps: halve where the energy would rise, else take them
        trial_rows = n_starts + np.arange(len(trials))
        worse = E[trial_rows] > lanes.energy[trials] * (1 + 1e-12)
        retry = worse & (lanes.halvings[trials] < MAX_HALVINGS)
        lanes.scale[trials[retry]] *= 0.5
        lanes.halvings[trials[retry]] += 1
        take = ~retry
        taken, taken_rows = trials[take], trial_rows[take]
        reject = worse[take]  # no descent along this step: keep the current state
        lanes.scale[taken[reject]] = 0.0
        ok = ~reject
        lanes.w[taken[ok]] = rows_w[taken_rows[ok]]
        lanes.energy[taken[ok]], lanes.gradient[taken[ok]] = E[taken_rows[ok]], G[taken_rows[ok]]
        for l, j in zip(taken[ok], taken_rows[ok]):
            lanes.mesh[l] = (x, j)
        lanes.iterations[taken] += 1
        taken_step = lanes.scale[taken, None] * lanes.step[taken]
        lanes.last_step[taken], lanes.last_gradient[taken] = taken_step, lanes.step_gradient[taken]
        lanes.has_pair[taken] = lanes.scale[taken] > 0
        lanes.stale[taken[lanes.scale[taken] < 1]] = True  # a shortened step: the reused model was poor
        small = np.abs(taken_step).max(axis=1) <= tol * np.maximum(1, np.abs(lanes.w[taken]).max(axis=1))
        lanes.finish(taken[small], True, w0, carry, finish)
        rest = taken[~small]
        lanes.finish(rest[lanes.iterations[rest] >= max_iter], False, w0, carry, finish)
        lanes.phase[rest[lanes.iterations[rest] < max_iter]] = STEP
