"""The keypoint-quality ladder (issue 8): the same ROBI-protocol evaluation from exact
ground-truth keypoints down to trained networks, in one table.

A *rung* (``configs/ladder.yaml`` ``rung_specs``, schema :class:`RungSpec`) is a keypoint
source given as ``configs/eval_robi.yaml`` overrides: ``oracle_clean`` (the oracle with
σ 1 px), ``oracle_degraded`` (σ 3 px, 20 % outliers, 10 % dropout, 2°/2 mm per view),
``trained_tiny`` / ``trained_full`` (the newest ``best.pt`` under
``<checkpoints_dir>/<object>/`` whose architecture is ``configs/model/<model>.yaml``'s;
else the shipped weights of that architecture; without either the row says "no checkpoint"
— nothing is trained here).

Every (rung, sensor, views) cell is evaluated per object with
:func:`dkpmv.eval.runner.evaluate` on configs composed like the ablation runner's
(:func:`dkpmv.configs.compose_config`), detector=gt, every solver on the same tracks, into
``<out>/runs/<rung>/<sensor>_<V>views/<object>/`` (skipped when that folder already holds
the tables of the same overrides). The cells are ``rungs x sensors x views`` plus
``extra_rows`` (by default one RealSense row). After every cell ``<out>/ladder.{md,json,csv}``
is rewritten atomically: per object and ALL (mean over objects, as the paper's tables), ADD /
(5 mm, 10°) / (2 mm, 3°) recall %, matching precision / recall %, estimates per valid GT and
seconds per scene by stage (det+kp, match, solver); markdown shows the main solver per
object and every solver's ALL row, the JSON and CSV hold every (object, solver).
"""

from __future__ import annotations

import csv
import functools
import io
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from dkpmv.configs import compose_config, plain_container
from dkpmv.eval.tables import ALL_ROW, nan_to_none, write_table_files
from dkpmv.io import atomic_write_json
from dkpmv.paths import PathsConfig

log = logging.getLogger(__name__)

__all__ = [
    "RungSpec",
    "LadderRowConfig",
    "LadderConfig",
    "LadderCell",
    "LadderEntry",
    "LadderResult",
    "METRICS",
    "plan_cells",
    "checkpoint_model_kind",
    "model_config_kind",
    "find_model_checkpoint",
    "cell_overrides",
    "summarize_entries",
    "write_ladder",
    "run_ladder",
    "register_configs",
]

#: Columns of the ladder (keys of the evaluation tables) and their headers.
METRICS = {
    "add": "ADD", "rt_5_10": "(5mm,10°)", "rt_2_3": "(2mm,3°)", "match_p": "match P",
    "match_r": "match R", "est_per_gt": "est/GT", "dup_per_gt": "dup/GT",
    "s_net": "s det+kp", "s_match": "s match",
    "s_solver": "s solver",
}
_DECIMALS = {"est_per_gt": 2, "dup_per_gt": 2, "s_net": 2, "s_match": 3, "s_solver": 2}
#: Architecture fields that tell the shipped model configs apart.
_ARCH_KEYS = ("crop_size", "stem_width", "widths", "blocks", "decoder_widths", "node_dim")


# ------------------------------------------------------------------------------ schema
@dataclass
class RungSpec:
    """One rung of the ladder.

    Attributes:
        label: row label (e.g. ``oracle clean (1 px)``).
        eval: ``configs/eval_robi.yaml`` overrides selecting its keypoint source.
        model: None (no checkpoint needed: the oracle) or ``tiny`` / ``full``: the rung
            evaluates the newest checkpoint of that ``configs/model`` architecture.
    """

    label: str = ""
    eval: list[str] = field(default_factory=list)
    model: str | None = None


@dataclass
class LadderRowConfig:
    """An extra (rung, views, sensor) cell besides ``rungs x sensors x views``."""

    rung: str = ""
    views: int = 4
    sensor: str = "realsense"


@dataclass
class LadderConfig:
    """Schema of ``configs/ladder.yaml``.

    Attributes:
        objects: short object names, None = every object.
        rungs: the rungs evaluated, in table order (keys of ``rung_specs``).
        views: view counts; sensors: sensors of the full grid.
        extra_rows: further cells (kept when their rung and views are selected).
        rung_specs: rung name -> :class:`RungSpec`.
        solvers: solver names of every evaluation (None = eval_robi.yaml's list); the
            first is the main solver of the markdown's per-object table.
        checkpoints_dir: where the trained rungs look for ``<object>/**/best.pt``.
        workers: evaluation worker processes.
        extra_eval: overrides added to every evaluation (data roots, device ...).
        out_dir: the ladder's folder (stable, so a rerun skips finished cells).
        reevaluate: evaluate again even where a cell's tables exist.
        paths: the ``configs/paths`` node (``checkpoints_dir`` and ``out_dir`` default
            under ``paths.outputs_root``).
    """

    objects: list[str] | None = None
    rungs: list[str] = field(default_factory=lambda: [
        "oracle_clean", "oracle_degraded", "trained_tiny", "trained_full"])
    views: list[int] = field(default_factory=lambda: [4, 8])
    sensors: list[str] = field(default_factory=lambda: ["ensenso"])
    extra_rows: list[LadderRowConfig] = field(default_factory=list)
    rung_specs: dict[str, RungSpec] = field(default_factory=dict)
    solvers: list[str] | None = None
    checkpoints_dir: str = "${paths.outputs_root}/train"
    workers: int = 1
    extra_eval: list[str] = field(default_factory=list)
    out_dir: str = "${paths.outputs_root}/ladder"
    reevaluate: bool = False
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register ``ladder_schema`` and the schemas the composed evaluations need
    (``eval_robi``'s and the model groups')."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.eval.config import register_configs as register_eval
    from dkpmv.models import register_model_schema

    ConfigStore.instance().store(name="ladder_schema", node=LadderConfig)
    register_eval()
    register_model_schema()


def _compose_eval(overrides: Sequence[str]):
    """``configs/eval_robi.yaml`` composed with ``overrides`` (schemas registered)."""
    register_configs()
    return compose_config("eval_robi", overrides)


# ------------------------------------------------------------------------------- cells
@dataclass(frozen=True)
class LadderCell:
    """One (rung, sensor, views) setting of the ladder."""

    rung: str
    sensor: str
    views: int

    @property
    def key(self) -> str:
        """Folder ``<rung>/<sensor>_<V>views``."""
        return f"{self.rung}/{self.sensor}_{self.views}views"


def plan_cells(cfg: Any) -> list[LadderCell]:
    """``rungs x sensors x views`` then the selected ``extra_rows``, without duplicates;
    unknown rungs raise ``ValueError`` naming them."""
    c = plain_container(cfg)
    specs = c.get("rung_specs") or {}
    rungs = list(c.get("rungs") or [])
    unknown = [r for r in rungs if r not in specs]
    unknown += [e["rung"] for e in c.get("extra_rows") or [] if e["rung"] not in specs]
    if unknown:
        raise ValueError(f"rungs: {sorted(set(unknown))} not in rung_specs "
                         f"{sorted(specs)}")
    views = [int(v) for v in c.get("views") or []]
    cells = [LadderCell(r, s, v) for r in rungs for s in c.get("sensors") or [] for v in views]
    cells += [LadderCell(e["rung"], e["sensor"], int(e["views"]))
              for e in c.get("extra_rows") or [] if e["rung"] in rungs and int(e["views"]) in views]
    if not cells:
        raise ValueError("rungs/views/sensors: the selection gives no cell to evaluate")
    return list(dict.fromkeys(cells))


# -------------------------------------------------------------------------- checkpoints
@functools.cache
def _model_arch(kind: str) -> dict:
    from hydra.errors import MissingConfigException

    from dkpmv.models.config import load_model_config

    try:
        arch = asdict(load_model_config(kind))
    except MissingConfigException as err:
        raise ValueError(f"rung_specs.*.model: no configs/model/{kind}.yaml") from err
    return {k: arch.get(k) for k in _ARCH_KEYS}


def checkpoint_model_kind(path: str | Path, kinds: Sequence[str] = ("tiny", "full")
                          ) -> str | None:
    """Which ``configs/model/<kind>.yaml`` architecture a checkpoint has (None: another);
    each file is read once per (path, modification time)."""
    p = Path(path)
    return _model_kind(str(p.resolve()), p.stat().st_mtime_ns, tuple(kinds))


@functools.lru_cache(maxsize=256)
def _model_kind(path: str, mtime_ns: int, kinds: tuple[str, ...]) -> str | None:
    from dkpmv.models import load_checkpoint

    return model_config_kind(dict(load_checkpoint(path)["model_config"]), kinds)


def model_config_kind(model_config: dict, kinds: Sequence[str] = ("tiny", "full")
                      ) -> str | None:
    """Which ``configs/model/<kind>.yaml`` architecture a model config dict has."""
    for kind in kinds:
        arch = _model_arch(kind)
        if all(model_config.get(k) == v for k, v in arch.items() if v is not None):
            return kind
    return None


def find_model_checkpoint(object_name: str, kind: str, checkpoints_dir: str | Path
                          ) -> Path | None:
    """The newest ``<checkpoints_dir>/<object>/**/best.pt`` of architecture ``kind``, else
    the object's shipped weights (``weights/<object>.pt``) when they have that architecture."""
    from dkpmv.models.zoo import pretrained_checkpoint, read_manifest

    root = Path(checkpoints_dir) / object_name
    found = (sorted(root.rglob("best.pt"), key=lambda p: p.stat().st_mtime, reverse=True)
             if root.is_dir() else [])
    trained = next((p for p in found if checkpoint_model_kind(p, (kind,)) == kind), None)
    if trained is not None:
        return trained
    entry = read_manifest().get(object_name)
    return pretrained_checkpoint(object_name) if entry and entry.model == kind else None


# ---------------------------------------------------------------------------- entries
@dataclass
class LadderEntry:
    """One (cell, object or ALL, solver) result.

    Fields: rung, label, sensor, views, object (``ALL`` = mean over objects), solver;
    metrics: :data:`METRICS` key -> value (NaN = none); note: why a row is empty or
    partial ("no checkpoint", ...); eval_dir: the evaluation's folder ("" for ALL).
    """

    rung: str
    label: str
    sensor: str
    views: int
    object: str
    solver: str
    metrics: dict[str, float]
    note: str = ""
    eval_dir: str = ""


@dataclass
class LadderResult:
    """What :func:`run_ladder` produced: the entries (ALL rows included) and the files."""

    entries: list[LadderEntry]
    files: dict[str, Path]
    out_dir: Path


def cell_overrides(cell: LadderCell, spec: dict, object_name: str, cfg: Any,
                   checkpoint: Path | None) -> list[str]:
    """The eval_robi overrides of one (cell, object): detector=gt, workers, extra_eval,
    the rung's own, then object / sensor / views / checkpoint / solvers."""
    c = plain_container(cfg)
    out = ["detector=gt", f"workers={int(c.get('workers', 1))}", *(c.get("extra_eval") or []),
           *(spec.get("eval") or []), f"object={object_name}", f"sensor={cell.sensor}",
           f"views={cell.views}"]
    if checkpoint is not None:
        out.append(f"checkpoint={checkpoint}")
    if c.get("solvers"):
        out.append("solvers=[" + ",".join(c["solvers"]) + "]")
    return out


def _read_cell(eval_dir: Path, object_name: str) -> tuple[dict[str, dict[str, float]], dict]:
    """solver -> metrics of ``object_name`` from ``results_<solver>.json``, and the meta."""
    solvers = json.loads((eval_dir / "solvers.json").read_text())
    out: dict[str, dict[str, float]] = {}
    for s in solvers["rows"]:
        data = json.loads((eval_dir / f"results_{s}.json").read_text())
        row = data["rows"].get(object_name) or {}
        out[s] = {k: (float("nan") if row.get(k) is None else float(row[k])) for k in METRICS}
    return out, solvers["meta"]


def _evaluate_cell(overrides: list[str], eval_dir: Path, reevaluate: bool) -> None:
    from dkpmv.eval.runner import evaluate

    stamp = eval_dir / "ladder_cell.json"
    if (not reevaluate and (eval_dir / "solvers.json").is_file() and stamp.is_file()
            and json.loads(stamp.read_text()) == overrides):
        log.info("%s: already evaluated, skipping", eval_dir)
        return
    evaluate(_compose_eval(overrides), eval_dir)
    atomic_write_json(stamp, overrides, indent=1)


def _nanmean(values) -> float:
    vals = [v for v in values if not math.isnan(v)]
    return sum(vals) / len(vals) if vals else float("nan")


def summarize_entries(entries: Sequence[LadderEntry]) -> list[LadderEntry]:
    """The entries with an ALL entry (mean over objects, NaN skipped) after each
    (cell, solver) group's objects; its note counts the objects that have results."""
    groups: dict[tuple, list[LadderEntry]] = {}
    for e in entries:
        groups.setdefault((e.rung, e.sensor, e.views, e.solver), []).append(e)
    out: list[LadderEntry] = []
    for (rung, sensor, views, solver), es in groups.items():
        out += es
        done = [e for e in es if not all(math.isnan(v) for v in e.metrics.values())]
        notes = sorted({e.note for e in es if e.note})
        note = ("; ".join(notes) if not done else
                (f"{len(done)} of {len(es)} objects" if len(done) < len(es) else ""))
        out.append(LadderEntry(rung, es[0].label, sensor, views, ALL_ROW, solver,
                               {k: _nanmean([e.metrics.get(k, math.nan) for e in done])
                                for k in METRICS},
                               note))
    return out


def _fmt(v: float, key: str) -> str:
    return "—" if v is None or math.isnan(v) else f"{v:.{_DECIMALS.get(key, 1)}f}"


def write_ladder(entries: Sequence[LadderEntry], out_dir: str | Path, meta: dict
                 ) -> dict[str, Path]:
    """``ladder.{md,json,csv}`` in ``out_dir`` (atomic). ``entries`` include the ALL rows
    (:func:`summarize_entries`); ``meta["main_solver"]`` picks the per-object table. A
    cell with no result at all (no checkpoint, no scenes) shows one row with the reason in
    each markdown table; the JSON and CSV keep every entry."""
    out_dir = Path(out_dir)
    cols = list(METRICS)
    main = meta.get("main_solver") or (entries[0].solver if entries else "")
    head = "| " + " | ".join([*(METRICS[c] for c in cols), "note"]) + " |"
    rule = "|" + "|".join(["---:"] * len(cols) + ["---"]) + "|"

    def cells(e: LadderEntry) -> str:
        return " | ".join([*(_fmt(e.metrics.get(c, float("nan")), c) for c in cols), e.note])

    md = [f"**{meta.get('title', 'Ladder')} — solver {main} per object**", "",
          "| Rung | Sensor | Views | Object " + head, "|---|---|---:|---" + rule]
    cell = lambda e: (e.rung, e.sensor, e.views)  # noqa: E731
    # a cell without any result (no checkpoint, no scenes) gets its ALL row only
    empty = {cell(e) for e in entries if e.object == ALL_ROW
             and all(math.isnan(v) for v in e.metrics.values())}
    for e in entries:
        if e.solver == main and (e.object == ALL_ROW or cell(e) not in empty):
            name = f"**{e.object}**" if e.object == ALL_ROW else e.object
            md.append(f"| {e.label} | {e.sensor} | {e.views} | {name} | {cells(e)} |")
    md += ["", f"**{meta.get('title', 'Ladder')} — every solver on the same tracks "
           f"(ALL rows)**", "", "| Rung | Sensor | Views | Solver " + head,
           "|---|---|---:|---" + rule]
    for e in entries:
        if e.object == ALL_ROW and cell(e) not in empty:
            md.append(f"| {e.label} | {e.sensor} | {e.views} | {e.solver} | {cells(e)} |")
        elif e.object == ALL_ROW and e.solver == main:  # one row for an empty cell
            md.append(f"| {e.label} | {e.sensor} | {e.views} | (all) | {cells(e)} |")
    if meta.get("notes"):
        md += [""] + [f"- {n}" for n in meta["notes"]]

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["rung", "label", "sensor", "views", "object", "solver", *cols, "note"])
    for e in entries:
        w.writerow([e.rung, e.label, e.sensor, e.views, e.object, e.solver,
                    *["" if math.isnan(x) else f"{x:.4f}"
                      for x in (e.metrics.get(c, math.nan) for c in cols)],
                    e.note])
    payload = {"title": meta.get("title"), "columns": cols, "labels": dict(METRICS),
               "rows": [{**asdict(e), "metrics": nan_to_none(e.metrics)} for e in entries],
               "meta": meta}
    return write_table_files(out_dir, "ladder", "\n".join(md) + "\n", payload, buf.getvalue(),
                             indent=1)


# ------------------------------------------------------------------------------ running
def run_ladder(cfg: Any, progress: bool = True) -> LadderResult:
    """Evaluate every cell x object of ``cfg`` (``configs/ladder.yaml`` composed) and
    write the ladder tables into ``cfg.out_dir``."""
    from tqdm.auto import tqdm

    from dkpmv.objects import OBJECT_NAMES, get_object

    c = plain_container(cfg)
    cells = plan_cells(c)
    specs = c["rung_specs"]
    if not c.get("solvers"):  # eval_robi.yaml's list, given explicitly to every cell
        c["solvers"] = list(_compose_eval(list(c.get("extra_eval") or [])).solvers)
    objects = [get_object(o).name for o in (c.get("objects") or list(OBJECT_NAMES))]
    out_dir = Path(c.get("out_dir") or "outputs/ladder")
    out_dir.mkdir(parents=True, exist_ok=True)
    entries: list[LadderEntry] = []
    sources: set[str] = set()
    detectors: set[str] = set()
    files: dict[str, Path] = {}
    t0 = time.perf_counter()
    bar = tqdm(total=len(cells) * len(objects), desc="ladder", unit="eval",
               disable=not progress)
    for cell in cells:
        spec = specs[cell.rung]
        label = spec.get("label") or cell.rung
        for o in objects:
            bar.set_postfix_str(f"{cell.key} {o}")
            eval_dir = out_dir / "runs" / cell.key / o
            ckpt, note = None, ""
            if spec.get("model"):
                ckpt = find_model_checkpoint(o, spec["model"], c["checkpoints_dir"])
                if ckpt is None:
                    note = "no checkpoint"
            if not note:
                try:
                    _evaluate_cell(cell_overrides(cell, spec, o, c, ckpt), eval_dir,
                                   bool(c.get("reevaluate")))
                except RuntimeError as err:  # nothing to evaluate (no scenes, ...)
                    if "nothing to evaluate" not in str(err):
                        raise
                    note = str(err).split(": ", 1)[-1].split(" (")[0]
            if note:
                entries += [LadderEntry(cell.rung, label, cell.sensor, cell.views, o, s,
                                        {k: float("nan") for k in METRICS}, note)
                            for s in c["solvers"]]
            else:
                per_solver, cell_meta = _read_cell(eval_dir, o)
                sources.add(str(cell_meta.get("data_source")))
                detectors.add(str(cell_meta.get("detector")))
                entries += [LadderEntry(cell.rung, label, cell.sensor, cell.views, o, s, m,
                                        "", str(eval_dir)) for s, m in per_solver.items()]
            bar.update()
        summary = summarize_entries(entries)
        meta = {
            "title": f"Ladder — ROBI protocol, {'/'.join(sorted(sources)) or '?'} test set, "
                     f"detector={'/'.join(sorted(detectors)) or 'gt'}",
            "main_solver": c["solvers"][0],
            "objects": objects, "cells": [asdict(x) for x in cells],
            "rung_specs": specs, "seconds": time.perf_counter() - t0,
            "notes": ["est/GT: estimates per valid ground-truth object (sum over the object's "
                      "scenes; objects below the validity bar that are estimated count "
                      "too); dup/GT: second estimates of one object per valid ground truth; "
                      "seconds are per scene; ALL = mean over objects."],
        }
        files = write_ladder(summary, out_dir, meta)
    bar.close()
    return LadderResult(summarize_entries(entries), files, out_dir)
