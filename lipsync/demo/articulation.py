"""Articulatory model of the demo face: viseme targets and Cohen-Massaro coarticulation.

Five articulatory parameters, each in [0, 1] (:data:`PARAMS`):

``jaw_open``
    Mandible lowered (0 at rest, 1 for a wide ``aa``).
``lip_spread``
    Mouth corners drawn outwards (``iy``).
``lip_round``
    Corners drawn inwards, lips pursed (``uw``, ``w``).
``lip_closure``
    Lips pressed together whatever the jaw does (``p``, ``b``, ``m``).
``labiodental``
    Lower lip raised and tucked under the upper teeth (``f``, ``v``).

Every phone maps onto one viseme (diphthongs onto two, reached at 30 % and 75 % of the
phone), and every viseme has a target value and a dominance strength per parameter
(:data:`VISEMES`). The trajectory follows Cohen & Massaro (1993): each segment s exerts
a dominance ``D_s(t) = alpha_s * exp(-(tau_s(t) / sigma_s)**2)`` on each parameter,
``tau_s`` being the distance of t from the segment's central plateau, and the parameter
is the dominance-weighted mean of the targets, ``x(t) = sum_s D_s T_s / sum_s D_s``.
Critical articulators carry a large alpha (the lips of ``p``/``b``/``m``), so they reach
their target even in short segments while the free ones follow the neighbours.
"""

import numpy as np

from lipsync.errors import InputError

#: The articulatory parameters, in the column order of every trajectory array.
PARAMS = ("jaw_open", "lip_spread", "lip_round", "lip_closure", "labiodental")

# Dominance strength of a parameter a viseme does not care about, and of one it does.
_FREE, _CRITICAL = 0.6, 25.0

#: viseme name -> (target per parameter, dominance alpha per parameter), both in PARAMS order.
VISEMES = {
    "rest": ((0.00, 0.00, 0.00, 0.00, 0.00), (1.0, 1.0, 1.0, 1.0, 1.0)),
    "bilabial": ((0.04, 0.00, 0.00, 1.00, 0.00), (8.0, 0.3, 0.3, _CRITICAL, 3.0)),
    "labiodental": ((0.08, 0.10, 0.00, 0.00, 1.00), (6.0, 0.5, 2.0, 3.0, _CRITICAL)),
    "dental": ((0.22, 0.25, 0.00, 0.00, 0.00), (1.5, 0.8, 1.0, 2.0, 2.0)),
    "alveolar": ((0.15, 0.20, 0.00, 0.00, 0.00), (_FREE, 0.4, 0.4, 1.0, 1.0)),
    "sibilant": ((0.08, 0.45, 0.00, 0.00, 0.00), (2.0, 1.0, 0.8, 1.0, 1.0)),
    "postalveolar": ((0.12, 0.00, 0.65, 0.00, 0.00), (1.5, 1.0, 3.0, 1.0, 1.0)),
    "velar": ((0.25, 0.10, 0.00, 0.00, 0.00), (_FREE, 0.3, 0.3, 1.0, 1.0)),
    "glottal": ((0.30, 0.00, 0.00, 0.00, 0.00), (0.05, 0.05, 0.05, 0.3, 0.3)),
    "spread": ((0.18, 1.00, 0.00, 0.00, 0.00), (2.0, 3.0, 2.0, 1.0, 1.0)),
    "spread_mid": ((0.35, 0.60, 0.00, 0.00, 0.00), (2.0, 2.0, 1.5, 1.0, 1.0)),
    "mid": ((0.60, 0.35, 0.00, 0.00, 0.00), (2.0, 1.5, 1.5, 1.0, 1.0)),
    "open": ((1.00, 0.15, 0.00, 0.00, 0.00), (3.0, 1.0, 1.5, 1.0, 1.0)),
    "rounded_open": ((0.70, 0.00, 0.50, 0.00, 0.00), (2.5, 1.5, 2.0, 1.0, 1.0)),
    "rounded_mid": ((0.40, 0.00, 0.80, 0.00, 0.00), (2.0, 1.5, 2.5, 1.0, 1.0)),
    "rounded": ((0.15, 0.00, 1.00, 0.00, 0.00), (1.5, 2.0, 4.0, 1.0, 1.0)),
    "rhotic": ((0.28, 0.00, 0.45, 0.00, 0.00), (1.5, 1.0, 2.0, 1.0, 1.0)),
    "lateral": ((0.30, 0.15, 0.00, 0.00, 0.00), (1.0, 0.5, 0.5, 1.0, 1.0)),
}

#: Number of distinct mouth shapes the model can hold (the visemes, rest included).
N_VISEMES = len(VISEMES)

#: lipsync phone (lower-case ARPAbet or ``sil``) -> its viseme, or two for a diphthong.
PHONE_VISEMES = {
    "sil": ("rest",),
    "p": ("bilabial",), "b": ("bilabial",), "m": ("bilabial",),
    "f": ("labiodental",), "v": ("labiodental",),
    "th": ("dental",), "dh": ("dental",),
    "t": ("alveolar",), "d": ("alveolar",), "n": ("alveolar",),
    "s": ("sibilant",), "z": ("sibilant",),
    "l": ("lateral",),
    "sh": ("postalveolar",), "zh": ("postalveolar",),
    "ch": ("postalveolar",), "jh": ("postalveolar",),
    "k": ("velar",), "g": ("velar",), "ng": ("velar",),
    "hh": ("glottal",),
    "y": ("spread",), "iy": ("spread",),
    "ih": ("spread_mid",), "eh": ("mid",), "ae": ("mid",),
    "aa": ("open",), "ah": ("open",), "ao": ("rounded_open",),
    "uh": ("rounded_mid",), "uw": ("rounded",), "w": ("rounded",),
    "er": ("rhotic",), "r": ("rhotic",),
    "ey": ("mid", "spread"), "ay": ("open", "spread"), "aw": ("open", "rounded"),
    "ow": ("rounded_open", "rounded"), "oy": ("rounded_open", "spread"),
}  # fmt: skip

# Gaussian fall-off (s) of a segment's dominance outside its plateau: vowels reach further
# than consonants (Cohen & Massaro's slower vowel gestures).
_SIGMA_VOWEL, _SIGMA_CONSONANT = 0.070, 0.045
# A critical articulator (alpha >= _CRITICAL) holds its target sharply: its dominance
# falls off faster, so lip closure does not bleed into the neighbouring vowels.
_SIGMA_CRITICAL = 0.025
_VOWELS = frozenset("aa ae ah ao aw ay eh er ey ih iy ow oy uh uw".split())
# A diphthong's two targets sit at these fractions of the phone.
_DIPHTHONG_AT = (0.30, 0.75)
# Half-width of a segment's full-dominance plateau, as a fraction of its duration.
_PLATEAU = 0.25


def viseme_targets(name):
    """Target and dominance of a viseme.

    Parameters
    ----------
    name : str
        A key of :data:`VISEMES`.

    Returns
    -------
    target, alpha : numpy.ndarray, shape (5,)
        Parameter values in [0, 1] and dominance strengths, in :data:`PARAMS` order.
    """
    target, alpha = VISEMES[name]
    return np.asarray(target, dtype=float), np.asarray(alpha, dtype=float)


def _gestures(segments, source):
    """Split phone segments into gestures: (centre s, plateau half-width s, sigma s, viseme)."""
    out = []
    for k, seg in enumerate(segments):
        start, end, phone = seg[0], seg[1], seg[2]
        if phone not in PHONE_VISEMES:
            raise InputError(f"segment {k}: unknown phone {phone!r} (expected a lipsync phone)", source)
        if not (np.isfinite(start) and np.isfinite(end) and end > start):
            raise InputError(f"segment {k} ({phone}): end {end} must be after start {start}", source)
        dur = end - start
        sigma = _SIGMA_VOWEL if phone in _VOWELS else _SIGMA_CONSONANT
        visemes = PHONE_VISEMES[phone]
        if len(visemes) == 1:
            out.append((start + dur / 2, _PLATEAU * dur, sigma, visemes[0]))
        else:
            for frac, vis in zip(_DIPHTHONG_AT, visemes):
                out.append((start + frac * dur, 0.1 * dur, sigma, vis))
    return out


def articulate(segments, times, source=None):
    """Articulatory parameters over time for a phone sequence (Cohen-Massaro blending).

    Parameters
    ----------
    segments : sequence of (start_s, end_s, phone)
        Phone segments in seconds; ``phone`` is a lipsync phone (lower-case ARPAbet
        or ``"sil"``). Times before the first and after the last segment rest.
    times : array_like, shape (T,)
        Sample times in seconds.
    source : str, optional
        Clip or utterance id named in error messages.

    Returns
    -------
    numpy.ndarray, shape (T, 5)
        Parameter values in [0, 1], columns in :data:`PARAMS` order. Smooth (C1) in t.

    Raises
    ------
    InputError
        If a phone is unknown or a segment does not have ``end > start``.
    """
    t = np.asarray(times, dtype=float)[:, None]
    gestures = _gestures(segments, source)
    rest_target, rest_alpha = viseme_targets("rest")
    # A faint everlasting rest gesture keeps the blend defined far from every segment.
    num = np.broadcast_to(1e-6 * rest_alpha * rest_target, (t.shape[0], len(PARAMS))).copy()
    den = np.full_like(num, 1e-6)
    for centre, half, sigma, vis in gestures:
        target, alpha = viseme_targets(vis)
        tau = np.maximum(np.abs(t - centre) - half, 0.0)
        sig = np.where(alpha >= _CRITICAL, min(sigma, _SIGMA_CRITICAL), sigma)
        dom = alpha[None, :] * np.exp(-((tau / sig[None, :]) ** 2))
        num += dom * target
        den += dom
    return np.clip(num / den, 0.0, 1.0)
