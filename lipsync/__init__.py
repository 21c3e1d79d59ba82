"""lipsync: learn an actor's visual speech from video and animate a 3D character.

The library is plain functions and small estimators on numpy arrays; the Snakemake
workflow in ``workflow/`` only wires them together.
"""

__version__ = "0.1.0"
