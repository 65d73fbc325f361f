"""Where the rotation errors are: the rotation error split over the object's principal axes.

The (5mm,10°) misses of the shipped networks are almost all rotation misses, and mostly a
rotation about one axis of the part (its symmetry axis, or the long axis of a slender part,
where keypoints have the smallest lever arm). This module measures that from a finished
evaluation (``scripts/eval_robi.py``'s ``scenes.json``), per object:

    python scripts/error_axes.py run_dir=outputs/eval/<run> ['solvers=[dkpmv,min3p]']

For every valid ground truth that the protocol's ADD matching pairs with an estimate, the
relative rotation ``R_gt_S^T R_est`` (object frame, for the symmetry element S nearest to
the estimate) is written as a rotation vector and projected on the object's principal
axes (of its keypoints: long, middle, short).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from dkpmv.eval.protocol import DEFAULT_CRITERIA, EvalObject, evaluate_scene, valid_gt_mask
from dkpmv.geometry.transforms import check_transforms
from dkpmv.pose.symmetry import check_symmetries

__all__ = ["AxisErrors", "ObjectAxisSummary", "principal_axes", "rotation_error_components",
           "error_axes_of_run", "format_axis_table"]


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axes of (N, 3) points (mm): ``(extent (3,) mm, axes (3, 3))``.

    ``extent`` is the root-mean-square spread along each axis, largest first; the columns
    of ``axes`` are the unit axes in the same order (long, middle, short), object frame.
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
        raise ValueError(f"points: expected shape (N >= 3, 3), got {P.shape}")
    C = P - P.mean(axis=0)
    w, U = np.linalg.eigh(C.T @ C / len(C))
    order = np.argsort(w)[::-1]
    return np.sqrt(np.maximum(w[order], 0.0)), U[:, order]


def rotation_error_components(
    T_est: np.ndarray, T_gt: np.ndarray, axes: np.ndarray, symmetries: np.ndarray | None = None
) -> np.ndarray:
    """(E, 3) |rotation-error| components (deg) about ``axes`` (3, 3) columns, object frame.

    ``T_est``, ``T_gt``: (E, 4, 4) paired poses. The error of each pair is the rotation
    vector of ``(R_gt R_S)^T R_est`` for the element S of ``symmetries`` (M, 4, 4; None =
    identity) with the smallest angle; its norm is the geodesic rotation error of
    :func:`dkpmv.eval.metrics.rotation_translation_errors`.
    """
    T_est = check_transforms(np.asarray(T_est, dtype=np.float64).reshape(-1, 4, 4), "T_est")
    T_gt = check_transforms(np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4), "T_gt")
    if len(T_est) != len(T_gt):
        raise ValueError(f"T_est and T_gt: expected the same number of poses, got "
                         f"{len(T_est)} and {len(T_gt)}")
    axes = np.asarray(axes, dtype=np.float64)
    if axes.shape != (3, 3):
        raise ValueError(f"axes: expected shape (3, 3) (columns = axes), got {axes.shape}")
    S = check_symmetries(symmetries, default_identity=True)[:, :3, :3]
    if not len(T_est):
        return np.zeros((0, 3))
    # (E, M, 3, 3) relative rotations against every equivalent ground truth
    R_gt = np.einsum("eij,mjk->emik", T_gt[:, :3, :3], S)
    R_rel = np.einsum("emji,ejk->emik", R_gt, T_est[:, :3, :3])
    angle = np.arccos(np.clip((np.einsum("emii->em", R_rel) - 1.0) / 2.0, -1.0, 1.0))
    best = R_rel[np.arange(len(R_rel)), angle.argmin(axis=1)]
    omega = Rotation.from_matrix(best).as_rotvec()
    return np.degrees(np.abs(omega @ axes))


@dataclass(frozen=True)
class AxisErrors:
    """The matched estimates of one object: (E, 3) |rotation| components (deg) about its
    principal axes, (E,) rotation (deg) and translation (mm) errors."""

    components_deg: np.ndarray
    rotation_deg: np.ndarray
    translation_mm: np.ndarray


@dataclass(frozen=True)
class ObjectAxisSummary:
    """One row of :func:`format_axis_table`.

    Fields:
        object_name: the object.
        extent_mm: (3,) rms spread of its keypoints along the long / middle / short axis.
        count: matched valid ground truths.
        median_components_deg: (3,) median |rotation| component about each axis.
        rotation_miss: fraction (%) of them with rotation error >= 10°.
        translation_miss: fraction (%) with translation error >= 5 mm.
        dominant_axis: (3,) among the rotation misses, the share (%) whose largest
            component is about each axis.
    """

    object_name: str
    extent_mm: np.ndarray
    count: int
    median_components_deg: np.ndarray
    rotation_miss: float
    translation_miss: float
    dominant_axis: np.ndarray

    def as_dict(self) -> dict:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in dataclasses.asdict(self).items()}


def _summary(name: str, extent: np.ndarray, e: AxisErrors) -> ObjectAxisSummary:
    n = len(e.rotation_deg)
    miss = e.rotation_deg >= 10.0
    dom = np.bincount(e.components_deg[miss].argmax(axis=1), minlength=3) if miss.any() \
        else np.zeros(3)
    pct = (lambda m: float(100.0 * m.mean()) if n else float("nan"))
    return ObjectAxisSummary(
        object_name=name, extent_mm=extent, count=n,
        median_components_deg=(np.median(e.components_deg, axis=0) if n
                               else np.full(3, np.nan)),
        rotation_miss=pct(miss), translation_miss=pct(e.translation_mm >= 5.0),
        dominant_axis=100.0 * dom / max(int(miss.sum()), 1),
    )


def error_axes_of_run(run_dir: str | Path, solver: str = "dkpmv",
                      objects: Sequence[str] | None = None) -> list[ObjectAxisSummary]:
    """Per-object :class:`ObjectAxisSummary` of a finished ``eval_robi`` run directory
    (its ``config.json`` and ``scenes.json``), for one of its solvers."""
    from dkpmv.data.robi import read_robi_scene
    from dkpmv.data.sensors import sensor_spec
    from dkpmv.eval.metrics import rotation_translation_errors
    from dkpmv.objects import get_object

    run_dir = Path(run_dir)
    for name in ("config.json", "scenes.json"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(f"run_dir: {run_dir / name} not found (expected a "
                                    "finished scripts/eval_robi.py run directory)")
    config = json.loads((run_dir / "config.json").read_text())
    records = json.loads((run_dir / "scenes.json").read_text())
    sensor = sensor_spec(config["sensor"])
    protocol = config.get("protocol") or {}
    per_object: dict[str, dict] = {}  # name -> its constants and the matched errors
    for rec in records:
        name = rec["object"]
        if objects is not None and name not in objects:
            continue
        if solver not in rec["solvers"]:
            raise ValueError(f"solver: {solver!r} not in {run_dir / 'scenes.json'} (it has "
                             f"{sorted(rec['solvers'])})")
        if name not in per_object:
            obj = get_object(name)
            extent, axes = principal_axes(obj.keypoints(256))
            per_object[name] = {
                "extent": extent, "axes": axes,
                "G": obj.symmetry_transforms() if obj.symmetric else None,
                "eval_obj": EvalObject.from_object_model(
                    obj, add_mode=protocol.get("add_mode", "min_sym")),
                "comp": [], "rot": [], "trans": []}
        acc = per_object[name]
        scene = read_robi_scene(Path(rec["scene"]), sensor)
        views = [v for v in scene.views if v.stem in set(rec["views"])]
        scene = dataclasses.replace(scene, views=views)
        ids = [inst.instance_id for inst in scene.instances]
        vis = np.array([scene.visibility(i) for i in ids]).reshape(len(ids), len(views))
        valid = valid_gt_mask(vis, protocol.get("visibility_threshold", 0.75),
                              protocol.get("visibility_aggregation", "max"))
        T = np.asarray(rec["solvers"][solver]["T_world_obj"], dtype=np.float64).reshape(-1, 4, 4)
        scores = np.asarray(rec["solvers"][solver]["scores"], dtype=np.float64).reshape(-1)
        T_gt = scene.T_world_obj
        res = evaluate_scene(T, scores, T_gt, valid, acc["eval_obj"], DEFAULT_CRITERIA)
        match = res.matches[DEFAULT_CRITERIA[0].name].estimate_of_gt
        g = np.flatnonzero(valid & (match >= 0))
        T_est, T_ref = T[match[g]], T_gt[g]
        acc["comp"].append(rotation_error_components(T_est, T_ref, acc["axes"], acc["G"]))
        rot, trans = rotation_translation_errors(T_est, T_ref, acc["G"])
        k = np.argmin(np.maximum(rot / 10.0, trans / 5.0), axis=1)  # the (5mm,10°) element
        acc["rot"].append(rot[np.arange(len(g)), k])
        acc["trans"].append(trans[np.arange(len(g)), k])
    return [_summary(name, acc["extent"],
                     AxisErrors(np.concatenate(acc["comp"]), np.concatenate(acc["rot"]),
                                np.concatenate(acc["trans"])))
            for name, acc in per_object.items()]


def format_axis_table(rows: Sequence[ObjectAxisSummary], title: str = "") -> str:
    """Markdown table of :func:`error_axes_of_run`'s rows."""
    head = ["| object | keypoint spread long / mid / short (mm) | matched | rotation >= 10° % | "
            "translation >= 5 mm % | median rotation about long / mid / short (°) | "
            "rotation misses mostly about long / mid / short (%) |",
            "|---|---|---:|---:|---:|---|---|"]
    lines = ([f"**{title}**", ""] if title else []) + head
    for r in rows:
        lines.append(
            f"| {r.object_name} | {' / '.join(f'{x:.1f}' for x in r.extent_mm)} | {r.count} | "
            f"{r.rotation_miss:.1f} | {r.translation_miss:.1f} | "
            f"{' / '.join(f'{x:.1f}' for x in r.median_components_deg)} | "
            f"{' / '.join(f'{x:.0f}' for x in r.dominant_axis)} |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ script
@dataclass
class ErrorAxesConfig:
    """Schema of ``configs/error_axes.yaml`` (``scripts/error_axes.py``).

    Fields:
        run_dir: a finished ``scripts/eval_robi.py`` run directory (required).
        solvers: which of its solvers' estimates to analyse, one table each.
        objects: only these objects (None: every object of the run).
    """

    run_dir: str = "???"
    solvers: list[str] = field(default_factory=lambda: ["dkpmv"])
    objects: list[str] | None = None


def register_configs() -> None:
    """Register ``error_axes_schema``."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="error_axes_schema", node=ErrorAxesConfig)


def error_axes_main(cfg) -> dict[str, list[ObjectAxisSummary]]:
    """Print one table per solver of a run and write ``<run_dir>/error_axes_<solver>.json``."""
    from dkpmv.io import atomic_write_json

    objects = None if cfg.objects is None else [str(o) for o in cfg.objects]
    out = {}
    for solver in [str(s) for s in cfg.solvers]:
        rows = error_axes_of_run(cfg.run_dir, solver, objects)
        print(format_axis_table(rows, f"{cfg.run_dir}, solver {solver}: rotation error by "
                                      "principal axis (ADD-matched valid ground truths)"))
        path = Path(cfg.run_dir) / f"error_axes_{solver}.json"
        atomic_write_json(path, {"run_dir": str(cfg.run_dir), "solver": solver,
                                 "objects": [r.as_dict() for r in rows]})
        print(f"\nwritten {path}\n")
        out[solver] = rows
    return out
