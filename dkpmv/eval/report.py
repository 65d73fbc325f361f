"""The evaluation report: per-solver tables, the solver comparison, TensorBoard.

:func:`build_tables` turns the per-scene records of :mod:`dkpmv.eval.runner` into the
objects x metrics table of every solver (the paper's Table I/II shape) and the solvers x
metrics comparison (Table V shape); :func:`write_report` writes them with the per-scene
records and the config; :func:`summarize` is the markdown a run prints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dkpmv.build import is_pretrained_path
from dkpmv.eval.keypoint_error import keypoint_error_summary
from dkpmv.eval.protocol import DEFAULT_CRITERIA, RecallAccumulator, SceneResult
from dkpmv.eval.tables import ResultTable, table_from_accumulator
from dkpmv.io import atomic_write_json

__all__ = ["SceneRecord", "EvalReport", "TABLE_DECIMALS", "build_tables", "write_tensorboard",
           "write_report", "summarize"]


@dataclass
class SceneRecord:
    """What one scene contributed.

    Fields:
        object_name, scene_dir, view_stems: which scene and views.
        results: solver -> :class:`SceneResult` (per-criterion correct counts, matches).
        poses: solver -> (E, 4, 4) estimated T_world_obj; scores: solver -> (E,).
        timings_ms: {"detection", "keypoints", "matching", "completion"} plus
            "solver/<name>", ms.
        matching: matching precision/recall against the detector's ground-truth ids
            (None when the detector gives none).
        n_detections: per view, the detector's boxes.
        n_completed: per view, the boxes ``pipeline.complete_views`` added to tracks.
        detection: the scene's :class:`dkpmv.eval.detection_metrics.DetectionAccumulator`
            (None without ground truth).
        keypoint_errors: (E,) symmetry-aware image errors (px) of the keypoints of the
            detections with a ground-truth instance (:mod:`dkpmv.eval.keypoint_error`;
            None when the detector gives no ids). Not written to ``scenes.json``.
    """

    object_name: str
    scene_dir: str
    view_stems: list[str]
    results: dict[str, SceneResult]
    poses: dict[str, np.ndarray]
    scores: dict[str, np.ndarray]
    timings_ms: dict[str, float]
    matching: dict[str, float] | None
    n_detections: list[int]
    keypoint_errors: np.ndarray | None = None
    detection: Any = None
    n_completed: list[int] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "object": self.object_name,
            "scene": self.scene_dir,
            "views": self.view_stems,
            "n_detections": self.n_detections,
            "n_completed": self.n_completed,
            "timings_ms": self.timings_ms,
            "matching": self.matching,
            "keypoint_error_px": (None if self.keypoint_errors is None
                                  else keypoint_error_summary(self.keypoint_errors)),
            "detection": (None if self.detection is None
                          else self.detection.summary().scalars()),
            "solvers": {
                s: {
                    "n_gt": r.n_gt,
                    "n_valid": r.n_valid,
                    "n_estimates": r.n_estimates,
                    "n_duplicates": r.n_duplicates,
                    "correct": r.correct,
                    "T_world_obj": self.poses[s].tolist(),
                    "scores": self.scores[s].tolist(),
                }
                for s, r in self.results.items()
            },
        }



@dataclass
class EvalReport:
    """All tables of a run and where they were written.

    Fields:
        tables: solver -> objects x metrics :class:`ResultTable` (recall %).
        solver_table: solvers x metrics (ALL row of each), the Table V shape.
        records: per-scene :class:`SceneRecord`.
        out_dir: where the files are. data_source: "robi" or "synthetic".
    """

    tables: dict[str, ResultTable]
    solver_table: ResultTable
    records: list[SceneRecord] = field(default_factory=list)
    out_dir: Path | None = None
    data_source: str = ""



def _mean(values) -> float:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def _detection_columns(records) -> dict[str, float]:
    """Pooled detection AP50 / recall (%) and detection ms per view of an object's scenes."""
    accs = [r.detection for r in records if r.detection is not None]
    nan = float("nan")
    if not accs:
        return {"det_ap50": nan, "det_recall": nan, "ms_det_view": nan}
    from dkpmv.eval.detection_metrics import DetectionAccumulator

    pooled = DetectionAccumulator(visibility_threshold=accs[0].visibility_threshold)
    for a in accs:
        pooled.merge(a)
    summary = pooled.summary()
    return {"det_ap50": 100.0 * summary.ap50, "det_recall": 100.0 * summary.recall,
            "ms_det_view": _mean(r.timings_ms["detection"] / max(len(r.view_stems), 1)
                                 for r in records)}


def _pooled_median(arrays) -> float:
    """Median of the concatenated arrays (None entries skipped; NaN when none)."""
    parts = [np.asarray(a) for a in arrays if a is not None and len(a)]
    return float(np.median(np.concatenate(parts))) if parts else float("nan")


#: Digits of the non-percent columns of the evaluation tables.
TABLE_DECIMALS = {"est_per_gt": 2, "dup_per_gt": 2, "kp_err": 2, "ms_det_view": 1,
                  "s_net": 2, "s_match": 3, "s_solver": 2}


def build_tables(records: Sequence[SceneRecord], solvers: Sequence[str], objects: Sequence[str],
                 meta: dict) -> tuple[dict[str, ResultTable], ResultTable]:
    """Per-solver objects x metrics tables and the solvers x metrics comparison.

    Columns: the recalls (%), matching precision / recall (%, mean over scenes), ``est/GT``
    (estimates per valid ground truth: sum of estimates / sum of valid GTs over the
    object's scenes; above 1 also where objects below the validity bar are estimated),
    ``dup/GT`` (second estimates of one object per valid GT; 0 = one estimate per object)
    and seconds per scene by stage.
    """
    tables: dict[str, ResultTable] = {}
    comparison_rows: dict[str, dict[str, float]] = {}
    for s in solvers:
        acc = RecallAccumulator(DEFAULT_CRITERIA)
        for r in records:
            acc.add(r.object_name, r.results[s])
        extra: dict[str, dict[str, float]] = {}
        for o in objects:
            rs = [r for r in records if r.object_name == o]
            n_valid = sum(r.results[s].n_valid for r in rs)
            extra[o] = {
                "match_p": 100.0 * _mean(r.matching["precision"] for r in rs if r.matching),
                "match_r": 100.0 * _mean(r.matching["recall"] for r in rs if r.matching),
                "est_per_gt": (sum(r.results[s].n_estimates for r in rs) / n_valid
                               if n_valid else float("nan")),
                "dup_per_gt": (sum(r.results[s].n_duplicates for r in rs) / n_valid
                               if n_valid else float("nan")),
                "kp_err": _pooled_median(r.keypoint_errors for r in rs),
                **_detection_columns(rs),
                "s_net": _mean((r.timings_ms["detection"] + r.timings_ms["keypoints"]
                                + r.timings_ms["completion"]) / 1e3 for r in rs),
                "s_match": _mean(r.timings_ms["matching"] / 1e3 for r in rs),
                "s_solver": _mean(r.timings_ms[f"solver/{s}"] / 1e3 for r in rs),
            }
        table = table_from_accumulator(
            acc, title=f"{meta['title']} — solver {s}", objects=objects, extra=extra,
            extra_labels={"match_p": "match P", "match_r": "match R", "est_per_gt": "est/GT",
                          "dup_per_gt": "dup/GT", "kp_err": "kp err px",
                          "det_ap50": "det AP50", "det_recall": "det R",
                          "ms_det_view": "ms/view det",
                          "s_net": "s/scene det+kp", "s_match": "s/scene match",
                          "s_solver": "s/scene solver"},
            meta={**meta, "solver": s},
            column_decimals=TABLE_DECIMALS,
        )
        tables[s] = table
        comparison_rows[s] = table.all_row()
    first = next(iter(tables.values()))
    solver_table = ResultTable(
        title=f"{meta['title']} — solvers on the same keypoints (ALL row)",
        columns=list(first.columns), rows=comparison_rows, labels=dict(first.labels),
        meta=dict(meta), row_header="Solver", summary_row=False,
        column_decimals=TABLE_DECIMALS,
    )
    return tables, solver_table


def write_tensorboard(out_dir: Path, tables: dict[str, ResultTable], solver_table: ResultTable
                      ) -> None:
    """A TensorBoard summary: the markdown tables as text, ALL-row recalls as scalars."""
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(out_dir / "tb"))
    try:
        writer.add_text("solvers", solver_table.to_markdown())
        for s, t in tables.items():
            writer.add_text(f"results/{s}", t.to_markdown())
            for col, value in t.all_row().items():
                if np.isfinite(value):
                    writer.add_scalar(f"{s}/{col}", value, 0)
    finally:
        writer.close()



def write_report(out: Path, records: Sequence[SceneRecord], solvers: Sequence[str],
                 objects: Sequence[str], meta: dict, config: dict, data_source: str
                 ) -> EvalReport:
    """Write ``results_<solver>.{md,json,csv}``, ``solvers.{md,json,csv}``,
    ``scenes.json`` (per-scene records), ``config.json`` and the TensorBoard summary."""
    tables, solver_table = build_tables(records, solvers, objects, meta)
    for s, t in tables.items():
        t.write(out, stem=f"results_{s}")
    solver_table.write(out, stem="solvers")
    atomic_write_json(out / "scenes.json", [r.to_json() for r in records], indent=1)
    atomic_write_json(out / "config.json", config, indent=1)
    write_tensorboard(out, tables, solver_table)
    return EvalReport(tables=tables, solver_table=solver_table, records=list(records),
                      out_dir=out, data_source=data_source)


def summarize(report: EvalReport) -> str:
    """The markdown printed at the end of a run."""
    first = next(iter(report.tables.values()))
    parts = [first.to_markdown(), "", report.solver_table.to_markdown(), ""]
    checkpoints = {k: v for k, v in first.meta.get("checkpoints", {}).items() if v}
    if checkpoints:
        parts.append("Keypoint weights: " + "; ".join(
            f"{k}: {v}" + (" (shipped)" if is_pretrained_path(v) else "")
            for k, v in checkpoints.items()))
    for name, why in first.meta.get("skipped", {}).items():
        parts.append(f"Not evaluated: {name}: {why}")
    parts.append(f"Tables, per-scene records and TensorBoard summary in {report.out_dir}")
    return "\n".join(parts)
