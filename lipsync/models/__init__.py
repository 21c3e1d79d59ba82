"""Mouth models: timed phones (+ the line's audio) → key-shape weight trajectory.

Three implementations of one interface (:class:`lipsync.models.base.MouthModel`):

``sequence``
    A dilated temporal convolutional network on each frame's phone and audio features,
    trained to the lip-landmark error (:class:`lipsync.models.sequence.SequenceModel`).
``context``
    Ridge regression on a window of phone context and the line's audio
    (:class:`lipsync.models.context.ContextModel`).
``ezzat``
    The seed's method: a Gaussian per phoneme and Eq. 2's smooth trajectory
    (:class:`lipsync.models.ezzat.EzzatModel`).

:func:`make_model` builds one from the config's ``model`` section, :func:`fit_model` fits it
(with the lip metric of the key-shapes for the models that take one); :func:`save_model` and
:func:`load_model` are the one owner of the learned file.

Model file (NPZ, written atomically with fixed zip times, so equal models give equal
bytes): ``format`` = ``"lipsync.mouth_model/1"``, ``kind``, ``params`` (JSON of the
constructor's hyperparameters), ``state`` (JSON of the learned scalars, dicts and lists),
and one array per learned array, named after its attribute.
"""

import json

import numpy as np

from lipsync.errors import InputError
from lipsync.models.base import Line, MouthModel, frame_times, load_line, normalize_weights
from lipsync.models.context import ContextModel
from lipsync.models.ezzat import EzzatModel
from lipsync.models.sequence import SequenceModel

__all__ = ["KINDS", "Line", "MouthModel", "ContextModel", "EzzatModel", "SequenceModel", "describe", "fit_model",
           "frame_times", "load_line", "load_model", "make_model", "normalize_weights", "save_model"]

#: Model kinds by name.
KINDS = {"sequence": SequenceModel, "context": ContextModel, "ezzat": EzzatModel}
FORMAT = "lipsync.mouth_model/1"


def make_model(kind, **params):
    """An unfitted model of ``kind`` with ``params`` (unknown names are an error).

    Raises
    ------
    InputError
        An unknown kind or parameter.
    """
    if kind not in KINDS:
        raise InputError(f"unknown model kind {kind!r}; known: {', '.join(KINDS)}")
    cls = KINDS[kind]
    unknown = set(params) - set(cls().get_params())
    if unknown:
        raise InputError(f"unknown {kind} model parameters: {', '.join(sorted(unknown))}")
    return cls(**params)


def fit_model(kind, lines, targets, keyshapes=None, **params):
    """A model of ``kind`` with ``params`` fitted on ``lines`` and ``targets``.

    Parameters
    ----------
    kind : str
    lines, targets
        As for the models' ``fit``.
    keyshapes : lipsync.keyshapes.KeyShapes, optional
        The key-shapes the weights blend: models that take a metric (``takes_metric``) then
        minimise the lip-landmark error (:func:`lipsync.metrics.lip_weight_metric`) instead
        of the weight error.
    **params
        Hyperparameters (:func:`make_model`).
    """
    model = make_model(kind, **params)
    if model.takes_metric and keyshapes is not None:
        from lipsync.landmarks import LIPS
        from lipsync.metrics import lip_weight_metric

        metric = lip_weight_metric(keyshapes.canonical_, LIPS, keyshapes.neutral_index_)
        return model.fit(lines, targets, metric=metric)
    return model.fit(lines, targets)


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return value


def save_model(path, model):
    """Write a fitted model to ``path`` (NPZ, module docstring) atomically."""
    from lipsync.atomic import save_npz

    model._check_fitted()
    state = model.learned_state()
    arrays = {k: v for k, v in state.items() if isinstance(v, np.ndarray)}
    scalars = {k: _jsonable(v) for k, v in state.items() if k not in arrays}
    save_npz(path, format=np.array(FORMAT), kind=np.array(model.kind),
             params=np.array(json.dumps(_jsonable(model.get_params()), sort_keys=True)),
             state=np.array(json.dumps(scalars, sort_keys=True)),
             **{f"array_{k}": v for k, v in arrays.items()})


def load_model(path):
    """Read a model written by :func:`save_model`.

    Raises
    ------
    InputError
        A missing or unreadable file, or one that is not a mouth model of a known kind.
    """
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z.files or str(z["format"]) != FORMAT:
                raise InputError(f"not a {FORMAT} file", path)
            kind = str(z["kind"])
            params = json.loads(str(z["params"]))
            state = json.loads(str(z["state"]))
            state.update({k[len("array_"):]: z[k] for k in z.files if k.startswith("array_")})
    except InputError:
        raise
    except FileNotFoundError:
        raise InputError("model file not found", path) from None
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise InputError(f"cannot read mouth model: {exc}", path) from None
    if kind not in KINDS:
        raise InputError(f"unknown model kind {kind!r}", path)
    for key, value in list(params.items()):
        if isinstance(value, list):
            params[key] = tuple(value)
    try:
        return KINDS[kind](**params).set_learned_state(state)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"inconsistent {kind} model file: {exc}", path) from None


def describe(model):
    """A fitted model in words and numbers, for reports: ``{"kind", "params", "learned", "cv_results"}``.

    ``learned`` holds the learned scalars (the chosen λ, α, offset, smoothing, …), not the
    arrays; ``cv_results`` the model's cross-validation table (``cv_results_``).
    """
    model._check_fitted()
    state = model.learned_state()
    learned = {k: _jsonable(v) for k, v in state.items()
               if k != "cv_results_" and not isinstance(v, (np.ndarray, dict, list, tuple))}
    return {"kind": model.kind, "params": _jsonable(model.get_params()), "learned": learned,
            "cv_results": _jsonable(getattr(model, "cv_results_", {}))}
