"""What every mouth model shares: the line it animates, the targets it learns, its output.

A mouth model maps a **line** (its timed phones and, where it has one, its audio) to a
trajectory of key-shape weights, (T, K), at any frame times. It is fitted on training
clips: each a line plus the clip's real weights at its video frame times (the cross-mapped
MeshIK weights of one character; NaN rows for frames without tracking).

Every model (:class:`MouthModel` subclasses) follows scikit-learn's conventions
(hyperparameters in the constructor, ``fit`` returns self, learned attributes end in ``_``)
and shares three things:

- **Offset.** ``offset_`` (s, learned by cross-validation or given) is a global lag of the
  mouth behind the sound: the weights shown at frame time t are predicted for the speech
  at t − offset (negative: the lips lead the voice). It absorbs the constant lead/lag
  between a corpus' audio (and the phone times aligned on it) and its video.
- **Output.** Each frame's weights sum to one, as the real weights do (key-shape blends sum
  to one): the learned models clip at 0 and divide by the sum (:func:`normalize_weights`);
  the seed's Eq. 2 divides by the sum only (:func:`lipsync.synthesis.normalize_rows`), so that
  it computes what the seed computes.
- **Folds.** Cross-validation is by clip: clip i of the training list is in fold
  i mod ``n_folds``, so no clip is split between fitting and scoring; the score is the root
  mean square weight error over the held-out frames (:func:`cv_rmse`).
"""

from dataclasses import dataclass, field

import numpy as np
from sklearn.base import BaseEstimator

from lipsync.errors import InputError

AUDIO_SR = 16000


@dataclass(frozen=True)
class Line:
    """One line: its timed phones and, optionally, its audio.

    Attributes
    ----------
    id : str
        Utterance or clip id, named in error messages.
    phones : tuple of (start_s, end_s, label)
        Timed phones (lipsync phone set), in order.
    audio : ndarray, (n,) float32, optional
        Mono samples at ``sr`` Hz; None for a line without audio.
    sr : int
        Sample rate of ``audio``.
    """

    id: str
    phones: tuple
    audio: np.ndarray | None = field(default=None, repr=False, compare=False)
    sr: int = AUDIO_SR

    @property
    def duration(self):
        """End of the last phone, or of the audio if longer (s)."""
        end = max((float(e) for _, e, _ in self.phones), default=0.0)
        if self.audio is not None:
            end = max(end, len(self.audio) / float(self.sr))
        return end


def load_line(line_id, textgrid, audio=None):
    """A :class:`Line` from a phone TextGrid and an optional audio file (read at 16 kHz).

    Parameters
    ----------
    line_id : str
    textgrid : str or os.PathLike
        Praat TextGrid with a ``phones`` tier (:func:`lipsync.alignment.read_textgrid`).
    audio : str or os.PathLike, optional
        Any file :func:`lipsync.audio.load_audio` reads.
    """
    from lipsync.alignment import read_textgrid
    from lipsync.audio import load_audio

    phones = tuple(read_textgrid(textgrid).phones)
    samples = None if audio is None else load_audio(audio, sr=AUDIO_SR)
    return Line(str(line_id), phones, samples, AUDIO_SR)


def frame_times(duration, fps, n_frames=None):
    """Frame times t / fps of a line: ``n_frames`` of them, by default ceil(duration × fps)."""
    fps = float(fps)
    if not fps > 0:
        raise InputError(f"fps must be positive, got {fps}")
    n = max(1, int(np.ceil(float(duration) * fps - 1e-9))) if n_frames is None else int(n_frames)
    return np.arange(n) / fps


def normalize_weights(W):
    """Weights clipped at 0, each frame divided by its sum (all-zero frames stay zero)."""
    W = np.clip(np.asarray(W, dtype=float), 0.0, None)
    total = W.sum(axis=1, keepdims=True)
    return np.divide(W, total, out=np.zeros_like(W), where=total > 1e-12)


def fold_of(n_clips, n_folds):
    """Fold of each clip (i mod n_folds, with 2 ≤ n_folds ≤ n_clips)."""
    n_folds = max(2, min(int(n_folds), int(n_clips)))
    return np.arange(int(n_clips)) % n_folds, n_folds


def cv_rmse(squared_error, count):
    """Root mean square error from summed squared errors and counts (NaN for no count)."""
    count = np.asarray(count, dtype=float)
    return np.sqrt(np.divide(squared_error, count, out=np.full(np.shape(squared_error), np.nan), where=count > 0))


def check_training(lines, targets, audio_for=None):
    """Validate training data: as many lines as targets, each target ``(times (T,), weights (T, K))``.

    ``audio_for`` names a model that reads audio (e.g. ``"context"``): every line must then
    carry audio.

    Returns
    -------
    list of (Line, times ndarray (T,), weights ndarray (T, K), valid ndarray (T,) bool)

    Raises
    ------
    InputError
        Fewer than 2 clips, mismatched counts, a malformed target (named by its line), K
        differing between clips, no valid frame at all, or a line without audio for a model
        that reads audio (named).
    """
    lines, targets = list(lines), list(targets)
    if len(lines) != len(targets):
        raise InputError(f"{len(lines)} lines but {len(targets)} weight tracks")
    if len(lines) < 2:
        raise InputError(f"a mouth model needs at least 2 training clips, got {len(lines)}")
    out, k = [], None
    for line, target in zip(lines, targets):
        try:
            times, weights = target
        except (TypeError, ValueError):
            raise InputError("target is not a (times, weights) pair", line.id) from None
        times = np.asarray(times, dtype=float)
        weights = np.asarray(weights, dtype=float)
        if weights.ndim != 2 or times.shape != (len(weights),) or not np.isfinite(times).all():
            raise InputError(f"weights {weights.shape} and times {times.shape} do not match", line.id)
        if k is None:
            k = weights.shape[1]
        elif weights.shape[1] != k:
            raise InputError(f"weights have {weights.shape[1]} dimensions, other clips {k}", line.id)
        if audio_for is not None and line.audio is None:
            raise InputError(f"the {audio_for} model uses audio (audio: true), but this training clip has none",
                             line.id)
        out.append((line, times, weights, np.isfinite(weights).all(axis=1)))
    if not any(v.any() for *_, v in out):
        raise InputError("no training frame has finite weights")
    return out


class MouthModel(BaseEstimator):
    """Base class: offset handling, output normalisation, the predict entry points."""

    kind = None
    #: Whether ``fit`` takes a ``metric`` of the weight error (:func:`lipsync.models.fit_model`).
    takes_metric = False

    def _check_fitted(self):
        if not hasattr(self, "offset_"):
            raise RuntimeError(f"{type(self).__name__} is not fitted; call fit() or load_model() first")

    def predict(self, line, times):
        """Key-shape weights of ``line`` at frame times ``times`` (s).

        Parameters
        ----------
        line : Line
        times : array_like, (T,) float

        Returns
        -------
        ndarray, (T, K)
            Each row summing to one (module docstring, Output).
        """
        self._check_fitted()
        times = np.asarray(times, dtype=float)
        return self._predict(line, times - self.offset_)

    def predict_frames(self, line, fps, n_frames=None):
        """:meth:`predict` at t / fps, t = 0 .. ``n_frames`` − 1 (default: the line's length)."""
        return self.predict(line, frame_times(line.duration, fps, n_frames))

    def _predict(self, line, times):  # pragma: no cover - abstract
        raise NotImplementedError
