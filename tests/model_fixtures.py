"""Synthetic training clips for the mouth-model tests: phones, a tone on the vowels, and weights that follow the phones."""

import numpy as np

from lipsync.models import Line

SR = 16000
WORDS = [("b", "aa"), ("m", "iy"), ("s", "uw"), ("p", "ae", "t"), ("w", "ih", "n"), ("f", "ow", "l")]
# K = 3 key-shapes: closed (bilabials, silence), open (open vowels), round (w, uw, ow)
SHAPE = {"sil": 0, "b": 0, "m": 0, "p": 0, "aa": 1, "ae": 1, "iy": 1, "ih": 1, "uw": 2, "w": 2, "ow": 2}


def synthetic_clip(rng, n_words=5, shift=0.0, fps=25.0):
    """A line of random words with a voiced tone on vowels, and weights that follow its phones.

    The mouth (weights) follows the phones ``shift`` seconds late, so a model's offset should
    find ``shift``.
    """
    from lipsync.phone_features import phone_labels_at

    phones, t = [(0.0, 0.2, "sil")], 0.2
    for w in rng.integers(0, len(WORDS), n_words):
        for p in WORDS[w]:
            d = float(rng.uniform(0.06, 0.16))
            phones.append((t, t + d, p))
            t += d
    phones.append((t, t + 0.3, "sil"))
    duration = t + 0.3
    n = int(duration * SR)
    audio = 0.003 * rng.standard_normal(n)
    for s, e, p in phones:
        if p in ("aa", "ae", "iy", "ih", "uw", "ow"):
            i, j = int(s * SR), int(e * SR)
            audio[i:j] += 0.3 * np.sin(2 * np.pi * (300 if SHAPE[p] == 1 else 600) * np.arange(j - i) / SR)
    times = np.arange(int(duration * fps)) / fps
    labels = phone_labels_at(phones, times - shift)
    W = np.full((len(times), 3), 0.05)
    W[np.arange(len(times)), [SHAPE.get(p, 0) for p in labels]] = 0.9
    W /= W.sum(axis=1, keepdims=True)
    W[3] = np.nan                                  # one frame without tracking
    return Line(f"clip{rng.integers(1e6)}", tuple(phones), audio.astype(np.float32), SR), (times, W)
