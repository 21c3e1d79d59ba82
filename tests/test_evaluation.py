"""lipsync.evaluation: baselines, the method table, the character's lip error, the evaluate dicts."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync import landmarks as lm
from lipsync.errors import InputError
from lipsync.evaluation import (
    BASELINES,
    METRICS,
    EvalClip,
    baseline_closed,
    baseline_linear,
    baseline_step,
    character_lip_error,
    evaluate,
    evaluate_lines,
    evaluation_markdown,
    predictions,
    resample_trajectory,
    score,
)
from lipsync.metrics import reconstruct_landmarks
from lipsync.models import EzzatModel, Line

PHONES = ((0.0, 0.2, "sil"), (0.2, 0.4, "b"), (0.4, 0.7, "aa"), (0.7, 1.0, "sil"))
CENTRES = {"sil": (1.0, 0.0), "b": (0.9, 0.1), "aa": (0.0, 1.0)}


def _track(phones, times, rng):
    """Weights of frames: the phone's centre plus noise (K = 2, rows sum to one)."""
    from lipsync.phone_features import phone_labels_at

    W = np.array([CENTRES[p] for p in phone_labels_at(phones, times)]) + 0.02 * rng.standard_normal((len(times), 2))
    W = np.clip(W, 0, None)
    return W / W.sum(axis=1, keepdims=True)


@pytest.fixture(scope="module")
def ezzat():
    """An ezzat model fitted on 12 noisy clips of the three phones (offset 0, λ given)."""
    rng = np.random.default_rng(0)
    times = np.arange(25) / 25.0
    lines = [Line(f"c{i}", PHONES) for i in range(12)]
    targets = [(times, _track(PHONES, times, rng)) for _ in lines]
    return EzzatModel(lam=0.01, offset=0.0, min_frames=5).fit(lines, targets)


def _keyshapes():
    L = np.zeros((2, 478, 3))
    L[:, lm.LOWER_LIP_MID, 1] = [0.0, 1.0]     # key-shape 1 opens the mouth by 1
    L[:, lm.MOUTH_CORNERS[1], 0] = 5.0          # a 5-wide mouth
    L[:, lm.MOUTH_AND_JAW, 2] += np.array([0.0, 0.3])[:, None]
    return L


def _clip(name, weights, times):
    canonical = reconstruct_landmarks(weights, _keyshapes(), neutral_index=0)
    canonical[3] = np.nan
    return EvalClip(name, Line(name, PHONES), times, weights, canonical, 9.0)


@pytest.fixture(scope="module")
def clips(ezzat):
    times = np.arange(25) / 25.0
    # the real weights are the ezzat prediction itself: that method scores perfectly
    return [_clip(n, ezzat.predict(Line(n, PHONES), times), times) for n in ("a", "b")]


# ------------------------------------------------------------------ baselines


def test_baseline_closed():
    out = baseline_closed(4, [0.0, 1.0, 0.0])
    assert out.shape == (4, 3) and np.all(out == [0.0, 1.0, 0.0])


def test_baseline_step_holds_phone_means(ezzat):
    pm = ezzat.phoneme_model_
    out = baseline_step(PHONES, pm, np.arange(10) / 10)
    means = {p: pm.mean_var([p])[0][0] for p in ("sil", "b", "aa")}
    expected = [means[p] for p in ["sil"] * 2 + ["b"] * 2 + ["aa"] * 3 + ["sil"] * 3]
    assert_allclose(out, expected)


def test_baseline_linear_interpolates_between_centres(ezzat):
    pm = ezzat.phoneme_model_
    out = baseline_linear(PHONES, pm, np.arange(20) / 20)
    sil, b, aa = (pm.mean_var([p])[0][0] for p in ("sil", "b", "aa"))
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


# ------------------------------------------------------------------ the method table


def test_score_table(ezzat, clips):
    predicted = predictions(clips, {"ezzat": ezzat}, neutral_index=0)
    assert list(predicted) == ["ezzat", *BASELINES]
    table = score(clips, predicted, _keyshapes(), neutral_index=0)
    assert list(table.index) == ["ezzat", *BASELINES]
    assert list(table.columns) == [*METRICS, "clips"]
    assert (table["clips"] == 2).all()
    # the real weights are the ezzat prediction: zero error, perfect correlation
    assert_allclose(table.loc["ezzat", ["weight_rmse", "lve_mm2", "landmark_error"]], 0.0, atol=1e-12)
    assert_allclose(table.loc[["ezzat", "measured"], "opening_corr"], 1.0)
    assert_allclose(table.loc[["ezzat", "measured"], "smoothness"], 1.0)
    assert np.isnan(table.loc["closed", "opening_corr"])
    assert (table.loc[["linear", "step", "closed"], "landmark_error"] > 0).all()
    text = evaluation_markdown(table)
    assert text.splitlines()[0] == "| method | " + " | ".join([*METRICS, "clips"]) + " |"
    assert "| closed |" in text and "n/a" in text


def test_score_compares_at_frame_times(ezzat, clips):
    """A 25 fps clip is compared frame by frame, not against a 30 fps trajectory."""
    at30 = [ezzat.predict(c.line, np.arange(25) / 30.0) for c in clips]
    table = score(clips, {"ezzat": [ezzat.predict(c.line, c.times) for c in clips], "at30": at30})
    assert_allclose(table.loc["ezzat", "weight_rmse"], 0.0, atol=1e-12)
    assert table.loc["at30", "weight_rmse"] > 0.01


def test_score_without_landmarks(ezzat, clips):
    table = score(clips, predictions(clips, {"ezzat": ezzat}, neutral_index=0))
    assert table["lve_mm2"].isna().all() and table["weight_rmse"].notna().all()


def test_baselines_follow_the_ezzat_offset(clips):
    times = np.arange(25) / 25.0
    rng = np.random.default_rng(1)
    lines = [Line(f"c{i}", PHONES) for i in range(6)]
    shifted = EzzatModel(lam=0.01, offset=0.08, min_frames=5).fit(lines, [(times, _track(PHONES, times, rng))
                                                                          for _ in lines])
    step = predictions(clips, {"ezzat": shifted})["step"][0]
    assert_allclose(step, baseline_step(PHONES, shifted.phoneme_model_, times - 0.08))


def test_predictions_errors(ezzat, clips):
    with pytest.raises(InputError, match="no held-out clips"):
        predictions([], {"ezzat": ezzat})
    with pytest.raises(InputError, match="no model"):
        predictions(clips, {})


def test_score_prediction_count(clips):
    with pytest.raises(InputError, match="1 predictions for 2 clips"):
        score(clips, {"x": [clips[0].weights]})


# ------------------------------------------------------------------ the character's lip error


def _grid_character():
    """A real MeshIK over a 5 × 5 vertex sheet with K = 2 sculpts (the second opens a dent)."""
    from lipsync.meshik import MeshIK

    xs, ys = np.meshgrid(np.arange(5.0), np.arange(5.0))
    V = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(25)])
    F = []
    for i in range(4):
        for j in range(4):
            a = 5 * i + j
            F += [(a, a + 1, a + 6), (a, a + 6, a + 5)]
    bump = V.copy()
    bump[12, 2] = 1.0
    return MeshIK(V, np.array(F), np.stack([V, bump]), anchors=[0, 4, 20, 24])


def test_character_lip_error(clips):
    ik = _grid_character()
    lips = [11, 12, 13]
    W = clips[0].weights.copy()
    other = np.tile([1.0, 0.0], (len(W), 1))
    out = character_lip_error(ik, clips[:1], {"same": [W], "other": [other], "measured": [W]}, lips,
                              mm_per_unit=10.0)
    assert out["measured"] == 0.0
    assert_allclose(out["same"], 0.0, atol=1e-10)
    ok = np.isfinite(W).all(axis=1)
    expected = np.mean(np.max(np.sum((ik.blend(other[ok])[:, lips] - ik.blend(W[ok])[:, lips]) ** 2, axis=2), axis=1))
    assert_allclose(out["other"], 100.0 * expected)


# ------------------------------------------------------------------ what the rules write


def test_evaluate_document(ezzat, clips):
    doc = evaluate(clips, {"ezzat": ezzat}, _keyshapes(), 0, ik=_grid_character(), lip_ids=[11, 12])
    assert doc["held_out_clips"] == ["a", "b"]
    assert list(doc["methods"]) == ["ezzat", *BASELINES]
    assert doc["methods"]["closed"]["opening_corr"] is None           # NaN becomes null
    assert "character_lve_mm2" in doc["methods"]["ezzat"]
    assert doc["models"]["ezzat"]["learned"]["lam_"] == 0.01
    example = doc["example"]
    assert example["clip"] == "a" and len(example["times"]) == 25
    assert set(example["opening"]) == {"tracked", "ezzat", *BASELINES}
    assert example["opening"]["tracked"][3] is None                    # the invalid frame
    import json

    json.dumps(doc)                                                    # JSON as it is


def test_evaluate_lines_reads_trajectories_at_frame_times(ezzat, clips):
    fps = 30.0
    trajectories = [(ezzat.predict(c.line, np.arange(31) / fps), fps) for c in clips]
    doc = evaluate_lines(clips, trajectories, "ezzat (workflow)", _keyshapes(), 0)
    assert doc["lines"] == ["a", "b"] and list(doc["methods"]) == ["ezzat (workflow)", "measured"]
    # the 30 fps trajectory is read at the 25 fps frame times
    from lipsync.metrics import weight_rmse

    expected = np.mean([weight_rmse(resample_trajectory(w, fps, c.times), c.weights)
                        for (w, _), c in zip(trajectories, clips)])
    assert_allclose(doc["methods"]["ezzat (workflow)"]["weight_rmse"], expected)
    assert 0 < expected < 0.1
