"""The package's layering (DESIGN.md §2), read from the source with ``ast``.

geometry -> pose / matching / objects -> data -> models: a lower layer never imports a
higher one, not even inside a function, so there is no import cycle through a package's
``__init__`` and ``dkpmv.pose`` stays usable with only NumPy/SciPy installed.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dkpmv"

# Subpackage -> the dkpmv subpackages it may import (besides itself); ``dkpmv.io`` (atomic
# writes, standard library only) and ``dkpmv.paths`` (the paths group's schema, omegaconf
# only) are leaves every layer above geometry may use.
LEAVES = {"io", "paths"}
ALLOWED = {
    "geometry": set(),
    "pose": {"geometry"},
    "matching": {"geometry", "pose"},
    "objects": {"geometry"} | LEAVES,
    "data": {"geometry", "objects"} | LEAVES,
}


def _imported_units(path: Path) -> set[str]:
    """The dkpmv subpackages (or top-level modules) ``path`` imports, anywhere in it."""
    units = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "dkpmv" and len(parts) > 1:
                units.add(parts[1])
    return units


@pytest.mark.parametrize("unit", sorted(ALLOWED))
def test_subpackage_imports_only_lower_layers(unit):
    bad = {}
    for path in sorted((PACKAGE / unit).rglob("*.py")):
        extra = _imported_units(path) - ALLOWED[unit] - {unit}
        if extra:
            bad[str(path.relative_to(PACKAGE.parent))] = sorted(extra)
    assert not bad, f"dkpmv.{unit} may import only {sorted(ALLOWED[unit])}; found {bad}"


def test_lower_layers_have_no_cycle():
    graph = {u: set() for u in ALLOWED}
    for unit in ALLOWED:
        for path in (PACKAGE / unit).rglob("*.py"):
            graph[unit] |= (_imported_units(path) & set(ALLOWED)) - {unit}
    seen: dict[str, int] = {}

    def visit(u: str, stack: tuple[str, ...]) -> None:
        assert seen.get(u) != 1, f"import cycle: {' -> '.join(stack + (u,))}"
        if seen.get(u) == 2:
            return
        seen[u] = 1
        for d in sorted(graph[u]):
            visit(d, stack + (u,))
        seen[u] = 2

    for u in sorted(graph):
        visit(u, ())


@pytest.mark.parametrize("module", ["dkpmv.pose", "dkpmv.geometry.codes", "dkpmv.matching",
                                    "dkpmv.io", "dkpmv.paths"])
def test_numpy_layers_import_without_torch(module):
    """A fresh interpreter with torch (and hydra) made unimportable still imports them."""
    code = (
        "import sys\n"
        "sys.modules['torch'] = None\n"
        "sys.modules['hydra'] = None\n"
        f"import {module}\n"
        "assert 'torch' not in {m for m, v in sys.modules.items() if v is not None}\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PACKAGE.parent)


@pytest.mark.parametrize("leaf", sorted(LEAVES))
def test_leaves_import_no_other_dkpmv_module(leaf):
    assert _imported_units(PACKAGE / f"{leaf}.py") <= {leaf}

