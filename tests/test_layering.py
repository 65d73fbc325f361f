"""The package's layering (DESIGN.md §2, README "Layout"), read from the source with ``ast``.

geometry -> pose / matching / objects -> data -> models -> detection -> pipeline -> eval ->
training: a lower layer never imports a higher one, not even inside a function (every
import statement anywhere in a file counts), so there is no import cycle through a
package's ``__init__`` and ``dkpmv.pose`` stays usable with only NumPy/SciPy installed.
The metric modules of ``dkpmv.eval`` sit below detection and training (the detector's
training scores AP with them), so they are checked as units of their own.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "dkpmv"

# Leaves every layer may use: ``dkpmv.io`` (atomic writes, standard library only),
# ``dkpmv.paths`` (the paths group's schema, omegaconf only) and ``dkpmv.configs``
# (compose a project config, the one typed-config check; imports only dkpmv.io).
LEAVES = {"io", "paths", "configs"}
#: What a leaf may import besides itself.
LEAF_IMPORTS = {"io": set(), "paths": set(), "configs": {"io"}}
#: The metric modules of dkpmv.eval (NumPy; no detector, pipeline or file layout).
EVAL_METRICS = {f"eval.{m}" for m in ("detection_metrics", "keypoint_error",
                                      "matching_metrics", "metrics", "protocol", "tables")}
_BELOW_PIPELINE = {"geometry", "pose", "matching", "objects", "data", "models", "detection"}
# Unit -> the dkpmv units it may import (besides itself). A unit is a subpackage, a
# top-level module, or ``eval.<module>``.
ALLOWED = {
    "geometry": set(),
    "pose": {"geometry", "configs", "io"},
    "matching": {"geometry", "pose"},
    "objects": {"geometry"} | LEAVES,
    "data": {"geometry", "objects"} | LEAVES,
    "models": {"geometry", "objects", "data"} | LEAVES,
    **{m: {"geometry", "pose", "matching", "objects", "data"} | LEAVES | EVAL_METRICS
       for m in EVAL_METRICS},
    "detection": {"geometry", "objects", "data", "models"} | LEAVES,
    "pipeline": _BELOW_PIPELINE | LEAVES,
    "eval": _BELOW_PIPELINE | {"pipeline", "build", "oracle", "schemas"} | LEAVES
    | EVAL_METRICS,
    "training": _BELOW_PIPELINE | {"pipeline", "build", "oracle", "schemas", "eval",
                                   "visualize"} | LEAVES | EVAL_METRICS,
}


def _unit_files(unit: str) -> list[Path]:
    """The source files of a unit (``eval`` without its metric modules: they are units)."""
    path = PACKAGE / unit.replace(".", "/")
    if path.is_dir():
        files = sorted(path.rglob("*.py"))
        return [f for f in files if _unit_of(f) == unit]
    return [path.with_suffix(".py")]


def _unit_of(path: Path) -> str:
    """The unit a source file belongs to (``eval.metrics`` for dkpmv/eval/metrics.py)."""
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    dotted = ".".join(parts[:2])
    return dotted if dotted in EVAL_METRICS else parts[0]


def _imported_units(path: Path) -> set[str]:
    """The dkpmv units ``path`` imports, anywhere in it (function bodies included)."""
    units = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
            if node.module == "dkpmv.eval":  # from dkpmv.eval import metrics
                names += [f"dkpmv.eval.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "dkpmv" and len(parts) > 1:
                dotted = ".".join(parts[1:3])
                units.add(dotted if dotted in EVAL_METRICS else parts[1])
    return units


@pytest.mark.parametrize("unit", sorted(ALLOWED))
def test_subpackage_imports_only_lower_layers(unit):
    bad = {}
    for path in _unit_files(unit):
        extra = _imported_units(path) - ALLOWED[unit] - {unit}
        if extra:
            bad[str(path.relative_to(PACKAGE.parent))] = sorted(extra)
    assert not bad, f"dkpmv.{unit} may import only {sorted(ALLOWED[unit])}; found {bad}"


def test_lower_layers_have_no_cycle():
    graph = {u: set() for u in ALLOWED}
    for unit in ALLOWED:
        for path in _unit_files(unit):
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
                                    "dkpmv.io", "dkpmv.paths", "dkpmv.configs"])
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
    assert _imported_units(PACKAGE / f"{leaf}.py") <= {leaf} | LEAF_IMPORTS[leaf]

