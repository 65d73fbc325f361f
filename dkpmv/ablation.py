"""Ablation runner: the paper's ablation tables, one command each (``scripts/ablation.py``).

An ablation (``configs/ablation/<name>.yaml``, schema :class:`AblationSpec`) is a list of
*variants*; each variant is a list of training overrides (``configs/train.yaml``) and a
list of evaluation overrides (``configs/eval_robi.yaml``), optionally crossed with a grid
of override values (:func:`expand_variants`). For every variant the runner

1. trains a model into a stable folder ``<out>/train/<key>`` (variants with the same
   training overrides share one model; a folder holding ``metrics.json`` is already
   trained and skipped, one holding only ``last.pt`` is resumed) with
   :func:`dkpmv.training.keypoints.train`;
2. evaluates it with :func:`dkpmv.eval.runner.evaluate` into ``<out>/eval/<variant>`` (skipped
   when that folder already holds the tables of the same overrides and checkpoint);
3. collects one row per (variant, solver): the ALL-row recalls of the evaluation and the
   validation keypoint errors from the training run's ``metrics.json``,

and writes ``<out>/results.{md,json,csv}`` (atomically, after every variant, so a killed
run leaves the table of what it finished). A variant whose evaluation uses the ground-truth
keypoint oracle (``keypoints=oracle`` on the runner's command line, or in the variant's
evaluation overrides) is not trained: it needs no checkpoint. Configs are composed with
``hydra.compose``; budget overrides (``budget.max_steps`` / ``budget.max_time_min``) are
appended to every training so the same command runs small on a CPU and in full on a GPU.

Tables: ``ablation=sat`` (Table III), ``ablation=gnn`` (Table IV), ``ablation=solver``
(Table V), ``ablation=views`` (4 vs 8 views).

Length (~550 lines): the schema, the variant expansion, the row table and the resumable
loop are one runner read top to bottom; about a fifth is the schema's documentation.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
import logging
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from dkpmv.configs import compose_config, plain_container
from dkpmv.eval.tables import nan_to_none, write_table_files
from dkpmv.io import atomic_write_json
from dkpmv.paths import PathsConfig

log = logging.getLogger(__name__)

__all__ = [
    "VariantConfig",
    "GridAxis",
    "AblationSpec",
    "BudgetConfig",
    "AblationRunConfig",
    "Variant",
    "AblationRow",
    "AblationResult",
    "expand_variants",
    "train_key",
    "budget_overrides",
    "keypoints_overrides",
    "read_training_metrics",
    "assemble_rows",
    "write_table",
    "run_ablation",
    "register_configs",
]

TARGETS = ("train", "eval")
#: ALL-row columns of the evaluation tables that go into the ablation table.
EVAL_COLUMNS = ("add", "rt_5_10", "rt_2_3", "match_p", "match_r", "est_per_gt")
#: Validation metrics (``metrics.json`` "final") that go into the ablation table.
VAL_COLUMNS = ("err_px_mean", "err_px_median", "sym_err_px_mean", "within_1_cell")
LABELS = {
    "add": "ADD", "rt_5_10": "(5mm,10°)", "rt_2_3": "(2mm,3°)", "match_p": "match P",
    "match_r": "match R", "est_per_gt": "est/GT", "err_px_mean": "val err px",
    "err_px_median": "val med px",
    "sym_err_px_mean": "val sym err px", "within_1_cell": "val ≤1 cell", "step": "steps",
}


# ------------------------------------------------------------------------------ schema
@dataclass
class VariantConfig:
    """One row group of an ablation.

    Attributes:
        name: identifier (folder name of its evaluation; letters, digits, ``_-.=``).
        label: row label in the table (default ``name``).
        train: overrides of ``configs/train.yaml`` (e.g. ``[sat=false]``).
        eval: overrides of ``configs/eval_robi.yaml`` (e.g. ``[views=8]``).
    """

    name: str = ""
    label: str | None = None
    train: list[str] = field(default_factory=list)
    eval: list[str] = field(default_factory=list)


@dataclass
class GridAxis:
    """A sweep crossed with every variant: ``key=value`` for each value.

    Attributes:
        name: short tag in the expanded variant names (``N`` -> ``sat-N64``).
        key: the override key (``data.num_keypoints``).
        values: the values swept.
        target: ``"train"`` or ``"eval"`` (which config the override goes to).
    """

    name: str = ""
    key: str = ""
    values: list[Any] = field(default_factory=list)
    target: str = "train"


@dataclass
class AblationSpec:
    """Schema of ``configs/ablation/<name>.yaml``.

    Attributes:
        name: the ablation's name (output folder ``<out_root>/<name>``).
        title: table caption. paper: the paper's figures for comparison (free text).
        object: short object name trained and evaluated.
        train, eval: overrides common to every variant (before the variant's own).
        variants: the variants (:class:`VariantConfig`).
        grid: sweeps crossed with the variants (:class:`GridAxis`), in order.
        solver_notes: solver name -> what that row is (e.g. which paper variant); written
            as a legend under the table and into its JSON (the solver ablation uses it).
    """

    name: str = ""
    title: str = ""
    paper: str = ""
    object: str = "gear"
    train: list[str] = field(default_factory=list)
    eval: list[str] = field(default_factory=list)
    variants: list[VariantConfig] = field(default_factory=list)
    grid: list[GridAxis] = field(default_factory=list)
    solver_notes: dict[str, str] = field(default_factory=dict)


@dataclass
class BudgetConfig:
    """Training budget appended to every variant's training overrides (None = train.yaml's).

    Attributes:
        max_steps: ``trainer.max_steps`` (the LR schedule's length).
        max_time_min: ``trainer.max_time_min`` (wall-clock budget per training invocation).
        batch_size: ``trainer.batch_size``.
    """

    max_steps: int | None = None
    max_time_min: float | None = None
    batch_size: int | None = None


@dataclass
class AblationRunConfig:
    """Schema of ``configs/ablations.yaml`` (the runner; ``ablation`` is the group node).

    Attributes:
        ablation: the ``configs/ablation`` node (:class:`AblationSpec`).
        budget: :class:`BudgetConfig`.
        out_root: outputs go to ``<out_root>/<ablation.name>``.
        extra_train, extra_eval: overrides added to every training / evaluation (data
            roots, ``trainer.device``, ``workers`` ...), after the ablation's common ones.
        keypoints: None, or a ``configs/keypoints`` node (``keypoints=oracle
            keypoints.sigma_px=3``) given to every evaluation (after ``extra_eval``); with
            the oracle no variant is trained.
        retrain: train again even where a finished run exists (into the same folder).
        reevaluate: evaluate again even where the tables exist.
        dry_run: only print the expanded variants and where they would go.
        paths: the ``configs/paths`` node (``out_root`` defaults under
            ``paths.outputs_root``).
    """

    ablation: Any = None
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    out_root: str = "${paths.outputs_root}/ablation"
    extra_train: list[str] = field(default_factory=list)
    extra_eval: list[str] = field(default_factory=list)
    keypoints: Any = None
    retrain: bool = False
    reevaluate: bool = False
    dry_run: bool = False
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register the runner schema (``ablations_schema``) and ``ablation/schema``, plus the
    train/eval/model/keypoints schemas the composed configs need."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.eval.config import register_configs as register_eval
    from dkpmv.models import register_model_schema
    from dkpmv.training.config import register_configs as register_train

    cs = ConfigStore.instance()
    cs.store(name="ablations_schema", node=AblationRunConfig)
    cs.store(group="ablation", name="schema", node=AblationSpec)
    register_train()
    register_eval()
    register_model_schema()


# --------------------------------------------------------------------------- variants
@dataclass(frozen=True)
class Variant:
    """An expanded variant: its full override lists (common ones first).

    Fields: name, label; train / eval: overrides in order; train_key: its training folder.
    """

    name: str
    label: str
    train: tuple[str, ...]
    eval: tuple[str, ...]
    train_key: str


_NAME_OK = re.compile(r"^[A-Za-z0-9_.=\-]+$")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.\-]+", "-", text).strip("-")


def train_key(overrides: Sequence[str], distinct: Sequence[str]) -> str:
    """Folder name of a training: readable ``distinct`` overrides + a hash of all of them.

    Two variants share a folder exactly when their full training override lists are equal.
    """
    digest = hashlib.sha1(json.dumps(list(overrides)).encode()).hexdigest()[:8]
    readable = _slug("_".join(distinct))[:60] or "base"
    return f"{readable}-{digest}"


def _format_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_format_value(x) for x in v) + "]"
    return str(v)


def expand_variants(spec: Any, extra_train: Sequence[str] = (), extra_eval: Sequence[str] = (),
                    budget: Sequence[str] = ()) -> list[Variant]:
    """Variants x grid, with full override lists.

    Training overrides: ``object=<spec.object>``, ``spec.train``, ``extra_train``, the
    variant's, the grid's, then ``budget``. Evaluation: ``object=<spec.object>``,
    ``spec.eval``, ``extra_eval``, the variant's, the grid's. Names: ``<variant>`` or
    ``<variant>-<axis name><value>...`` with a grid.
    """
    spec_d = plain_container(spec)
    variants = spec_d.get("variants") or []
    if not variants:
        raise ValueError(f"ablation {spec_d.get('name')!r}: variants: expected at least one")
    axes = spec_d.get("grid") or []
    for a in axes:
        if a.get("target", "train") not in TARGETS:
            raise ValueError(f"grid axis {a.get('name')!r}: target: expected one of {TARGETS}, "
                             f"got {a.get('target')!r}")
        if not a.get("key") or not a.get("values"):
            raise ValueError(f"grid axis {a.get('name')!r}: expected a key and >= 1 values")
    obj = str(spec_d.get("object") or "")
    if not obj:
        raise ValueError("ablation.object: expected a short object name (e.g. gear)")
    base_train = [f"object={obj}", *spec_d.get("train", []), *extra_train]
    base_eval = [f"object={obj}", *spec_d.get("eval", []), *extra_eval]
    out: list[Variant] = []
    combos = list(itertools.product(*[a["values"] for a in axes])) if axes else [()]
    for v in variants:
        name = str(v.get("name") or "")
        if not _NAME_OK.match(name):
            raise ValueError(f"variants: name {name!r}: expected letters, digits and _-.= only")
        for combo in combos:
            grid_train = [f"{a['key']}={_format_value(x)}" for a, x in zip(axes, combo)
                          if a.get("target", "train") == "train"]
            grid_eval = [f"{a['key']}={_format_value(x)}" for a, x in zip(axes, combo)
                         if a.get("target", "train") == "eval"]
            tag = "-".join(f"{a.get('name') or a['key']}{_format_value(x)}"
                           for a, x in zip(axes, combo))
            vname = f"{name}-{_slug(tag)}" if tag else name
            label = str(v.get("label") or name) + (f" {tag}" if tag else "")
            own_train = [*v.get("train", []), *grid_train]
            train = (*base_train, *own_train, *budget)
            out.append(Variant(
                name=vname, label=label, train=tuple(train),
                eval=(*base_eval, *v.get("eval", []), *grid_eval),
                train_key=train_key(train, own_train)))
    names = [v.name for v in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"variants: duplicate names after expansion: {dup}")
    return out


def budget_overrides(budget: Any) -> list[str]:
    """``trainer.*`` overrides of the non-null :class:`BudgetConfig` fields."""
    b = plain_container(budget) or {}
    keys = {"max_steps": "trainer.max_steps", "max_time_min": "trainer.max_time_min",
            "batch_size": "trainer.batch_size"}
    return [f"{keys[k]}={b[k]}" for k in keys if b.get(k) is not None]


def keypoints_overrides(node: Any) -> list[str]:
    """Evaluation overrides selecting a ``configs/keypoints`` node: ``keypoints=<name>``
    then ``keypoints.<key>=<value>`` for its other keys (none for a None node)."""
    d = plain_container(node)
    if not d:
        return []
    name = str(d.get("name") or "")
    if not name:
        raise ValueError(f"keypoints: expected a configs/keypoints node with a name, got {d!r}")
    return [f"keypoints={name}"] + [f"keypoints.{k}={_format_value(v)}"
                                    for k, v in d.items() if k != "name"]


def _uses_oracle(v: Variant) -> bool:
    """Whether the variant's evaluation uses the keypoint oracle (then it is not trained)."""
    from dkpmv.build import is_oracle

    return is_oracle(_compose("eval_robi", v.eval).get("keypoints"))


# -------------------------------------------------------------------------------- rows
@dataclass
class AblationRow:
    """One table row: a (variant, solver) pair.

    Fields: variant, label, solver; metrics: column -> value (recalls in %, errors in px,
    NaN = not available); train_dir / eval_dir: where the run and the tables are.
    """

    variant: str
    label: str
    solver: str
    metrics: dict[str, float]
    train_dir: str
    eval_dir: str


@dataclass
class AblationResult:
    """What :func:`run_ablation` produced: rows, the table files, and the variants."""

    rows: list[AblationRow]
    files: dict[str, Path]
    variants: list[Variant]
    out_dir: Path


def read_training_metrics(run_dir: str | Path) -> dict[str, float]:
    """Validation metrics of a finished training (``metrics.json``; NaN where absent)."""
    path = Path(run_dir) / "metrics.json"
    out = {k: float("nan") for k in (*VAL_COLUMNS, "step")}
    if not path.is_file():
        return out
    data = json.loads(path.read_text())
    final = data.get("final") or {}
    for k in VAL_COLUMNS:
        v = final.get(k)
        out[k] = float(v) if isinstance(v, (int, float)) else float("nan")
    out["step"] = float(data.get("step", float("nan")))
    return out


def _read_solver_rows(eval_dir: Path) -> dict[str, dict[str, float]]:
    data = json.loads((eval_dir / "solvers.json").read_text())
    return {s: {k: (float("nan") if v is None else float(v)) for k, v in row.items()}
            for s, row in data["rows"].items()}


def assemble_rows(variants: Sequence[Variant], out_dir: str | Path) -> list[AblationRow]:
    """Rows of every variant whose evaluation exists under ``<out_dir>/eval/<variant>``."""
    out_dir = Path(out_dir)
    rows: list[AblationRow] = []
    for v in variants:
        eval_dir = out_dir / "eval" / v.name
        train_dir = out_dir / "train" / v.train_key
        if not (eval_dir / "solvers.json").is_file():
            continue
        val = read_training_metrics(train_dir)
        for solver, recalls in _read_solver_rows(eval_dir).items():
            metrics = {k: recalls.get(k, float("nan")) for k in EVAL_COLUMNS}
            metrics.update(val)
            rows.append(AblationRow(v.name, v.label, solver, metrics, str(train_dir),
                                    str(eval_dir)))
    return rows


def _fmt(v: float, decimals: int) -> str:
    return "—" if v is None or math.isnan(v) else f"{v:.{decimals}f}"


def write_table(rows: Sequence[AblationRow], out_dir: str | Path, title: str, meta: Mapping
                ) -> dict[str, Path]:
    """``results.{md,json,csv}`` in ``out_dir`` (atomic): variant x solver rows x metrics."""
    out_dir = Path(out_dir)
    cols = [*EVAL_COLUMNS, *VAL_COLUMNS, "step"]
    head = ["Variant", "Solver", *[LABELS[c] for c in cols]]
    md = [f"**{title}**", "", "| " + " | ".join(head) + " |",
          "|" + "|".join(["---", "---"] + ["---:"] * len(cols)) + "|"]
    for r in rows:
        cells = [r.label, r.solver]
        cells += [_fmt(r.metrics.get(c, float("nan")), 0 if c == "step" else
                       (3 if c == "within_1_cell" else
                        (2 if c in VAL_COLUMNS or c == "est_per_gt" else 1)))
                  for c in cols]
        md.append("| " + " | ".join(cells) + " |")
    notes = meta.get("solver_notes") or {}
    shown = [s for s in dict.fromkeys(r.solver for r in rows) if s in notes]
    if shown:
        md += ["", "Solvers:"] + [f"- `{s}`: {notes[s]}" for s in shown]
    paper = meta.get("paper")
    if paper:
        md += ["", f"Paper: {paper}"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["variant", "label", "solver", *cols])
    for r in rows:
        w.writerow([r.variant, r.label, r.solver,
                    *["" if math.isnan(r.metrics.get(c, float("nan"))) else
                      f"{r.metrics[c]:.4f}" for c in cols]])
    payload = {"title": title, "columns": cols, "labels": {c: LABELS[c] for c in cols},
               "rows": [{**asdict(r), "metrics": nan_to_none(r.metrics)} for r in rows],
               "meta": dict(meta)}
    return write_table_files(out_dir, "results", "\n".join(md) + "\n", payload, buf.getvalue())


# ------------------------------------------------------------------------------ running
def _compose(config_name: str, overrides: Sequence[str]):
    """:func:`dkpmv.configs.compose_config` with this runner's schemas registered."""
    register_configs()
    return compose_config(config_name, overrides)


def _train_variant(v: Variant, train_dir: Path, retrain: bool) -> None:
    from dkpmv.training.keypoints import train

    finished = (train_dir / "metrics.json").is_file()
    if finished and not retrain:
        log.info("%s: already trained in %s, skipping", v.name, train_dir)
        return
    resume = (train_dir / "last.pt").is_file() and not retrain
    overrides = [*v.train, f"run_dir={train_dir}", f"resume={'true' if resume else 'false'}"]
    cfg = _compose("train", overrides)
    train_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_json(train_dir / "overrides.json", list(v.train), indent=1)
    log.info("%s: training in %s%s", v.name, train_dir, " (resumed)" if resume else "")
    if retrain and finished:
        (train_dir / "metrics.json").unlink()
    train(cfg, run_dir=train_dir)


def _evaluate_variant(v: Variant, train_dir: Path | None, eval_dir: Path, reevaluate: bool
                      ) -> None:
    """Evaluate a variant with its training's checkpoint (``train_dir`` None: the oracle)."""
    from dkpmv.eval.runner import evaluate

    overrides = list(v.eval) if train_dir is None else [*v.eval, f"checkpoint={train_dir}"]
    stamp = eval_dir / "ablation_variant.json"
    record = {"eval": overrides, "train_dir": None if train_dir is None else str(train_dir),
              "checkpoint_mtime": None if train_dir is None else _checkpoint_mtime(train_dir)}
    if (not reevaluate and (eval_dir / "solvers.json").is_file() and stamp.is_file()
            and json.loads(stamp.read_text()) == record):
        log.info("%s: already evaluated in %s, skipping", v.name, eval_dir)
        return
    cfg = _compose("eval_robi", overrides)
    evaluate(cfg, eval_dir)
    atomic_write_json(stamp, record, indent=1)


def _checkpoint_mtime(train_dir: Path) -> float | None:
    for name in ("best.pt", "last.pt"):
        if (train_dir / name).is_file():
            return (train_dir / name).stat().st_mtime
    return None


def run_ablation(cfg: Any, progress: bool = True) -> AblationResult:
    """Run (or resume) the ablation of ``cfg`` (``configs/ablations.yaml`` composed)."""
    from tqdm.auto import tqdm

    spec = plain_container(cfg.ablation)
    if not spec or not spec.get("name"):
        raise ValueError("ablation: expected an ablation config (ablation=sat|gnn|solver|views)")
    out_dir = Path(str(cfg.out_root)) / spec["name"]
    variants = expand_variants(spec, list(cfg.get("extra_train") or []),
                               [*(cfg.get("extra_eval") or []),
                                *keypoints_overrides(cfg.get("keypoints"))],
                               budget_overrides(cfg.budget))
    oracle = {v.name: _uses_oracle(v) for v in variants}
    title = spec.get("title") or spec["name"]
    if cfg.get("keypoints") is not None:
        from dkpmv.build import keypoints_label

        title += f" — keypoints={keypoints_label(plain_container(cfg.keypoints))}"
    meta = {"ablation": spec["name"], "object": spec.get("object"), "paper": spec.get("paper"),
            "solver_notes": dict(spec.get("solver_notes") or {}),
            "keypoints": plain_container(cfg.get("keypoints")),
            "budget": plain_container(cfg.budget),
            "variants": [{"name": v.name, "train": list(v.train), "eval": list(v.eval),
                          "train_dir": str(out_dir / "train" / v.train_key)} for v in variants]}
    if cfg.get("dry_run"):
        for v in variants:
            train = ("(none: keypoints=oracle)" if oracle[v.name] else
                     f"-> {out_dir / 'train' / v.train_key}: {' '.join(v.train)}")
            print(f"{v.name}\n  train {train}"
                  f"\n  eval  -> {out_dir / 'eval' / v.name}: {' '.join(v.eval)}")
        return AblationResult([], {}, variants, out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    trained: set[str] = set()
    bar = tqdm(variants, desc=f"ablation {spec['name']}", unit="variant", disable=not progress)
    for v in bar:
        bar.set_postfix_str(v.name)
        train_dir = None if oracle[v.name] else out_dir / "train" / v.train_key
        if train_dir is not None and v.train_key not in trained:  # shared models: once
            _train_variant(v, train_dir, bool(cfg.get("retrain")))
            trained.add(v.train_key)
        _evaluate_variant(v, train_dir, out_dir / "eval" / v.name, bool(cfg.get("reevaluate")))
        files = write_table(assemble_rows(variants, out_dir), out_dir, title, meta)
    bar.close()
    rows = assemble_rows(variants, out_dir)
    return AblationResult(rows, files, variants, out_dir)
