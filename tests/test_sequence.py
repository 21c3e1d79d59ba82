"""lipsync.models.sequence and its network (lipsync.models.convnet): the forward pass, the lip metric, lines, errors.

The estimator contract, the model file and long lines are tested for every kind in
test_models.py.
"""

from types import SimpleNamespace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync.errors import InputError
from lipsync.models import Line, SequenceModel, convnet, fit_model, make_model, normalize_weights
from lipsync.models.postfilter import scale_spread
from model_fixtures import synthetic_clip

FAST = {"hidden": 16, "dilations": (1, 2), "epochs": 300, "check_every": 100, "batch_clips": 8,
        "validation_every": 5, "learning_rate": 5e-3}
DILATIONS = (1, 2, 4)


@pytest.fixture(scope="module")
def training():
    rng = np.random.default_rng(0)
    clips = [synthetic_clip(rng) for _ in range(10)]
    return [c[0] for c in clips], [c[1] for c in clips]


@pytest.fixture(scope="module")
def fitted(training):
    return SequenceModel(**FAST).fit(*training)


def _params(seed=0, n_features=7, n_weights=4, hidden=16):
    return convnet.init_params(n_features, n_weights, hidden, DILATIONS, np.random.default_rng(seed))


# ------------------------------------------------------------------ the network


def test_forward_in_numpy_equals_forward_in_jax():
    import jax.numpy as jnp

    p = _params()
    x = np.random.default_rng(1).standard_normal((2, 30, 7)).astype(np.float32)
    mask = np.ones((2, 30, 1), np.float32)
    a = convnet.forward(np, p, x, mask, DILATIONS)
    b = convnet.forward(jnp, {k: jnp.asarray(v) for k, v in p.items()}, jnp.asarray(x), jnp.asarray(mask), DILATIONS)
    assert_allclose(a, np.asarray(b), atol=1e-6)
    assert_allclose(a.sum(axis=-1), 1.0, rtol=1e-6) and (a > 0).all()


def test_padding_past_the_end_changes_nothing():
    """A sequence padded with junk frames (masked) gives, frame for frame, the unpadded output."""
    p = _params()
    rng = np.random.default_rng(2)
    x = rng.standard_normal((1, 25, 7))
    padded = np.concatenate([x, 50 * rng.standard_normal((1, 11, 7))], axis=1)
    mask = np.concatenate([np.ones((1, 25, 1)), np.zeros((1, 11, 1))], axis=1)
    alone = convnet.forward(np, p, x, np.ones((1, 25, 1)), DILATIONS)
    assert_allclose(convnet.forward(np, p, padded, mask, DILATIONS)[:, :25], alone, atol=1e-12)


def test_receptive_field():
    """A change at frame 40 reaches exactly the frames within half the receptive field of it."""
    p = _params()
    rng = np.random.default_rng(3)
    x = rng.standard_normal((1, 81, 7))
    y = x.copy()
    y[0, 40] += 1.0
    mask = np.ones((1, 81, 1))
    changed = np.abs(convnet.forward(np, p, x, mask, DILATIONS) - convnet.forward(np, p, y, mask, DILATIONS)).max(-1)[0]
    reach = convnet.receptive_field(DILATIONS) // 2
    assert reach == (convnet.INPUT_WIDTH // 2) + sum(DILATIONS)
    assert (changed[40 - reach:40 + reach + 1] > 0).all()
    assert (changed[:40 - reach] == 0).all() and (changed[40 + reach + 1:] == 0).all()


# ------------------------------------------------------------------ the lip metric


def test_lip_weight_metric_is_the_mean_squared_lip_distance():
    from lipsync.metrics import lip_weight_metric, reconstruct_landmarks

    rng = np.random.default_rng(4)
    canonical = rng.standard_normal((5, 478, 3))
    lips = np.arange(100, 140)
    G = lip_weight_metric(canonical, lips, neutral_index=2)
    w, v = rng.dirichlet(np.ones(5), 3), rng.dirichlet(np.ones(5), 3)
    a, b = (reconstruct_landmarks(u, canonical, lips, 2) for u in (w, v))
    expected = 100.0 * np.sum((a - b) ** 2, axis=2).mean(axis=1)          # cm → mm
    assert_allclose(np.einsum("tk,kl,tl->t", w - v, G, w - v), expected, rtol=1e-10)
    assert_allclose(G, G.T) and np.linalg.eigvalsh(G).min() > -1e-9


def test_fit_model_gives_the_sequence_model_the_lip_metric(training):
    rng = np.random.default_rng(5)
    keyshapes = SimpleNamespace(canonical_=rng.standard_normal((3, 478, 3)), neutral_index_=0)
    model = fit_model("sequence", *training, keyshapes=keyshapes, **FAST)
    assert model.cv_results_["loss"] == "lip mm2"
    assert fit_model("sequence", *training, **FAST).cv_results_["loss"] == "weights"
    assert fit_model("ezzat", *training, keyshapes=keyshapes, lam=0.01, offset=0.0).n_clips_ == 10


@pytest.mark.parametrize("metric, message", [
    (np.eye(2), r"finite \(3, 3\) matrix"),
    (np.full((3, 3), np.nan), r"finite \(3, 3\) matrix"),
    (np.triu(np.ones((3, 3))), "symmetric"),
    (np.diag([1.0, -1.0, 1.0]), "positive semi-definite"),
])
def test_metric_errors(training, metric, message):
    with pytest.raises(InputError, match=message):
        SequenceModel(**FAST).fit(*training, metric=metric)


# ------------------------------------------------------------------ training, lines, errors


def test_validation_curve(fitted, training):
    cv = fitted.cv_results_
    assert cv["epoch"] == [100, 200, 300] and cv["loss"] == "weights"
    assert np.isfinite(cv["validation_loss"]).all() and np.isfinite(cv["phone_validation_loss"]).all()
    assert cv["validation_loss"][-1] < cv["validation_loss"][0]       # it learns
    none = SequenceModel(**{**FAST, "validation_every": 0, "epochs": 20}).fit(*training)
    assert none.cv_results_["epoch"] == [] and none.n_clips_ == 10


def test_line_without_audio_uses_the_phone_only_network(fitted, training):
    line = training[0][0]
    times = np.arange(50) / 25
    silent = Line(line.id, line.phones)
    without = fitted.predict(silent, times)
    x = fitted._features(silent, times, audio=False)
    z = (x - fitted.mean_[:x.shape[1]]) / fitted.scale_[:x.shape[1]]
    raw = convnet.forward(np, fitted.phone_net_, z[None], np.ones((1, 50, 1)), FAST["dilations"])[0]
    closed = make_model("sequence", **{**FAST, "closure": 0.0}).set_learned_state(fitted.learned_state())
    expected = normalize_weights(scale_spread(raw, fitted.spread_mean_, fitted.phone_spread_scale_))
    assert_allclose(closed.predict(silent, times), expected, atol=1e-12)
    assert not np.allclose(without, fitted.predict(line, times))
    assert_allclose(without.sum(axis=1), 1.0)


def test_variance_scaling_matches_the_validation_clips_spread(fitted, training):
    """Scaled, the raw outputs on the validation clips spread about the mean as the real weights do."""
    lines, targets = training
    held = [i for i in range(len(lines)) if i % FAST["validation_every"] == FAST["validation_every"] - 1]
    for net, scale, columns in ((fitted.net_, fitted.spread_scale_, None),
                                (fitted.phone_net_, fitted.phone_spread_scale_, fitted._features(
                                    lines[0], targets[0][0], audio=False).shape[1])):
        real, spread = 0.0, 0.0
        for i in held:
            times, w = targets[i]
            x = fitted._features(lines[i], times, audio=columns is None)
            n = x.shape[1]
            raw = fitted._network(net, (x - fitted.mean_[:n]) / fitted.scale_[:n])
            ok = np.isfinite(w).all(axis=1)
            real = real + ((w[ok] - fitted.spread_mean_) ** 2).sum(axis=0)
            spread = spread + ((scale * (raw[ok] - fitted.spread_mean_)) ** 2).sum(axis=0)
        assert_allclose(spread, real, rtol=1e-9)
    assert not np.allclose(fitted.spread_scale_, 1.0)
    plain = SequenceModel(**{**FAST, "variance_scaling": False, "epochs": 20}).fit(*training)
    none = SequenceModel(**{**FAST, "validation_every": 0, "epochs": 20}).fit(*training)
    for model in (plain, none):
        assert_allclose(model.spread_scale_, 1.0) and assert_allclose(model.phone_spread_scale_, 1.0)


def test_closure_closes_the_lips_at_bilabials(fitted, training):
    line = training[0][0]
    b = next((s + e) / 2 for s, e, p in line.phones if p in ("b", "m", "p"))
    assert_allclose(fitted.predict(line, np.array([b]))[0], fitted.closed_pose_ / fitted.closed_pose_.sum(),
                    atol=1e-9)


def test_silent_audio_is_refused_and_another_rate_resampled(fitted, training):
    from lipsync.audio import resample

    line = training[0][0]
    with pytest.raises(InputError, match="quiet_line.*silent"):
        fitted.predict(Line("quiet_line", line.phones, np.zeros_like(line.audio), line.sr), np.arange(10) / 25)
    low = Line(line.id, line.phones, resample(line.audio, line.sr, 8000).astype(np.float32), 8000)
    times = np.arange(50) / 25
    assert np.abs(fitted.predict(line, times) - fitted.predict(low, times)).mean() < 0.05


def test_training_clip_without_audio_is_refused(training):
    lines = [Line(training[0][0].id, training[0][0].phones)] + list(training[0][1:])
    with pytest.raises(InputError, match=f"{lines[0].id}.*has none"):
        SequenceModel(**FAST).fit(lines, training[1])
    phones_only = SequenceModel(**{**FAST, "audio": False, "epochs": 20}).fit(lines, training[1])
    assert_allclose(phones_only.predict(lines[0], np.arange(5) / 25).sum(axis=1), 1.0)


@pytest.mark.parametrize("params, message", [
    ({"hidden": 0}, "hidden must be a positive integer"),
    ({"epochs": 2.5}, "epochs must be a positive integer"),
    ({"dilations": ()}, "dilations must be positive integers"),
    ({"dilations": (1, 0)}, "dilations must be positive integers"),
    ({"dropout": 1.0}, r"dropout must be in \[0, 1\)"),
    ({"validation_every": 1}, "validation_every must be 0"),
    ({"learning_rate": 0.0}, "learning_rate must be > 0"),
    ({"weight_loss": -1.0}, "weight_loss >= 0"),
    ({"offset": float("nan")}, "offset must be a finite number"),
    ({"closure": True}, r"closure must be a number in \[0, 1\]"),
    ({"variance_scaling": "yes"}, "variance_scaling must be true or false"),
])
def test_parameter_errors(training, params, message):
    with pytest.raises(InputError, match=message):
        SequenceModel(**{**FAST, **params}).fit(*training)
