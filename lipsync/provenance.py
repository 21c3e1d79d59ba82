"""Content hashes: of files (for provenance) and of the library code a workflow script runs.

Snakemake reruns a job when its parameters change but does not look into the Python
modules a script imports. Rules therefore pass :func:`code_hash` of their script as a
parameter: the hash of every ``lipsync`` module the script imports, directly or through other
``lipsync`` modules, at module level or inside a function (which of those a job reaches
depends on what it calls, so all count), and of the package data files those modules name. So
editing e.g. ``lipsync/meshik/energy.py`` reruns exactly the rules that use it.

What a module imports is read from its source (:func:`imported_modules`), not by running it:
``import lipsync.x``, ``from lipsync import x``, ``from lipsync.x import y`` and relative
imports, wherever they stand. Importing a submodule runs its subpackages' ``__init__`` too,
so a module depends on those (the top-level ``lipsync/__init__.py`` only where it is imported
by name, e.g. for ``__version__``). A package data file (e.g. ``data/visemes.tsv``) belongs
to the modules whose source names it.
"""

import ast
import hashlib
import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent

#: Modules that shape no output and are left out of the code hashes: the errors' classes (their
#: messages), the job logs and this module.
NEUTRAL = frozenset({"lipsync.errors", "lipsync.runlog", "lipsync.provenance"})


def file_hash(path, algorithm="sha256", chunk=1 << 20):
    """Hex digest of a file's bytes."""
    digest = hashlib.new(algorithm)
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


class _Package:
    """The package's files: module name -> source file, and the data files (one listing)."""

    def __init__(self, package_dir):
        self.dir = Path(package_dir).resolve()
        self.modules, self.data = {}, []
        for folder, dirs, files in os.walk(self.dir):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            rel = Path(folder).relative_to(self.dir).parts
            for f in sorted(files):
                path = Path(folder, f)
                if f.endswith(".py"):
                    parts = ["lipsync", *rel] + ([] if f == "__init__.py" else [f[:-3]])
                    self.modules[".".join(parts)] = path
                elif not f.endswith(".pyc"):
                    self.data.append(path)

    def deepest(self, name):
        """The longest dotted prefix of ``name`` that is a module of the package (or None)."""
        parts = name.split(".")
        for end in range(len(parts), 0, -1):
            if ".".join(parts[:end]) in self.modules:
                return ".".join(parts[:end])
        return None

    def name_of(self, path):
        """The module name of a file in the package (None for a file outside it)."""
        path = Path(path).resolve()
        return next((name for name, p in self.modules.items() if p == path), None)


def _statements(body):
    """Every statement in ``body``, nested ones too (imports are statements; the expressions
    around them need no visit)."""
    todo = list(body)
    while todo:
        node = todo.pop()
        yield node
        for field in ("body", "orelse", "finalbody", "handlers", "cases"):
            todo += getattr(node, field, ())


_PARSED = {}


def _import_statements(path):
    """(module, names, level) of every import statement of a file, parsed once per content."""
    path = Path(path)
    source = path.read_bytes()
    cached = _PARSED.get(path)
    if cached is None or cached[0] != source:
        found = []
        for node in _statements(ast.parse(source, filename=str(path)).body):
            if isinstance(node, ast.Import):
                found += [(alias.name, (), 0) for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                found.append((node.module or "", tuple(a.name for a in node.names), node.level))
        cached = _PARSED[path] = (source, found)
    return cached[1]


def _imports(path, package):
    here = package.name_of(path)
    if here is not None and Path(path).name != "__init__.py":
        here = here.rpartition(".")[0]  # the package relative imports start from
    found = set()
    for base, names, level in _import_statements(path):
        if level:
            if here is None:
                continue
            parts = here.split(".")
            base = ".".join(parts[: len(parts) - (level - 1)] + ([base] if base else []))
        if base.split(".")[0] != "lipsync":
            continue
        if not names:  # import lipsync.x.y
            found.add(package.deepest(base))
        for name in names:  # from base import name: a submodule, or a name defined in base
            sub = package.deepest(f"{base}.{name}")
            found.add(sub if sub is not None and sub.count(".") > base.count(".") else package.deepest(base))
    found.discard(None)
    return found


def imported_modules(path, package_dir=PACKAGE_DIR):
    """The ``lipsync`` modules a Python file imports anywhere in it (not transitively).

    Parameters
    ----------
    path : str or os.PathLike
        A Python file: a workflow script or a module of the package.
    package_dir : str or os.PathLike
        The ``lipsync`` package folder the names resolve in.

    Returns
    -------
    set of str
        Dotted module names (``"lipsync.meshik.kernels"``); ``"lipsync"`` where the package
        itself is imported by name (``from lipsync import __version__``).
    """
    return _imports(path, _Package(package_dir))


def _closure(sources, package):
    todo, seen = [], set()
    for source in sources:
        if isinstance(source, str) and source.split(".")[0] == "lipsync" and not source.endswith(".py"):
            if source not in package.modules:
                raise FileNotFoundError(f"no lipsync module {source!r} in {package.dir}")
            todo.append(source)
        else:
            todo += _imports(source, package)
    while todo:
        name = todo.pop()
        if name in seen or name in NEUTRAL:
            continue
        seen.add(name)
        parts = name.split(".")
        todo += [".".join(parts[:end]) for end in range(2, len(parts))]  # enclosing subpackages
        todo += _imports(package.modules[name], package)
    return sorted(seen)


def module_closure(*sources, package_dir=PACKAGE_DIR):
    """Every ``lipsync`` module that ``sources`` run, following imports transitively.

    Parameters
    ----------
    *sources : str or os.PathLike
        Python files (e.g. workflow scripts) or dotted module names (``"lipsync.batches"``).
    package_dir : str or os.PathLike

    Returns
    -------
    list of str
        Sorted dotted names, without :data:`NEUTRAL`; a module brings the ``__init__`` of the
        subpackages it is in.

    Raises
    ------
    FileNotFoundError
        A source file that does not exist, or a named module that is not in the package.
    """
    return _closure(sources, _Package(package_dir))


def code_hash(*sources, package_dir=PACKAGE_DIR, length=16):
    """Hash of the ``lipsync`` source that ``sources`` run (module docstring).

    Parameters
    ----------
    *sources : str or os.PathLike
        Python files (a workflow script) or dotted module names (the imports of a rule's
        ``run:`` block).
    package_dir : str or os.PathLike
        The package folder (default: this installed package).
    length : int
        Number of hex digits returned.

    Returns
    -------
    str
        Stable across machines and clones: file paths enter relative to the package. The
        sources themselves do not enter (Snakemake reruns a job whose script or ``run:`` code
        changed by itself).

    Raises
    ------
    FileNotFoundError
        As :func:`module_closure`.
    """
    package = _Package(package_dir)
    files = set()
    for name in _closure(sources, package):
        path = package.modules[name]
        files.add(path)
        text = path.read_text(encoding="utf-8")
        files.update(p for p in package.data if p.name in text)
    digest = hashlib.sha256()
    for path in sorted(files, key=lambda p: p.relative_to(package.dir).as_posix()):
        digest.update(path.relative_to(package.dir).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:length]
