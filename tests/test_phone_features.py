"""lipsync.phone_features: the phonetic table, phones at times, the context window's layout."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.arpabet import PHONES
from lipsync.phone_features import (
    MAX_DURATION,
    context_size,
    phone_context,
    phone_labels_at,
    phones_at,
    phonetic_table,
)

PHONES_ = [(0.1, 0.2, "HH"), (0.2, 0.3, "ay1"), (0.5, 1.5, "m")]


def test_phonetic_table_covers_the_phone_set():
    names, table = phonetic_table()
    assert table.shape == (len(PHONES), len(names)) and set(np.unique(table)) <= {0.0, 1.0}
    row = dict(zip(PHONES, table))
    col = {n: i for i, n in enumerate(names)}
    assert row["p"][col["bilabial"]] == row["b"][col["bilabial"]] == row["m"][col["bilabial"]] == 1
    assert row["m"][col["nasal"]] == 1 and row["p"][col["voiced"]] == 0
    assert row["uw"][col["rounded"]] == 1 and row["iy"][col["rounded"]] == 0
    assert row["sil"][col["silence"]] == 1 and row["sil"].sum() == 1
    # every phone but silence is a vowel or has a place of articulation
    places = [col[n] for n in ("bilabial", "labiodental", "dental", "alveolar", "postalveolar", "palatal",
                               "velar", "glottal")]
    for p in PHONES[:-1]:
        assert row[p][col["vowel"]] == 1 or row[p][places].sum() >= 1, p
    # no two phones alike but for identity... except where phonetics has no difference at this detail
    assert len({tuple(r) for r in table}) >= 30


def test_phones_at_position_and_duration():
    times = np.array([0.0, 0.1, 0.15, 0.25, 0.4, 1.0, 1.5, 2.0])
    index, position, duration = phones_at(PHONES_, times)
    assert_array_equal(np.asarray(PHONES)[index], ["sil", "hh", "hh", "ay", "sil", "m", "sil", "sil"])
    assert_allclose(position, [0, 0, 0.5, 0.5, 0, 0.5, 0, 0])
    assert_allclose(duration, [0, 0.1, 0.1, 0.1, 0, 1.0, 0, 0])
    assert_array_equal(phone_labels_at(PHONES_, times), np.asarray(PHONES)[index])


def test_phones_at_without_phones():
    index, position, duration = phones_at([], np.arange(3) / 10)
    assert_array_equal(np.asarray(PHONES)[index], ["sil"] * 3)


def test_phone_context_layout():
    times = np.array([0.15, 1.0])
    offsets = [-0.1, 0.0, 0.1]
    X = phone_context(PHONES_, times, offsets)
    names, table = phonetic_table()
    width = len(PHONES) + len(names)
    assert X.shape == (2, context_size(3)) == (2, 3 * width + 3)
    # frame at 0.15 s: sil at 0.05, hh at 0.15, ay at 0.25
    for block, phone in enumerate(("sil", "hh", "ay")):
        one_hot = X[0, block * width: block * width + len(PHONES)]
        assert PHONES[int(np.argmax(one_hot))] == phone and one_hot.sum() == 1
        assert_array_equal(X[0, block * width + len(PHONES): (block + 1) * width], table[PHONES.index(phone)])
    assert_allclose(X[0, -3:], [0.5, 0.25, 0.1])
    assert_allclose(X[1, -3:], [0.5, 0.25, min(1.0, MAX_DURATION)])


@pytest.mark.parametrize("offsets", [[0.0], np.linspace(-0.4, 0.4, 21)])
def test_context_size(offsets):
    assert phone_context(PHONES_, np.arange(5) / 25, offsets).shape[1] == context_size(len(offsets))
