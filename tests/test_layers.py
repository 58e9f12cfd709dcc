"""The package's layers: physics and geometry below everything; io, cg and analysis read snapshots
and never import the engine (``import siloflow.cg`` stays light)."""

import ast
import subprocess
import sys
from pathlib import Path

import siloflow

SOURCE = Path(siloflow.__file__).parent

# the rule, in one place (the layers of ARCHITECTURE.md): the modules under each subpackage may
# not import these subpackages
FORBIDDEN = {
    "physics": ("engine", "experiments", "cg", "io", "report", "reproduce"),
    "geometry": ("engine", "experiments", "cg", "io", "report", "reproduce"),
    "io": ("engine", "experiments"),
    "cg": ("engine", "experiments"),
    "analysis": ("engine", "experiments"),
    "report": ("engine", "experiments", "reproduce"),  # reads results only (ARCHITECTURE.md)
}


def imported(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in the file at ``path`` (a module of the package at
    ``root``), at any depth, relative imports resolved; ``from siloflow import Name`` names the
    subpackage that the package's lazy attribute would import."""
    parts = [root.name, *path.relative_to(root).with_suffix("").parts]
    package = parts[:-1]  # a module's package; an __init__.py's is its own directory
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            module = ".".join(base + (node.module.split(".") if node.module else []))
            found.append((node.lineno, module))
            if module == root.name:  # from siloflow import engine / Engine
                for alias in node.names:
                    lazy = getattr(siloflow, "_LAZY", {}).get(alias.name)
                    found.append((node.lineno, f"{module}.{lazy or alias.name}"))
    return found


def violations(root: Path, rule: dict = FORBIDDEN) -> list[str]:
    """'file:line imports module' for every import that ``rule`` forbids under ``root``."""
    out = []
    for layer, banned in rule.items():
        for path in sorted((root / layer).rglob("*.py")):
            for line, module in imported(path, root):
                if any(module == f"{root.name}.{b}" or module.startswith(f"{root.name}.{b}.") for b in banned):
                    out.append(f"{path.relative_to(root.parent)}:{line} imports {module}")
    return out


def test_no_layer_imports_what_it_must_not():
    assert all((SOURCE / layer).is_dir() for layer in FORBIDDEN)
    assert violations(SOURCE) == []


def test_the_check_finds_a_forbidden_import(tmp_path):
    root = tmp_path / "siloflow"
    for layer in ("io", "cg", "physics", "engine"):
        (root / layer).mkdir(parents=True)
        (root / layer / "__init__.py").write_text("")
    (root / "io" / "ok.py").write_text("from .durable import write_atomic\nfrom ..physics import species\n")
    (root / "cg" / "bad.py").write_text("import numpy\n\ndef f():\n    from ..engine.cpu import rebuild\n")
    (root / "physics" / "bad.py").write_text("from siloflow.io import snapshots\nfrom .. import Engine\n")
    (root / "engine" / "free.py").write_text("from ..cg import fields\n")  # the engine may import anything
    assert violations(root) == ["siloflow/physics/bad.py:1 imports siloflow.io",
                                "siloflow/physics/bad.py:2 imports siloflow.engine",
                                "siloflow/cg/bad.py:4 imports siloflow.engine.cpu"]


def test_reading_snapshots_does_not_import_the_engine():
    code = ("import siloflow.cg, siloflow.io, siloflow.analysis, sys; "
            "print(sorted(m for m in sys.modules if m.startswith('siloflow.engine')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.splitlines()[-1] == "[]"


def test_the_packages_names_load_on_first_use():
    code = ("import sys, siloflow; before = 'siloflow.engine' in sys.modules; from siloflow import Engine; "
            "print(before, Engine is sys.modules['siloflow.engine'].Engine, siloflow.Silo.__module__, "
            "siloflow.engine.GRAVITY == siloflow.GRAVITY, 'Engine' in dir(siloflow))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.split() == ["False", "True", "siloflow.geometry.silo", "True", "True"]
