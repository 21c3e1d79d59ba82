"""Tests of the demo corpus generator (lipsync.demo): sentences, articulation, rig, corpus."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lipsync.arpabet import ARPABET
from lipsync.demo import articulation, corpus, face, sentences
from lipsync.demo.articulation import PARAMS, VISEMES, articulate
from lipsync.errors import InputError

FPS = 25


# ------------------------------------------------------------------------- sentences
def test_training_sentences_cover_all_arpabet_phones_as_espeak_speaks_them():
    from lipsync.tts import speak

    counts = dict.fromkeys(ARPABET, 0)
    durations = []
    for text in sentences.TRAINING:
        speech = speak(text)
        durations.append(len(speech.samples) / speech.sample_rate)
        for _, _, phone in speech.phones:
            if phone in counts:
                counts[phone] += 1
    assert [p for p, n in counts.items() if n == 0] == []
    assert len(sentences.TRAINING) == 30
    assert 1.4 <= min(durations) and max(durations) <= 3.0


def test_all_sentence_words_are_in_the_pocketsphinx_dictionary():
    import pocketsphinx

    dict_path = Path(pocketsphinx.get_model_path()) / "en-us" / "cmudict-en-us.dict"
    words = {line.split(maxsplit=1)[0] for line in dict_path.read_text(encoding="utf-8").splitlines() if line}
    missing = {
        w for text in sentences.TRAINING + sentences.NOVEL for w in corpus.transcript_text(text).split()
    } - words
    assert missing == set()


def test_novel_sentences_are_new_and_speakable():
    from lipsync.tts import speak

    assert len(sentences.NOVEL) == 5
    assert not set(sentences.NOVEL) & set(sentences.TRAINING)
    for text in sentences.NOVEL:
        assert len(speak(text).phones) > 5


# ---------------------------------------------------------------------- articulation
def _isolated(phone, dur=0.16):
    """A phone between vowels 'ah' and its parameters at its centre."""
    segs = [(0.0, 0.3, "sil"), (0.3, 0.45, "ah"), (0.45, 0.45 + dur, phone), (0.45 + dur, 0.6 + dur, "ah"),
            (0.6 + dur, 0.9 + dur, "sil")]  # fmt: skip
    return articulate(segs, [0.45 + dur / 2])[0]


def test_every_lipsync_phone_has_a_viseme():
    from lipsync.arpabet import PHONES

    assert set(articulation.PHONE_VISEMES) == set(PHONES)
    assert set(v for vs in articulation.PHONE_VISEMES.values() for v in vs) == set(VISEMES)
    assert articulation.N_VISEMES == len(VISEMES) >= 10


@pytest.mark.parametrize("phone", ["p", "b", "m"])
def test_bilabials_close_the_lips(phone):
    x = _isolated(phone, dur=0.08)
    assert x[PARAMS.index("lip_closure")] > 0.9
    rig = _rig()
    gap = _gap(rig.landmarks(x[None]))[0]
    assert gap < 0.02 * _gap(rig.landmarks(_isolated("aa")[None]))[0]


@pytest.mark.parametrize("phone", ["f", "v"])
def test_labiodentals_tuck_the_lower_lip(phone):
    x = _isolated(phone, dur=0.08)
    assert x[PARAMS.index("labiodental")] > 0.9


def test_aa_opens_the_jaw_most_and_uw_rounds_iy_spreads():
    # Isolated between silences so that no neighbour pulls the parameters.
    at = {}
    for phone in articulation.PHONE_VISEMES:
        segs = [(0.0, 0.3, "sil"), (0.3, 0.6, phone), (0.6, 0.9, "sil")]
        at[phone] = articulate(segs, [0.45])[0]
    jaw = {p: v[0] for p, v in at.items()}
    assert max(jaw, key=jaw.get) == "aa"
    assert at["uw"][PARAMS.index("lip_round")] > 0.9 and at["w"][PARAMS.index("lip_round")] > 0.9
    assert at["iy"][PARAMS.index("lip_spread")] > 0.9
    assert at["sil"].max() < 0.05


def test_coarticulation_is_continuous_and_bounded():
    rng = np.random.default_rng(0)
    phones = list(articulation.PHONE_VISEMES)
    edges = np.cumsum(np.r_[0.0, rng.uniform(0.04, 0.2, size=40)])
    segs = [(a, b, phones[rng.integers(len(phones))]) for a, b in zip(edges[:-1], edges[1:])]
    t = np.arange(0.0, edges[-1], 0.0005)
    x = articulate(segs, t)
    assert x.shape == (len(t), 5) and np.isfinite(x).all()
    assert x.min() >= 0.0 and x.max() <= 1.0
    # Continuous: no jump between samples 0.5 ms apart (a step would show as a jump ~1).
    assert np.abs(np.diff(x, axis=0)).max() < 0.05
    # Smooth: the slope changes gradually too (C1); second differences stay tiny.
    assert np.abs(np.diff(x, 2, axis=0)).max() < 0.01


def test_articulate_rejects_unknown_phone_and_bad_segment():
    with pytest.raises(InputError, match="unknown phone 'xx'"):
        articulate([(0.0, 0.1, "xx")], [0.05], source="clip7")
    with pytest.raises(InputError, match="clip7.*end 0.1 must be after start 0.2"):
        articulate([(0.2, 0.1, "aa")], [0.05], source="clip7")


# -------------------------------------------------------------------------------- rig
_RIG = {}


def _rig(size=360):
    if size not in _RIG:
        _RIG[size] = face.FaceRig(size=size)
    return _RIG[size]


def _gap(landmarks):
    return np.linalg.norm(landmarks[:, 13] - landmarks[:, 14], axis=-1)


def test_rig_rest_is_the_photo_and_the_jaw_lowers_the_chin():
    rig = _rig()
    zero = rig.landmarks(np.zeros((1, 5)))[0]
    assert_allclose(zero, rig.rest_, atol=1e-9)
    opened = rig.landmarks(np.array([[1.0, 0, 0, 0, 0]]))[0]
    chin_drop = opened[152, 1] - rig.rest_[152, 1]
    assert_allclose(chin_drop, face.JAW_DROP * rig.width_, rtol=0.05)
    assert_allclose(opened[10], rig.rest_[10])  # forehead stays
    assert _gap(opened[None])[0] > 0.7 * rig.width_


def test_rig_rounding_narrows_and_spreading_widens_the_mouth():
    rig = _rig()
    width = lambda p: np.linalg.norm(np.diff(rig.landmarks(np.array([p]))[0][[61, 291]], axis=0))  # noqa: E731
    rest = width([0, 0, 0, 0, 0])
    assert width([0, 0, 1, 0, 0]) < 0.65 * rest
    assert width([0, 1, 0, 0, 0]) > 1.15 * rest


def test_rig_lip_sets_match_lipsync_landmarks():
    from lipsync import landmarks

    assert set(face.UPPER_OUTER + face.LOWER_OUTER) == set(landmarks.LIPS_OUTER.tolist())
    assert set(face.UPPER_INNER + face.LOWER_INNER) == set(landmarks.LIPS_INNER.tolist())


def test_warp_mesh_stays_almost_unfolded_for_every_viseme():
    rig = _rig()
    targets = np.array([articulation.viseme_targets(v)[0] for v in VISEMES])
    tri = rig.triangles_

    def signed_area(points):
        verts = np.concatenate([points[: face._N_MESH], rig.border_])
        a, b, c = (verts[tri[:, k]] for k in range(3))
        return (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]

    for pose in rig.landmarks(targets):
        area = signed_area(pose)
        # Only slivers along the closed lip seam may fold, and they are sub-pixel sized.
        assert (area < 0).sum() <= 10
        assert -area[area < 0].sum() < 5.0


def test_render_open_mouth_is_dark_inside_and_closed_mouth_is_not(tmp_path):
    import cv2

    rig = _rig()
    closed = np.zeros(5)
    opened = articulation.viseme_targets("open")[0]
    frames = {}
    for name, p in (("closed", closed), ("open", opened)):
        frame, lm = rig.render(rig.landmarks(p[None])[0], p)
        cv2.imwrite(str(tmp_path / f"{name}.png"), frame)
        frames[name] = (frame, lm)
    frame, lm = frames["open"]
    centre = np.round((lm[13] + lm[14]) / 2).astype(int)
    patch = frame[centre[1] - 2 : centre[1] + 3, centre[0] - 2 : centre[0] + 3]
    assert patch.mean() < 80  # cavity (or tongue), not skin
    # The upper teeth show as a light band just under the upper lip.
    teeth = frame[int(lm[13, 1]) + 1 : int(lm[13, 1]) + 4, centre[0] - 3 : centre[0] + 4]
    assert teeth.mean() > 150
    frame, lm = frames["closed"]
    centre = np.round((lm[13] + lm[14]) / 2).astype(int)
    patch = frame[centre[1] - 2 : centre[1] + 3, centre[0] - 2 : centre[0] + 3].astype(float)
    assert patch.mean() > 60  # lips, not a cavity
    assert frames["open"][0].shape == (360, 360, 3)


def test_facerig_rejects_bad_size():
    with pytest.raises(InputError, match="frame size"):
        face.FaceRig(size=10)


# ----------------------------------------------------------------------------- corpus
TWO = ("Please pass the map to the happy baby", "How about a loud shout from the mountain")


@pytest.fixture(scope="module")
def small_corpus(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "corpus"
    result = corpus.generate_corpus(out, training=TWO, jobs=1)
    return out, result


def test_corpus_layout_and_formats(small_corpus):
    import av

    out, result = small_corpus
    assert result["clips"] == ["demo_01", "demo_02"]
    sheet = (out / "train.tsv").read_text().splitlines()
    assert sheet[0] == "clip\tvideo\ttranscript\talignment"
    assert sheet[1] == "demo_01\tvideo/demo_01.mp4\tplease pass the map to the happy baby\talignments/demo_01.TextGrid"
    from lipsync.alignment import read_textgrid
    from lipsync.sheets import read_training_sheet

    (clip, _) = read_training_sheet(out / "train.tsv")
    alignment = read_textgrid(clip.alignment)
    assert [w for _, _, w in alignment.words] == "please pass the map to the happy baby".split()
    truth_phones = np.load(out / "truth" / "demo_01.npz")["phone"]
    assert [p for _, _, p in alignment.phones] == list(truth_phones)
    assert (out / "transcripts" / "demo_01.txt").read_text() == "please pass the map to the happy baby\n"
    utter = (out / "utterances.tsv").read_text().splitlines()
    assert utter[0] == "id\ttext" and len(utter) == 1 + len(sentences.NOVEL)
    assert utter[1] == f"novel_01\t{sentences.NOVEL[0]}"

    truth = np.load(out / "truth" / "demo_01.npz")
    T = len(truth["time"])
    assert_allclose(truth["time"], np.arange(T) / FPS)
    for k, name in enumerate(PARAMS):
        assert truth[name].shape == (T,)
        assert_allclose(truth[name], truth["params"][:, k])
    assert truth["landmarks"].shape == (T, 478, 2)
    assert truth["phone"][0] == "sil" and truth["phone"][-1] == "sil"
    assert_allclose(truth["phone_end"][:-1], truth["phone_start"][1:])
    assert str(truth["text"]) == TWO[0]

    with av.open(str(out / "video" / "demo_01.mp4")) as container:
        v, a = container.streams.video[0], container.streams.audio[0]
        assert (v.codec_context.name, v.width, v.height) == ("h264", 360, 360)
        assert a.codec_context.name == "aac"
        n_frames = sum(1 for _ in container.decode(video=0))
    assert n_frames == T

    manifest = (out / "MANIFEST.sha256").read_text().splitlines()
    assert len(manifest) == 2 * 4 + 2  # 4 files a clip (video, transcript, alignment, truth) + 2 sheets
    for line in manifest:
        digest, rel = line.split("  ")
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == digest


def test_corpus_is_byte_identical_across_runs_and_job_counts(small_corpus, tmp_path):
    out, result = small_corpus
    again = corpus.generate_corpus(tmp_path / "again", training=TWO, jobs=2)
    assert again["manifest"] == result["manifest"]
    # A rerun into the same folder replaces the earlier corpus in place.
    corpus.generate_corpus(tmp_path / "again", training=TWO[:1], jobs=1)
    assert not (tmp_path / "again" / "video" / "demo_02.mp4").exists()


def test_mediapipe_tracks_the_demo_and_mouth_opening_follows_the_jaw(small_corpus):
    from lipsync.landmarks import mouth_opening
    from lipsync.tracking import track_video

    out, _ = small_corpus
    tracked, opening, jaw = [], [], []
    for cid in ("demo_01", "demo_02"):
        frames = track_video(out / "video" / f"{cid}.mp4")
        truth = np.load(out / "truth" / f"{cid}.npz")
        assert len(frames["valid"]) == len(truth["jaw_open"])
        tracked.append(frames["tracked"])
        ok = frames["valid"]
        opening.append(mouth_opening(frames["canonical"])[ok])
        jaw.append(truth["jaw_open"][ok])
        # Tracked landmarks land near the true ones: mouth corners within a small
        # fraction of the mouth width (about 75 frame pixels).
        true = truth["landmarks"][ok]
        width = np.linalg.norm(true[:, 291] - true[:, 61], axis=-1)
        err = np.linalg.norm(frames["landmarks"][ok][:, [61, 291], :2] - true[:, [61, 291]], axis=-1)
        assert np.median(err / width[:, None]) < 0.06
    assert np.concatenate(tracked).mean() >= 0.99
    r = np.corrcoef(np.concatenate(opening), np.concatenate(jaw))[0, 1]
    assert r >= 0.9


def test_head_motion_is_small_slow_and_optional():
    t = np.arange(100) / FPS
    head = corpus.head_motion_track(t, index=3, seed=0)
    assert np.abs(head[:, 0]).max() <= np.deg2rad(1.5) + 1e-12
    assert np.abs(np.diff(head, axis=0)).max() < 0.4  # px (or rad) per frame: slow
    assert_allclose(corpus.head_motion_track(t, 3, 0, scale=0.0), 0.0)
    assert not np.allclose(head, corpus.head_motion_track(t, 4, 0))


# ----------------------------------------------------------------------------- errors
def test_refuses_to_overwrite_a_folder_that_is_not_a_demo_corpus(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty and holds no demo corpus"):
        corpus.generate_corpus(tmp_path, training=TWO[:1])
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]


def test_refuses_an_output_path_that_is_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        corpus.generate_corpus(tmp_path / "f")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"fps": 0}, "fps must be"),
        ({"size": 361}, "size must be"),
        ({"head_motion": -1.0}, "head_motion must be"),
        ({"n_sentences": 0}, "n_sentences must be"),
        ({"jobs": 0}, "jobs must be"),
        ({"training": ("ok words", "  ,, ")}, "training sentence 1 has no words"),
        ({"novel": ("a\tb",)}, "novel sentence 0 contains a tab"),
    ],
)
def test_bad_settings_raise_input_error_and_write_nothing(tmp_path, kwargs, message):
    with pytest.raises(InputError, match=message):
        corpus.generate_corpus(tmp_path / "out", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_failure_during_generation_leaves_no_partial_output(tmp_path):
    with pytest.raises(InputError, match="no voice"):
        corpus.generate_corpus(tmp_path / "out", training=TWO[:1], voice="no-such-voice")
    assert list(tmp_path.iterdir()) == []


def test_cli_writes_a_corpus_and_reports_errors(tmp_path, capsys):
    from lipsync.demo.__main__ import main

    assert main([str(tmp_path / "c"), "--sentences", "1", "--size", "128", "--jobs", "1", "--quiet"]) == 0
    assert "wrote 1 clips" in capsys.readouterr().out
    assert (tmp_path / "c" / "video" / "demo_01.mp4").is_file()
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x").write_text("x")
    assert main([str(tmp_path / "d"), "--quiet"]) == 2
    assert "holds no demo corpus" in capsys.readouterr().err
