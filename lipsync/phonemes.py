"""Gaussian-phoneme model: mean and diagonal variance of the blend weights per phone.

For every phone p of the lipsync phone set (:data:`lipsync.arpabet.PHONES`, 39 ARPAbet
phones + ``sil``) the model holds μ_p (K,) and a diagonal Σ_p (K,) of the MeshIK weights of
the training frames labelled p. Silence is a phone (and a viseme class) of its own.

Fallbacks (so that every phone has statistics, whatever the training set holds):

- a phone with at least ``min_frames`` training frames keeps its own statistics;
- a phone with fewer frames, or none, takes the pooled statistics of its viseme class
  (all training frames of all phones of that class) if the class has ``min_frames`` frames;
- otherwise the ``nearest`` class of the viseme table is tried, and its nearest, and so on;
- if no class on that chain has enough frames, the pooled statistics of all frames are used.

Each phone taken from elsewhere is recorded in ``fallback_`` and named in a warning.

Variances are floored at ``variance_floor`` times the variance of that weight dimension over
all training frames (plus 1e-12), so a phone whose frames all share one value in a dimension
does not pin the trajectory with infinite precision.

Viseme table ``lipsync/data/visemes.tsv``: tab-separated, ``#`` comments, a header line
``phone viseme nearest``, one row per phone of the phone set (exactly the phone set).

Saved model, JSON (``.json``)::

    {"format": "lipsync.phoneme_model", "version": 1,
     "params": {"min_frames": 10, "variance_floor": 0.001, "viseme_table": null},
     "phones": ["aa", ...], "means": [[...], ...], "variances": [[...], ...],
     "counts": [..], "fallback": {"zh": "viseme:postalveolar", ...}}

or NPZ (``.npz``) with arrays ``phones`` (P,) str, ``means`` (P,K), ``variances`` (P,K),
``counts`` (P,) int, ``fallback_phones`` / ``fallback_sources`` (F,) str, and ``params``
(a 0-d str array holding the params JSON). Both are written atomically.
"""

import json
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from lipsync.arpabet import PHONES, normalize_phone
from lipsync.errors import InputError

FORMAT = "lipsync.phoneme_model"
VERSION = 1
_ABS_VARIANCE_FLOOR = 1e-12


def load_viseme_table(path=None):
    """Read a phone → viseme class table.

    Parameters
    ----------
    path : str or os.PathLike, optional
        A TSV as described in the module docstring; the packaged
        ``lipsync/data/visemes.tsv`` if omitted.

    Returns
    -------
    dict
        ``{phone: (viseme_class, nearest_class)}`` for every phone of :data:`PHONES`.

    Raises
    ------
    InputError
        If the file is missing, malformed, does not cover the phone set exactly, or names
        a nearest class that is not a class of the table.
    """
    if path is None:
        source = resources.files("lipsync") / "data" / "visemes.tsv"
        text, where = source.read_text(encoding="utf-8"), "lipsync/data/visemes.tsv"
    else:
        where = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise InputError(f"cannot read viseme table: {exc.strerror}", where) from None
    rows = [line.split("\t") for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if not rows or [c.strip() for c in rows[0]] != ["phone", "viseme", "nearest"]:
        raise InputError("viseme table must start with the header 'phone<TAB>viseme<TAB>nearest'", where)
    table = {}
    for lineno, row in enumerate(rows[1:], start=2):
        if len(row) != 3:
            raise InputError(f"row {lineno} ({row!r}) has {len(row)} columns, expected 3", where)
        phone, viseme, nearest = (c.strip() for c in row)
        phone = normalize_phone(phone, where)
        if phone in table:
            raise InputError(f"phone {phone!r} listed twice", where)
        table[phone] = (viseme, nearest)
    missing = [p for p in PHONES if p not in table]
    if missing:
        raise InputError(f"viseme table lacks phones {', '.join(missing)}", where)
    classes = {v for v, _ in table.values()}
    for phone, (viseme, nearest) in table.items():
        if nearest not in classes:
            raise InputError(f"nearest class {nearest!r} of phone {phone!r} is not a viseme class", where)
        if any(v == viseme and n != nearest for v, n in table.values()):
            raise InputError(f"class {viseme!r} names more than one nearest class", where)
    return table


class PhonemeModel:
    """Per-phone Gaussian (diagonal) of blend weights, with viseme-class fallbacks.

    Parameters
    ----------
    min_frames : int
        Fewest training frames for a phone (or a viseme class) to use its own statistics.
    variance_floor : float
        Variances are at least ``variance_floor`` × the variance of that dimension over
        all training frames (plus 1e-12).
    viseme_table : str or os.PathLike, optional
        Phone → viseme table (see :func:`load_viseme_table`); the packaged one if None.

    Attributes
    ----------
    phones_ : tuple of str, (P,)
        The phone set, in :data:`lipsync.arpabet.PHONES` order.
    means_ : ndarray, (P, K)
    variances_ : ndarray, (P, K)
        Diagonal covariances, floored.
    counts_ : ndarray of int, (P,)
        Training frames per phone (0 for unseen phones).
    fallback_ : dict
        ``{phone: source}`` for every phone not using its own frames; source is
        ``"viseme:<class>"`` (its own class), ``"nearest:<class>"`` (a class down the
        nearest chain) or ``"all"`` (all training frames).
    """

    def __init__(self, min_frames=10, variance_floor=1e-3, viseme_table=None):
        self.min_frames = min_frames
        self.variance_floor = variance_floor
        self.viseme_table = viseme_table

    def get_params(self, deep=True):
        """Hyperparameters as a dict (scikit-learn convention)."""
        return {"min_frames": self.min_frames, "variance_floor": self.variance_floor,
                "viseme_table": self.viseme_table}

    def set_params(self, **params):
        """Set hyperparameters (scikit-learn convention); returns self."""
        for key, value in params.items():
            if key not in self.get_params():
                raise ValueError(f"unknown parameter {key!r}")
            setattr(self, key, value)
        return self

    def fit(self, weights, labels, source=None):
        """Estimate μ and Σ per phone.

        Parameters
        ----------
        weights : array_like, (N, K) float
            Blend weights of N training frames.
        labels : sequence of str, (N,)
            Phone label of each frame, any spelling :func:`normalize_phone` accepts.
        source : str, optional
            Clip or file the data came from, named in error messages.

        Returns
        -------
        self

        Raises
        ------
        InputError
            If weights are not a finite non-empty (N, K) array, labels do not have N
            entries, or a label is not a phone.
        """
        weights = np.asarray(weights, dtype=float)
        if weights.ndim != 2 or weights.shape[0] == 0 or weights.shape[1] == 0:
            raise InputError(f"weights must be a non-empty (N, K) array, got shape {weights.shape}", source)
        if not np.all(np.isfinite(weights)):
            raise InputError("weights contain NaN or infinite values", source)
        labels = np.asarray(labels, dtype=object)
        if labels.shape != (weights.shape[0],):
            raise InputError(f"labels must have shape ({weights.shape[0]},), got {labels.shape}", source)
        if int(self.min_frames) < 1 or not float(self.variance_floor) >= 0:
            raise InputError("min_frames must be >= 1 and variance_floor >= 0", source)
        table = load_viseme_table(self.viseme_table)

        phone_index = {p: i for i, p in enumerate(PHONES)}
        uniq, inverse = np.unique(labels.astype(str), return_inverse=True)
        frame_phone = np.array([phone_index[normalize_phone(str(u), source)] for u in uniq])[inverse]

        classes = sorted({v for v, _ in table.values()})
        class_index = {c: i for i, c in enumerate(classes)}
        phone_class = np.array([class_index[table[p][0]] for p in PHONES])
        floor = float(self.variance_floor) * weights.var(axis=0) + _ABS_VARIANCE_FLOOR

        p_mean, p_var, p_count = _group_stats(weights, frame_phone, len(PHONES))
        c_mean, c_var, c_count = _group_stats(weights, phone_class[frame_phone], len(classes))
        all_mean, all_var = weights.mean(axis=0), weights.var(axis=0)

        means, variances, fallback = p_mean.copy(), p_var.copy(), {}
        for i, phone in enumerate(PHONES):
            if p_count[i] >= self.min_frames:
                continue
            source_name, mean, var = "all", all_mean, all_var
            for depth, cls in enumerate(_class_chain(table, phone)):
                if c_count[class_index[cls]] >= self.min_frames:
                    kind = "viseme" if depth == 0 else "nearest"
                    c = class_index[cls]
                    source_name, mean, var = f"{kind}:{cls}", c_mean[c], c_var[c]
                    break
            means[i], variances[i], fallback[phone] = mean, var, source_name

        self.phones_ = PHONES
        self.means_ = means
        self.variances_ = np.maximum(variances, floor)
        self.counts_ = p_count
        self.fallback_ = fallback
        self._warn_fallbacks()
        return self

    def _warn_fallbacks(self):
        own = {p: s for p, s in self.fallback_.items() if s.startswith("viseme:")}
        other = {p: s for p, s in self.fallback_.items() if not s.startswith("viseme:")}
        counts = dict(zip(self.phones_, self.counts_.tolist()))
        if own:
            listed = ", ".join(f"{p} ({counts[p]} frames)" for p in own)
            warnings.warn(f"phones with fewer than {self.min_frames} training frames use their "
                          f"viseme class statistics: {listed}", stacklevel=3)
        if other:
            listed = ", ".join(f"{p} ({counts[p]} frames, from {s})" for p, s in other.items())
            warnings.warn(f"phones whose viseme class has fewer than {self.min_frames} training "
                          f"frames use the nearest class by the viseme table: {listed}", stacklevel=3)

    def _check_fitted(self):
        if not hasattr(self, "means_"):
            raise RuntimeError("PhonemeModel is not fitted; call fit() or load() first")

    def index(self, phones, source=None):
        """Row of ``means_`` / ``variances_`` for each phone label.

        Parameters
        ----------
        phones : sequence of str, (n,)
        source : str, optional
            Utterance or file the labels come from, named in error messages.

        Returns
        -------
        ndarray of int, (n,)

        Raises
        ------
        InputError
            If a label is not a phone.
        """
        self._check_fitted()
        position = {p: i for i, p in enumerate(self.phones_)}
        phones = np.asarray(list(phones), dtype=object)
        if phones.size == 0:
            return np.zeros(0, dtype=int)
        uniq, inverse = np.unique(phones.astype(str), return_inverse=True)
        return np.array([position[normalize_phone(str(u), source)] for u in uniq])[inverse]

    def mean_var(self, phones, source=None):
        """Means and variances for a phone sequence.

        Parameters
        ----------
        phones : sequence of str, (n,)
        source : str, optional
            Named in error messages.

        Returns
        -------
        means, variances : ndarray, (n, K)

        Raises
        ------
        InputError
            If a label is not a phone.
        """
        rows = self.index(phones, source)
        return self.means_[rows], self.variances_[rows]

    def save(self, path):
        """Write the fitted model to ``path`` (``.json`` or ``.npz``) atomically.

        Raises
        ------
        InputError
            If the suffix is neither ``.json`` nor ``.npz``.
        """
        from lipsync.atomic import save_npz, write_text

        self._check_fitted()
        suffix = Path(path).suffix.lower()
        params = self.get_params()
        params["viseme_table"] = None if params["viseme_table"] is None else str(params["viseme_table"])
        if suffix == ".json":
            doc = {"format": FORMAT, "version": VERSION, "params": params,
                   "phones": list(self.phones_), "means": self.means_.tolist(),
                   "variances": self.variances_.tolist(), "counts": self.counts_.tolist(),
                   "fallback": self.fallback_}
            write_text(path, json.dumps(doc, indent=1) + "\n")
        elif suffix == ".npz":
            save_npz(path, phones=np.array(self.phones_), means=self.means_,
                     variances=self.variances_, counts=self.counts_,
                     fallback_phones=np.array(list(self.fallback_), dtype=str),
                     fallback_sources=np.array(list(self.fallback_.values()), dtype=str),
                     params=np.array(json.dumps(params)), format=np.array(f"{FORMAT}/{VERSION}"))
        else:
            raise InputError("phoneme model files must end in .json or .npz", path)

    @classmethod
    def load(cls, path):
        """Read a model written by :meth:`save`.

        Raises
        ------
        InputError
            If the file cannot be read, is not a phoneme model, or its arrays are inconsistent.
        """
        suffix = Path(path).suffix.lower()
        try:
            if suffix == ".json":
                doc = json.loads(Path(path).read_text(encoding="utf-8"))
                if doc.get("format") != FORMAT or doc.get("version") != VERSION:
                    raise InputError(f"not a {FORMAT} version {VERSION} file", path)
                params, phones = doc["params"], doc["phones"]
                means, variances = doc["means"], doc["variances"]
                counts, fallback = doc["counts"], doc["fallback"]
            elif suffix == ".npz":
                with np.load(path, allow_pickle=False) as z:
                    if str(z["format"]) != f"{FORMAT}/{VERSION}":
                        raise InputError(f"not a {FORMAT} version {VERSION} file", path)
                    params = json.loads(str(z["params"]))
                    phones, means, variances, counts = z["phones"].tolist(), z["means"], z["variances"], z["counts"]
                    fallback = dict(zip(z["fallback_phones"].tolist(), z["fallback_sources"].tolist()))
            else:
                raise InputError("phoneme model files must end in .json or .npz", path)
        except InputError:
            raise
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"cannot read phoneme model: {exc}", path) from None
        model = cls(**params)
        means = np.asarray(means, dtype=float)
        variances = np.asarray(variances, dtype=float)
        counts = np.asarray(counts, dtype=int)
        if (tuple(phones) != PHONES or means.ndim != 2 or means.shape[0] != len(PHONES)
                or variances.shape != means.shape or counts.shape != (len(PHONES),)
                or not np.all(np.isfinite(means)) or not np.all(variances > 0)):
            raise InputError("phoneme model arrays are inconsistent with the phone set", path)
        model.phones_, model.means_, model.variances_ = PHONES, means, variances
        model.counts_, model.fallback_ = counts, dict(fallback)
        return model

    def plot_means(self, path, dim_names=None):
        """Write a heatmap PNG of the means (phones × weight dimensions).

        Phones that took their statistics from elsewhere are marked with ``*``.

        Parameters
        ----------
        path : str or os.PathLike
            Output ``.png``; written atomically.
        dim_names : sequence of str, optional
            Names of the K weight dimensions (key-shape names) for the x axis.
        """
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from lipsync.atomic import atomic_path

        self._check_fitted()
        n_phones, k = self.means_.shape
        fig, ax = plt.subplots(figsize=(max(4.0, 0.35 * k + 2.0), 0.22 * n_phones + 1.5))
        image = ax.imshow(self.means_, aspect="auto", cmap="viridis", interpolation="nearest")
        ax.set_yticks(range(n_phones))
        ax.set_yticklabels([p + ("*" if p in self.fallback_ else "") for p in self.phones_], fontsize=7)
        ax.set_xticks(range(k))
        ax.set_xticklabels(list(dim_names) if dim_names is not None else [str(i) for i in range(k)],
                           rotation=90, fontsize=7)
        ax.set_xlabel("weight dimension")
        ax.set_ylabel("phone (* = fallback statistics)")
        ax.set_title("Gaussian-phoneme model: mean weights")
        fig.colorbar(image, ax=ax, label="mean weight")
        fig.tight_layout()
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=100)
        plt.close(fig)


def _group_stats(weights, group, n_groups):
    """Mean, variance (population) and count of the rows of ``weights`` per group id."""
    counts = np.bincount(group, minlength=n_groups)
    k = weights.shape[1]
    sums = np.stack([np.bincount(group, weights=weights[:, j], minlength=n_groups) for j in range(k)], axis=1)
    safe = np.maximum(counts, 1)[:, None]
    means = sums / safe
    centred = weights - means[group]
    sq = np.stack([np.bincount(group, weights=centred[:, j] ** 2, minlength=n_groups) for j in range(k)], axis=1)
    return means, sq / safe, counts


def _class_chain(table, phone):
    """The phone's viseme class, then its nearest class, and so on, without repeats."""
    by_class = {v: n for v, n in table.values()}
    chain, cls = [], table[phone][0]
    while cls not in chain:
        chain.append(cls)
        cls = by_class[cls]
    return chain
