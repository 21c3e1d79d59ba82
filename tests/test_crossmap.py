"""Cross-mapping many clips (lipsync.crossmap.crossmap_clips), in one process or several."""

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal

from character_fixtures import keyshapes, performer  # noqa: F401
from lipsync import sculpts as sc
from lipsync.crossmap import build_meshik, crossmap_clips, crossmap_weights
from lipsync.drafting import draft_sculpts


def _clips(K, seed=3):
    rng = np.random.default_rng(seed)
    clips = []
    for T in (9, 5, 12):
        W = rng.dirichlet(np.ones(K) * 0.5, size=T)
        W[rng.integers(T)] = np.nan  # an invalid frame
        clips.append(W)
    return clips


def test_processes_give_the_same_weights_as_one(tmp_path, keyshapes, performer):
    drafts, _, _ = draft_sculpts(performer, keyshapes)
    path = tmp_path / "sculpts.npz"
    sc.save_sculpts(path, performer, drafts, np.zeros(len(drafts), dtype=bool), keyshapes.neutral_index_)
    clips = _clips(len(drafts))
    one = crossmap_clips(path, clips, n_jobs=1)
    two = crossmap_clips(path, clips, n_jobs=2)
    sculpts = sc.load_sculpts(path)
    direct = crossmap_weights(build_meshik(sculpts), sculpts, clips[1])
    assert len(one) == len(two) == 3
    for a, b, W in zip(one, two, clips):
        assert_array_equal(a["valid"], np.isfinite(W).all(axis=1))
        assert_array_equal(a["valid"], b["valid"])
        assert_allclose(a["weights"], b["weights"], atol=1e-10, equal_nan=True)
        assert_array_equal(a["iterations"], b["iterations"])
    assert_allclose(one[1]["weights"], direct["weights"], atol=1e-10, equal_nan=True)
