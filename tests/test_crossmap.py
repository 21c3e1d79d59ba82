"""Cross-mapping many clips (lipsync.crossmap.crossmap_clips): one solve of all frames, the
ridge toward the NNLS weights, and the fast settings against a tight solve on the ICT head."""

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose, assert_array_equal

from character_fixtures import REPO, ict, ict_drafts, keyshapes, performer  # noqa: F401
from lipsync import crossmap as cm
from lipsync import sculpts as sc
from lipsync.drafting import draft_sculpts


def _clips(K, seed=3):
    rng = np.random.default_rng(seed)
    clips = []
    for T in (9, 5, 12):
        W = rng.dirichlet(np.ones(K) * 0.5, size=T)
        W[rng.integers(T)] = np.nan  # an invalid frame
        clips.append(W)
    return clips


@pytest.fixture(scope="module")
def performer_sculpts(tmp_path_factory, keyshapes, performer):
    drafts, _, _ = draft_sculpts(performer, keyshapes)
    path = tmp_path_factory.mktemp("performer") / "sculpts.npz"
    sc.save_sculpts(path, performer, drafts, np.zeros(len(drafts), dtype=bool), keyshapes.neutral_index_)
    return path


def test_all_clips_in_one_solve_whatever_the_threads(performer_sculpts):
    clips = _clips(len(sc.load_sculpts(performer_sculpts)["sculpts"]))
    one = cm.crossmap_clips(performer_sculpts, clips, threads=1)
    two = cm.crossmap_clips(performer_sculpts, clips, threads=2)
    assert len(one) == len(two) == 3
    for a, b, W in zip(one, two, clips):
        assert_array_equal(a["valid"], np.isfinite(W).all(axis=1))
        assert_array_equal(a["valid"], b["valid"])
        assert_allclose(a["weights"], b["weights"], atol=1e-10, equal_nan=True)
        assert_array_equal(a["iterations"], b["iterations"])
    # the clips solved together are the stacked frames solved at once
    sculpts = sc.load_sculpts(performer_sculpts)
    stacked = cm.crossmap_weights(cm.build_meshik(sculpts), sculpts, np.concatenate(clips))
    assert_allclose(np.concatenate([r["weights"] for r in one]), stacked["weights"], atol=1e-10, equal_nan=True)


def test_clips_solved_together_or_apart_agree_within_the_tolerance(performer_sculpts):
    sculpts = sc.load_sculpts(performer_sculpts)
    clips = _clips(len(sculpts["sculpts"]), seed=4)
    together = cm.crossmap_clips(performer_sculpts, clips, tol=1e-8)
    ik = cm.build_meshik(sculpts)
    for W, res in zip(clips, together):
        alone = cm.crossmap_weights(ik, sculpts, W, tol=1e-8)
        assert_allclose(res["weights"], alone["weights"], atol=1e-5, equal_nan=True)


def test_nnls_prior_gives_the_shortfall_to_the_neutral():
    W = np.array([[0.2, 0.5, 0.1], [0.0, 0.6, 0.6]])
    P = cm.nnls_prior(W, neutral_index=0)
    assert_allclose(P, [[0.4, 0.5, 0.1], [-0.2, 0.6, 0.6]])
    assert_allclose(P.sum(axis=1), 1.0)
    assert_allclose(W, [[0.2, 0.5, 0.1], [0.0, 0.6, 0.6]])  # not changed in place


def test_regularisation_zero_is_the_plain_meshik_energy(performer_sculpts):
    sculpts = sc.load_sculpts(performer_sculpts)
    W = _clips(len(sculpts["sculpts"]), seed=5)[2]
    ik = cm.build_meshik(sculpts)
    zero = cm.crossmap_weights(ik, sculpts, W, regularisation=0.0)
    valid = np.isfinite(W).all(axis=1)
    targets = sc.control_targets(W[valid], sculpts["sculpts"], sculpts["controls"], int(sculpts["neutral_index"]))
    plain = ik.solve(sculpts["controls"], targets, w0=W[valid], tol=cm.TOL, threads=1)
    assert np.array_equal(zero["weights"][valid], plain.weights)


def test_library_defaults_are_the_config_schema_defaults():
    schema = yaml.safe_load((REPO / "workflow" / "schemas" / "config.schema.yaml").read_text())
    props = schema["properties"]["crossmap"]["properties"]
    assert props["regularisation"]["default"] == cm.REGULARISATION
    assert props["tol"]["default"] == cm.TOL


# -- the real workload: GRID frames onto the ICT head ------------------------------------------
@pytest.fixture(scope="module")
def ict_workload(tmp_path_factory, ict, ict_drafts, keyshapes, grid_frames):
    from lipsync.blendfit import fit_clip

    drafts, _, _ = ict_drafts
    path = tmp_path_factory.mktemp("ict") / "sculpts.npz"
    sc.save_sculpts(path, ict, drafts, np.zeros(len(drafts), dtype=bool), keyshapes.neutral_index_)
    clips = []
    for frames in grid_frames.values():
        table = fit_clip(frames, keyshapes)
        clips.append(table[[c for c in table.columns if c.startswith("w_")]].to_numpy(float))
    return path, sc.load_sculpts(path), clips


@pytest.mark.parametrize("regularisation", [cm.REGULARISATION, 0.0])
def test_fast_crossmap_is_within_1e_3_cm_of_a_tight_solve_on_real_ict_frames(ict_workload, regularisation):
    # the workflow's path (all frames in one solve, tol TOL, lanes of segments, reused and
    # BFGS-updated models) against a tight solve of the same energy on the reference path
    # (each frame alone from its NNLS weights, plain Gauss-Newton): meshes within 1e-3 cm
    path, sculpts, clips = ict_workload
    fast = cm.crossmap_clips(path, clips, threads=2, regularisation=regularisation)
    ik = cm.build_meshik(sculpts)
    controls, neutral = sculpts["controls"], int(sculpts["neutral_index"])
    picks = [np.nonzero(r["valid"])[0][20:26] for r in fast]  # a run of 6 frames from each clip
    W = np.concatenate([W[p] for W, p in zip(clips, picks)])
    Wf = np.concatenate([r["weights"][p] for r, p in zip(fast, picks)])
    targets = sc.control_targets(W, sculpts["sculpts"], controls, neutral)
    kw = dict(prior=cm.nnls_prior(W, neutral), strength=regularisation)
    tight = ik.solve(controls, targets, w0=W, tol=1e-9, max_iter=200, sequence=False, secant=False, refresh=1, **kw)
    assert tight.converged.all()
    at_fast = ik.solve(controls, targets, w0=Wf, max_iter=0, sequence=False, **kw)
    assert np.linalg.norm(at_fast.points - tight.points, axis=2).max() <= 1e-3  # cm
    assert np.all(at_fast.energy >= tight.energy * (1 - 1e-9))  # the tight one is the minimum


def test_threads_are_a_power_of_two_that_shares_the_lanes_out():
    assert [cm._threads(t) for t in (0, 1, 2, 3, 4, 7, 64)] == [1, 1, 2, 2, 4, 4, 32]
    assert all(cm.LANES % cm._threads(t) == 0 for t in range(1, 70))
