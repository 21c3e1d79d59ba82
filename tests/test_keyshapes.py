"""Key-shape identification: AP correctness, the staged path at scale, files, errors."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync import landmarks as lm
from lipsync.errors import ConvergenceError, InputError
from lipsync.keyshapes import (KeyShapes, identify_keyshapes, load_keyshapes,
                               median_similarity, merge_consecutive, save_keyshapes,
                               select_exemplars, weighted_affinity_propagation)


# The synthetic clusters are few and far apart: the plain median preference finds them.
SYNTH = {"preference_factor": 1.0}


def base_face(rng):
    face = rng.normal(scale=3.0, size=(478, 3))
    face[lm.EYE_OUTER_CORNERS[0]] = (-4.5, -3.0, 0.0)
    face[lm.EYE_OUTER_CORNERS[1]] = (4.5, -3.0, 0.0)
    return face


def shell_clusters(rng, n_clusters, n_per, dim, radius=0.05, sep=1.0):
    """Clusters whose exact centre is a member and the others lie on a shell around it,
    so the centre is the best exemplar of any subset containing it."""
    centres = rng.normal(scale=sep, size=(n_clusters, dim))
    d = rng.normal(size=(n_clusters, n_per - 1, dim))
    d *= radius / np.linalg.norm(d, axis=2, keepdims=True)
    points = np.concatenate([centres[:, None], centres[:, None] + d], axis=1)
    return centres, points.reshape(-1, dim)


def synthetic_records(seed=0, n_clusters=5, n_per=31, n_clips=3):
    """Frame records of a face whose mouth takes ``n_clusters`` shapes (each the exact
    centre of its frames); returns records and the (clip, frame) of each true exemplar."""
    rng = np.random.default_rng(seed)
    face = base_face(rng)
    idx = lm.MOUTH_AND_JAW
    _, pts = shell_clusters(rng, n_clusters, n_per, 3 * len(idx), radius=0.05, sep=0.3)
    order = rng.permutation(len(pts))
    canonical = np.repeat(face[None], len(pts), axis=0)
    canonical[:, idx] += pts[order].reshape(len(pts), len(idx), 3)
    true_pos = np.flatnonzero(np.isin(order, np.arange(n_clusters) * n_per))
    records, bounds, truth = {}, np.array_split(np.arange(len(pts)), n_clips), set()
    for c, frames in enumerate(bounds):
        T = len(frames)
        records[f"clip{c}"] = {
            "time": np.arange(T) / 25.0,
            "valid": np.ones(T, bool),
            "canonical": canonical[frames].astype(np.float32),
            "mouth_crop": rng.integers(0, 255, size=(T, 48, 96), dtype=np.uint8),
            "crop_center": np.array([0.0, 4.0, 0.0]),
            "crop_pixel_size": np.float64(0.08),
        }
        truth |= {(f"clip{c}", int(j)) for j in np.flatnonzero(np.isin(frames, true_pos))}
    return records, truth


def test_matches_sklearn_affinity_propagation():
    from sklearn.cluster import AffinityPropagation

    rng = np.random.default_rng(1)
    X = np.concatenate([rng.normal(m, 0.6, size=(40, 6)) for m in (0, 3, 6)])
    pref = median_similarity(X)
    ours, labels, _ = weighted_affinity_propagation(X, pref, damping=0.9)
    ref = AffinityPropagation(damping=0.9, max_iter=1000, preference=pref, random_state=0)
    ref.fit(X)
    assert_array_equal(ours, np.sort(ref.cluster_centers_indices_))
    assert_array_equal(ours[labels], ref.cluster_centers_indices_[ref.labels_])


def test_weighted_ap_finds_weighted_optimum():
    # Points standing for many frames (weights) around a mean other than themselves: the
    # exemplars must be the brute-force optimum of sum_i w_i ||m_i - x_e(i)||^2 - p K.
    from itertools import combinations

    rng = np.random.default_rng(2)
    X = np.concatenate([rng.normal(m, 0.4, size=(4, 2)) for m in (0.0, 3.0)])
    means = X + rng.normal(scale=0.2, size=X.shape)
    weights = rng.uniform(1, 20, size=len(X))
    pref = -8.0

    def cost(ex):
        d = ((means[:, None] - X[None, list(ex)]) ** 2).sum(2)
        return (weights * d.min(1)).sum() - pref * len(ex)

    best = min((c for k in range(1, 5) for c in combinations(range(len(X)), k)), key=cost)
    ex, _, _ = weighted_affinity_propagation(X, pref, weights, means)
    assert_allclose(cost(ex), cost(best))
    assert_array_equal(ex, best)
    plain, _, _ = weighted_affinity_propagation(X, pref)
    assert not np.array_equal(plain, ex)  # the weights matter on this data


def test_ap_recovers_true_exemplars():
    records, truth = synthetic_records()
    ks = identify_keyshapes(records, **SYNTH)
    assert ks.n_keyshapes_ == 5
    assert set(zip(ks.clip_.tolist(), ks.frame_.tolist())) == truth
    assert_array_equal(ks.cluster_size_, np.full(5, 31))


def test_staged_path_agrees_with_exact():
    rng = np.random.default_rng(3)
    centres, X = shell_clusters(rng, 8, 60, 10, radius=0.2)
    X = X[rng.permutation(len(X))]
    ex_exact, lab_exact, st_exact = select_exemplars(X, max_exact=1000)
    ex_staged, lab_staged, st_staged = select_exemplars(X, max_exact=100, chunk_size=80)
    assert st_exact["method"] == "exact" and st_staged["method"] == "staged"
    assert st_staged["n_chunks"][0] == 6
    assert_array_equal(ex_staged, ex_exact)
    assert_array_equal(lab_staged, lab_exact)
    assert_allclose(np.sort(X[ex_exact], axis=0), np.sort(centres, axis=0))


def test_merged_duplicates_agree_with_exact():
    rng = np.random.default_rng(4)
    _, U = shell_clusters(rng, 6, 20, 8, radius=0.2)
    U = U[rng.permutation(len(U))]
    X = np.repeat(U, 3, axis=0)  # every frame held for three frames
    groups = np.repeat(np.arange(4), len(X) // 4)
    ex_exact, _, _ = select_exemplars(X, groups)
    ex_merged, _, st = select_exemplars(X, groups, dedup_threshold=1e-6)
    assert st["method"] == "merged" and st["n_units"] == len(U)
    assert_allclose(np.unique(X[ex_merged], axis=0), np.unique(X[ex_exact], axis=0))


def test_merge_consecutive_respects_clips_and_threshold():
    X = np.array([[0.0], [0.05], [0.3], [0.31], [0.31], [0.31]])
    groups = np.array([0, 0, 0, 0, 1, 1])
    assert_array_equal(merge_consecutive(X, groups, 0.1), [0, 0, 1, 1, 2, 2])
    assert_array_equal(merge_consecutive(X, groups, 0.0), [0, 1, 2, 3, 4, 4])


def test_identical_across_runs():
    rng = np.random.default_rng(5)
    X = np.cumsum(rng.normal(size=(900, 6)), axis=0)
    a = select_exemplars(X, max_exact=200, chunk_size=150)
    b = select_exemplars(X, max_exact=200, chunk_size=150)
    assert_array_equal(a[0], b[0])
    assert_array_equal(a[1], b[1])
    records, _ = synthetic_records(seed=6)
    k1, k2 = identify_keyshapes(records, **SYNTH), identify_keyshapes(records, **SYNTH)
    assert_array_equal(k1.keyshapes_, k2.keyshapes_)
    assert_array_equal(k1.frame_, k2.frame_)


def test_save_load_roundtrip(tmp_path):
    records, _ = synthetic_records(seed=7)
    ks = identify_keyshapes(records, features="both", n_components=8, **SYNTH)
    path = tmp_path / "keyshapes.npz"
    save_keyshapes(path, ks)
    back = load_keyshapes(path)
    for name in ("keyshapes_", "canonical_", "mouth_crop_", "frame_", "cluster_size_",
                 "crop_center_", "feature_mean_"):
        assert_array_equal(getattr(back, name), getattr(ks, name))
    assert back.clip_.tolist() == ks.clip_.tolist()
    assert back.neutral_index_ == ks.neutral_index_
    F1, ok1 = ks.transform(records["clip1"])
    F2, ok2 = back.transform(records["clip1"])
    assert_allclose(F2, F1)
    assert_array_equal(ok1, ok2)


def test_neutral_is_smallest_opening():
    records, _ = synthetic_records(seed=8)
    ks = identify_keyshapes(records, **SYNTH)
    opening = lm.mouth_opening(ks.canonical_)
    assert ks.neutral_index_ == int(np.argmin(opening))
    assert_allclose(ks.mouth_opening_, opening)


def test_invalid_frames_are_skipped():
    records, truth = synthetic_records(seed=9)
    rec = records["clip0"]
    true0 = {j for c, j in truth if c == "clip0"}
    bad = np.array([j for j in range(len(rec["valid"])) if j not in true0][:3])
    rec["valid"][bad] = False
    rec["canonical"][bad] = np.nan
    ks = identify_keyshapes(records, **SYNTH)
    assert not set(zip(ks.clip_.tolist(), ks.frame_.tolist())) & {("clip0", int(j)) for j in bad}
    assert ks.cluster_size_.sum() == sum(len(r["valid"]) for r in records.values()) - len(bad)


def test_contact_sheet(tmp_path):
    import cv2

    from lipsync.contact_sheet import LABEL_HEIGHT, PAD, contact_sheet

    records, _ = synthetic_records(seed=10)
    ks = identify_keyshapes(records, **SYNTH)
    path = tmp_path / "sheet.png"
    sheet = contact_sheet(ks, path, columns=3, scale=2)
    back = cv2.imread(str(path))
    assert_array_equal(back, sheet)
    assert sheet.shape == (2 * (96 + LABEL_HEIGHT + PAD) + PAD, 3 * (192 + PAD) + PAD, 3)
    red = (sheet[..., 2] > 200) & (sheet[..., 1] < 30) & (sheet[..., 0] < 30)
    assert red.sum() > 500  # the neutral key-shape's frame


def test_rule_entry_points(tmp_path):
    import json

    from lipsync.blendfit import fit_weights, load_weights
    from lipsync.keyshapes import build_keyshapes

    records, truth = synthetic_records(seed=16)
    paths = {}
    for clip, rec in records.items():
        paths[clip] = tmp_path / f"{clip}.npz"
        np.savez_compressed(paths[clip], **rec)
    out = tmp_path / "ks"
    ks = build_keyshapes(list(paths.values()), out / "keyshapes.npz", out / "sheet.png",
                         out / "metrics.json", **SYNTH)
    assert set(zip(ks.clip_.tolist(), ks.frame_.tolist())) == truth
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["K"] == 5 and metrics["features"] == "landmarks"
    for method in ("ap", "kmeans", "pca"):
        assert {"mean", "p95"} <= set(metrics[method])
    assert metrics["ap"]["share_max_weight_ge_0_5"] == 1.0  # every frame is near one shape
    assert (out / "sheet.png").stat().st_size > 0
    table = fit_weights(paths["clip1"], load_keyshapes(out / "keyshapes.npz"), out / "clip1.tsv")
    back, W = load_weights(out / "clip1.tsv")
    assert W.shape == (len(records["clip1"]["valid"]), 5) and (W >= 0).all()
    assert_allclose(back["residual"], table["residual"], rtol=1e-8)


def test_build_keyshapes_writes_nothing_on_error(tmp_path):
    from lipsync.keyshapes import build_keyshapes

    records, _ = synthetic_records(seed=17, n_clips=1)
    records["clip0"]["valid"][1:] = False
    with pytest.raises(InputError):
        build_keyshapes(records, tmp_path / "k.npz", tmp_path / "s.png", tmp_path / "m.json")
    assert list(tmp_path.iterdir()) == []


def test_real_grid_clips(grid_dir, tmp_path):
    from lipsync.blendfit import fit_clip
    from lipsync.tracking import track_video

    videos = sorted((grid_dir / "video").glob("*.mpg"))[:2]
    records = {v.stem: track_video(v) for v in videos}
    ks = identify_keyshapes(records, preference_factor=5.0)
    assert 3 <= ks.n_keyshapes_ <= 40
    assert set(ks.clip_) <= set(records)
    # an exemplar is a real frame: its stored landmarks are that frame's landmarks
    i = 0
    assert_allclose(ks.canonical_[i], records[ks.clip_[i]]["canonical"][ks.frame_[i]])
    table = fit_clip(records[videos[0].stem], ks)
    assert len(table) == len(records[videos[0].stem]["time"])
    assert np.nanmean(table["relative_error"]) < 0.6


# ----------------------------------------------------------------------- bad input
def test_error_fewer_than_two_valid_frames():
    records, _ = synthetic_records(seed=11, n_clips=1)
    rec = records["clip0"]
    rec["valid"][1:] = False
    with pytest.raises(InputError, match="at least 2 valid frames"):
        identify_keyshapes(records, **SYNTH)


def test_error_all_frames_identical():
    records, _ = synthetic_records(seed=12, n_clips=2)
    for rec in records.values():
        rec["canonical"][:] = rec["canonical"][0]
    records["clip1"]["canonical"][:] = records["clip0"]["canonical"][0]
    with pytest.raises(InputError, match="identical"):
        identify_keyshapes(records, **SYNTH)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_error_non_finite_features(value):
    records, _ = synthetic_records(seed=13)
    records["clip2"]["canonical"][4, lm.LIPS[0], 1] = value
    with pytest.raises(InputError, match="clip2.*valid frame 4 has non-finite"):
        identify_keyshapes(records, **SYNTH)


def test_error_ap_not_converging():
    rng = np.random.default_rng(14)
    X = np.cumsum(rng.normal(size=(300, 5)), axis=0)
    with pytest.raises(ConvergenceError, match="raise `damping`.*or `max_iter`"):
        select_exemplars(X, max_iter=20)


def test_error_bad_settings():
    records, _ = synthetic_records(seed=15)
    with pytest.raises(InputError, match="damping"):
        KeyShapes(damping=1.0, **SYNTH).fit(records)
    with pytest.raises(InputError, match="features kind"):
        KeyShapes(features="pixels", **SYNTH).fit(records)


def test_error_unreadable_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_text("not an npz")
    with pytest.raises(InputError, match="bad.npz"):
        load_keyshapes(bad)
    with pytest.raises(InputError, match="bad.npz: not a frame NPZ"):
        identify_keyshapes([bad])
    with pytest.raises(InputError, match="not found"):
        identify_keyshapes([tmp_path / "missing.npz"])
    partial = tmp_path / "partial.npz"
    rec = synthetic_records(seed=18, n_clips=1)[0]["clip0"]
    np.savez(partial, valid=rec["valid"], canonical=rec["canonical"])
    with pytest.raises(InputError, match=r"partial.npz: frame NPZ lacks fields \['time', 'mouth_crop'"):
        identify_keyshapes([partial])
