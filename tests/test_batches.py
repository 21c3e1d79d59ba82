"""Content-defined batches of sheet lines (lipsync.batches)."""

import re

import numpy as np
import pytest

from lipsync.batches import _ends_batch, batch_items, batch_name


def _ids(n, seed=0):
    rng = np.random.default_rng(seed)
    return [f"utt_{k:05d}_{rng.integers(1 << 30):08x}" for k in range(n)]


def _flatten(batches):
    return [i for ids in batches.values() for i in ids]


@pytest.mark.parametrize("size", [1, 3, 40])
def test_every_id_in_one_batch_in_sheet_order(size):
    ids = _ids(500)
    batches = batch_items(ids, size)
    assert _flatten(batches) == ids
    assert all(1 <= len(b) <= 2 * size for b in batches.values())
    assert all(re.fullmatch(r"\w+", name) for name in batches)


def test_size_one_gives_one_batch_per_id():
    ids = _ids(20)
    assert list(batch_items(ids, 1).values()) == [[i] for i in ids]


def test_batches_hold_about_size_ids():
    sizes = [len(b) for b in batch_items(_ids(20000), 40).values()]
    assert 28 < np.mean(sizes) < 40  # geometric lengths of mean 40, cut at 80


def test_appending_changes_only_the_last_batch():
    ids = _ids(400)
    before = batch_items(ids, 10)
    after = batch_items(ids + ["appended"], 10)
    changed = [name for name, b in after.items() if before.get(name) != b]
    assert len(changed) <= 2  # the last batch grows, or "appended" starts a new one
    assert list(after.values())[-1][-1] == "appended"
    assert all(after[name] == before[name] for name in list(before)[:-1])


@pytest.mark.parametrize("seed", range(20))
def test_inserting_or_removing_a_line_leaves_far_batches_alone(seed):
    rng = np.random.default_rng(seed)
    ids = _ids(600, seed)
    size = 8
    before = batch_items(ids, size)
    k = int(rng.integers(len(ids)))
    for changed_ids in (ids[:k] + [f"new_{seed}"] + ids[k:], ids[:k] + ids[k + 1:]):
        after = batch_items(changed_ids, size)
        old = {tuple(b) for b in before.values()}
        new = {tuple(b) for b in after.values()}
        # the batches that hold different ids are those around position k, up to the
        # next id that ends a batch by its hash
        next_end = next(j for j in range(k + 1, len(ids)) if _ends_batch(ids[j], size))
        moved = {i for b in old ^ new for i in b}
        assert moved <= set(ids[max(0, k - 2 * size):next_end + 1]) | {f"new_{seed}"}
        assert len(old ^ new) <= 6


def test_names_follow_the_first_id_and_stay_distinct():
    assert batch_name("grid-s1.bbaf2n") == "grid_s1_bbaf2n"
    assert batch_name("a.b", taken={"a_b"}) == "a_b_2"
    assert batch_name("a.b", taken={"a_b", "a_b_2"}) == "a_b_3"
    batches = batch_items(["a.b", "a_b", "x"], 1)
    assert list(batches) == ["a_b", "a_b_2", "x"]


@pytest.mark.parametrize("size", [0, -3, 2.5])
def test_size_must_be_a_positive_integer(size):
    with pytest.raises(ValueError, match="positive integer"):
        batch_items(["a"], size)


# ------------------------------------------------------------------ manifests


@pytest.fixture
def batch_files(tmp_path):
    files = {"wav": [], "textgrid": []}
    for k in range(3):
        for kind in files:
            path = tmp_path / f"u{k}.{kind}"
            path.write_bytes(bytes([k]) * (k + 1) + kind.encode())
            files[kind].append(path)
    return ["u0", "u1", "u2"], files


def test_manifest_round_trip(tmp_path, batch_files):
    from lipsync.batches import read_manifest, write_manifest

    ids, files = batch_files
    write_manifest(tmp_path / "m.tsv", ids, files)
    rows = read_manifest(tmp_path / "m.tsv")
    assert list(rows) == ids
    for k, item_id in enumerate(ids):
        assert rows[item_id] == {kind: str(files[kind][k]) for kind in files}
    # listed relative to the manifest: the same from any working directory
    assert "\tu0.wav\t" in (tmp_path / "m.tsv").read_text()


def test_manifest_names_a_missing_file(tmp_path, batch_files):
    from lipsync.batches import read_manifest, write_manifest
    from lipsync.errors import InputError

    ids, files = batch_files
    write_manifest(tmp_path / "m.tsv", ids, files)
    files["wav"][1].unlink()
    with pytest.raises(InputError, match=r"u1\.wav is missing") as err:
        read_manifest(tmp_path / "m.tsv")
    assert "m.tsv" in str(err.value)
    assert list(read_manifest(tmp_path / "m.tsv", check=False)) == ids


def test_manifest_names_a_changed_file(tmp_path, batch_files):
    from lipsync.batches import read_manifest, write_manifest
    from lipsync.errors import InputError

    ids, files = batch_files
    write_manifest(tmp_path / "m.tsv", ids, files)
    files["textgrid"][2].write_bytes(b"edited")
    with pytest.raises(InputError, match=r"u2\.textgrid changed after the batch"):
        read_manifest(tmp_path / "m.tsv")


def test_manifest_needs_one_file_per_id(tmp_path, batch_files):
    from lipsync.batches import write_manifest

    ids, files = batch_files
    with pytest.raises(ValueError, match="2 wav files for 3 ids"):
        write_manifest(tmp_path / "m.tsv", ids, {"wav": files["wav"][:2]})
    assert not (tmp_path / "m.tsv").exists()
