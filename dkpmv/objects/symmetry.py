"""Object symmetries in BOP form, group enumeration and SAT pose canonicalisation.

A symmetry S (4x4, mm) acts in the object frame: ``T_world_obj @ S`` is a pose that looks
the same as ``T_world_obj`` (DESIGN.md §3). BOP stores them in ``models_info.json`` as
``symmetries_discrete`` (flattened row-major 4x4 lists) and ``symmetries_continuous``
(``{"axis": [3], "offset": [3]}``: rotations of any angle about ``axis`` through
``offset``, i.e. ``t = -R·offset + offset``).

Symmetry-aware training (SAT, DESIGN.md §1.5) replaces a pose by its canonical
equivalent ``T_canon = T @ S*`` with ``S* = argmin_S ||R·R_S − I||_F``
(= argmax trace(R·R_S)), so two poses that render the same image get the same labels.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dkpmv.geometry.transforms import (
    canonical_symmetry_index,
    check_transforms,
    make_transform,
    rotation_from_axis_angle,
)

__all__ = [
    "CONTINUOUS_STEPS",
    "CanonicalPose",
    "canonical_pose",
    "continuous_rotation",
    "dedupe_transforms",
    "discrete_from_bop",
    "discrete_to_bop",
    "enumerate_symmetries",
    "rotation_symmetries",
]


@dataclass(frozen=True)
class CanonicalPose:
    """Result of :func:`canonical_pose`.

    Attributes:
        T_canon: (..., 4, 4) canonical pose ``T_cam_obj @ S``.
        S: (..., 4, 4) the chosen symmetry transform (object frame).
    """

    T_canon: np.ndarray
    S: np.ndarray


def rotation_symmetries(
    order: int, axis: Sequence[float] = (0.0, 0.0, 1.0), offset: Sequence[float] = (0, 0, 0)
) -> np.ndarray:
    """The ``order`` rotations by 2πk/order (k = 0..order-1) about ``axis`` through
    ``offset``, as (order, 4, 4); k = 0 is the identity."""
    if int(order) < 1:
        raise ValueError(f"order: expected >= 1, got {order}")
    angles = 2.0 * np.pi * np.arange(int(order)) / int(order)
    return continuous_rotation({"axis": axis, "offset": offset}, angles)


def continuous_rotation(sym: Mapping, angles: np.ndarray) -> np.ndarray:
    """Rotations (*, 4, 4) by ``angles`` (*,) radians about a BOP continuous symmetry
    ``{"axis": [3], "offset": [3]}``: R = rot(axis, angle), t = -R·offset + offset."""
    axis, offset = _axis_offset(sym)
    angles = np.asarray(angles, dtype=np.float64)
    R = rotation_from_axis_angle(angles[..., None] * axis)
    t = offset - np.einsum("...ij,j->...i", R, offset)
    return make_transform(R, t)


def discrete_to_bop(symmetries: Sequence[np.ndarray]) -> list[list[float]]:
    """4x4 symmetries -> BOP ``symmetries_discrete`` (row-major 16-float lists)."""
    return [[float(v) for v in np.asarray(S, dtype=np.float64).reshape(16)] for S in symmetries]


def discrete_from_bop(entries: Sequence[Sequence[float]]) -> list[np.ndarray]:
    """BOP ``symmetries_discrete`` (16 floats each, row-major) -> list of 4x4 arrays."""
    out = []
    for i, entry in enumerate(entries):
        a = np.asarray(entry, dtype=np.float64)
        if a.size != 16:
            raise ValueError(f"symmetries_discrete[{i}]: expected 16 floats, got {a.size}")
        out.append(a.reshape(4, 4))
    return out


def dedupe_transforms(T: np.ndarray, atol_rot: float = 1e-6, atol_t: float = 1e-4) -> np.ndarray:
    """Drop duplicate transforms from (M, 4, 4), keeping the first of each, in order.

    Two transforms are duplicates when their rotation entries agree on a grid of step
    ``atol_rot`` and their translations on a grid of step ``atol_t`` (vectorised: one
    ``np.unique`` over the quantised entries)."""
    T = check_transforms(T, "T")
    if T.ndim != 3:
        raise ValueError(f"T: expected shape (M, 4, 4), got {T.shape}")
    keys = np.concatenate(
        [np.round(T[:, :3, :3].reshape(-1, 9) / atol_rot), np.round(T[:, :3, 3] / atol_t)],
        axis=1,
    ).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return T[np.sort(first)]


#: Rotations per continuous symmetry axis wherever such an axis is discretised (the
#: enumerated group of the metrics and solvers, SAT labels when an object has more than
#: one axis): 1° steps. The one default; every ``n_continuous`` argument falls back to it.
CONTINUOUS_STEPS = 360


def enumerate_symmetries(
    discrete: Sequence[np.ndarray] | np.ndarray = (),
    continuous: Sequence[Mapping] = (),
    n_continuous: int = CONTINUOUS_STEPS,
) -> np.ndarray:
    """Enumerate a symmetry group as (M, 4, 4), identity first, duplicates removed.

    Follows BOP (``misc.get_symmetry_transformations``): every continuous symmetry is
    discretised into ``n_continuous`` rotations (step 2π/n_continuous), and the result is
    {C @ D} over continuous elements C and discrete elements D (both including identity).
    """
    if int(n_continuous) < 1:
        raise ValueError(f"n_continuous: expected >= 1, got {n_continuous}")
    D = [np.eye(4)] + [check_transforms(S, "discrete[i]").reshape(4, 4) for S in discrete]
    C = [np.eye(4)[None]]
    for sym in continuous:
        C.append(continuous_rotation(sym, 2.0 * np.pi * np.arange(1, n_continuous) / n_continuous))
    C_all = np.concatenate(C, axis=0)
    D_all = np.stack(D)
    group = np.einsum("cij,djk->cdik", C_all, D_all).reshape(-1, 4, 4)
    return dedupe_transforms(group)


def canonical_pose(
    T_cam_obj: np.ndarray,
    symmetries: np.ndarray,
    continuous: Sequence[Mapping] | None = None,
    n_fallback: int = CONTINUOUS_STEPS,
) -> CanonicalPose:
    """SAT canonical pose: ``T_canon = T_cam_obj @ S*``, S* = argmin_S ||R·R_S − I||_F.

    Args:
        T_cam_obj: (4, 4) or (B, 4, 4) poses (any target frame works; only R matters for
            the choice of S).
        symmetries: (M, 4, 4) symmetry transforms in the object frame. Without
            ``continuous`` this is the whole (enumerated) group, e.g. from
            :func:`enumerate_symmetries`; include the identity.
        continuous: optional BOP continuous symmetries. With exactly one, ``symmetries``
            is taken as its discrete part and the angle about the axis is solved in closed
            form for each discrete element (S = C(θ) @ D, exact). With several, they are
            discretised into ``n_fallback`` steps each and enumerated.
        n_fallback: discretisation for more than one continuous axis.

    Returns:
        :class:`CanonicalPose` with T_canon and S shaped like ``T_cam_obj``. Ties (poses
        exactly between two group elements) resolve to the first element.
    """
    T = check_transforms(T_cam_obj, "T_cam_obj")
    single = T.ndim == 2
    if T.ndim not in (2, 3):
        raise ValueError(f"T_cam_obj: expected shape (4, 4) or (B, 4, 4), got {T.shape}")
    Tb = T[None] if single else T
    G = check_transforms(symmetries, "symmetries")
    if G.ndim != 3 or len(G) == 0:
        raise ValueError(f"symmetries: expected shape (M, 4, 4) with M >= 1, got {G.shape}")
    continuous = list(continuous or [])
    if len(continuous) > 1:
        G = enumerate_symmetries(list(G), continuous, n_continuous=n_fallback)
        continuous = []

    R = Tb[:, :3, :3]
    if not continuous:
        S = G[canonical_symmetry_index(R, G)]
    else:
        axis, _ = _axis_offset(continuous[0])
        # trace(R C(θ) D) = trace(M C(θ)) with M = R_D R; C(θ) = cI + s[a]x + (1-c)aaᵀ.
        M = np.einsum("mij,bjk->bmik", G[:, :3, :3], R)
        ata = np.einsum("i,bmij,j->bm", axis, M, axis)
        A = np.trace(M, axis1=-2, axis2=-1) - ata
        K = _skew(axis)
        B = np.einsum("bmij,ji->bm", M, K)
        theta = np.arctan2(B, A)
        value = ata + np.hypot(A, B)
        best = np.argmax(value, axis=1)
        rows = np.arange(len(Tb))
        C = continuous_rotation(continuous[0], theta[rows, best])
        S = C @ G[best]
    T_canon = Tb @ S
    if single:
        return CanonicalPose(T_canon=T_canon[0], S=S[0])
    return CanonicalPose(T_canon=T_canon, S=S)


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _axis_offset(sym: Mapping) -> tuple[np.ndarray, np.ndarray]:
    try:
        axis = np.asarray(sym["axis"], dtype=np.float64).reshape(3)
        offset = np.asarray(sym.get("offset", (0.0, 0.0, 0.0)), dtype=np.float64).reshape(3)
    except (KeyError, ValueError, TypeError) as err:
        raise ValueError(
            f"continuous symmetry: expected {{'axis': [3 floats], 'offset': [3 floats]}}, "
            f"got {sym!r}"
        ) from err
    norm = np.linalg.norm(axis)
    if not norm > 0:
        raise ValueError(f"continuous symmetry: axis must be non-zero, got {sym!r}")
    return axis / norm, offset
