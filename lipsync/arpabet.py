"""The phone set: the 39 ARPAbet phones of the CMU dictionary, without stress, plus ``sil``.

All phone labels in lipsync are **lower case** (``"ah"``, ``"ch"``, ``"sil"``), whatever
tool produced them: pocketsphinx writes ``AH`` and ``SIL``, the Montreal Forced Aligner
writes stress-marked ``AH0`` / ``AH1`` and ``sil`` / ``sp`` / ``spn`` or an empty label
for silence. :func:`normalize_phone` maps all of these onto :data:`PHONES`.
"""

from lipsync.errors import InputError

#: The 39 CMU-dictionary ARPAbet phones, lower case, without stress digits.
ARPABET = (
    "aa", "ae", "ah", "ao", "aw", "ay", "b", "ch", "d", "dh", "eh", "er", "ey",
    "f", "g", "hh", "ih", "iy", "jh", "k", "l", "m", "n", "ng", "ow", "oy", "p",
    "r", "s", "sh", "t", "th", "uh", "uw", "v", "w", "y", "z", "zh",
)  # fmt: skip

SILENCE = "sil"

#: The full phone set: :data:`ARPABET` followed by ``"sil"`` (40 labels).
PHONES = ARPABET + (SILENCE,)

_PHONE_SET = frozenset(PHONES)
# Silence and non-speech labels of pocketsphinx (SIL, <sil>) and MFA (sp: short pause,
# spn: spoken noise, usually an out-of-dictionary word); empty intervals are silence too.
_SILENCE_ALIASES = frozenset({"", "sil", "<sil>", "sp", "spn", "sl", "pau", "h#"})


def normalize_phone(symbol, source=None):
    """Map a phone symbol from an aligner onto the lipsync phone set.

    Parameters
    ----------
    symbol : str
        An ARPAbet phone in any case, optionally with a stress digit (``"AH0"``,
        ``"ey1"``), or a silence label: ``sil``, ``SIL``, ``<sil>``, ``sp``, ``spn``,
        the empty string, or a pocketsphinx filler such as ``+NSN+`` / ``+SPN+``.
    source : str or os.PathLike, optional
        File or utterance the symbol comes from, named in the error message.

    Returns
    -------
    str
        A member of :data:`PHONES` (lower case).

    Raises
    ------
    InputError
        If ``symbol`` is not an ARPAbet phone or a silence label.
    """
    if not isinstance(symbol, str):
        raise InputError(f"phone label must be a string, got {symbol!r}", source)
    sym = symbol.strip().lower()
    if sym in _SILENCE_ALIASES or (len(sym) > 2 and sym[0] == "+" and sym[-1] == "+"):
        return SILENCE
    if len(sym) > 1 and sym[-1] in "012" and sym[:-1] in _PHONE_SET and sym[:-1] != SILENCE:
        sym = sym[:-1]
    if sym not in _PHONE_SET:
        raise InputError(
            f"unknown phone symbol {symbol!r} (expected one of the 39 ARPAbet phones, "
            "optionally with stress 0/1/2, or a silence label sil/sp/spn)",
            source,
        )
    return sym
