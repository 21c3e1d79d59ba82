"""Shared fixtures: where the real data lives, and skips where it is absent."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _shared_data():
    env = os.environ.get("LIPSYNC_DATA")
    if env:
        return Path(env)
    return REPO.parent / "shared" / "data"


SHARED_DATA = _shared_data()
# the workflows the tests run in other folders (snapshots, temporary working directories) read
# the default config's ICT head from here too (characters/ict_facekit/character.yaml)
os.environ.setdefault("LIPSYNC_DATA", str(SHARED_DATA))
GRID_DIR = SHARED_DATA / "grid_s1"
ICT_DIR = SHARED_DATA / "ict_facekit"


@pytest.fixture(scope="session")
def grid_dir():
    if not (GRID_DIR / "video").is_dir():
        pytest.skip(f"GRID s1 data not found at {GRID_DIR} (set LIPSYNC_DATA to the shared data folder)")
    return GRID_DIR


@pytest.fixture(scope="session")
def ict_dir():
    if not (ICT_DIR / "FaceXModel").is_dir():
        pytest.skip(f"ICT-FaceKit data not found at {ICT_DIR} (set LIPSYNC_DATA to the shared data folder)")
    return ICT_DIR


@pytest.fixture(scope="session")
def grid_frames(grid_dir):
    """Frame records of the GRID clips of ``character_fixtures.CLIPS`` (tracked once a session),
    clip -> record."""
    from character_fixtures import CLIPS
    from lipsync.tracking import track_video

    return {clip: track_video(grid_dir / "video" / f"{clip}.mpg") for clip in CLIPS}
