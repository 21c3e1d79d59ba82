"""Write the demo corpus: talking-photo clips, transcripts, truth, sheets, manifest.

Layout of ``OUT_DIR`` (all paths in the sheets are relative to ``OUT_DIR``)::

    video/demo_XX.mp4        H.264 (yuv420p, CRF 18, x264 veryfast), 25 fps, size x size (360),
                             + AAC mono at espeak-ng's 22,050 Hz; audio and video equally long
    transcripts/demo_XX.txt  the sentence, lower case, words only, one line
    alignments/demo_XX.TextGrid  words and phones as espeak-ng spoke them (exact timings)
    truth/demo_XX.npz        the true articulation of every frame (below)
    train.tsv                columns clip, video, transcript, alignment (the training sheet)
    utterances.tsv           columns id, text (novel sentences, text only)
    MANIFEST.sha256          "sha256  relative/path" for every other file, sorted

Truth NPZ (T frames; frame k shows the face at ``time[k] = k / fps``):

``time`` (T,) float64 s; ``fps`` () float64;
``jaw_open``, ``lip_spread``, ``lip_round``, ``lip_closure``, ``labiodental`` (T,) float32
    the articulatory parameters in [0, 1] (:mod:`lipsync.demo.articulation`);
``params`` (T, 5) float32
    the same, columns in :data:`~lipsync.demo.articulation.PARAMS` order;
``landmarks`` (T, 478, 2) float32
    the true mediapipe-numbered landmarks in frame pixels (x right, y down);
``head`` (T, 4) float64
    head motion (rotation rad, log scale, dx px, dy px) about the mouth centre;
``phone`` (P,) str, ``phone_start``, ``phone_end`` (P,) float64 s
    the phones espeak-ng spoke (lipsync phones, :mod:`lipsync.arpabet`), contiguous on
    the video's time axis, with ``sil`` at both ends (``PAD_S`` of padding each);
``text`` () str.

Errors (:class:`lipsync.errors.InputError`): a bad setting or sentence, an output path
that is a file or a non-empty folder without ``MANIFEST.sha256``, or a failure of the
speech synthesis (e.g. an unknown voice). The corpus is built in a temporary sibling
folder and renamed into place, so no partial output is left behind.

Everything is a deterministic function of the settings: the same settings write the
same bytes (fixed encoder settings, one encoder thread, no time stamps in the MP4 or in
the NPZ zip entries), which ``MANIFEST.sha256`` makes easy to check.
"""

import contextlib
import hashlib
import os
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np

from lipsync.alignment import Alignment, write_textgrid
from lipsync.atomic import save_npz, temporary_dir
from lipsync.demo import articulation, sentences
from lipsync.errors import InputError

#: Silence added before and after each sentence (s): the clip starts and ends at rest.
PAD_S = 0.30
_MANIFEST = "MANIFEST.sha256"
# Head motion at head_motion=1: amplitudes of (rotation rad, log scale, dx px, dy px).
_HEAD_AMPLITUDE = np.array([np.deg2rad(1.5), 0.015, 3.0, 2.0])
_HEAD_FREQ_HZ = (0.15, 0.45)


def clip_id(index):
    """Name of the ``index``-th (0-based) training clip: ``demo_01``, ``demo_02``, ..."""
    return f"demo_{index + 1:02d}"


def transcript_text(sentence):
    """The transcript line for a sentence: lower case words separated by single spaces."""
    words = "".join(c if c.isalnum() or c in "' " else " " for c in sentence.lower()).split()
    return " ".join(words)


def head_motion_track(times, index, seed=0, scale=1.0):
    """Small slow head motion: a sum of sinusoids per pose component.

    Parameters
    ----------
    times : array_like, shape (T,)
        Frame times, s.
    index : int
        Clip index (each clip moves differently).
    seed : int
        Corpus seed.
    scale : float
        Multiplier of the default amplitudes (1.5 deg, 1.5 % scale, 3 / 2 px); 0 keeps
        the head still.

    Returns
    -------
    numpy.ndarray, shape (T, 4)
        (rotation rad, log scale, dx px, dy px) per frame.
    """
    t = np.asarray(times, dtype=float)[:, None]
    rng = np.random.default_rng([int(seed), int(index), 7])
    freq = rng.uniform(*_HEAD_FREQ_HZ, size=4)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=4)
    return scale * _HEAD_AMPLITUDE * np.sin(2.0 * np.pi * freq * t + phase)


def synthesize_clip(rig, text, index=0, *, fps=25, head_motion=1.0, seed=0, voice="en-us"):
    """Speak ``text`` and animate the face: frames, audio and truth of one clip.

    Parameters
    ----------
    rig : lipsync.demo.face.FaceRig
        The face.
    text : str
        The sentence.
    index : int
        Clip index (selects the head motion).
    fps : int
        Frame rate.
    head_motion : float
        Head-motion scale (0: still).
    seed : int
        Corpus seed.
    voice : str
        espeak-ng voice.

    Returns
    -------
    dict
        ``frames`` (T, size, size, 3) uint8 BGR; ``audio`` (n,) float32 with ``n ==
        T * sample_rate / fps`` rounded; ``sample_rate`` int; and the truth NPZ fields
        of the module docstring.
    """
    from lipsync.tts import speak

    speech = speak(text, voice=voice, source=text)
    sr = int(speech.sample_rate)
    pad = int(round(PAD_S * sr))
    body = np.asarray(speech.samples, dtype=np.float32)
    n_frames = int(np.ceil((len(body) + 2 * pad) * fps / sr))
    n_samples = int(round(n_frames * sr / fps))
    audio = np.zeros(n_samples, np.float32)
    audio[pad : pad + len(body)] = body

    offset = pad / sr
    phones = [("sil", 0.0, offset)]
    for start, end, phone in speech.phones:
        phones.append((phone, start + offset, end + offset))
    phones.append(("sil", offset + len(body) / sr, n_samples / sr))
    merged = []
    for phone, start, end in phones:
        if end <= start:
            continue
        if merged and phone == "sil" and merged[-1][0] == "sil":
            merged[-1] = ("sil", merged[-1][1], end)
        else:
            merged.append((phone, start, end))

    times = np.arange(n_frames) / fps
    params = articulation.articulate([(s, e, p) for p, s, e in merged], times, source=text)
    head = head_motion_track(times, index, seed, head_motion)
    posed = rig.landmarks(params)
    frames = np.empty((n_frames, rig.size, rig.size, 3), np.uint8)
    lms = np.empty((n_frames, posed.shape[1], 2), np.float32)
    for k in range(n_frames):
        frames[k], lms[k] = rig.render(posed[k], params[k], head[k])

    words = [(start + offset, end + offset, word.lower()) for start, end, word in speech.words]
    truth = {
        "time": times,
        "fps": np.float64(fps),
        **{name: params[:, j].astype(np.float32) for j, name in enumerate(articulation.PARAMS)},
        "params": params.astype(np.float32),
        "landmarks": lms,
        "head": head,
        "phone": np.array([p for p, _, _ in merged]),
        "phone_start": np.array([s for _, s, _ in merged]),
        "phone_end": np.array([e for _, _, e in merged]),
        "text": np.array(text),
    }
    return {"frames": frames, "audio": audio, "sample_rate": sr, "words": words, **truth}


def _x264_options():
    """libx264 settings that give the same bytes on every run.

    With x264's AVX-512 kernels (picked by CPU detection on these Xeons) the output
    changed from run to run within one process (measured: 2-4 different files in 8
    encodes of the same frames); capped at SSE4.2 it is identical every time and the
    same as with AVX2, and not measurably slower at this frame size. One thread, so no
    scheduling enters either.
    """
    import platform

    options = {"crf": "18", "preset": "veryfast", "threads": "1"}
    if platform.machine().lower() in ("x86_64", "amd64"):
        options["x264-params"] = "asm=SSE4.2"
    return options


def encode_mp4(path, frames, audio, sample_rate, fps):
    """Encode BGR frames and mono audio as an H.264 + AAC MP4, reproducibly.

    Parameters
    ----------
    path : str or os.PathLike
        Output file (written in place; callers use a temporary folder).
    frames : numpy.ndarray, shape (T, H, W, 3), uint8
        BGR frames (H, W even).
    audio : numpy.ndarray, shape (n,), float32
        Mono samples in [-1, 1].
    sample_rate, fps : int
        Audio rate in Hz and frame rate.
    """
    import av
    import cv2

    T, H, W = frames.shape[:3]
    with av.open(str(path), mode="w", format="mp4") as container:
        video = container.add_stream("libx264", rate=int(fps), options=_x264_options())
        video.width, video.height, video.pix_fmt = W, H, "yuv420p"
        video.codec_context.thread_count = 1
        sound = container.add_stream("aac", rate=int(sample_rate), layout="mono")
        sound.codec_context.thread_count = 1
        # Both streams are encoded first, then muxed in time order.
        packets = []
        for k in range(T):
            # Colour conversion here, not in libswscale, so the encoder input is exact.
            yuv = cv2.cvtColor(frames[k], cv2.COLOR_BGR2YUV_I420)
            frame = av.VideoFrame.from_ndarray(yuv, format="yuv420p")
            frame.pts, frame.time_base = k, Fraction(1, int(fps))
            packets += video.encode(frame)
        packets += video.encode()
        block = 1024
        for start in range(0, len(audio), block):
            chunk = np.ascontiguousarray(audio[None, start : start + block], dtype=np.float32)
            aframe = av.AudioFrame.from_ndarray(chunk, format="fltp", layout="mono")
            aframe.sample_rate = int(sample_rate)
            aframe.pts, aframe.time_base = start, Fraction(1, int(sample_rate))
            packets += sound.encode(aframe)
        packets += sound.encode()
        packets.sort(key=lambda p: (p.dts * p.time_base, p.stream.index))
        for packet in packets:
            container.mux(packet)


def _sha256(path):
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(root):
    """Write ``root/MANIFEST.sha256`` over every other file below ``root``; return its text."""
    root = Path(root)
    files = sorted(p for p in root.rglob("*") if p.is_file() and p.name != _MANIFEST)
    text = "".join(f"{_sha256(p)}  {p.relative_to(root).as_posix()}\n" for p in files)
    (root / _MANIFEST).write_text(text, encoding="utf-8")
    return text


def _check_settings(n_sentences, fps, size, head_motion, train, novel):
    if not isinstance(fps, (int, np.integer)) or not 10 <= fps <= 60:
        raise InputError(f"fps must be an integer in [10, 60], got {fps!r}")
    if not isinstance(size, (int, np.integer)) or size % 2 or not 128 <= size <= 1024:
        raise InputError(f"size must be an even integer in [128, 1024], got {size!r}")
    if not (isinstance(head_motion, (int, float)) and 0.0 <= head_motion <= 5.0):
        raise InputError(f"head_motion must be a number in [0, 5], got {head_motion!r}")
    if n_sentences is not None and (
        not isinstance(n_sentences, (int, np.integer)) or not 1 <= n_sentences <= len(train)
    ):
        raise InputError(f"n_sentences must be an integer in [1, {len(train)}], got {n_sentences!r}")
    for kind, texts in (("training", train), ("novel", novel)):
        for k, text in enumerate(texts):
            if not isinstance(text, str) or not transcript_text(text):
                raise InputError(f"{kind} sentence {k} has no words: {text!r}")
            if "\t" in text or "\n" in text:
                raise InputError(f"{kind} sentence {k} contains a tab or newline: {text!r}")


def _prepare_target(out_dir):
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("output path exists and is not a folder", out)
    # empty sub-folders (a workflow manager creates the output folders first) hold nothing
    has_files = out.is_dir() and any(p.is_file() or p.is_symlink() for p in out.rglob("*"))
    if has_files and not (out / _MANIFEST).is_file():
        raise InputError(
            "output folder is not empty and holds no demo corpus (no MANIFEST.sha256); "
            "refusing to overwrite it",
            out,
        )
    return out


_RIGS = {}


def _write_clip(task):
    """Render, encode and write one clip (runs in a worker process when jobs > 1)."""
    from lipsync.demo.face import FaceRig

    root, index, text, settings = task
    root = Path(root)
    size = settings["size"]
    if size not in _RIGS:
        _RIGS[size] = FaceRig(size=size)
    cid = clip_id(index)
    clip = synthesize_clip(
        _RIGS[size],
        text,
        index,
        fps=settings["fps"],
        head_motion=settings["head_motion"],
        seed=settings["seed"],
        voice=settings["voice"],
    )
    encode_mp4(root / "video" / f"{cid}.mp4", clip["frames"], clip["audio"], clip["sample_rate"], settings["fps"])
    (root / "transcripts" / f"{cid}.txt").write_text(transcript_text(text) + "\n", encoding="utf-8")
    truth = {k: clip[k] for k in clip if k not in ("frames", "audio", "sample_rate", "words")}
    save_npz(root / "truth" / f"{cid}.npz", **truth)
    # espeak-ng's own phone timings: the demo's exact alignment (no forced aligner needed)
    phones = [(float(s), float(e), str(p)) for p, s, e in zip(clip["phone"], clip["phone_start"], clip["phone_end"])]
    write_textgrid(Alignment(clip["words"], phones, len(clip["audio"]) / clip["sample_rate"], source=cid),
                   root / "alignments" / f"{cid}.TextGrid")
    return cid, len(clip["frames"])


def generate_corpus(
    out_dir,
    *,
    n_sentences=None,
    fps=25,
    size=360,
    head_motion=1.0,
    seed=0,
    training=None,
    novel=None,
    voice="en-us",
    jobs=1,
    progress=None,
):
    """Generate the demo corpus into ``out_dir`` (replacing a previous demo corpus there).

    Parameters
    ----------
    out_dir : str or os.PathLike
        Destination folder: absent, empty, or an earlier demo corpus (it is replaced).
        The corpus is built in a temporary sibling folder and moved into place at the
        end, so a failure leaves no partial output.
    n_sentences : int, optional
        Use only the first ``n_sentences`` training sentences (default: all).
    fps : int
        Frame rate (10-60).
    size : int
        Frame side in pixels (even, 128-1024).
    head_motion : float
        Head-motion scale in [0, 5]; 0 keeps the head still, 1 is the default small
        slow motion (about 1.5 deg, 1.5 % scale, 3 px).
    seed : int
        Seed of the head motion.
    training, novel : sequence of str, optional
        Sentences replacing :data:`~lipsync.demo.sentences.TRAINING` /
        :data:`~lipsync.demo.sentences.NOVEL`.
    voice : str
        espeak-ng voice.
    jobs : int
        Worker processes (clips are independent; the bytes do not depend on it).
    progress : callable, optional
        Called with ``(clip_id, n_frames)`` after each clip.

    Returns
    -------
    dict
        ``out_dir`` (Path), ``clips`` (list of ids), ``n_frames`` (int), ``duration_s``
        (float), ``manifest`` (str, the manifest text).

    Raises
    ------
    InputError
        A bad setting or sentence, or an ``out_dir`` that is a file or a non-empty
        folder without a demo corpus.
    """
    train = tuple(sentences.TRAINING if training is None else training)
    novel = tuple(sentences.NOVEL if novel is None else novel)
    _check_settings(n_sentences, fps, size, head_motion, train, novel)
    if not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise InputError(f"jobs must be a positive integer, got {jobs!r}")
    if n_sentences is not None:
        train = train[:n_sentences]
    out = _prepare_target(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    settings = {"fps": int(fps), "size": int(size), "head_motion": float(head_motion), "seed": int(seed), "voice": voice}

    tmp = temporary_dir(out)
    try:
        for sub in ("video", "transcripts", "alignments", "truth"):
            (tmp / sub).mkdir()
        tasks = [(str(tmp), index, text, settings) for index, text in enumerate(train)]
        if jobs <= 1 or len(tasks) == 1:
            done = (_write_clip(task) for task in tasks)
        else:
            from lipsync.workers import process_imap

            # spawned processes (mediapipe and espeak-ng keep threads and global state); one
            # that raises or dies fails the corpus at once (lipsync.workers)
            done = process_imap(_write_clip, [(task,) for task in tasks], jobs,
                                describe=lambda i: f"making demo clip {i + 1} of {len(tasks)}")
        rows, ids, n_total = [], [], 0
        with contextlib.closing(done):  # stops the workers if anything fails
            for cid, n_frames in done:
                text = (tmp / "transcripts" / f"{cid}.txt").read_text(encoding="utf-8").strip()
                rows.append(f"{cid}\tvideo/{cid}.mp4\t{text}\talignments/{cid}.TextGrid\n")
                ids.append(cid)
                n_total += n_frames
                if progress is not None:
                    progress(cid, n_frames)
        (tmp / "train.tsv").write_text("clip\tvideo\ttranscript\talignment\n" + "".join(rows), encoding="utf-8")
        utter = "".join(f"novel_{k + 1:02d}\t{text}\n" for k, text in enumerate(novel))
        (tmp / "utterances.tsv").write_text("id\ttext\n" + utter, encoding="utf-8")
        manifest = write_manifest(tmp)
        os.chmod(tmp, 0o755)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "out_dir": out,
        "clips": ids,
        "n_frames": n_total,
        "duration_s": n_total / fps,
        "manifest": manifest,
    }
