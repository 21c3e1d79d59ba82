"""Key-shape identification: AP correctness, the staged path at scale, files, errors."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync import landmarks as lm
from lipsync.errors import InputError
from lipsync.keyshapes import KeyShapes, identify_keyshapes, load_keyshapes, save_keyshapes
from test_affinity import shell_clusters


# The synthetic clusters are few and far apart: the plain median preference finds them.
SYNTH = {"preference_factor": 1.0}


def base_face(rng):
    face = rng.normal(scale=3.0, size=(478, 3))
    face[lm.EYE_OUTER_CORNERS[0]] = (-4.5, -3.0, 0.0)
    face[lm.EYE_OUTER_CORNERS[1]] = (4.5, -3.0, 0.0)
    return face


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


def test_ap_recovers_true_exemplars():
    records, truth = synthetic_records()
    ks = identify_keyshapes(records, **SYNTH)
    assert ks.n_keyshapes_ == 5
    assert set(zip(ks.clip_.tolist(), ks.frame_.tolist())) == truth
    assert_array_equal(ks.cluster_size_, np.full(5, 31))


def test_identical_across_runs():
    records, _ = synthetic_records(seed=6)
    k1, k2 = identify_keyshapes(records, **SYNTH), identify_keyshapes(records, **SYNTH)
    assert_array_equal(k1.keyshapes_, k2.keyshapes_)
    assert_array_equal(k1.frame_, k2.frame_)


def test_save_load_roundtrip(tmp_path):
    # every learned attribute comes back, with its type: a new one fails here until it is saved
    import json

    records, _ = synthetic_records(seed=7)
    ks = identify_keyshapes(records, features="both", n_components=8, **SYNTH)
    path = tmp_path / "keyshapes.npz"
    save_keyshapes(path, ks)
    back = load_keyshapes(path)
    learned = {k for k in vars(ks) if k.endswith("_")}
    assert learned - set(vars(back)) == {"train_features_", "train_labels_"}  # not saved, by design
    assert back.get_params() == ks.get_params()
    for name in sorted(learned - {"train_features_", "train_labels_", "featurizer_", "stats_"}):
        ours, theirs = getattr(ks, name), getattr(back, name)
        assert type(theirs) is type(ours), name
        if isinstance(ours, np.ndarray):
            assert theirs.dtype.kind == ours.dtype.kind and theirs.shape == ours.shape, name
        assert_array_equal(theirs, ours, err_msg=name)
    # all but the run's time and memory (logged, not saved: the bytes depend on the data only)
    from lipsync.keyshapes import RUN_STATS

    assert {k: v for k, v in json.loads(json.dumps(ks.stats_)).items() if k not in RUN_STATS} == back.stats_
    fa, fb = ks.featurizer_.to_arrays(), back.featurizer_.to_arrays()
    assert fa.keys() == fb.keys()
    for k in fa:
        assert_array_equal(fb[k], fa[k], err_msg=k)
    F1, ok1 = ks.transform(records["clip1"])
    F2, ok2 = back.transform(records["clip1"])
    assert_array_equal(F2, F1)
    assert_array_equal(ok1, ok2)
    save_keyshapes(tmp_path / "again.npz", back)  # a loaded model writes the same file
    assert (tmp_path / "again.npz").read_bytes() == path.read_bytes()


def test_get_and_set_params():
    import inspect

    ks = KeyShapes(preference_factor=5.0, n_jobs=1)
    params = ks.get_params()
    assert list(params) == [p for p in inspect.signature(KeyShapes).parameters]
    assert params["preference_factor"] == 5.0 and params["n_jobs"] == 1
    assert KeyShapes(**params).get_params() == params
    assert ks.set_params(damping=0.95, features="both") is ks
    assert ks.damping == 0.95 and ks.get_params()["features"] == "both"


def test_error_set_unknown_param():
    with pytest.raises(InputError, match=r"unknown KeyShapes parameters \['dampign'\]"):
        KeyShapes().set_params(dampign=0.95)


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


def test_outputs_are_the_same_bytes_on_every_run_and_thread_count(tmp_path):
    # cached outputs: one cache key must hold one content (the file once kept the fit's wall
    # time, memory and thread count, so every run and every clone wrote other bytes)
    from lipsync.keyshapes import build_keyshapes

    records, _ = synthetic_records(seed=16)
    runs = []
    for n_jobs in (1, 2):
        out = tmp_path / f"jobs{n_jobs}"
        ks = build_keyshapes(records, out / "keyshapes.npz", out / "sheet.png", out / "metrics.json",
                             n_jobs=n_jobs, **SYNTH)
        assert {"seconds", "peak_rss_gib"} <= set(ks.stats_)  # still measured, for the log
        runs.append([(out / name).read_bytes() for name in ("keyshapes.npz", "sheet.png", "metrics.json")])
    assert runs[0] == runs[1]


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
