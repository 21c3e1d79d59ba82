"""Fixtures shared by the character, drafting and sculpt tests (real GRID s1 and ICT data).

Import them in a test file with ``from character_fixtures import keyshapes, ...  # noqa: F401``.
pytest registers an imported fixture once per test module, so the session-scoped ones keep
their value in :data:`_CACHE`: the clips are tracked and the ICT rig drafted once per session.
"""

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
ICT_YAML = REPO / "characters" / "ict_facekit" / "character.yaml"
# Real GRID s1 clips (tracked by the `grid_frames` fixture, conftest); bwbg8n holds a wide
# jaw-open frame (1.9 cm inner-lip opening). With
# only narrow openings the widest can come from a raised upper lip rather than the jaw
# (bbas3a: 1.1 cm, chin 0.1 cm lower than neutral), and jawOpen rightly stays small there.
CLIPS = ("bbaf2n", "bgat8n", "bwbg8n")

_CACHE = {}


def _cached(key, make):
    if key not in _CACHE:
        _CACHE[key] = make()
    return _CACHE[key]


@pytest.fixture(scope="session")
def keyshapes(grid_frames):
    """Key-shapes of the first real GRID s1 clips (``grid_frames``, conftest)."""

    def make():
        from lipsync.keyshapes import KeyShapes

        return KeyShapes(features="landmarks").fit(grid_frames)

    return _cached("keyshapes", make)


@pytest.fixture(scope="session")
def performer(keyshapes):
    from lipsync.characters import performer_character

    return _cached("performer", lambda: performer_character(keyshapes))


@pytest.fixture(scope="session")
def ict(ict_dir):
    from lipsync.characters import load_character

    return _cached("ict", lambda: load_character(ICT_YAML))


@pytest.fixture(scope="session")
def ict_drafts(ict, keyshapes):
    from lipsync.drafting import draft_sculpts

    return _cached("ict_drafts", lambda: draft_sculpts(ict, keyshapes))


@pytest.fixture()
def plain_character(tmp_path, performer):
    """A character folder with a rest mesh file and no drafting (the performer's face)."""
    from lipsync.sculpt_request import write_obj

    rest = tmp_path / "rest.obj"
    write_obj(rest, performer.rest_V, performer)
    doc = {"name": "face", "rest_mesh": "rest.obj", "meters_per_unit": 0.01,
           "anchors": performer.anchors.tolist(), "controls": performer.controls.tolist()}
    return tmp_path, doc


def write_yaml(folder, doc):
    """Write ``doc`` as ``folder/character.yaml``; returns the path."""
    path = Path(folder) / "character.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def performer_yaml(folder, sculpts):
    """A performer character YAML in ``folder`` with the given ``sculpts:`` entry."""
    return write_yaml(folder, {"name": "actor", "drafting": {"method": "performer"},
                               "sculpts": sculpts})
