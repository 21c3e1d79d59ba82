"""lipsync.metrics: each metric against hand-computed values."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync import landmarks as lm
from lipsync.errors import InputError
from lipsync.metrics import (
    bilabial_closure,
    closed_phones,
    landmark_error,
    lip_vertex_error,
    opening_correlation,
    reconstruct_landmarks,
    roughness,
    weight_rmse,
)



def test_weight_rmse_known_value():
    pred = np.zeros((4, 2))
    true = np.array([[1.0, 1.0], [0.0, 0.0], [np.nan, 5.0], [1.0, -1.0]])
    # finite frames 0, 1, 3: squared errors 1, 1, 0, 0, 1, 1 over 6 entries
    assert_allclose(weight_rmse(pred, true), np.sqrt(4 / 6))


def test_weight_rmse_shape_mismatch():
    with pytest.raises(InputError, match="equal 2-D shapes"):
        weight_rmse(np.zeros((3, 2)), np.zeros((3, 3)))


def test_lip_vertex_error_is_mean_of_frame_maxima():
    rng = np.random.default_rng(1)
    true = rng.standard_normal((5, 10, 3))
    pred = true.copy()
    pred[:, 3, 0] += np.arange(1, 6)       # the largest lip error per frame: 1, 2, ..., 5
    pred[:, 7, 1] += 0.5                   # smaller, on a lip vertex
    pred[:, 9, 2] += 100.0                 # not a lip vertex
    assert_allclose(lip_vertex_error(pred, true, [3, 7]), np.mean(np.arange(1, 6) ** 2))
    assert_allclose(lip_vertex_error(pred, true), 100.0**2)


def test_reconstruct_landmarks_conventions():
    rng = np.random.default_rng(2)
    L = rng.standard_normal((3, 478, 3))
    w = np.array([[0.2, 0.5, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    plain = reconstruct_landmarks(w, L)
    assert_allclose(plain[0], 0.2 * L[0] + 0.5 * L[1])
    neutral = reconstruct_landmarks(w, L, ids=[0, 5], neutral_index=2)
    # shortfall 1 - sum(w) goes to the neutral key-shape
    assert_allclose(neutral[0], 0.2 * L[0, [0, 5]] + 0.5 * L[1, [0, 5]] + 0.3 * L[2, [0, 5]])
    assert_allclose(neutral[1], L[2, [0, 5]])           # zero weights: the neutral face
    assert_allclose(neutral[2], L[1, [0, 5]])           # weights summing to one: exact


def test_landmark_error_known_value():
    L = np.zeros((2, 478, 3))
    L[1, :, 0] = 1.0
    tracked = np.zeros((3, 478, 3))
    tracked[2] = np.nan                                  # invalid frame, skipped
    w = np.array([[0.0, 0.5], [0.0, 0.25], [0.0, 0.0]])
    # plain sums: frames at x = 0.5 and 0.25; mean distance 0.375, over inter-ocular 2
    assert_allclose(landmark_error(w, L, tracked, lm.MOUTH_AND_JAW, 2.0), 0.375 / 2)


def test_landmark_error_bad_interocular():
    with pytest.raises(InputError, match="inter-ocular"):
        landmark_error(np.zeros((1, 2)), np.zeros((2, 478, 3)), np.zeros((1, 478, 3)), lm.LIPS, 0.0)


def test_opening_correlation():
    rng = np.random.default_rng(3)
    true = rng.random(50)
    assert_allclose(opening_correlation(2.0 * true + 1.0, true), 1.0)
    assert_allclose(opening_correlation(-true, true), -1.0)
    other = rng.random(50)
    assert_allclose(opening_correlation(other, true), np.corrcoef(other, true)[0, 1])
    with_nan = true.copy()
    with_nan[[3, 7]] = np.nan
    ok = np.isfinite(with_nan)
    assert_allclose(opening_correlation(other, with_nan), np.corrcoef(other[ok], true[ok])[0, 1])
    assert np.isnan(opening_correlation(np.full(50, 0.3), true))


def test_closed_phones_uses_the_narrowest_frame_of_each_bilabial():
    times = np.arange(10) * 0.1
    ratio = np.array([0.3, 0.3, 0.02, 0.3, 0.3, 0.3, 0.3, 0.04, 0.06, 0.3])
    phones = [(0.0, 0.15, "sil"), (0.15, 0.35, "b"), (0.35, 0.65, "aa"), (0.65, 0.85, "m"), (0.85, 1.0, "p")]
    # b: frames 2-3 (min 0.02, closed); m: frames 7-8 (min 0.04, closed); p: frame 9 (0.3, open)
    assert_allclose(closed_phones(ratio, times, phones), [1.0, 1.0, 0.0])
    assert_allclose(closed_phones(ratio, times, phones, closed_fraction=0.03), [1.0, 0.0, 0.0])


def test_closed_phones_short_phone_takes_the_nearest_frame():
    times = np.arange(5) * 0.04
    ratio = np.array([0.3, 0.01, 0.3, 0.3, 0.3])
    # a 10 ms /p/ between frame times: the frame nearest its middle (0.045 s) is frame 1
    assert_allclose(closed_phones(ratio, times, [(0.04 + 1e-3, 0.05, "p")]), [1.0])


def test_closed_phones_unknown_frames():
    times = np.arange(4) * 0.1
    assert np.isnan(closed_phones(np.full(4, np.nan), times, [(0.0, 0.2, "b")])[0])


def test_bilabial_closure_counts_only_phones_the_tracked_lips_close():
    pred = np.array([1.0, 0.0, 1.0, 1.0, np.nan])
    true = np.array([1.0, 1.0, 0.0, 1.0, 1.0])
    # tracked closes phones 0, 1, 3, 4; phone 4's prediction is unknown: 2 of 3 close
    assert_allclose(bilabial_closure(pred, true), 2 / 3)
    assert np.isnan(bilabial_closure(np.ones(2), np.zeros(2)))


def test_roughness_is_mean_absolute_second_difference():
    o = np.array([0.0, 1.0, 0.0, 1.0, np.nan, 1.0])
    total, count = roughness(o)
    # second differences: -2, 2, (nan), (nan): only the triples of finite values count
    assert (total, count) == (4.0, 2)
    assert roughness(np.array([1.0, 2.0])) == (0.0, 0)
    line = np.linspace(0, 1, 20)
    assert_allclose(roughness(line)[0], 0.0, atol=1e-12)
