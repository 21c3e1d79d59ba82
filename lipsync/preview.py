"""Preview videos: rendered frames (optionally beside the real video) with the audio, as MP4.

Output format: MP4 (ISO BMFF, ``movflags=faststart``) with one H.264 video stream (libx264,
yuv420p, constant frame rate ``fps``; odd image sizes are padded by one pixel) and, when audio is
given, one AAC stream at 48 kHz (resampled: the rate players expect with video, and AAC's
1024-sample frames then pad the end by at most 21 ms), mono or stereo. Both streams start at time 0, so frame t is shown at t / fps seconds with the sound of
that moment. The audio is not trimmed: a file longer than the animation plays on over the last
frame.
"""

from collections import deque
from fractions import Fraction
from pathlib import Path

import numpy as np

from lipsync.atomic import atomic_path
from lipsync.errors import InputError

AAC_RATE = 48000


def write_preview(path, frames, fps, audio_path=None, *, side_by_side=None, crf=20,
                  preset="veryfast"):
    """Encode frames (and audio) into an MP4, atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Output ``.mp4``.
    frames : iterable of (H, W, 3) uint8
        RGB images, all the same size (e.g. :meth:`lipsync.render.MeshRenderer.iter_render`).
    fps : float
        Frame rate of ``frames``.
    audio_path : str or os.PathLike, optional
        Sound (any format ffmpeg reads: WAV, FLAC, MP3, M4A, or a video's audio track),
        muxed from time 0.
    side_by_side : iterable of (h, w, 3) uint8, optional
        Real video frames (RGB), one per frame of ``frames``, resized to height H keeping
        their aspect and put to the left of each render. One frame too few repeats the last.
    crf : int
        x264 constant rate factor (lower: better, larger).
    preset : str
        x264 speed preset.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        No frames, frames of another shape or type, audio file unreadable, ``side_by_side``
        with a different number of frames (more than one off).
    """
    import av

    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise InputError("preview must be an .mp4 file", path)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps must be a positive number, got {fps}", path)
    fps = Fraction(float(fps)).limit_denominator(1001)  # 29.97 -> 30000/1001
    audio = None if audio_path is None else _decode_audio(audio_path)
    frames = iter(frames)
    real = None if side_by_side is None else iter(side_by_side)
    first = next(frames, None)
    if first is None:
        raise InputError("no frames to encode", path)

    side = None if real is None else _SidePanels(real, path)
    with atomic_path(path, suffix=".mp4") as tmp:
        with av.open(str(tmp), "w", format="mp4", options={"movflags": "faststart"}) as out:
            image = _compose(first, side, path, 0)
            height, width = image.shape[:2]
            video = out.add_stream("libx264", rate=fps)
            video.width, video.height = width + width % 2, height + height % 2
            video.pix_fmt = "yuv420p"
            video.options = {"crf": str(int(crf)), "preset": preset}
            sound = None if audio is None else _add_audio_stream(out, audio)
            audio_queue = deque() if audio is None else deque(audio[0])
            t = 0
            while True:
                # interleave: first the audio that starts before this frame ends
                while audio_queue and _audio_time(audio_queue[0]) < (t + 1) / fps:
                    out.mux(sound.encode(audio_queue.popleft()))
                frame = av.VideoFrame.from_ndarray(_even(image), format="rgb24")
                frame.pts = t
                out.mux(video.encode(frame))
                t += 1
                render = next(frames, None)
                if render is None:
                    break
                image = _compose(render, side, path, t, (height, width))
            if side is not None:
                side.finish(t)
            out.mux(video.encode(None))
            if sound is not None:
                for chunk in audio_queue:
                    out.mux(sound.encode(chunk))
                out.mux(sound.encode(None))
        _readable(tmp)
    return path


def make_preview(path, renderer, points, fps, audio_path=None, real_frames=None, **kwargs):
    """Render an animation and write it as an MP4 preview with sound.

    Parameters
    ----------
    path : str or os.PathLike
        Output ``.mp4``.
    renderer : lipsync.render.MeshRenderer
        Framed already (``fit`` / ``bbox``), or it is fitted here on all frames of ``points``.
    points : (T, n, 3) array_like of float
        The animation.
    fps : float
    audio_path : str or os.PathLike, optional
    real_frames : iterable of (h, w, 3) uint8, optional
        Real video frames shown to the left (see :func:`write_preview`).
    **kwargs
        Passed to :func:`write_preview` (``crf``, ``preset``).

    Returns
    -------
    pathlib.Path
    """
    points = np.asarray(points)
    if points.ndim != 3 or points.shape[2] != 3:
        raise InputError(f"points must have shape (T, n, 3), got {points.shape}", path)
    if not np.isfinite(points).all():
        raise InputError("points contain NaN or inf", path)
    if renderer.bbox_ is None:
        renderer.fit(points)
    return write_preview(path, renderer.iter_render(points), fps, audio_path,
                         side_by_side=real_frames, **kwargs)


def video_frames(path):
    """Yield the frames of a video file as (H, W, 3) uint8 RGB arrays.

    The frames of :func:`lipsync.video.iter_frames`, without their times.

    Raises
    ------
    InputError
        When the file cannot be opened, has no video stream or cannot be decoded.
    """
    from lipsync.video import iter_frames

    for _, frame in iter_frames(path):
        yield frame


def frames_at_rate(path, fps, n_frames):
    """A video's frames resampled in time to ``n_frames`` frames at ``fps``.

    Output frame ``t`` is the video frame nearest in time to ``t / fps`` seconds, so a 25 fps
    recording lines up with a 30 fps render of the same speech. Decoding streams: the video
    is never held in memory whole.

    Parameters
    ----------
    path : str or os.PathLike
        The real video (any container PyAV reads; see :func:`lipsync.video.iter_frames`).
    fps : float
        Frame rate of the output.
    n_frames : int
        Number of output frames.

    Yields
    ------
    (H, W, 3) uint8
        RGB frames, ``n_frames`` of them while the video lasts (its last frame is the nearest
        until 1.5 video frame periods after it starts); a shorter video ends the iteration
        early, and
        :func:`write_preview` holds one missing frame and reports a longer shortfall.

    Raises
    ------
    InputError
        The video cannot be read (see :func:`lipsync.video.iter_frames`).
    """
    from lipsync.video import iter_frames, probe

    period = 1.0 / probe(path).fps
    decoded = iter_frames(path)
    try:
        current = next(decoded)
        upcoming = next(decoded, None)
        for t in range(int(n_frames)):
            time = t / fps
            while upcoming is not None and upcoming[0] <= time + 0.5 * period:
                current, upcoming = upcoming, next(decoded, None)
            if upcoming is None and time > current[0] + 1.5 * period:
                return  # the video has ended
            yield current[1]
    finally:
        decoded.close()


# ------------------------------------------------------------------------- helpers


def _check_frame(image, path, t, shape=None):
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise InputError(
            f"frame {t} must be an (H, W, 3) uint8 array, got {image.dtype} {image.shape}", path
        )
    if shape is not None and image.shape[:2] != shape:
        raise InputError(f"frame {t} is {image.shape[:2]}, the first frame {shape}", path)
    return image


class _SidePanels:
    """Real video frames resized to the render height; may run one frame short."""

    def __init__(self, frames, path):
        self.frames, self.path = iter(frames), path
        self.last, self.held = None, False

    def next(self, t, height):
        frame = next(self.frames, None)
        if frame is None:
            if self.last is None or self.held:
                raise InputError(f"side_by_side ran out of frames at frame {t}", self.path)
            self.held = True
            return self.last
        import cv2

        frame = _check_frame(frame, self.path, f"{t} of side_by_side")
        width = max(1, round(frame.shape[1] * height / frame.shape[0]))
        self.last = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
        return self.last

    def finish(self, n_rendered):
        extra = sum(1 for _ in self.frames)
        if extra > 1:
            raise InputError(
                f"side_by_side has {n_rendered + extra} frames for {n_rendered} rendered frames",
                self.path,
            )


def _compose(render, side, path, t, shape=None):
    render = _check_frame(render, path, t)
    image = render if side is None else np.concatenate(
        [side.next(t, render.shape[0]), render], axis=1
    )
    if shape is not None and image.shape[:2] != shape:
        raise InputError(f"frame {t} is {image.shape[:2]}, the first frame {shape}", path)
    return image


def _even(image):
    """Pad to even height and width (yuv420p needs them) by repeating the last row/column."""
    h, w = image.shape[:2]
    if h % 2 or w % 2:
        image = np.pad(image, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return np.ascontiguousarray(image)


def _decode_audio(audio_path):
    """Decode a sound file to planar float frames; returns (frames, rate, layout)."""
    import av

    audio_path = Path(audio_path)
    if not audio_path.is_file():
        raise InputError("audio file not found", audio_path)
    try:
        with av.open(str(audio_path)) as container:
            if not container.streams.audio:
                raise InputError("file has no audio stream", audio_path)
            stream = container.streams.audio[0]
            rate = AAC_RATE
            layout = "mono" if stream.channels == 1 else "stereo"
            resampler = av.AudioResampler(format="fltp", layout=layout, rate=rate)
            chunks = []
            for frame in container.decode(stream):
                chunks.extend(resampler.resample(frame))
            chunks.extend(resampler.resample(None))
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"audio file unreadable ({exc})", audio_path) from None
    if not chunks:
        raise InputError("audio file holds no samples", audio_path)
    start = 0
    for chunk in chunks:  # our own clock: the output audio starts at 0 with the video
        chunk.pts, chunk.time_base = start, Fraction(1, rate)
        start += chunk.samples
    return chunks, rate, layout


def _audio_time(chunk):
    return chunk.pts * chunk.time_base


def _add_audio_stream(out, audio):
    _, rate, layout = audio
    stream = out.add_stream("aac", rate=rate)
    stream.layout = layout
    stream.format = "fltp"
    return stream


def _readable(tmp):
    """Give a temporary file (created 0600) the usual permissions of a new file."""
    import os

    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
