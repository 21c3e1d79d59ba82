"""Read the frames of a video file (PyAV) as RGB arrays with their timestamps.

Training clips (GRID: MPEG-1 video in an MPEG program stream, 360x288, 25 fps) and
any other container/codec that FFmpeg reads are supported.

What counts as a broken file (every case raises :class:`lipsync.errors.InputError`
naming the file):

- it is missing, or FFmpeg cannot open it, or it has no video stream;
- decoding fails part-way (a corrupt packet FFmpeg reports as an error);
- it decodes no frame at all;
- it decodes far fewer frames than its header announces
  (fewer than ``min_frame_share`` of ``n_frames``, default 90 %);
- it is an MPEG program stream (``.mpg``) whose last packet is cut short, i.e. the
  file was truncated. This check is needed because FFmpeg estimates the duration of
  a program stream from its file size, so a truncated ``.mpg`` announces exactly the
  frames it still has and the frame-count check alone cannot see the truncation.
  (A cut exactly at a packet boundary leaves a valid, shorter stream and is not
  detected; GRID packs are 2 KiB, so that is one cut position in 2048.)

A file that decodes fully but is shorter than the user expected is *not* an error
here: the caller knows what length it expects.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lipsync.errors import InputError

__all__ = ["VideoInfo", "probe", "iter_frames", "read_video"]


@dataclass(frozen=True)
class VideoInfo:
    """What a video's header says.

    Attributes
    ----------
    path : str
    fps : float
        Average frame rate (frames/s).
    width, height : int
        Frame size in pixels.
    n_frames : int
        Frame count from the header (or duration x fps where the container has
        no count; for MPEG program streams that is an estimate from the file size).
    duration : float
        Seconds.
    """

    path: str
    fps: float
    width: int
    height: int
    n_frames: int
    duration: float


def _open(path):
    import av

    path = Path(path)
    if not path.is_file():
        raise InputError("video file not found", path)
    av.logging.set_level(av.logging.PANIC)  # we report problems ourselves
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as exc:
        raise InputError(f"cannot open video ({exc})", path) from exc
    if not container.streams.video:
        container.close()
        raise InputError("no video stream in file", path)
    return container


def _info(path, container):
    stream = container.streams.video[0]
    rate = stream.average_rate or stream.guessed_rate or stream.base_rate
    fps = float(rate) if rate else 0.0
    if stream.duration is not None and stream.time_base is not None:
        duration = float(stream.duration * stream.time_base)
    elif container.duration is not None:
        duration = container.duration / 1e6
    else:
        duration = 0.0
    n_frames = int(stream.frames) if stream.frames else int(round(duration * fps))
    return VideoInfo(str(path), fps, stream.codec_context.width, stream.codec_context.height, n_frames, duration)


def probe(path):
    """Read a video's header.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    VideoInfo

    Raises
    ------
    InputError
        Missing or unreadable file, or no video stream.
    """
    container = _open(path)
    try:
        return _info(path, container)
    finally:
        container.close()


def _mpeg_ps_truncated(path):
    """True if the MPEG program stream at ``path`` ends inside a pack or packet.

    Walks the pack/packet structure (ISO 11172-1 / 13818-1 program stream):
    every packet after a start code ``00 00 01 xx`` carries its length, so a
    file that stops before the end of its last packet was cut.
    """
    import mmap

    with open(path, "rb") as fh:
        if Path(path).stat().st_size == 0:
            return False
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
            return _walk_program_stream(data)


def _walk_program_stream(data):
    n = len(data)
    pos = 0
    while pos + 4 <= n:
        if data[pos : pos + 3] != b"\x00\x00\x01":
            nxt = data.find(b"\x00\x00\x01\xba", pos + 1)  # resynchronise on the next pack
            if nxt < 0:
                return False
            pos = nxt
            continue
        code = data[pos + 3]
        if code == 0xBA:  # pack header
            if pos + 5 > n:
                return True
            if data[pos + 4] >> 6 == 1:  # MPEG-2: 14 bytes + stuffing
                if pos + 14 > n:
                    return True
                end = pos + 14 + (data[pos + 13] & 0x07)
            else:  # MPEG-1: 12 bytes
                end = pos + 12
        elif code == 0xB9:  # program end code
            end = pos + 4
        elif code >= 0xBB:  # system header or PES packet: 16-bit length follows
            if pos + 6 > n:
                return True
            end = pos + 6 + int.from_bytes(data[pos + 4 : pos + 6], "big")
        else:
            end = pos + 4  # an elementary-stream start code outside a packet: skip it
        if end > n:
            return True
        pos = end
    return pos < n and any(data[pos:])  # trailing garbage shorter than a start code


def iter_frames(path, *, min_frame_share=0.9):
    """Decode a video frame by frame.

    Parameters
    ----------
    path : str or os.PathLike
    min_frame_share : float
        The file is an error if it decodes fewer than this share of the frames
        its header announces.

    Yields
    ------
    time : float
        Presentation time of the frame in seconds, from the start of the stream.
    frame : ndarray, shape (H, W, 3), uint8
        RGB image.

    Raises
    ------
    InputError
        See the module docstring; raised when the problem is found (a truncated
        MPEG program stream before the first frame, a shortfall after the last).
    """
    import av

    container = _open(path)
    try:
        info = _info(path, container)
        if container.format.name in ("mpeg", "vob", "mpegps") and _mpeg_ps_truncated(path):
            raise InputError("truncated MPEG program stream (its last packet is cut short)", path)
        stream = container.streams.video[0]
        stream.thread_type = "NONE"  # the caller parallelises over clips
        start = stream.start_time or 0
        n = 0
        try:
            for frame in container.decode(stream):
                pts = frame.pts if frame.pts is not None else start + n
                t = float((pts - start) * stream.time_base) if stream.time_base else n / info.fps
                n += 1
                yield t, frame.to_ndarray(format="rgb24")
        except av.FFmpegError as exc:
            raise InputError(f"video decoding failed after {n} frames ({exc})", path) from exc
        if n == 0:
            raise InputError("no video frame could be decoded", path)
        if info.n_frames and n < min_frame_share * info.n_frames:
            raise InputError(f"decoded only {n} of the {info.n_frames} frames its header announces", path)
    finally:
        container.close()


def read_video(path, **kwargs):
    """Decode a whole video.

    Parameters
    ----------
    path : str or os.PathLike
    **kwargs
        Passed to :func:`iter_frames`.

    Returns
    -------
    times : ndarray, shape (T,), float64
        Seconds.
    frames : ndarray, shape (T, H, W, 3), uint8
        RGB.
    info : VideoInfo
    """
    info = probe(path)
    times, frames = [], []
    for t, frame in iter_frames(path, **kwargs):
        times.append(t)
        frames.append(frame)
    return np.asarray(times, dtype=np.float64), np.stack(frames), info
