"""A temporal convolutional network over each frame's phone and sound (``sequence``).

The context model regresses each frame linearly on a fixed window of features. This model
reads the same kind of per-frame features, only at the frame itself (the phone sounding
there with its phonetic features, the frame's position in it and its duration,
:func:`lipsync.phone_features.phone_context`; and the log-mel audio a few steps around it,
:func:`lipsync.audio_features.log_mel`), and lets a dilated convolutional network
(:mod:`lipsync.models.convnet`) learn which context to read, non-linearly, over a
receptive field of about ±0.7 s at 25 fps. The softmax read-out gives non-negative weights
that sum to one.

**What it minimises.** With a ``metric`` G (K, K) passed to :meth:`SequenceModel.fit` the
loss of a frame is (w − w*) (G + ``weight_loss`` · I) (w − w*)ᵀ.
:func:`lipsync.metrics.lip_weight_metric` makes the first part the mean squared distance
(mm²) between the lip landmarks of the predicted and the real key-shape blend, i.e. what
the lip vertex error reads: key-shapes that look alike cost little to confuse. The small
weight-space part pins the weight directions the lips do not show (without it they drift,
and the held-out lip error rises). Without a metric the loss is the weight error (G = I).

**Training.** AdamW (:mod:`optax`) on mini-batches of ``batch_clips`` training clips, with
dropout, for ``epochs`` passes over the training clips (so a small corpus trains in
proportionally fewer steps); the final parameters are kept. Every ``check_every`` epochs the
loss on the validation clips (every ``validation_every``-th training clip, never
trained on; 0: none) is measured: ``cv_results_`` holds that curve, which shows whether
the budget over- or under-trains. (Keeping the lowest point of the curve instead chose
worse held-out models: the curve is flat and noisy past its knee.) Training runs in JAX
(automatic differentiation, float32); prediction is the same network in numpy, so
animating needs no JAX.

**Lines without audio.** With ``audio=True`` a second network on the phone columns alone is
trained the same way; it predicts lines that carry no audio.

**Post-filters** (:mod:`lipsync.models.postfilter`). A network trained to a squared error
predicts a conditional mean, so its mouth opens and closes less than the actor's. With
``variance_scaling`` each weight's deviation from the training mean is scaled to the real
weights' spread about it, the factor measured on the validation clips (never trained on;
1 without them). Then over every /p b m/ the weights are blended toward the training clips'
closed pose (``closure``, :func:`lipsync.models.postfilter.close_lips`). The lag between
sound and mouth is inside the receptive field, so ``offset`` is a given number (0 by
default), not cross-validated.
"""

import numpy as np

from lipsync.errors import InputError
from lipsync.models import convnet
from lipsync.models.base import MouthModel, check_training, normalize_weights
from lipsync.models.context import frame_features, window_offsets
from lipsync.models.postfilter import check_closure, close_lips, closed_pose, scale_spread, spread_scale
from lipsync.phone_features import context_size

_NETS = ("net", "phone_net")


class SequenceModel(MouthModel):
    """Dilated temporal convolutional network from frame features to key-shape weights.

    Parameters
    ----------
    audio : bool
        Use the line's audio (lines without audio use the phone-only network).
    audio_window : (float, float)
    audio_step : float
        Offsets (s) around each frame at which the log-mel features are read.
    n_mels : int
        Mel bands.
    hidden : int
        Channels H of every layer.
    dilations : sequence of int
        One residual block per dilation (frames between taps).
    dropout : float in [0, 1)
        Dropout rate on the activations entering each block.
    learning_rate, weight_decay : float
        AdamW's.
    weight_loss : float
        Weight-space part of the loss with a metric (mm² per unit of weight², module
        docstring).
    batch_clips : int
        Clips per training step.
    epochs, check_every : int
        Passes over the training clips, and epochs between validation checks.
    validation_every : int
        Every this-many-th training clip is held out to measure the validation curve and
        the spread factors (0: none; all clips train).
    variance_scaling : bool
        Scale the output's deviations from the training mean to the real weights' spread
        (module docstring).
    closure : float in [0, 1]
        Blend toward the closed pose over every /p b m/ (0: off).
    offset : float
        Lag of the mouth behind the sound (s), :mod:`lipsync.models.base`.
    random_state : int
        Seed of the initialisation, the batches and the dropout.

    Attributes
    ----------
    mean_, scale_ : ndarray, (F,)
        Feature standardisation (phone columns first).
    net_, phone_net_ : dict of str -> ndarray
        The trained parameters of the full and of the phone-only network.
    offset_ : float
    spread_mean_ : ndarray, (K,)
        Training mean of the real weights (the centre of the variance scaling).
    spread_scale_, phone_spread_scale_ : ndarray, (K,)
        Per-weight spread factors of the two networks (ones without ``variance_scaling``
        or without validation clips).
    closed_pose_ : ndarray, (K,)
        Mean real weights at the middle of the training clips' bilabials (NaN: none).
    cv_results_ : dict
        ``epoch``, ``validation_loss`` and ``phone_validation_loss`` (the validation curves;
        empty without validation clips), ``loss`` ("lip mm2" or "weights").
    n_weights_, n_clips_ : int
    """

    kind = "sequence"
    takes_metric = True

    def __init__(self, audio=True, audio_window=(-0.02, 0.02), audio_step=0.02, n_mels=40, hidden=128,
                 dilations=(1, 2, 4, 8), dropout=0.2, learning_rate=2e-3, weight_decay=1e-4, weight_loss=1.0,
                 batch_clips=32, epochs=300, check_every=20, validation_every=10, variance_scaling=True,
                 closure=1.0, offset=0.0, random_state=0):
        self.audio = audio
        self.audio_window = audio_window
        self.audio_step = audio_step
        self.n_mels = n_mels
        self.hidden = hidden
        self.dilations = dilations
        self.dropout = dropout
        self.learning_rate = learning_rate
        self.weight_decay = weight_decay
        self.weight_loss = weight_loss
        self.batch_clips = batch_clips
        self.epochs = epochs
        self.check_every = check_every
        self.validation_every = validation_every
        self.variance_scaling = variance_scaling
        self.closure = closure
        self.offset = offset
        self.random_state = random_state

    # ------------------------------------------------------------------ features
    def _audio_offsets(self):
        return window_offsets(self.audio_window, self.audio_step) if self.audio else None

    def _features(self, line, times, audio=True, audio_cache=None):
        offsets = self._audio_offsets() if audio else None
        return frame_features(line, times, np.zeros(1), offsets, self.n_mels, audio_cache, self.kind)

    def _check_params(self):
        for name in ("hidden", "batch_clips", "epochs", "check_every", "validation_every", "n_mels"):
            value = getattr(self, name)
            lowest = 0 if name == "validation_every" else 1
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lowest:
                raise InputError(f"{name} must be a positive integer, got {value!r}")
        if self.validation_every == 1:
            raise InputError("validation_every must be 0 (none) or at least 2, got 1")
        dil = tuple(self.dilations)
        if not dil or any(isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1 for d in dil):
            raise InputError(f"dilations must be positive integers, got {self.dilations!r}")
        if not (isinstance(self.dropout, (int, float)) and 0 <= self.dropout < 1):
            raise InputError(f"dropout must be in [0, 1), got {self.dropout!r}")
        for name in ("learning_rate", "weight_decay", "weight_loss", "offset"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, (int, float)) and np.isfinite(value)):
                raise InputError(f"{name} must be a finite number, got {value!r}")
        if not self.learning_rate > 0 or self.weight_decay < 0 or self.weight_loss < 0:
            raise InputError(f"learning_rate must be > 0, weight_decay and weight_loss >= 0, got "
                             f"{self.learning_rate}, {self.weight_decay}, {self.weight_loss}")
        if not isinstance(self.variance_scaling, (bool, np.bool_)):
            raise InputError(f"variance_scaling must be true or false, got {self.variance_scaling!r}")
        check_closure(self.closure)
        self._audio_offsets()

    # ------------------------------------------------------------------ fitting
    def fit(self, lines, targets, metric=None):
        """Fit on training clips.

        Parameters
        ----------
        lines : sequence of Line
            With audio when ``audio`` is set.
        targets : sequence of (times (T,), weights (T, K))
            Each clip's frame times (s) and real weights (NaN rows: invalid frames).
        metric : ndarray, (K, K), optional
            Symmetric positive semi-definite G of the loss (module docstring); the weight
            error if omitted.

        Returns
        -------
        self
        """
        self._check_params()
        data = check_training(lines, targets, self.kind if self.audio else None)
        K = data[0][2].shape[1]
        if metric is not None:
            metric = _checked_metric(metric, K) + float(self.weight_loss) * np.eye(K)
        factor = _metric_factor(np.eye(K) if metric is None else metric)
        self.offset_ = float(self.offset)
        cache = {}
        X = [self._features(line, t - self.offset_, self.audio, cache) for line, t, _, _ in data]
        frames = np.vstack([x[v] for x, (*_, v) in zip(X, data)])
        self.mean_ = frames.mean(axis=0)
        spread = frames.std(axis=0)
        # constant columns (a phone never heard) get scale 1: they stay 0 once standardised
        self.scale_ = np.where(spread > 1e-6, spread, 1.0)
        Z = [(x - self.mean_) / self.scale_ for x in X]
        W = [np.where(v[:, None], w, 0.0) for _, _, w, v in data]
        valid = [v for *_, v in data]
        n, every = len(data), int(self.validation_every)
        # fewer clips than validation_every: none held out, no curve
        dev = (np.arange(n) % every == every - 1) if every else np.zeros(n, bool)
        real = [w for _, _, w, _ in data]
        self.spread_mean_ = np.nanmean(np.vstack(real), axis=0)
        bias = np.log(self.spread_mean_ + 1e-3)
        self.net_, curve = self._train(Z, W, valid, dev, factor, bias)
        self.cv_results_ = {"loss": "weights" if metric is None else "lip mm2", "epoch": curve[0],
                            "validation_loss": curve[1], "phone_validation_loss": None}
        columns = context_size(1)                # the phone columns come first
        if self.audio:
            self.phone_net_, phone_curve = self._train([z[:, :columns] for z in Z], W, valid, dev, factor, bias)
            self.cv_results_["phone_validation_loss"] = phone_curve[1]
        else:
            self.phone_net_ = self.net_
        self.spread_scale_ = self.phone_spread_scale_ = np.ones(K)
        if self.variance_scaling and dev.any():
            held = np.flatnonzero(dev)

            def factors(net, n_columns):
                predicted = [self._network(net, Z[i][:, :n_columns]) for i in held]
                return spread_scale([real[i] for i in held], predicted, self.spread_mean_)

            self.spread_scale_ = factors(self.net_, None)
            self.phone_spread_scale_ = factors(self.phone_net_, columns) if self.audio else self.spread_scale_
        pose = closed_pose([line for line, *_ in data], [(t - self.offset_, w) for _, t, w, _ in data])
        self.closed_pose_ = np.full(K, np.nan) if pose is None else pose
        self.n_weights_, self.n_clips_ = K, n
        return self

    def _train(self, Z, W, valid, dev, factor, bias):
        """Train one network; returns (final parameters, (epochs, validation losses))."""
        import jax
        import jax.numpy as jnp
        import optax

        # the pinned jaxlib runs on the CPU; naming it skips the probe (and log lines) for TPUs
        jax.config.update("jax_platforms", "cpu")
        dilations = tuple(int(d) for d in self.dilations)
        x, y, v, m = _padded(Z, W, valid)
        train, held = np.flatnonzero(~dev), np.flatnonzero(dev)
        rng = np.random.default_rng(self.random_state)
        params = convnet.init_params(x.shape[2], y.shape[2], self.hidden, dilations, rng, bias)
        params = {k: jnp.asarray(p) for k, p in params.items()}
        factor = jnp.asarray(factor, dtype=jnp.float32)
        rate = float(self.dropout)
        optimiser = optax.adamw(float(self.learning_rate), weight_decay=float(self.weight_decay))
        state = optimiser.init(params)

        def loss(p, xb, yb, vb, mb, key):
            keys = jax.random.split(key, len(dilations))

            def drop(i, h):
                return h * jax.random.bernoulli(keys[i], 1 - rate, h.shape) / (1 - rate) if rate > 0 else h

            pred = convnet.forward(jnp, p, xb, mb, dilations, drop)
            err = jnp.sum(((pred - yb) @ factor) ** 2, axis=-1)
            return jnp.sum(err * vb) / jnp.maximum(jnp.sum(vb), 1.0)

        @jax.jit
        def step(p, s, xb, yb, vb, mb, key):
            value, grads = jax.value_and_grad(loss)(p, xb, yb, vb, mb, key)
            updates, s = optimiser.update(grads, s, p)
            return optax.apply_updates(p, updates), s

        @jax.jit
        def validation(p):
            pred = convnet.forward(jnp, p, x[held], m[held], dilations)
            err = jnp.sum(((pred - y[held]) @ factor) ** 2, axis=-1)
            return jnp.sum(err * v[held]) / jnp.maximum(jnp.sum(v[held]), 1.0)

        key = jax.random.PRNGKey(int(self.random_state))
        size = min(int(self.batch_clips), len(train))
        epochs, every = int(self.epochs), int(self.check_every)
        n_steps = int(np.ceil(epochs * len(train) / size))
        # the step that ends each checked epoch (and the last one)
        checks = {min(n_steps, int(np.ceil(e * len(train) / size))): e
                  for e in [*range(every, epochs + 1, every), epochs]}
        done, losses = [], []
        for it in range(1, n_steps + 1):
            key, sub = jax.random.split(key)
            batch = np.sort(rng.choice(train, size, replace=False))
            params, state = step(params, state, x[batch], y[batch], v[batch], m[batch], sub)
            if len(held) and it in checks:
                done.append(checks[it])
                losses.append(float(validation(params)))
        return {k: np.asarray(p) for k, p in params.items()}, (done, losses)

    # ------------------------------------------------------------------ prediction
    def _network(self, net, Z):
        """(T, K) output of ``net`` for one line's standardised (T, F) features."""
        return convnet.forward(np, net, Z[None], np.ones((1, len(Z), 1)), tuple(int(d) for d in self.dilations))[0]

    def _predict(self, line, times):
        use_audio = self.audio and line.audio is not None
        net, spread = (self.net_, self.spread_scale_) if use_audio else (self.phone_net_, self.phone_spread_scale_)
        X = self._features(line, times, use_audio)
        n = X.shape[1]
        W = scale_spread(self._network(net, (X - self.mean_[:n]) / self.scale_[:n]), self.spread_mean_, spread)
        if np.isfinite(self.closed_pose_).all():
            W = close_lips(W, line.phones, times, self.closed_pose_, self.closure)
        return normalize_weights(W)

    def learned_state(self):
        """Arrays and values that :func:`lipsync.models.save_model` stores."""
        state = {name: getattr(self, name) for name in (
            "offset_", "mean_", "scale_", "spread_mean_", "spread_scale_", "phone_spread_scale_", "closed_pose_",
            "cv_results_", "n_weights_", "n_clips_")}
        for net in _NETS:
            state.update({f"{net}__{k}": v for k, v in getattr(self, f"{net}_").items()})
        return state

    def set_learned_state(self, state):
        state = dict(state)
        for net in _NETS:
            prefix = f"{net}__"
            setattr(self, f"{net}_", {k[len(prefix):]: np.asarray(state.pop(k)) for k in sorted(state)
                                      if k.startswith(prefix)})
        for name, value in state.items():
            setattr(self, name, value)
        self.offset_ = float(self.offset_)
        self.n_weights_, self.n_clips_ = int(self.n_weights_), int(self.n_clips_)
        self.cv_results_ = dict(self.cv_results_)
        return self


def _checked_metric(metric, K):
    """The loss metric G as a finite, symmetric, positive semi-definite (K, K) array."""
    G = np.asarray(metric, dtype=float)
    if G.shape != (K, K) or not np.isfinite(G).all():
        raise InputError(f"the loss metric must be a finite ({K}, {K}) matrix, got shape {G.shape}")
    if not np.allclose(G, G.T, rtol=1e-6, atol=1e-12 * max(1.0, np.abs(G).max())):
        raise InputError("the loss metric must be symmetric")
    if np.linalg.eigvalsh(0.5 * (G + G.T)).min() < -1e-9 * max(1.0, np.abs(G).max()):
        raise InputError("the loss metric must be positive semi-definite")
    return 0.5 * (G + G.T)


def _metric_factor(G):
    """B with B Bᵀ = G, from a symmetric positive semi-definite G (K, K)."""
    values, vectors = np.linalg.eigh(G)
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def _padded(Z, W, valid):
    """Clips padded to the longest: features, weights, valid-frame and inside-sequence masks."""
    T = max(len(z) for z in Z)
    n, F, K = len(Z), Z[0].shape[1], W[0].shape[1]
    x = np.zeros((n, T, F), np.float32)
    y = np.zeros((n, T, K), np.float32)
    v = np.zeros((n, T), np.float32)
    m = np.zeros((n, T, 1), np.float32)
    for i, (z, w, ok) in enumerate(zip(Z, W, valid)):
        x[i, :len(z)], y[i, :len(z)], v[i, :len(z)], m[i, :len(z), 0] = z, w, ok, 1.0
    return x, y, v, m
