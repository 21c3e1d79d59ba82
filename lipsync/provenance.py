"""Content hashes: of files (for provenance) and of the library's own source code.

Snakemake reruns a job when its parameters change but does not look into the Python
modules a script imports. Rules therefore pass :func:`source_hash` of the modules they
run as a parameter, so that editing e.g. ``lipsync/meshik/energy.py`` reruns exactly the rules
that use it.
"""

import hashlib
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent


def file_hash(path, algorithm="sha256", chunk=1 << 20):
    """Hex digest of a file's bytes."""
    digest = hashlib.new(algorithm)
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _module_files(name):
    target = PACKAGE_DIR / name.replace(".", "/")
    if target.is_dir():
        return sorted(p for p in target.rglob("*") if p.is_file() and p.suffix in (".py", ".tsv", ".yaml", ".json"))
    path = target.with_suffix(".py")
    if not path.is_file():
        raise FileNotFoundError(f"no lipsync module {name!r} (looked for {path})")
    return [path]


def source_hash(*modules, length=16):
    """Hash of the source of the named ``lipsync`` modules or subpackages.

    Parameters
    ----------
    *modules : str
        Module names relative to the package, e.g. ``"meshik"``, ``"demo"``
        (a subpackage: all its files), ``"data"`` (the data folder).
    length : int
        Number of hex digits returned.

    Returns
    -------
    str
        Stable across machines and clones: file paths enter relative to the package.
    """
    digest = hashlib.sha256()
    for name in sorted(set(modules)):
        for path in _module_files(name):
            digest.update(path.relative_to(PACKAGE_DIR).as_posix().encode() + b"\0")
            digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:length]
