"""The forward pass of the sequence model's network, written once for numpy and jax.numpy.

A stack of 1-D convolutions over time (a temporal convolutional network, after Bai et al.
2018; the sliding window of Taylor et al. 2017 learnt end to end):

1. an input convolution of width ``INPUT_WIDTH`` from the F frame features to H channels;
2. residual blocks ``h ← h + gelu(conv₃,d(h))``, one per dilation d (width 3, taps d frames
   apart), so that the receptive field is ``INPUT_WIDTH − 1 + 2 Σd`` frames, centred;
3. a linear read-out to K logits and a softmax over them: K non-negative weights summing
   to one in every frame.

Convolutions pad with zeros ("same" length), and every layer's activations are zeroed past
each sequence's end (``mask``), so a padded sequence gives, frame for frame, what the
unpadded one gives: batches of clips of different lengths train together.

:func:`forward` takes the array module (``numpy`` to predict, ``jax.numpy`` to train with
automatic differentiation), so the network is defined in one place.
"""

import numpy as np

INPUT_WIDTH = 5


def init_params(n_features, n_weights, hidden, dilations, rng, bias=None):
    """Initial parameters (He-style scaled normal weights, zero biases).

    Parameters
    ----------
    n_features, n_weights, hidden : int
        F, K and H.
    dilations : sequence of int
    rng : numpy.random.Generator
    bias : ndarray, (K,), optional
        Initial read-out bias (e.g. log of the mean weights, so the untrained network
        predicts the mean pose).

    Returns
    -------
    dict of str -> ndarray (float32)
    """
    F, K, H = int(n_features), int(n_weights), int(hidden)
    p = {"in_w": rng.standard_normal((INPUT_WIDTH, F, H)) / np.sqrt(INPUT_WIDTH * F), "in_b": np.zeros(H)}
    for i, _ in enumerate(dilations):
        p[f"block{i}_w"] = rng.standard_normal((3, H, H)) / np.sqrt(3 * H)
        p[f"block{i}_b"] = np.zeros(H)
    p["out_w"] = rng.standard_normal((H, K)) * 0.01
    p["out_b"] = np.zeros(K) if bias is None else np.asarray(bias, dtype=float)
    return {k: np.asarray(v, dtype=np.float32) for k, v in p.items()}


def receptive_field(dilations):
    """Frames the output of one frame depends on (centred on it)."""
    return INPUT_WIDTH + 2 * int(sum(dilations))


def _conv(xp, h, w, dilation):
    """'Same' 1-D convolution of (B, T, C) by taps (W, C, C') spaced ``dilation`` frames."""
    width = w.shape[0]
    reach = (width // 2) * dilation
    padded = xp.pad(h, ((0, 0), (reach, reach), (0, 0)))
    T = h.shape[1]
    return sum(padded[:, j * dilation:j * dilation + T] @ w[j] for j in range(width))


def gelu(xp, x):
    """GELU, tanh approximation (Hendrycks & Gimpel 2016)."""
    return 0.5 * x * (1.0 + xp.tanh(0.7978845608028654 * (x + 0.044715 * x**3)))


def forward(xp, params, x, mask, dilations, dropout=None):
    """Key-shape weights of a batch of feature sequences.

    Parameters
    ----------
    xp : module
        ``numpy`` or ``jax.numpy``.
    params : dict
        From :func:`init_params` (or trained).
    x : array, (B, T, F)
        Standardised frame features; frames past a sequence's end are ignored.
    mask : array, (B, T, 1)
        1 for frames inside the sequence, 0 past its end.
    dilations : sequence of int
    dropout : callable, optional
        ``dropout(i, h)`` applied to the activations entering block i (training only).

    Returns
    -------
    array, (B, T, K)
        Softmax weights (rows sum to one).
    """
    h = gelu(xp, _conv(xp, x * mask, params["in_w"], 1) + params["in_b"]) * mask
    for i, d in enumerate(dilations):
        if dropout is not None:
            h = dropout(i, h)
        h = (h + gelu(xp, _conv(xp, h, params[f"block{i}_w"], int(d)) + params[f"block{i}_b"])) * mask
    logits = h @ params["out_w"] + params["out_b"]
    logits = logits - xp.max(logits, axis=-1, keepdims=True)
    e = xp.exp(logits)
    return e / xp.sum(e, axis=-1, keepdims=True)
