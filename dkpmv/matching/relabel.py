"""Keypoint relabellings of a symmetric object (SAT labels, DESIGN.md §7): a SAT network
labels each view with its own symmetry element, so the matcher compares every instance under
every element's keypoint permutation (:func:`keypoint_relabelings`), one array row per
(instance, element) (:func:`relabel`)."""

from __future__ import annotations

import numpy as np

from dkpmv.pose.symmetry import check_symmetries, symmetry_permutations

__all__ = ["keypoint_relabelings", "check_relabelings", "relabel"]


def keypoint_relabelings(
    model_points: np.ndarray, symmetries: np.ndarray | None, tol_mm: float = 1e-3
) -> np.ndarray | None:
    """Keypoint permutations of a symmetry group, as :func:`match_instances` takes them.

    Row m maps keypoint n to the keypoint ``index[m, n]`` nearest to ``S_m · p_n``; -1 where
    that keypoint is farther than ``tol_mm`` (no exact partner: the keypoint set is not
    closed under S_m there; keypoints sampled as symmetry orbits, see
    :mod:`dkpmv.objects.keypoints`, are closed up to ``N mod |G|`` of them).

    Args:
        model_points: (N, 3) model keypoints, object frame, mm.
        symmetries: (M, 4, 4) group, identity first, or None.
        tol_mm: largest distance of a partner, mm.

    Returns:
        (M, N) int64, or None when ``symmetries`` is None or holds only the identity.
    """
    G = check_symmetries(symmetries)
    if G is None or len(G) < 2:
        return None
    index, dist = symmetry_permutations(np.asarray(model_points, dtype=np.float64), G)
    return np.where(dist <= tol_mm, index, -1).astype(np.int64)


def check_relabelings(relabelings, N: int) -> np.ndarray:
    if relabelings is None:
        return np.arange(N, dtype=np.int64)[None]
    perm = np.asarray(relabelings)
    if perm.ndim != 2 or perm.shape[1] != N or perm.dtype.kind not in "iu":
        raise ValueError(f"relabelings: expected (M, {N}) int keypoint indices, got "
                         f"{perm.shape} {perm.dtype}")
    if perm.min() < -1 or perm.max() >= N:
        raise ValueError(f"relabelings: expected indices in [-1, {N}), got "
                         f"[{perm.min()}, {perm.max()}]")
    return perm.astype(np.int64)


def relabel(kp: np.ndarray, vis: np.ndarray, perm: np.ndarray, sub: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Every instance under every relabelling: (I * M, n, 2) and (I * M, n), row i * M + m
    holding instance i's keypoints ``perm[m]`` (restricted to the columns ``sub``)."""
    P = perm if sub is None else perm[:, sub]  # (M, n)
    ok = P >= 0
    Pc = np.maximum(P, 0)
    I, (M, n) = kp.shape[0], P.shape
    if I == 0:
        return np.zeros((0, n, 2)), np.zeros((0, n), dtype=bool)
    kr = kp[:, Pc]  # (I, M, n, 2)
    vr = vis[:, Pc] & ok[None]
    return kr.reshape(I * M, n, 2), vr.reshape(I * M, n)
