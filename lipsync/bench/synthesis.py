"""Benchmark: trajectory synthesis speed, the mouth models' speed, and text-to-speech speed.

``python -m lipsync.bench synthesis [--repeats N] [--short N] [--no-tts]`` measures

- frames/s of :func:`lipsync.synthesis.synthesize_trajectory` for one 60 s utterance at
  30 fps (random phone sequence with durations drawn from 40-200 ms, K = 20 dims), first
  and second order;
- frames/s over 1,000 short (3 s) utterances synthesized one after the other in one process;
- for each mouth model kind (:mod:`lipsync.models`, default settings, fitted on 20 random
  3 s clips with noise audio, K = 20), the prediction time of a 6 s and a 60 s line at 30 fps
  and their ratio (10 for a time linear in the line's length);
- seconds of :func:`lipsync.tts.speak` per second of synthesized speech.

The phoneme model is fitted on random weights (20 frames per phone): the solve does not
depend on the values. Medians over ``--repeats``.
"""

import argparse
import statistics
import time
import warnings

import numpy as np

TTS_TEXT = (
    "The quick brown fox jumps over the lazy dog. Pack my box with five dozen liquor jugs. "
    "She sells sea shells by the sea shore, while the animator waits for the mouth to move."
)


def random_phones(rng, duration, phones):
    """A phone sequence with durations uniform in 40-200 ms, starting at 0."""
    bounds = np.cumsum(rng.uniform(0.04, 0.2, size=int(duration / 0.04) + 2))
    bounds = np.concatenate([[0.0], bounds[bounds < duration], [duration]])
    labels = rng.choice(phones, size=bounds.size - 1)
    return list(zip(bounds[:-1].tolist(), bounds[1:].tolist(), labels.tolist()))


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None):
    from lipsync.arpabet import PHONES
    from lipsync.phonemes import PhonemeModel
    from lipsync.synthesis import synthesize_trajectory

    parser = argparse.ArgumentParser(prog="python -m lipsync.bench synthesis")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--short", type=int, default=1000, help="number of 3 s utterances")
    parser.add_argument("--no-tts", action="store_true")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    k, fps = 20, 30.0
    labels = np.repeat(np.array(PHONES), 20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PhonemeModel().fit(rng.random((labels.size, k)), labels)

    result = {"k": k, "fps": fps, "note": "measured on a shared 2-core machine under load"}
    long_phones = random_phones(rng, 60.0, PHONES)
    for order in (1, 2):
        n = synthesize_trajectory(long_phones, model, fps=fps, order=order).shape[0]
        t = _median_time(lambda: synthesize_trajectory(long_phones, model, fps=fps, order=order), args.repeats)
        result[f"long_60s_order{order}"] = {"frames": n, "phones": len(long_phones), "seconds": t,
                                            "frames_per_s": n / t}

    short = [random_phones(rng, 3.0, PHONES) for _ in range(args.short)]
    t0 = time.perf_counter()
    frames = sum(synthesize_trajectory(p, model, fps=fps).shape[0] for p in short)
    t = time.perf_counter() - t0
    result["short_3s"] = {"utterances": args.short, "frames": frames, "seconds": t,
                          "frames_per_s": frames / t, "ms_per_utterance": 1000 * t / max(args.short, 1)}

    result["models"] = _models(rng, k, fps, args.repeats)

    if not args.no_tts:
        from lipsync.tts import speak

        speech = speak(TTS_TEXT)  # first call loads the voice
        audio_s = speech.samples.size / speech.sample_rate
        t = _median_time(lambda: speak(TTS_TEXT), args.repeats)
        result["tts"] = {"speech_seconds": audio_s, "seconds": t, "seconds_per_speech_second": t / audio_s,
                         "phones": len(speech.phones)}
    return result


def _models(rng, k, fps, repeats):
    from lipsync.arpabet import PHONES
    from lipsync.models import KINDS, Line, make_model

    sr = 16000

    def line(i, duration):
        audio = (0.1 * rng.standard_normal(int(duration * sr))).astype(np.float32)
        return Line(f"line{i}", tuple(random_phones(rng, duration, PHONES)), audio, sr)

    lines = [line(i, 3.0) for i in range(20)]
    targets = [(np.arange(75) / 25.0, rng.dirichlet(np.ones(k), 75)) for _ in lines]
    six, sixty = line(100, 6.0), line(101, 60.0)
    out = {}
    for kind in KINDS:
        t0 = time.process_time()
        model = make_model(kind).fit(lines, targets)
        fit_cpu = time.process_time() - t0
        t6 = _median_time(lambda: model.predict_frames(six, fps), repeats)
        t60 = _median_time(lambda: model.predict_frames(sixty, fps), repeats)
        out[kind] = {"fit_cpu_s_20_clips": fit_cpu, "predict_6s_ms": 1e3 * t6, "predict_60s_ms": 1e3 * t60,
                     "ratio_60s_to_6s": t60 / t6, "frames_per_s_60s": 60.0 * fps / t60}
    return out
