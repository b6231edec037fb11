"""The package layout: imports go one way, no module uses another's private names, imports at module top."""

from __future__ import annotations

import ast
from pathlib import Path

import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

import splintcad

ROOT = Path(splintcad.__file__).parent
TEMPLATES = ROOT.parent / "templates"

# Function-level imports with a measured reason (given in a comment at each place).
LAZY_IMPORTS = {("splintcad.cli", "splintcad.pipeline"), ("splintcad.cli", "splintcad.batch"),
                ("splintcad.cli", "splintcad.commands")}


def _modules() -> dict[str, Path]:
    mods = {}
    for base, package in ((ROOT, "splintcad"), (TEMPLATES, "splintcad.templates")):
        for path in sorted(base.rglob("*.py")):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join([package, *parts])] = path
    return mods


def _imports(name: str, path: Path):
    """(imported module, names, at module top?) for every splintcad import of one module."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    top = set(map(id, tree.body))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("splintcad"):
                out.append((mod, [a.name for a in node.names], id(node) in top))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("splintcad"):
                    out.append((a.name, [], id(node) in top))
    return out


def test_no_import_cycle():
    mods = _modules()
    names = sorted(mods)
    index = {n: i for i, n in enumerate(names)}
    rows, cols = [], []
    for name, path in mods.items():
        for mod, imported, _ in _imports(name, path):
            # "from . import x" names a submodule; "from .m import f" the module m.
            targets = [f"{mod}.{n}" for n in imported if f"{mod}.{n}" in index] or [mod]
            for t in targets:
                if t in index and t != name and not name.startswith(t + "."):
                    # a package's __init__ importing its own submodules is not a cycle edge back
                    rows.append(index[name])
                    cols.append(index[t])
    graph = sp.coo_matrix(([1] * len(rows), (rows, cols)), shape=(len(names),) * 2)
    n, label = connected_components(graph, directed=True, connection="strong")
    cycles = [[names[i] for i in range(len(names)) if label[i] == c] for c in range(n)]
    cycles = [c for c in cycles if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_no_private_names_across_modules():
    bad = []
    for name, path in _modules().items():
        for mod, imported, _ in _imports(name, path):
            bad += [f"{name} imports {mod}.{n}" for n in imported if n.startswith("_") and n != "__version__"]
    assert not bad, bad


def test_imports_at_module_top():
    late = []
    for name, path in _modules().items():
        for mod, _, at_top in _imports(name, path):
            if not at_top and (name, mod) not in LAZY_IMPORTS:
                late.append(f"{name}: {mod}")
    assert not late, late


def test_front_door():
    import splintcad as sc

    for name in sc.__all__:
        assert getattr(sc, name) is not None
    assert sc.build.__module__ == "splintcad.pipeline"
    assert sc.DesignParams().bar_radius_mm > 0


def test_every_subpackage_is_installed():
    """pyproject lists every package, so a plain (non-editable) install has them all."""
    import tomllib

    listed = set(tomllib.loads((ROOT.parent / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(("splintcad", *p.parent.relative_to(ROOT).parts)).rstrip(".")
             for p in ROOT.rglob("__init__.py")} | {"splintcad.templates"}
    assert found == listed
