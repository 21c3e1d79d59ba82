"""lipsync.evaluation: metrics against hand-computed values, baselines, and the evaluation table."""

import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync import landmarks as lm
from lipsync.errors import InputError
from lipsync.evaluation import (
    METRICS,
    EvalClip,
    baseline_closed,
    baseline_linear,
    baseline_step,
    evaluate_clips,
    evaluation_markdown,
    landmark_error,
    lip_vertex_error,
    opening_correlation,
    reconstruct_landmarks,
    resample_trajectory,
    weight_rmse,
)
from lipsync.phonemes import PhonemeModel

PHONES = [(0.0, 0.2, "sil"), (0.2, 0.4, "b"), (0.4, 0.7, "aa"), (0.7, 1.0, "sil")]


@pytest.fixture(scope="module")
def model():
    """K = 2: sil at (0, 0), b at (0, 1), aa at (1, 0); all other phones fall back."""
    rng = np.random.default_rng(0)
    labels = np.repeat(["sil", "b", "aa"], 40)
    centres = {"sil": (0.0, 0.0), "b": (0.0, 1.0), "aa": (1.0, 0.0)}
    W = np.array([centres[p] for p in labels]) + 0.01 * rng.standard_normal((labels.size, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return PhonemeModel(min_frames=10).fit(W, labels)


# ------------------------------------------------------------------ metrics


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


# ------------------------------------------------------------------ baselines


def test_baseline_closed():
    out = baseline_closed(4, [0.0, 1.0, 0.0])
    assert out.shape == (4, 3) and np.all(out == [0.0, 1.0, 0.0])


def test_baseline_step_holds_phone_means(model):
    out = baseline_step(PHONES, model, fps=10)
    means = {p: model.mean_var([p])[0][0] for p in ("sil", "b", "aa")}
    expected = [means[p] for p in ["sil"] * 2 + ["b"] * 2 + ["aa"] * 3 + ["sil"] * 3]
    assert_allclose(out, expected)


def test_baseline_linear_interpolates_between_centres(model):
    out = baseline_linear(PHONES, model, fps=20)
    sil, b, aa = (model.mean_var([p])[0][0] for p in ("sil", "b", "aa"))
    assert out.shape == (20, 2)
    assert_allclose(out[0], sil)               # before the first centre (0.1 s): held
    assert_allclose(out[6], b)                 # 0.30 s: the centre of "b"
    assert_allclose(out[8], b + (0.40 - 0.30) / (0.55 - 0.30) * (aa - b))
    assert_allclose(out[11], aa)               # 0.55 s: the centre of "aa"


def test_resample_trajectory_to_frame_times():
    traj = np.arange(10, dtype=float)[:, None] * [1.0, -2.0]   # at t/30
    times = np.array([0.0, 1 / 60, 0.1, 1.0])
    assert_allclose(resample_trajectory(traj, 30, times), [[0, 0], [0.5, -1], [3, -6], [9, -18]])
    assert resample_trajectory(traj, 30, np.arange(10) / 30) is traj


# ------------------------------------------------------------------ evaluation table


def _clip(model, name, fps=25.0):
    """A clip whose real weights are the synthesis-free ground truth: the step baseline, smoothed."""
    from lipsync.synthesis import synthesize_trajectory

    T = 25
    times = np.arange(T) / fps
    W = synthesize_trajectory(PHONES, model, fps=fps, lam=0.01, n_frames=T)
    L = np.zeros((2, 478, 3))
    L[:, lm.LOWER_LIP_MID, 1] = [0.0, 1.0]     # key-shape 1 opens the mouth by 1
    L[:, lm.MOUTH_AND_JAW, 0] += np.array([0.0, 0.3])[:, None]
    canonical = reconstruct_landmarks(W, L, neutral_index=0)
    canonical[3] = np.nan
    return EvalClip(name, PHONES, times, fps, W, canonical, 9.0), L


def test_evaluate_clips_table(model):
    clip_a, L = _clip(model, "a")
    clip_b, _ = _clip(model, "b")
    table = evaluate_clips([clip_a, clip_b], model, keyshape_canonical=L, neutral_index=0, lam=0.01)
    assert list(table.index) == ["synthesis", "synthesis_raw", "linear", "step", "closed", "measured"]
    assert list(table.columns) == [*METRICS, "clips"]
    assert (table["clips"] == 2).all()
    # the real weights are this synthesis: zero error, perfect correlation
    assert_allclose(table.loc["synthesis", ["weight_rmse", "lve_mm2", "landmark_error"]], 0.0, atol=1e-12)
    assert_allclose(table.loc["synthesis", "opening_corr"], 1.0)
    assert_allclose(table.loc["measured", ["weight_rmse", "landmark_error"]], 0.0, atol=1e-12)
    assert np.isnan(table.loc["closed", "opening_corr"])
    assert (table.loc[["linear", "step", "closed"], "landmark_error"] > 0).all()
    per_clip = evaluate_clips([clip_a, clip_b], model, keyshape_canonical=L, neutral_index=0, per_clip=True)
    assert len(per_clip) == 12 and set(per_clip["clip"]) == {"a", "b"}
    text = evaluation_markdown(table)
    assert text.splitlines()[0] == "| method | weight_rmse | lve_mm2 | landmark_error | opening_corr | clips |"
    assert "| closed |" in text and "n/a" in text


def test_evaluate_clips_compares_at_frame_times(model):
    """A 25 fps clip is compared frame by frame, not against a 30 fps trajectory."""
    from lipsync.synthesis import synthesize_trajectory

    clip, L = _clip(model, "a", fps=25.0)
    table = evaluate_clips([clip], model, methods=("synthesis",), keyshape_canonical=L, neutral_index=0, lam=0.01)
    assert_allclose(table.loc["synthesis", "weight_rmse"], 0.0, atol=1e-12)
    at30 = synthesize_trajectory(PHONES, model, fps=30.0, lam=0.01, n_frames=25)
    assert weight_rmse(at30, clip.weights) > 0.01


def test_synthesis_is_the_raw_solution_rescaled_to_sum_one(model):
    from lipsync.evaluation import predict

    clip, _ = _clip(model, "a")
    raw = predict("synthesis_raw", clip, model, lam=0.3)
    rescaled = predict("synthesis", clip, model, lam=0.3)
    assert_allclose(rescaled.sum(axis=1), 1.0)
    assert_allclose(rescaled * raw.sum(axis=1, keepdims=True), raw)


def test_evaluate_clips_without_landmarks(model):
    clip, _ = _clip(model, "a")
    table = evaluate_clips([clip], model, methods=("synthesis", "step"), lam=0.01)
    assert table["lve_mm2"].isna().all() and table["weight_rmse"].notna().all()


def test_evaluate_clips_unknown_method(model):
    clip, _ = _clip(model, "a")
    with pytest.raises(InputError, match="unknown method 'oracle'"):
        evaluate_clips([clip], model, methods=("oracle",))


def test_evaluate_clips_empty(model):
    with pytest.raises(InputError, match="no clips"):
        evaluate_clips([], model)


# ------------------------------------------------------------------ the quality benchmark's plumbing


def test_quality_split_is_fixed():
    from lipsync.bench.quality import split_clips

    ids = [f"c{i:03d}" for i in range(200)][::-1]
    train, test = split_clips(ids)
    assert (len(train), len(test)) == (180, 20)
    assert test[:3] == ["c000", "c010", "c020"] and not set(train) & set(test)


def test_quality_runs_to_phones():
    from lipsync.bench.quality import runs_to_phones

    phones = runs_to_phones(np.arange(5) * 0.04, ["sil", "sil", "b", "aa", "aa"], 25.0)
    assert [p for _, _, p in phones] == ["sil", "b", "aa"]
    assert_allclose([(s, e) for s, e, _ in phones], [(0, 0.08), (0.08, 0.12), (0.12, 0.2)])


def test_quality_reports_missing_inputs(tmp_path):
    from lipsync.bench.quality import main

    (tmp_path / "data" / "video").mkdir(parents=True)
    for name in ("aa1", "bb2", "cc3"):
        (tmp_path / "data" / "video" / f"{name}.mpg").touch()
    result = main(["--data", str(tmp_path / "data"), "--results", str(tmp_path / "results"),
                   "--crossmap-dir", str(tmp_path / "results" / "crossmap" / "ict")])
    assert result["status"] == "missing"
    text = " ".join(result["missing"])
    assert "no cross-mapped weights folder" in text and "3 clips lack a frame NPZ" in text
