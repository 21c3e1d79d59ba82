"""Tests of the Gaussian-phoneme model and the viseme table."""

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.arpabet import PHONES
from lipsync.errors import InputError
from lipsync.phonemes import PhonemeModel, load_viseme_table

# The phone set, spelled out here so the table test does not rest on arpabet.py alone.
REFERENCE_PHONES = set(
    "aa ae ah ao aw ay b ch d dh eh er ey f g hh ih iy jh k l m n ng ow oy p "
    "r s sh t th uh uw v w y z zh sil".split()
)


def _data(rng, counts, k=4):
    """Weights and labels with ``counts[phone]`` frames per phone, phone-specific means."""
    labels = np.concatenate([[p] * n for p, n in counts.items()])
    offsets = {p: i for i, p in enumerate(PHONES)}
    weights = rng.normal(size=(labels.size, k)) * 0.1 + 0.01 * np.array([offsets[p] for p in labels])[:, None]
    return weights, labels


def test_table_covers_phone_set_exactly():
    table = load_viseme_table()
    assert set(table) == REFERENCE_PHONES == set(PHONES)
    assert table["sil"][0] == "silence"
    assert [p for p, (v, _) in table.items() if v == "silence"] == ["sil"]
    assert {table[p][0] for p in ("p", "b", "m")} == {"bilabial"}
    assert {table[p][0] for p in ("f", "v")} == {"labiodental"}


def _write_table(tmp_path, rows, header="phone\tviseme\tnearest"):
    path = tmp_path / "visemes.tsv"
    path.write_text("\n".join([header] + rows) + "\n")
    return path


def _good_rows():
    return [f"{p}\t{v}\t{n}" for p, (v, n) in load_viseme_table().items()]


def test_table_missing_phone(tmp_path):
    with pytest.raises(InputError, match="lacks phones zh"):
        load_viseme_table(_write_table(tmp_path, [r for r in _good_rows() if not r.startswith("zh\t")]))


def test_table_bad_header(tmp_path):
    with pytest.raises(InputError, match="header"):
        load_viseme_table(_write_table(tmp_path, _good_rows(), header="a\tb\tc"))


def test_table_unknown_nearest_class(tmp_path):
    rows = [("p\tbilabial\tnowhere" if r.startswith("p\t") else r) for r in _good_rows()]
    with pytest.raises(InputError, match="nowhere"):
        load_viseme_table(_write_table(tmp_path, rows))


def test_table_duplicate_phone(tmp_path):
    with pytest.raises(InputError, match="twice"):
        load_viseme_table(_write_table(tmp_path, _good_rows() + ["p\tbilabial\tlabiodental"]))


def test_table_unknown_phone(tmp_path):
    with pytest.raises(InputError, match="unknown phone"):
        load_viseme_table(_write_table(tmp_path, _good_rows() + ["qq\tbilabial\tlabiodental"]))


def test_table_missing_file(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        load_viseme_table(tmp_path / "absent.tsv")


def test_fit_matches_per_phone_statistics():
    rng = np.random.default_rng(0)
    counts = {p: 30 + 3 * i for i, p in enumerate(PHONES)}
    weights, labels = _data(rng, counts)
    upper = np.array([s.upper() for s in labels])  # pocketsphinx spelling is accepted
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = PhonemeModel().fit(weights, upper)
    assert model.phones_ == PHONES and model.fallback_ == {}
    for i, p in enumerate(PHONES):
        rows = weights[labels == p]
        assert model.counts_[i] == counts[p]
        assert_allclose(model.means_[i], rows.mean(axis=0), rtol=1e-12)
        assert_allclose(model.variances_[i], rows.var(axis=0), rtol=1e-10)
    means, variances = model.mean_var(["b", "sil", "b"])
    assert means.shape == variances.shape == (3, 4)
    assert_allclose(means[0], means[2])
    assert_allclose(means[1], weights[labels == "sil"].mean(axis=0))


def test_variance_floor():
    rng = np.random.default_rng(1)
    weights, labels = _data(rng, {p: 20 for p in PHONES})
    weights[labels == "aa", 2] = 0.5  # constant dimension for one phone
    model = PhonemeModel(variance_floor=1e-2).fit(weights, labels)
    floor = 1e-2 * weights[:, 2].var() + 1e-12
    assert model.variances_[PHONES.index("aa"), 2] == pytest.approx(floor)
    assert np.all(model.variances_ >= 1e-2 * weights.var(axis=0) + 1e-12 - 1e-15)


def test_rare_phone_takes_viseme_class_with_warning():
    rng = np.random.default_rng(2)
    counts = {p: 25 for p in PHONES}
    counts["b"] = 3
    weights, labels = _data(rng, counts)
    with pytest.warns(UserWarning, match=r"viseme class statistics: b \(3 frames\)"):
        model = PhonemeModel(min_frames=10).fit(weights, labels)
    assert model.fallback_ == {"b": "viseme:bilabial"}
    pooled = weights[np.isin(labels, ["p", "b", "m"])]
    b = PHONES.index("b")
    assert_allclose(model.means_[b], pooled.mean(axis=0))
    assert_allclose(model.variances_[b], pooled.var(axis=0))
    assert model.counts_[b] == 3


def test_unseen_phones_use_class_or_nearest_class():
    rng = np.random.default_rng(3)
    counts = {p: 25 for p in PHONES if p not in ("zh", "f", "v")}
    weights, labels = _data(rng, counts)
    with pytest.warns(UserWarning) as record:
        model = PhonemeModel().fit(weights, labels)
    messages = " | ".join(str(w.message) for w in record)
    assert "zh (0 frames)" in messages
    assert "f (0 frames, from nearest:bilabial)" in messages and "v (0 frames" in messages
    assert model.fallback_ == {"zh": "viseme:postalveolar", "f": "nearest:bilabial", "v": "nearest:bilabial"}
    bilabial = weights[np.isin(labels, ["p", "b", "m"])]
    assert_allclose(model.means_[PHONES.index("f")], bilabial.mean(axis=0))
    assert model.counts_[PHONES.index("zh")] == 0


def test_silence_is_its_own_class():
    rng = np.random.default_rng(4)
    weights, labels = _data(rng, {"sil": 40, "p": 40, "aa": 40})
    with pytest.warns(UserWarning):
        model = PhonemeModel().fit(weights, labels)
    sil = PHONES.index("sil")
    assert "sil" not in model.fallback_
    assert_allclose(model.means_[sil], weights[labels == "sil"].mean(axis=0))


def test_all_frames_when_no_class_on_chain_has_data():
    rng = np.random.default_rng(5)
    weights, labels = _data(rng, {"aa": 12})
    with pytest.warns(UserWarning):
        model = PhonemeModel().fit(weights, labels)
    # bilabial -> labiodental -> bilabial: no data anywhere on the chain
    assert model.fallback_["p"] == "all"
    assert_allclose(model.means_[PHONES.index("p")], weights.mean(axis=0))


def test_fit_shape_mismatch():
    with pytest.raises(InputError, match="labels must have shape"):
        PhonemeModel().fit(np.zeros((5, 2)), ["aa"] * 4, source="clip7")


def test_fit_non_finite():
    w = np.zeros((3, 2))
    w[1, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        PhonemeModel().fit(w, ["aa"] * 3)


def test_fit_bad_shape():
    with pytest.raises(InputError, match=r"\(N, K\)"):
        PhonemeModel().fit(np.zeros(5), ["aa"] * 5)


def test_fit_unknown_label():
    with pytest.raises(InputError, match="clip3.*unknown phone symbol 'xx'"):
        PhonemeModel().fit(np.zeros((2, 2)), ["aa", "xx"], source="clip3")


def test_mean_var_unknown_label():
    rng = np.random.default_rng(6)
    model = PhonemeModel().fit(*_data(rng, {p: 12 for p in PHONES}))
    with pytest.raises(InputError, match="unknown phone"):
        model.mean_var(["aa", "q"])


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_save_load_roundtrip(tmp_path, suffix):
    rng = np.random.default_rng(7)
    counts = {p: 15 for p in PHONES}
    counts["zh"] = 2
    with pytest.warns(UserWarning):
        model = PhonemeModel(min_frames=5).fit(*_data(rng, counts, k=3))
    path = tmp_path / f"model{suffix}"
    model.save(path)
    loaded = PhonemeModel.load(path)
    assert_array_equal(loaded.means_, model.means_)
    assert_array_equal(loaded.variances_, model.variances_)
    assert_array_equal(loaded.counts_, model.counts_)
    assert loaded.fallback_ == model.fallback_ and loaded.min_frames == 5
    assert [p.name for p in tmp_path.iterdir()] == [path.name]


def test_save_bad_suffix(tmp_path):
    rng = np.random.default_rng(8)
    model = PhonemeModel().fit(*_data(rng, {p: 12 for p in PHONES}))
    with pytest.raises(InputError, match=".json or .npz"):
        model.save(tmp_path / "model.txt")
    assert list(tmp_path.iterdir()) == []


def test_load_corrupt_file(tmp_path):
    path = tmp_path / "model.json"
    path.write_text("{not json")
    with pytest.raises(InputError, match="model.json"):
        PhonemeModel.load(path)


def test_load_wrong_format(tmp_path):
    path = tmp_path / "model.json"
    path.write_text('{"format": "something else"}')
    with pytest.raises(InputError, match="not a lipsync.phoneme_model"):
        PhonemeModel.load(path)


def test_plot_means_png(tmp_path):
    import matplotlib.image

    rng = np.random.default_rng(9)
    model = PhonemeModel().fit(*_data(rng, {p: 12 for p in PHONES}, k=6))
    path = tmp_path / "means.png"
    model.plot_means(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 200 and image.shape[1] > 200
    assert image[..., :3].std() > 0.05  # not a blank picture
