"""lipsync.models.postfilter: the variance scaling and the bilabial closure of a regression's output."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.errors import InputError
from lipsync.models import ContextModel, Line
from lipsync.models.postfilter import close_lips, closed_pose, closure_gate, scale_spread, spread_scale

PHONES = ((0.0, 0.2, "sil"), (0.2, 0.3, "b"), (0.3, 0.5, "aa"), (0.5, 0.6, "m"), (0.6, 0.9, "sil"))


def _clips(rng, n=4, T=30, K=3):
    real = [rng.dirichlet(np.ones(K), T) for _ in range(n)]
    real[0][5] = np.nan
    return real


def test_spread_scale_undoes_a_shrink_toward_the_mean():
    rng = np.random.default_rng(0)
    real = _clips(rng)
    mean = np.nanmean(np.vstack(real), axis=0)
    shrink = np.array([0.5, 0.8, 0.25])
    predicted = [mean + shrink * (np.nan_to_num(w) - mean) for w in real]
    scale = spread_scale(real, predicted, mean)
    assert_allclose(scale, 1 / shrink, rtol=1e-12)
    for w, p in zip(real, predicted):
        ok = np.isfinite(w).all(axis=1)
        assert_allclose(scale_spread(p, mean, scale)[ok], w[ok], atol=1e-12)


def test_spread_scale_ignores_invalid_frames_and_flat_predictions():
    rng = np.random.default_rng(1)
    real = _clips(rng)
    mean = np.nanmean(np.vstack(real), axis=0)
    flat = [np.tile(mean, (len(w), 1)) for w in real]
    flat[0][5] = 1e6                      # the frame without real weights does not count
    assert_array_equal(spread_scale(real, flat, mean), np.ones(3))


def test_closure_gate_is_flat_over_each_bilabial_with_ramps_at_its_edges():
    times = np.arange(0, 0.9, 0.01)
    gate = closure_gate(PHONES, times)
    # b: 0.2-0.3, ramps over 0.2-0.21 and 0.29-0.3 (a raised cosine: 0.5 halfway up)
    assert_allclose(closure_gate(PHONES, np.array([0.205, 0.215, 0.25, 0.295, 0.575])), [0.5, 1, 1, 0.5, 1],
                    atol=1e-12)
    assert_allclose(closure_gate(PHONES[:2], np.array([0.225]), ramp=0.5), [0.5], atol=1e-12)
    outside = (times <= 0.2) | ((times >= 0.3) & (times <= 0.5)) | (times >= 0.6)
    assert_array_equal(gate[outside], 0.0)
    assert np.all((gate >= 0) & (gate <= 1))


def test_closure_gate_of_a_bilabial_between_two_frames():
    times = np.array([0.0, 0.04, 0.08, 0.12])
    gate = closure_gate(((0.045, 0.07, "p"), (0.07, 0.12, "aa")), times)
    assert_array_equal(gate, [0.0, 1.0, 0.0, 0.0])      # the frame nearest its middle (0.0575)


def test_closed_pose_is_the_mean_at_the_bilabials_middle():
    times = np.arange(0, 0.9, 0.05)
    W = np.zeros((len(times), 2))
    W[:, 0] = times
    W[:, 1] = 1 - times
    pose = closed_pose([Line("a", PHONES)], [(times, W)])
    # frames nearest 0.25 and 0.55
    assert_allclose(pose, W[[5, 11]].mean(axis=0))
    assert closed_pose([Line("a", PHONES[2:3])], [(times, W)]) is None


def test_close_lips_reaches_the_pose_at_the_middle_and_nothing_outside():
    times = np.arange(0, 0.9, 0.05)
    W = np.tile([0.2, 0.8], (len(times), 1))
    pose = np.array([1.0, 0.0])
    out = close_lips(W, PHONES, times, pose, 1.0)
    assert_allclose(out[5], pose)
    assert_allclose(out[times < 0.2], W[times < 0.2])
    assert_array_equal(close_lips(W, PHONES, times, pose, 0.0), W)
    half = close_lips(W, PHONES, times, pose, 0.5)
    assert_allclose(half[5], 0.5 * (W[5] + pose))


# ------------------------------------------------------------------ in the context model


@pytest.fixture(scope="module")
def training():
    from model_fixtures import synthetic_clip

    rng = np.random.default_rng(11)
    clips = [synthetic_clip(rng) for _ in range(8)]
    return [c[0] for c in clips], [c[1] for c in clips]


FAST = {"alpha": 10.0, "offset": 0.0, "phone_window": (-0.16, 0.16), "audio_window": (-0.04, 0.04)}


def test_context_model_closes_the_lips_at_every_bilabial(training):
    model = ContextModel(**FAST).fit(*training)
    assert np.isfinite(model.closed_pose_).all()
    line = training[0][0]
    middles = [0.5 * (s + e) for s, e, p in line.phones if p in ("p", "b", "m")]
    W = model.predict(line, np.asarray(middles))
    assert_allclose(W, np.tile(model.closed_pose_, (len(middles), 1)), atol=1e-12)
    open_model = ContextModel(**FAST, closure=0.0).fit(*training)
    assert not np.allclose(open_model.predict(line, np.asarray(middles)), W)


def test_context_model_variance_scaling(training):
    scaled = ContextModel(**FAST).fit(*training)
    plain = ContextModel(**FAST, variance_scaling=False).fit(*training)
    assert_array_equal(plain.spread_scale_, np.ones(3))
    assert_array_equal(plain.coef_, scaled.coef_)
    # a ridge regression shrinks toward the mean: the factors widen the output
    assert np.all(scaled.spread_scale_ > 1) and np.all(scaled.phone_spread_scale_ > 1)


@pytest.mark.parametrize("closure", [-0.1, 1.5, "yes", True])
def test_context_model_closure_must_lie_in_0_1(training, closure):
    with pytest.raises(InputError, match="closure must be a number in \\[0, 1\\]"):
        ContextModel(**FAST, closure=closure).fit(*training)
