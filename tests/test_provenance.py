"""Code hashes derived from imports (lipsync.provenance) and the package's import graph."""

import ast
import shutil
from pathlib import Path

import pytest

from lipsync import provenance
from workflow_helpers import REPO

SCRIPTS = REPO / "workflow" / "scripts"
PACKAGE = REPO / "lipsync"


def _write(root, files):
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


@pytest.fixture
def toy(tmp_path):
    """A small package named lipsync with every import form, and a script outside it."""
    pkg = tmp_path / "lipsync"
    _write(pkg, {
        "__init__.py": "__version__ = '1'\n",
        "errors.py": "class InputError(ValueError):\n    pass\n",
        "a.py": "from lipsync import b\nfrom lipsync.errors import InputError\n",
        "b.py": "def f():\n    try:\n        from lipsync.sub.c import g\n    except ImportError:\n        pass\n",
        "sub/__init__.py": "from lipsync.sub.d import D\n",
        "sub/c.py": "from . import d\nfrom .d import D\n\ndef g():\n    return 'table.tsv'\n",
        "sub/d.py": "import lipsync.e\nD = 1\n",
        "e.py": "",
        "lonely.py": "from lipsync import a\n",
        "data/table.tsv": "x\n",
        "data/other.tsv": "y\n",
    })
    script = tmp_path / "script.py"
    script.write_text("import os\nfrom lipsync import __version__\n\n\ndef main():\n    from lipsync.a import b\n")
    return pkg, script


def test_imported_modules_reads_every_import_form(toy):
    pkg, script = toy
    assert provenance.imported_modules(script, pkg) == {"lipsync", "lipsync.a"}
    assert provenance.imported_modules(pkg / "b.py", pkg) == {"lipsync.sub.c"}  # inside a function and a try
    assert provenance.imported_modules(pkg / "sub" / "c.py", pkg) == {"lipsync.sub.d"}  # relative
    assert provenance.imported_modules(pkg / "sub" / "d.py", pkg) == {"lipsync.e"}
    assert provenance.imported_modules(pkg / "a.py", pkg) == {"lipsync.b", "lipsync.errors"}


def test_closure_follows_imports_and_enclosing_packages(toy):
    pkg, script = toy
    # sub/c.py brings sub/__init__.py; errors is neutral; lonely.py is imported by nobody
    assert provenance.module_closure(script, package_dir=pkg) == [
        "lipsync", "lipsync.a", "lipsync.b", "lipsync.e", "lipsync.sub", "lipsync.sub.c", "lipsync.sub.d"]
    assert provenance.module_closure("lipsync.sub.d", package_dir=pkg) == ["lipsync.e", "lipsync.sub", "lipsync.sub.d"]


def test_code_hash_changes_exactly_with_the_code_run(toy):
    pkg, script = toy
    h0 = provenance.code_hash(script, package_dir=pkg)
    for rel in ("__init__.py", "a.py", "b.py", "sub/__init__.py", "sub/c.py", "sub/d.py", "e.py", "data/table.tsv"):
        path = pkg / rel
        text = path.read_text()
        path.write_text(text + "\n# an edit\n")
        assert provenance.code_hash(script, package_dir=pkg) != h0, rel
        path.write_text(text)
    assert provenance.code_hash(script, package_dir=pkg) == h0
    for rel in ("errors.py", "lonely.py", "data/other.tsv"):  # neutral, not imported, not named
        (pkg / rel).write_text((pkg / rel).read_text() + "\n# an edit\n")
        assert provenance.code_hash(script, package_dir=pkg) == h0, rel
    # the hash does not depend on where the package is
    moved = shutil.copytree(pkg, pkg.parent / "elsewhere" / "lipsync")
    assert provenance.code_hash(script, package_dir=moved) == h0


def test_error_unknown_module_or_script(toy, tmp_path):
    pkg, _ = toy
    with pytest.raises(FileNotFoundError, match="no lipsync module 'lipsync.nothing'"):
        provenance.code_hash("lipsync.nothing", package_dir=pkg)
    with pytest.raises(FileNotFoundError, match="missing.py"):
        provenance.code_hash(tmp_path / "missing.py", package_dir=pkg)


# ------------------------------------------------------------------ the real package and scripts


def _reached(path, package):
    """Independently of lipsync.provenance: the package's .py files a file reaches through
    imports anywhere in it (every node of the tree), with the __init__ of every subpackage on
    the way; lipsync/__init__.py only where imported by name."""
    def files_of(dotted):
        parts = dotted.split(".")[1:]
        out = []
        for end in range(1, len(parts) + 1):
            base = package.joinpath(*parts[:end])
            out += [p for p in (base / "__init__.py", base.with_suffix(".py")) if p.is_file()]
        return out

    todo, seen = [Path(path)], set()
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        here = ".".join(["lipsync", *f.relative_to(package).parent.parts]) if package in f.parents else None
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                names = [f"{base}.{a.name}" for a in node.names] if base == "lipsync" else \
                    [base] + [f"{base}.{a.name}" for a in node.names]
                if base == "lipsync" and not all(files_of(n) for n in names):
                    names.append("lipsync")  # a name defined in lipsync/__init__.py
            else:
                continue
            for name in names:
                if name == "lipsync":
                    todo.append(package / "__init__.py")
                elif name.split(".")[0] == "lipsync":
                    todo += files_of(name)
    return {f for f in seen if package in f.parents} - {package / "errors.py", package / "runlog.py",
                                                         package / "provenance.py"}


def test_editing_any_module_a_rule_imports_rekeys_that_rule(tmp_path):
    # a copy of the package, edited one file at a time: every file a rule's script reaches
    # (directly or inside a function, through other modules) must change that rule's hash
    pkg = shutil.copytree(PACKAGE, tmp_path / "lipsync", ignore=shutil.ignore_patterns("__pycache__"))
    scripts = sorted(SCRIPTS.glob("*.py"))
    reached = {s: _reached(s, pkg) for s in scripts}
    before = {s: provenance.code_hash(s, package_dir=pkg) for s in scripts}
    missed = {}
    for path in sorted(set().union(*reached.values())):
        text = path.read_bytes()
        path.write_bytes(text + b"\n# an edit\n")
        for s in scripts:
            if path in reached[s] and provenance.code_hash(s, package_dir=pkg) == before[s]:
                missed.setdefault(s.stem, []).append(path.relative_to(pkg).as_posix())
        path.write_bytes(text)
    assert not missed, missed
    # the known case a hand-made list once missed: the report imports synthesis inside a function
    assert pkg / "synthesis.py" in reached[SCRIPTS / "report.py"]


def test_code_hash_leaves_out_what_a_rule_does_not_run(tmp_path):
    pkg = shutil.copytree(PACKAGE, tmp_path / "lipsync", ignore=shutil.ignore_patterns("__pycache__"))
    keyshapes, model = SCRIPTS / "keyshapes.py", SCRIPTS / "train_model.py"
    h_key, h_model = (provenance.code_hash(s, package_dir=pkg) for s in (keyshapes, model))
    for rel in ("render.py", "data/visemes.tsv", "bench/meshik.py"):
        (pkg / rel).write_text((pkg / rel).read_text() + "\n# an edit\n")
    assert provenance.code_hash(keyshapes, package_dir=pkg) == h_key
    assert provenance.code_hash(model, package_dir=pkg) != h_model  # phonemes reads visemes.tsv


def _cycles(graph):
    """The strongly connected components with more than one module (Tarjan), or self-loops."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_circle_in_the_package():
    # imports anywhere in a module, function-local ones too
    modules = provenance._Package(PACKAGE).modules
    graph = {name: provenance.imported_modules(path) - {name} for name, path in modules.items()}
    graph = {name: {m for m in deps if m in graph} for name, deps in graph.items()}
    assert _cycles(graph) == []
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]  # the check works
