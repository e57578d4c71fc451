"""Architecture guard: every module imports only its own package and the packages of lower layers.

The order (docs/design.md, ``dispose/__init__.py``): cross-cutting helpers -> geometry -> data ->
assignment (Stage I; also the hypergraph and the Association type the solvers share) -> solvers ->
regression (Stage II) -> evaluation -> training -> pipeline -> bench / cli / experiments.
Lazy imports inside functions, relative imports, ``from dispose import x`` and modules named by a string
to importlib count too.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

import dispose

LAYERS = (
    ("__init__", "errors", "checks", "configio", "fileio", "threads", "nested", "precision", "weights",
     "quiet_imports"),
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


STRING_IMPORTERS = ("import_module", "find_spec", "__import__")  # calls that import a module named by a string


def _module_name(path: Path) -> list[str]:
    """``dispose/a/b.py`` -> ["dispose", "a", "b"] (a package's ``__init__`` is the package)."""
    parts = ["dispose", *path.relative_to(ROOT).with_suffix("").parts]
    return parts[:-1] if parts[-1] == "__init__" else parts


def _dotted_imports(path: Path, source: str | None = None) -> list[str]:
    """Every module name the file imports: absolute and relative imports (resolved), each name of
    ``from dispose import x`` (a package or module of its own), and string constants given to
    ``importlib.import_module`` / ``importlib.util.find_spec`` / ``__import__`` (``source``: the file's
    text, read from ``path`` when None)."""
    here = _module_name(path)
    package = here if path.name == "__init__.py" else here[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text() if source is None else source)):
        if isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            out.append(module)
            out += [f"{module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name in STRING_IMPORTERS and isinstance(node.args[0].value, str):
                out.append(node.args[0].value)
    return out


def _imported_packages(path: Path, source: str | None = None) -> set[str]:
    out = set()
    for name in _dotted_imports(path, source):
        parts = name.split(".")
        if parts[0] == "dispose":
            # "dispose.x.y" -> x; "dispose.x" where x is no package or module (a name of __init__) -> __init__
            out.add(parts[1] if len(parts) > 1 and parts[1] in RANK else "__init__")
    return out


def test_the_import_scan_sees_relative_string_and_package_imports():
    """The guard itself: the forms of import that a plain scan of ``import dispose.x`` would miss."""
    code = ("from . import cameras\nfrom ..training import loop\nfrom dispose import pipeline, __version__\n"
            "import importlib\ndef f():\n    return importlib.import_module('dispose.cli.main')\n")
    probe = ROOT / "geometry" / "probe.py"  # read from ``code``, not from disk
    assert _imported_packages(probe, code) == {"geometry", "training", "pipeline", "__init__", "cli"}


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


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_compiles_without_warnings(path):
    """No invalid escape sequence or similar (a DeprecationWarning in 3.11, a SyntaxWarning from 3.12 on)."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        compile(path.read_text(encoding="utf-8"), str(path), "exec")


def test_importing_the_package_shows_no_torch_jit_deprecation():
    """torch_geometric's own torch.jit.script calls warn on import (a FutureWarning on every run with torch 2.14)."""
    import subprocess
    import sys
    code = ("import warnings; warnings.simplefilter('always'); import dispose.regression.blocks, "
            "dispose.assignment.denoiser_layers, dispose.cli.main")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and "torch.jit.script" not in done.stderr, done.stderr
