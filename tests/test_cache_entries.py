"""Cache entries with checksums (lipsync.cache_entries), without Snakemake."""

import hashlib

import pytest

from lipsync.cache_entries import (
    CorruptEntry, EntryMissing, checksum_path, discard_entry, entry_exists, read_checksums, restore_entry,
    store_entry,
)

KEY = "ab" * 32


@pytest.fixture
def entry(tmp_path):
    cache, out = tmp_path / "cache", tmp_path / "results"
    cache.mkdir()
    out.mkdir()
    (out / "a.npz").write_bytes(b"\x00\x01" * 1000)
    (out / "b.txt").write_text("hello\n")
    files = [(out / "a.npz", cache / f"{KEY}_a.npz"), (out / "b.txt", cache / f"{KEY}_b.txt")]
    store_entry(cache, KEY, files)
    return cache, files


def test_stored_entry_is_read_only_and_sha256sum_checkable(entry):
    cache, files = entry
    assert entry_exists(cache, KEY, files)
    digests = read_checksums(checksum_path(cache, KEY))
    for output, cached in files:
        assert cached.stat().st_mode & 0o777 == 0o444
        assert digests[cached.name] == hashlib.sha256(output.read_bytes()).hexdigest()
    line = checksum_path(cache, KEY).read_text().splitlines()[0]
    assert line == f"{digests[files[0][1].name]}  {files[0][1].name}"  # sha256sum's format


def test_restore_copies_and_verifies(entry):
    cache, files = entry
    originals = [o.read_bytes() for o, _ in files]
    for output, _ in files:
        output.unlink()
    restore_entry(cache, KEY, files)
    assert [o.read_bytes() for o, _ in files] == originals
    assert all(not o.is_symlink() and o.stat().st_ino != c.stat().st_ino for o, c in files)


def test_corrupt_file_raises_naming_both_and_writes_nothing(entry):
    cache, files = entry
    for output, _ in files:
        output.unlink()
    damaged = files[1][1]
    damaged.chmod(0o644)
    damaged.write_text("hellO\n")
    with pytest.raises(CorruptEntry, match=f"corrupt cache entry {damaged} \\(for {files[1][0]}\\)") as info:
        restore_entry(cache, KEY, files)
    assert info.value.output == files[1][0] and info.value.entry == damaged
    assert list(files[0][0].parent.iterdir()) == []  # not even the good first file, nor a temporary


def test_missing_parts_are_a_miss(entry):
    cache, files = entry
    files[0][1].unlink()
    assert not entry_exists(cache, KEY, files)
    with pytest.raises(EntryMissing):
        restore_entry(cache, KEY, files)
    discard_entry(cache, KEY, files)
    assert list(cache.rglob("*.*")) == []
    with pytest.raises(EntryMissing):
        restore_entry(cache, KEY, files)


def test_malformed_checksum_file_is_corrupt(entry):
    cache, files = entry
    path = checksum_path(cache, KEY)
    path.chmod(0o644)
    path.write_text("not a checksum line\n")
    with pytest.raises(CorruptEntry, match="checksum file"):
        restore_entry(cache, KEY, files)


def test_folders_are_not_stored(tmp_path):
    (tmp_path / "dir").mkdir()
    with pytest.raises(IsADirectoryError, match="stores files only"):
        store_entry(tmp_path, KEY, [(tmp_path / "dir", tmp_path / f"{KEY}.d")])
