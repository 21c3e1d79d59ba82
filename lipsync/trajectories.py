"""The per-line trajectory file: one line's key-shape weights as animated.

NPZ (written atomically with fixed zip times, :func:`lipsync.atomic.save_npz`), one per
line and character (``results/trajectories/<character>/<id>.npz``):

``weights`` (T, K) float
    Key-shape weights of frame t, shown at time t / fps; rows sum to one.
``fps`` () float
    Frames per second.
``time`` (T,) float
    t / fps, s.
``duration`` () float
    The line's length in seconds.
``model`` () str
    The mouth model's kind that made it (:mod:`lipsync.models`).

:func:`resample_trajectory` reads a trajectory sampled at t / fps at other times (e.g. a
clip's video frame timestamps).
"""

import numpy as np

from lipsync.errors import InputError

FIELDS = ("weights", "fps", "time", "duration", "model")


def write_trajectory(path, weights, fps, duration, model):
    """Write a trajectory file (module docstring)."""
    from lipsync.atomic import save_npz

    weights = np.asarray(weights, dtype=float)
    save_npz(path, weights=weights, fps=np.asarray(float(fps)), time=np.arange(len(weights)) / float(fps),
             duration=np.asarray(float(duration)), model=np.asarray(str(model)))


def read_trajectory(path):
    """Read a trajectory file: ``(weights (T, K), fps, {"duration", "model"})``.

    Raises
    ------
    InputError
        A missing or unreadable file, or one without the fields.
    """
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [f for f in FIELDS if f not in npz.files]
            if missing:
                raise InputError(f"trajectory file lacks {missing}", path)
            weights, fps = np.asarray(npz["weights"], dtype=float), float(npz["fps"])
            info = {"duration": float(npz["duration"]), "model": str(npz["model"])}
    except InputError:
        raise
    except FileNotFoundError:
        raise InputError("trajectory file not found", path) from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"not a trajectory file ({exc})", path) from None
    return weights, fps, info


def resample_trajectory(trajectory, fps, times):
    """Values of a trajectory sampled at t / fps, read at other times (linear interpolation).

    Parameters
    ----------
    trajectory : ndarray, (T, K)
    fps : float
    times : ndarray, (n,)
        Seconds; held at the ends outside [0, (T-1)/fps].

    Returns
    -------
    ndarray, (n, K)
    """
    trajectory = np.asarray(trajectory, dtype=float)
    grid = np.arange(len(trajectory)) / float(fps)
    times = np.asarray(times, dtype=float)
    if len(grid) == len(times) and np.allclose(grid, times, atol=1e-6, rtol=0):
        return trajectory
    return np.stack([np.interp(times, grid, trajectory[:, k]) for k in range(trajectory.shape[1])], axis=1)
