"""Result tables shaped like the paper's Table I/II: objects x metrics plus an ALL row.

``ALL`` is the mean over objects of each column (as in the paper), not the recall pooled
over instances; objects with no valid instance (NaN) are left out of the mean. Writers are
atomic (temporary file + ``os.replace``) so a crashed run never leaves a half table.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dkpmv.eval.protocol import DEFAULT_CRITERIA, RecallAccumulator
from dkpmv.io import atomic_write_json, atomic_write_text

__all__ = ["ResultTable", "table_from_accumulator", "nan_to_none", "write_table_files", "ALL_ROW"]

ALL_ROW = "ALL"


def _nanmean(values: Sequence[float]) -> float:
    vals = [v for v in values if v is not None and not math.isnan(v)]
    return sum(vals) / len(vals) if vals else float("nan")


@dataclass
class ResultTable:
    """A table of objects (rows) x metrics (columns), values in percent unless stated.

    Fields:
        title: caption (say which detector, sensor and view count it used).
        columns: column keys in order.
        rows: object -> column key -> value (NaN = not available).
        labels: column key -> header text (defaults to the key).
        meta: free-form run description stored in the JSON (detector, views, sensor, ...).
        decimals: digits shown in markdown and CSV.
        column_decimals: per-column overrides of ``decimals`` (ratios, seconds).
        row_header: header of the first column ("Object"; "Solver" for comparisons).
        summary_row: append the ALL row (mean over rows); off when rows are alternatives
            (solvers, variants) rather than objects.
    """

    title: str
    columns: list[str]
    rows: dict[str, dict[str, float]]
    labels: dict[str, str] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    decimals: int = 1
    row_header: str = "Object"
    summary_row: bool = True
    column_decimals: dict[str, int] = field(default_factory=dict)

    def _rows_out(self) -> list[tuple[str, Mapping[str, float]]]:
        rows = list(self.rows.items())
        return rows + [(ALL_ROW, self.all_row())] if self.summary_row else rows

    def all_row(self) -> dict[str, float]:
        """Mean over objects of every column (NaN entries skipped)."""
        return {
            c: _nanmean([r.get(c, float("nan")) for r in self.rows.values()]) for c in self.columns
        }

    def _decimals(self, column: str) -> int:
        return int(self.column_decimals.get(column, self.decimals))

    def _fmt(self, v: float, column: str | None = None) -> str:
        d = self.decimals if column is None else self._decimals(column)
        return "—" if v is None or math.isnan(v) else f"{v:.{d}f}"

    def to_markdown(self) -> str:
        head = [self.row_header] + [self.labels.get(c, c) for c in self.columns]
        lines = [
            f"**{self.title}**",
            "",
            "| " + " | ".join(head) + " |",
            "|" + "|".join(["---"] + ["---:"] * len(self.columns)) + "|",
        ]
        for name, r in self._rows_out():
            cells = [f"**{name}**" if name == ALL_ROW else name]
            cells += [self._fmt(r.get(c, float("nan")), c) for c in self.columns]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict:
        """JSON-ready dict; NaN becomes null."""
        return {
            "title": self.title,
            "columns": list(self.columns),
            "labels": {c: self.labels.get(c, c) for c in self.columns},
            "rows": {k: nan_to_none(v) for k, v in self.rows.items()},
            "all": nan_to_none(self.all_row()) if self.summary_row else None,
            "meta": self.meta,
        }

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow([self.row_header.lower()] + list(self.columns))
        for name, r in self._rows_out():
            vals = [r.get(c, float("nan")) for c in self.columns]
            w.writerow([name] + ["" if math.isnan(v) else f"{v:.{self._decimals(c) + 2}f}"
                                 for c, v in zip(self.columns, vals)])
        return buf.getvalue()

    def write(self, out_dir: str | os.PathLike, stem: str = "results") -> dict[str, Path]:
        """Write ``<stem>.md``, ``<stem>.json`` and ``<stem>.csv`` into ``out_dir`` atomically."""
        return write_table_files(out_dir, stem, self.to_markdown(), self.to_dict(), self.to_csv())


def nan_to_none(d: Mapping[str, float]) -> dict:
    """``d`` with float NaN values replaced by None (JSON null)."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def write_table_files(out_dir: str | os.PathLike, stem: str, markdown: str, payload: Mapping,
                      csv_text: str, *, indent: int = 2) -> dict[str, Path]:
    """The one writer of a results table: ``<stem>.md`` (``markdown``), ``<stem>.json``
    (``payload``, NaN already made null, ``indent``) and ``<stem>.csv`` in ``out_dir``, each
    atomically; returns ``{"markdown", "json", "csv"}`` -> path. Used by
    :meth:`ResultTable.write` and by the ablation and ladder tables, whose rows have more
    keys than one name."""
    out_dir = Path(out_dir)
    return {
        "markdown": atomic_write_text(out_dir / f"{stem}.md", markdown),
        "json": atomic_write_json(out_dir / f"{stem}.json", payload, indent=indent),
        "csv": atomic_write_text(out_dir / f"{stem}.csv", csv_text),
    }


def table_from_accumulator(
    acc: RecallAccumulator,
    title: str,
    objects: Sequence[str] | None = None,
    extra: Mapping[str, Mapping[str, float]] | None = None,
    extra_labels: Mapping[str, str] | None = None,
    meta: Mapping | None = None,
    column_decimals: Mapping[str, int] | None = None,
) -> ResultTable:
    """A :class:`ResultTable` of recalls (%) per object from a :class:`RecallAccumulator`.

    Args:
        acc: accumulated scene results.
        title: caption.
        objects: row order (default: insertion order of ``acc``); objects absent from
            ``acc`` get NaN rows.
        extra: additional columns, object -> key -> value (e.g. matching precision/recall
            in %, seconds per scene); their keys are appended after the criteria.
        extra_labels: headers of the extra columns.
        meta: stored in the JSON.
        column_decimals: digits of particular columns (default 1).
    """
    recalls = acc.recalls()
    names = list(objects) if objects is not None else list(recalls)
    crit_cols = [c.name for c in acc.criteria]
    extra = extra or {}
    extra_cols: list[str] = []
    for per in extra.values():
        extra_cols += [k for k in per if k not in extra_cols]
    rows = {}
    for n in names:
        row = {c: recalls.get(n, {}).get(c, float("nan")) for c in crit_cols}
        row.update({k: float(extra.get(n, {}).get(k, float("nan"))) for k in extra_cols})
        rows[n] = row
    labels = {c.name: c.label or c.name for c in acc.criteria}
    labels.update(extra_labels or {})
    m = dict(meta or {})
    m.setdefault("n_valid", {n: acc.n_valid.get(n, 0) for n in names})
    m.setdefault("n_scenes", {n: acc.n_scenes.get(n, 0) for n in names})
    return ResultTable(
        title=title, columns=crit_cols + extra_cols, rows=rows, labels=labels, meta=m,
        column_decimals=dict(column_decimals or {}),
    )


# Column order of the paper's tables, for callers that build rows by hand.
PAPER_COLUMNS = [c.name for c in DEFAULT_CRITERIA]
