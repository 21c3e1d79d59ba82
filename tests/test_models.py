"""lipsync.models: the estimator contract of every kind, the model file, the offset, every line kind."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lipsync.errors import InputError
from lipsync.models import (
    KINDS,
    ContextModel,
    EzzatModel,
    Line,
    describe,
    frame_times,
    load_line,
    load_model,
    make_model,
    save_model,
)

from model_fixtures import synthetic_clip

SR = 16000


@pytest.fixture(scope="module")
def training():
    rng = np.random.default_rng(0)
    clips = [synthetic_clip(rng) for _ in range(10)]
    return [c[0] for c in clips], [c[1] for c in clips]


FAST = {"sequence": {"hidden": 16, "dilations": (1, 2), "epochs": 300, "check_every": 100, "batch_clips": 8,
                     "validation_every": 5, "learning_rate": 5e-3},
        "ezzat": {"lam": 0.01, "offset": 0.0},
        "context": {"alpha": 10.0, "smoothing": 0.0, "offset": 0.0, "phone_window": (-0.16, 0.16),
                    "audio_window": (-0.04, 0.04)}}


@pytest.fixture(scope="module")
def fitted(training):
    return {kind: make_model(kind, **FAST[kind]).fit(*training) for kind in KINDS}


# ------------------------------------------------------------------ the estimator contract


@pytest.mark.parametrize("kind", list(KINDS))
def test_get_params_round_trip(kind):
    model = make_model(kind)
    params = model.get_params()
    assert type(model)(**params).get_params() == params
    model.set_params(offset=0.02)
    assert model.get_params()["offset"] == 0.02
    assert "offset_" not in vars(model)                  # nothing learned before fit


@pytest.mark.parametrize("kind", list(KINDS))
def test_fit_returns_self_and_predicts_rows_summing_to_one(kind, training, fitted):
    model = fitted[kind]
    assert model.n_weights_ == 3 and model.n_clips_ == 10
    line = training[0][0]
    W = model.predict(line, np.arange(40) / 30.0)
    assert W.shape == (40, 3) and np.isfinite(W).all()
    assert_allclose(W.sum(axis=1), 1.0)
    assert_allclose(model.predict_frames(line, 30.0), model.predict(line, frame_times(line.duration, 30.0)))
    if kind != "ezzat":
        assert (W >= 0).all()


@pytest.mark.parametrize("kind", list(KINDS))
def test_fit_is_deterministic(kind, training):
    a = make_model(kind, **FAST[kind]).fit(*training)
    b = make_model(kind, **FAST[kind]).fit(*training)
    line, (times, _) = training[0][0], training[1][0]
    assert_array_equal(a.predict(line, times), b.predict(line, times))


@pytest.mark.parametrize("kind", list(KINDS))
def test_models_learn_the_mouth(kind, training, fitted):
    """On a held-out synthetic clip every model beats a constant mouth by far."""
    rng = np.random.default_rng(99)
    line, (times, W) = synthetic_clip(rng)
    pred = fitted[kind].predict(line, times)
    ok = np.isfinite(W).all(axis=1)
    err = np.sqrt(np.mean((pred[ok] - W[ok]) ** 2))
    constant = np.sqrt(np.mean((np.nanmean(W, axis=0) - W[ok]) ** 2))
    assert err < 0.6 * constant


@pytest.mark.parametrize("kind", list(KINDS))
def test_predict_before_fit(kind):
    with pytest.raises(RuntimeError, match="not fitted"):
        make_model(kind).predict(Line("x", ((0.0, 1.0, "aa"),)), np.arange(3) / 30)


# ------------------------------------------------------------------ the model file


@pytest.mark.parametrize("kind", list(KINDS))
def test_save_load_round_trip_is_exact(kind, training, fitted, tmp_path):
    path = tmp_path / f"{kind}.npz"
    save_model(path, fitted[kind])
    loaded = load_model(path)
    assert type(loaded) is KINDS[kind] and loaded.get_params() == fitted[kind].get_params()
    line, (times, _) = training[0][1], training[1][1]
    assert_array_equal(loaded.predict(line, times), fitted[kind].predict(line, times))
    save_model(tmp_path / "again.npz", loaded)
    assert (tmp_path / "again.npz").read_bytes() == path.read_bytes()    # equal models, equal bytes
    assert describe(loaded) == describe(fitted[kind])


def test_load_model_errors(tmp_path):
    with pytest.raises(InputError, match="model file not found"):
        load_model(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="cannot read mouth model"):
        load_model(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(2))
    with pytest.raises(InputError, match="not a lipsync.mouth_model/1 file"):
        load_model(tmp_path / "other.npz")


def test_make_model_errors():
    with pytest.raises(InputError, match="unknown model kind 'hmm'"):
        make_model("hmm")
    with pytest.raises(InputError, match="unknown context model parameters: lambda"):
        make_model("context", **{"lambda": 1.0})


# ------------------------------------------------------------------ the offset


@pytest.mark.parametrize("kind", ["context", "ezzat"])       # the sequence model's window holds the lag
def test_offset_is_recovered_on_clips_with_a_known_shift(kind):
    rng = np.random.default_rng(5)
    clips = [synthetic_clip(rng, n_words=6, shift=0.08) for _ in range(10)]
    grid = (-0.08, -0.04, 0.0, 0.04, 0.08, 0.12)
    params = {**FAST[kind], "offset": "auto", "offset_grid": grid}
    if kind == "context":
        params.update(audio=False, phone_window=(0.0, 0.0))   # no window to absorb the shift
    model = make_model(kind, **params).fit([c[0] for c in clips], [c[1] for c in clips])
    assert model.offset_ == pytest.approx(0.08)
    table = model.cv_results_ if kind == "ezzat" else model.cv_results_["offset"]
    assert table["offset"] == list(grid)


# ------------------------------------------------------------------ lines and errors


def test_context_without_audio_uses_the_phone_only_fit(training, fitted):
    model = fitted["context"]
    line = training[0][0]
    silent = Line(line.id, line.phones)
    with_audio, without = model.predict(line, np.arange(50) / 25), model.predict(silent, np.arange(50) / 25)
    phones_only = ContextModel(**{**model.get_params(), "audio": False}).fit(
        [Line(ln.id, ln.phones) for ln in training[0]], training[1])
    assert_allclose(without, phones_only.predict(silent, np.arange(50) / 25), atol=1e-10)
    assert not np.allclose(with_audio, without)


def test_context_training_clip_without_audio(training):
    lines = [Line(training[0][0].id, training[0][0].phones)] + list(training[0][1:])
    with pytest.raises(InputError, match=f"{lines[0].id}.*has none"):
        ContextModel(**FAST["context"]).fit(lines, training[1])


def test_context_audio_at_another_rate_is_resampled(training, fitted):
    from lipsync.audio import resample

    line = training[0][0]
    low = Line(line.id, line.phones, resample(line.audio, SR, 8000).astype(np.float32), 8000)
    times = np.arange(50) / 25
    a, b = fitted["context"].predict(line, times), fitted["context"].predict(low, times)
    # the tone lies below 4 kHz: nearly the same mouth (the noise above 4 kHz is gone at 8 kHz)
    assert np.abs(a - b).mean() < 0.02 and np.abs(a - b).max() < 0.2


def test_context_silent_audio_is_refused(training, fitted):
    line = training[0][0]
    silent = Line("quiet_line", line.phones, np.zeros_like(line.audio), SR)
    with pytest.raises(InputError, match="quiet_line.*silent"):
        fitted["context"].predict(silent, np.arange(10) / 25)


@pytest.mark.parametrize("kind", list(KINDS))
def test_line_longer_than_any_training_clip(kind, fitted):
    rng = np.random.default_rng(7)
    long, _ = synthetic_clip(rng, n_words=210)           # about 60 s; training clips are 2-3 s
    assert long.duration > 50
    W = fitted[kind].predict_frames(long, 30.0)
    assert W.shape == (int(np.ceil(long.duration * 30.0 - 1e-9)), 3) and np.isfinite(W).all()


def test_fit_errors(training):
    lines, targets = training
    with pytest.raises(InputError, match="at least 2 training clips"):
        EzzatModel().fit(lines[:1], targets[:1])
    with pytest.raises(InputError, match="2 lines but 3 weight tracks"):
        EzzatModel().fit(lines[:2], targets[:3])
    bad = [(targets[0][0], targets[0][1][:, :2])] + targets[1:]
    with pytest.raises(InputError, match="weights have 2 dimensions, other clips 3"):
        EzzatModel(**FAST["ezzat"]).fit(lines, [targets[1]] + bad[:1] + targets[2:])
    with pytest.raises(InputError, match="lam must be >= 0"):
        EzzatModel(lam=-1.0).fit(lines, targets)
    with pytest.raises(InputError, match="alpha must be a number or 'auto'"):
        ContextModel(alpha="big").fit(lines, targets)


# ------------------------------------------------------------------ every line kind, real audio


@pytest.fixture(scope="module")
def grid_context(grid_dir, tmp_path_factory):
    """A context model fitted on 8 real GRID clips (phones from their .align, NNLS-free targets:
    weights that follow the phones), to run real lines of every kind through."""
    from lipsync.alignment import align_grid
    from lipsync.audio import load_audio

    rng = np.random.default_rng(3)
    lines, targets = [], []
    for video in sorted((grid_dir / "video").glob("*.mpg"))[:8]:
        alignment = align_grid(grid_dir / "align" / f"{video.stem}.align", video, source=video.stem)
        line = Line(video.stem, tuple(alignment.phones), load_audio(video), SR)
        times = np.arange(int(line.duration * 25)) / 25
        W = rng.dirichlet(np.ones(3), len(times))
        lines.append(line)
        targets.append((times, W))
    return ContextModel(**FAST["context"]).fit(lines, targets)


@pytest.mark.parametrize("kind", ["transcript", "textgrid", "text"])
def test_every_line_kind_through_the_context_model(kind, grid_dir, grid_context, tmp_path):
    from lipsync.alignment import write_textgrid
    from lipsync.sheets import Utterance
    from lipsync.utterances import prepare_utterance

    video = sorted((grid_dir / "video").glob("*.mpg"))[10]
    transcript = "bin blue at f two now"
    if kind == "transcript":
        utt = Utterance(id="line", kind=kind, audio=video, transcript=transcript)
    elif kind == "textgrid":
        first = prepare_utterance(Utterance(id="tg", kind="transcript", audio=video, transcript=transcript),
                                  tmp_path / "tg.wav")
        write_textgrid(first, tmp_path / "line.TextGrid")
        utt = Utterance(id="line", kind=kind, audio=video, textgrid=tmp_path / "line.TextGrid")
    else:
        utt = Utterance(id="line", kind=kind, text="bin blue at f two now")
    alignment = prepare_utterance(utt, tmp_path / "line.wav")
    write_textgrid(alignment, tmp_path / "out.TextGrid")
    line = load_line("line", tmp_path / "out.TextGrid", tmp_path / "line.wav")
    assert line.audio is not None and line.sr == SR and len(line.phones) > 5
    W = grid_context.predict_frames(line, 30.0)
    assert len(W) == int(np.ceil(line.duration * 30 - 1e-9)) and np.isfinite(W).all()
    assert_allclose(W.sum(axis=1), 1.0)
