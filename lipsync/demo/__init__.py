"""The embedded demo corpus: a talking photo that the project generates itself.

No talking-face video ships in a package registry, so the default run trains on a
small deterministic corpus made here: a real frontal face photo (matplotlib's bundled
``grace_hopper.jpg``), mediapipe landmarks on it as a face mesh, espeak-ng speech with
phone timings for a fixed list of sentences covering all 39 ARPAbet phones, an
articulatory model per viseme with Cohen-Massaro coarticulation moving the mouth
landmarks, a piecewise-affine warp of the photo per frame with a painted mouth interior,
and H.264 + AAC MP4 clips with transcripts and the true articulation per frame.

Modules: :mod:`~lipsync.demo.articulation` (viseme targets, coarticulation),
:mod:`~lipsync.demo.face` (photo, landmarks, rig, rendering),
:mod:`~lipsync.demo.sentences` (the sentence lists), :mod:`~lipsync.demo.corpus`
(writing the corpus; its docstring documents the output layout and formats).
Command line: ``python -m lipsync.demo OUT_DIR``.
"""

from lipsync.demo.corpus import generate_corpus

__all__ = ["generate_corpus"]
