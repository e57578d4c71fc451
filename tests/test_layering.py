"""Architecture guard: every module imports only its own package and the packages of lower layers.

The order (docs/design.md, ``dispose/__init__.py``): cross-cutting helpers -> geometry -> data ->
assignment (Stage I; also the hypergraph and the Association type the solvers share) -> solvers ->
regression (Stage II) -> evaluation -> training -> pipeline -> bench / cli / experiments.
Lazy imports inside functions count too.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import dispose

LAYERS = (
    ("__init__", "errors", "checks", "configio", "fileio", "threads", "nested", "precision", "weights"),
    ("geometry",),
    ("data",),
    ("assignment",),
    ("solvers",),
    ("regression",),
    ("evaluation",),
    ("training",),
    ("pipeline",),
    ("bench", "cli", "experiments"),
)
RANK = {pkg: rank for rank, pkgs in enumerate(LAYERS) for pkg in pkgs}
ROOT = Path(dispose.__file__).resolve().parent
MODULES = sorted(p for p in ROOT.rglob("*.py"))


def _package(path: Path) -> str:
    rel = path.relative_to(ROOT)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imported_packages(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        for name in names:
            parts = name.split(".")
            if parts[0] == "dispose":
                out.add(parts[1] if len(parts) > 1 else "__init__")
    return out


def test_every_package_has_a_layer():
    packages = {_package(p) for p in MODULES}
    assert packages <= set(RANK), f"add {sorted(packages - set(RANK))} to LAYERS"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_upward_import(path):
    own = _package(path)
    if own not in RANK:
        return
    upward = sorted(pkg for pkg in _imported_packages(path) if RANK.get(pkg, -1) > RANK[own])
    assert not upward, f"{path.relative_to(ROOT)} ({own}) imports higher layers {upward}"
