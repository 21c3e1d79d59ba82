"""Tests of trajectory synthesis (Eq. 2), and of λ chosen by the ezzat model's cross-validation."""

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync.arpabet import PHONES
from lipsync.errors import InputError
from lipsync.phone_features import phone_labels_at
from lipsync.phonemes import PhonemeModel
from lipsync.synthesis import data_term, smoothness_bands, synthesize_trajectory


def raw_trajectory(*args, **kwargs):
    """The exact minimiser of E, without the sum-to-one rescaling (what most tests check)."""
    return synthesize_trajectory(*args, sum_to_one=False, **kwargs)


def _model(seed=0, k=3):
    rng = np.random.default_rng(seed)
    labels = np.repeat(np.array(PHONES), 20)
    centres = rng.uniform(0, 1, size=(len(PHONES), k))
    spreads = rng.uniform(0.05, 0.3, size=(len(PHONES), k))
    idx = np.repeat(np.arange(len(PHONES)), 20)
    weights = centres[idx] + spreads[idx] * rng.normal(size=(idx.size, k))
    return PhonemeModel().fit(weights, labels)


def _random_phones(rng, duration, lo=0.02, hi=0.25, gaps=False):
    phones, t = [], 0.0
    while t < duration:
        d = rng.uniform(lo, hi)
        start = t + (rng.uniform(0, 0.05) if gaps and rng.random() < 0.2 else 0.0)
        phones.append((start, start + d, str(rng.choice(PHONES))))
        t = start + d
    return phones


def _dense_reference(phones, model, fps, lam, order, alpha, d_ref, n_frames):
    """Assemble E's Hessian densely from its definition (explicit overlaps) and solve."""
    filled, t = [], 0.0
    for s, e, p in phones:
        if s > t:
            filled.append((t, s, "sil"))
        filled.append((s, e, p))
        t = e
    last_hi = (n_frames - 0.5) / fps
    if last_hi > t:
        filled.append((t, last_hi, "sil"))
    k = model.means_.shape[1]
    h = np.zeros((k, n_frames, n_frames))
    b = np.zeros((k, n_frames))
    for j in range(n_frames):
        lo, hi = max((j - 0.5) / fps, 0.0), (j + 0.5) / fps
        for s, e, p in filled:
            a = max(0.0, min(hi, e) - max(lo, s))
            if a == 0:
                continue
            mu, var = model.mean_var([p])
            weight = a * (d_ref / (e - s)) ** (2 * alpha) / var[0]
            h[:, j, j] += weight
            b[:, j] += weight * mu[0]
    w = np.diff(np.eye(n_frames), n=order, axis=0)
    h += lam * fps ** (2 * order - 1) * (w.T @ w)[None]
    return np.stack([np.linalg.solve(h[i], b[i]) for i in range(k)], axis=1)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_matches_dense_reference(order, alpha):
    rng = np.random.default_rng(10 + order)
    model = _model()
    phones = _random_phones(rng, 2.0, gaps=True)
    fps, lam = 30.0, 0.02 if order == 1 else 1e-4
    x = raw_trajectory(phones, model, fps=fps, lam=lam, order=order, duration_weight=alpha)
    n_frames = int(np.ceil(phones[-1][1] * fps - 1e-9))
    assert x.shape == (n_frames, 3)
    ref = _dense_reference(phones, model, fps, lam, order, alpha, 0.1, n_frames)
    assert_allclose(x, ref, rtol=1e-10, atol=1e-10)


def test_n_frames_longer_than_phones_is_silence():
    model = _model()
    phones = [(0.0, 0.5, "aa")]
    x = raw_trajectory(phones, model, fps=25, lam=1e-9, n_frames=40)
    assert x.shape == (40, 3)
    assert_allclose(x[-5:], np.tile(model.mean_var(["sil"])[0], (5, 1)), atol=1e-6)


def test_lambda_zero_gives_frame_means():
    rng = np.random.default_rng(11)
    model = _model()
    fps = 25.0
    # phone boundaries on frame-interval boundaries: every frame lies in one phone
    frames = rng.integers(1, 6, size=30)
    edges = np.concatenate([[0.0], (np.cumsum(frames) - 0.5) / fps])
    edges[0] = 0.0
    labels = rng.choice(PHONES, size=frames.size)
    phones = list(zip(edges[:-1], edges[1:], labels))
    x = raw_trajectory(phones, model, fps=fps, lam=0.0)
    expected, _ = model.mean_var(phone_labels_at(phones, np.arange(x.shape[0]) / fps))
    assert_allclose(x, expected, rtol=1e-12, atol=1e-12)
    assert_allclose(raw_trajectory(phones, model, fps=fps, lam=1e-12), expected, atol=1e-6)


def test_lambda_infinite_gives_weighted_mean():
    rng = np.random.default_rng(12)
    model = _model()
    phones = _random_phones(rng, 3.0)
    precision, rhs = data_term(phones, model, fps=30.0)
    x = raw_trajectory(phones, model, fps=30.0, lam=1e9)
    weighted_mean = rhs.sum(axis=0) / precision.sum(axis=0)
    assert_allclose(x, np.tile(weighted_mean, (x.shape[0], 1)), rtol=1e-5)


def test_lambda_infinite_second_order_is_a_line():
    rng = np.random.default_rng(13)
    model = _model()
    phones = _random_phones(rng, 3.0)
    x = raw_trajectory(phones, model, fps=30.0, lam=1e9, order=2)
    assert_allclose(np.diff(x, n=2, axis=0), 0.0, atol=1e-6)
    assert np.ptp(np.diff(x, axis=0), axis=0).max() < 1e-6 and np.abs(x[-1] - x[0]).max() > 1e-4


def test_duration_weight_gives_every_phone_equal_total_pull():
    model = _model()
    fps = 100.0
    # boundaries on frame-interval edges (m - 1/2) / fps, so each frame lies in one phone
    edges = [0.0, 0.295, 0.335, 1.195, 1.255]
    labels = ["aa", "p", "iy", "f"]
    phones = list(zip(edges[:-1], edges[1:], labels))
    precision, _ = data_term(phones, model, fps=fps, duration_weight=0.5, ref_duration=0.1)
    assert precision.shape[0] == 126
    first = [0] + [int(round(e * fps + 0.5)) for e in edges[1:]]
    _, var = model.mean_var(labels)
    for i, v in enumerate(var):
        assert_allclose(precision[first[i]:first[i + 1]].sum(axis=0), 0.1 / v, rtol=1e-9)
    # alpha = 0: pull proportional to duration
    precision0, _ = data_term(phones, model, fps=fps, duration_weight=0.0)
    for i, v in enumerate(var):
        assert_allclose(precision0[first[i]:first[i + 1]].sum(axis=0), (edges[i + 1] - edges[i]) / v, rtol=1e-9)


def test_short_phone_is_reached_closer_with_duration_weight():
    model = _model(seed=1)
    phones = [(0.0, 0.6, "aa"), (0.6, 0.66, "p"), (0.66, 1.26, "aa")]
    fps, lam = 50.0, 0.05
    mid = int(0.63 * fps)
    target = model.mean_var(["p"])[0][0]
    away = model.mean_var(["aa"])[0][0]
    gap = {}
    for alpha in (0.0, 0.5):
        x = raw_trajectory(phones, model, fps=fps, lam=lam, duration_weight=alpha)
        gap[alpha] = np.abs(x[mid] - target) / np.abs(away - target)
    assert np.all(gap[0.5] < gap[0.0])
    # a long phone is followed more loosely per frame: lower per-frame weight than a short one
    precision, _ = data_term(phones, model, fps=fps)
    _, var = model.mean_var(["aa", "p"])
    assert np.all(precision[10] * var[0] < precision[mid] * var[1])


def test_lambda_is_frame_rate_independent():
    rng = np.random.default_rng(14)
    model = _model()
    phones = _random_phones(rng, 2.0, lo=0.08, hi=0.2)
    lam = 0.01
    x50 = raw_trajectory(phones, model, fps=50, lam=lam)
    x200 = raw_trajectory(phones, model, fps=200, lam=lam)
    common = np.arange(x50.shape[0])
    # the same continuous trajectory: frame t at 50 fps is frame 4t at 200 fps
    err = np.abs(x50[common] - x200[4 * common]).max(axis=0)
    assert np.all(err < 0.15 * np.ptp(x200, axis=0))
    # without the fps scaling of lambda the trajectories would differ far more
    x50_unscaled = raw_trajectory(phones, model, fps=50, lam=lam * 4)
    assert np.all(err < 0.5 * np.abs(x50_unscaled - x50).max(axis=0))


def test_size_linear_in_length():
    model = _model()
    rng = np.random.default_rng(15)
    for order in (1, 2):
        assert smoothness_bands(1800, order).shape == (order + 1, 1800)
    phones = _random_phones(rng, 60.0)
    x = raw_trajectory(phones, model, fps=30.0, lam=0.05)
    assert x.shape == (int(np.ceil(phones[-1][1] * 30 - 1e-9)), 3)
    assert np.all(np.isfinite(x))
    # a long utterance is the concatenation of its parts away from the seam
    half = [p for p in phones if p[1] <= 30.0]
    xh = raw_trajectory(half, model, fps=30.0, lam=0.05)
    n = xh.shape[0] - 60
    assert_allclose(x[:n], xh[:n], atol=1e-8)


def _synthetic_clips(lam_true, n_clips=12, seed=16):
    """Lines and targets whose weights are Eq. 2 trajectories with λ = ``lam_true``, plus noise."""
    from lipsync.models import Line

    rng = np.random.default_rng(seed)
    truth = _model(seed=seed, k=2)
    lines, targets = [], []
    for i in range(n_clips):
        phones = _random_phones(rng, 3.0, lo=0.05, hi=0.2)
        x = raw_trajectory(phones, truth, fps=25, lam=lam_true)
        lines.append(Line(f"clip{i}", tuple(phones)))
        targets.append((np.arange(len(x)) / 25.0, x + 0.01 * rng.normal(size=x.shape)))
    return lines, targets


def test_ezzat_cross_validation_recovers_the_generating_lambda():
    from lipsync.models import EzzatModel

    grid = tuple(np.logspace(-4, 0, 9))
    lines, targets = _synthetic_clips(lam_true=grid[4])
    model = EzzatModel(offset=0.0, min_frames=3, lam_grid=grid, n_folds=4).fit(lines, targets)
    assert grid[3] <= model.lam_ <= grid[5]
    rmse = np.asarray(model.cv_results_["rmse"])[0]
    assert rmse.shape == (len(grid),) and np.argmin(rmse) == list(grid).index(model.lam_)
    assert rmse[0] > rmse.min() and rmse[-1] > rmse.min()


def test_ezzat_with_given_lambda_and_no_offset_is_eq2():
    """The seed's model computes exactly synthesize_trajectory of its phoneme model."""
    from lipsync.models import EzzatModel

    lines, targets = _synthetic_clips(lam_true=0.01, n_clips=4)
    model = EzzatModel(lam=0.02, offset=0.0, min_frames=3).fit(lines, targets)
    assert model.cv_results_ == {}
    expected = synthesize_trajectory(lines[0].phones, model.phoneme_model_, fps=30.0, lam=0.02, n_frames=90)
    assert_allclose(model.predict_frames(lines[0], 30.0, n_frames=90), expected, atol=1e-12)


@pytest.mark.parametrize(
    "phones, message",
    [
        ([(0.0, 0.2, "aa"), (0.1, 0.3, "b")], "overlaps"),
        ([(-0.1, 0.2, "aa")], "negative"),
        ([(0.3, 0.2, "aa")], "ends before it starts"),
        ([(0.0, 0.2)], "triple"),
        ([], "no phone"),
        ([(0.0, 0.2, "qq")], "unknown phone"),
    ],
)
def test_bad_phones(phones, message):
    with pytest.raises(InputError, match=message):
        raw_trajectory(phones, _model(), source="utt1")


def test_bad_settings():
    model, phones = _model(), [(0.0, 0.5, "aa")]
    with pytest.raises(InputError, match="fps"):
        raw_trajectory(phones, model, fps=0)
    with pytest.raises(InputError, match="lambda"):
        raw_trajectory(phones, model, lam=-1)
    with pytest.raises(InputError, match="order"):
        raw_trajectory(phones, model, order=3)


def test_accepts_alignment():
    from lipsync.alignment import Alignment

    model = _model()
    alignment = Alignment(words=[(0.1, 0.5, "hi")], phones=[(0.1, 0.3, "hh"), (0.3, 0.5, "ay")], duration=0.6)
    x = raw_trajectory(alignment, model, fps=30)
    assert_allclose(x, raw_trajectory(alignment.phones, model, fps=30))
    assert x.shape == (18, 3)


def test_no_warnings_for_complete_model():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        raw_trajectory([(0.0, 0.4, "aa")], _model())


def test_default_trajectory_is_the_minimiser_rescaled_to_sum_one():
    model = _model()
    phones = [(0.0, 0.2, "sil"), (0.2, 0.5, "aa"), (0.5, 0.7, "m"), (0.7, 1.0, "sil")]
    raw = raw_trajectory(phones, model, fps=30, lam=0.05)
    X = synthesize_trajectory(phones, model, fps=30, lam=0.05)
    assert_allclose(X.sum(axis=1), 1.0)
    assert_allclose(X * raw.sum(axis=1, keepdims=True), raw)
