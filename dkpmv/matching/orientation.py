"""A symmetry-aware orientation cue for matching: each detection's single-view orientation.

A SAT network labels view v's keypoints with the projections of ``T_world_obj · S_v · p``
(DESIGN.md §7), so a single-view PnP of one detection recovers ``W_v = T_world_obj · S_v``
up to the view's noise: a poorly known depth, but an orientation good to a few degrees.
Two detections u, v of one object then agree up to the group: the relabelling m that maps
v's labels onto u's (``S_m = S_v⁻¹ S_u``, the rows of
:func:`dkpmv.matching.keypoint_relabelings`) has ``R_m ≈ R_v⁻¹ R_u``. Comparing rotations
is label-free and cheap, and it rules out almost every element of a large group before any
keypoint distance is computed (with 28 elements, a neighbour in the pile lands within 20°
of one of them with probability ~3 %), which the minimum of keypoint distances over the
group does not.

:func:`detection_orientations` runs OpenCV's PnP RANSAC per detection (OpenCV is a core
dependency; imported on first use); :func:`orientation_agreement` is the batched test the
matcher applies. Rotations are world-frame ``R_world_obj`` (3, 3); NaN = unknown (too few
visible keypoints, PnP failed), which every test treats as agreement.
"""

from __future__ import annotations

import numpy as np

from dkpmv.geometry.transforms import rotation_from_axis_angle

__all__ = ["OrientationCue", "detection_orientations", "detection_poses",
           "orientation_agreement", "reference_orientation", "refine_pnp"]


def detection_orientations(
    keypoints: np.ndarray, visible: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray,
    model_points: np.ndarray, threshold_px: float = 8.0, iterations: int = 100,
    min_points: int = 6,
) -> np.ndarray:
    """World-frame orientation of each detection of one view from its own keypoints: the
    rotation part of :func:`detection_poses` (same arguments).

    Returns:
        (I, 3, 3) ``R_world_obj`` under each detection's own labelling; NaN where unknown.
    """
    return detection_poses(keypoints, visible, K, T_cam_world, model_points, threshold_px,
                           iterations, min_points)[:, :3, :3]


def detection_poses(
    keypoints: np.ndarray, visible: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray,
    model_points: np.ndarray, threshold_px: float = 8.0, iterations: int = 100,
    min_points: int = 6,
) -> np.ndarray:
    """World-frame single-view pose of each detection of one view from its own keypoints.

    OpenCV's AP3P RANSAC per detection, then Gauss-Newton on its inliers for all the
    view's detections at once (:func:`refine_pnp`). The orientation is good to a few
    degrees; the depth (and so the position along the viewing ray) is the weak part.

    Args:
        keypoints: (I, N, 2) pixels; visible: (I, N) bool.
        K: (3, 3) the view's intrinsics; T_cam_world: (4, 4) world -> camera, mm.
        model_points: (N, 3) object-frame keypoints, mm.
        threshold_px: PnP RANSAC inlier threshold, px.
        iterations: RANSAC iterations per detection.
        min_points: fewer visible keypoints (or PnP inliers) leave the pose unknown.

    Returns:
        (I, 4, 4) ``T_world_obj`` (mm) under each detection's own labelling; NaN where
        unknown.
    """
    import cv2

    kp = np.asarray(keypoints, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool) & np.all(np.isfinite(kp), axis=-1)
    P = np.asarray(model_points, dtype=np.float64)
    I, N = vis.shape
    out = np.full((I, 4, 4), np.nan)
    T_world_cam = np.linalg.inv(np.asarray(T_cam_world, dtype=np.float64))
    Kf = np.asarray(K, dtype=np.float64)
    rvecs, tvecs = np.zeros((I, 3)), np.zeros((I, 3))
    inlier = np.zeros((I, N), dtype=bool)
    for i in range(I):  # one OpenCV call per detection: no batched PnP RANSAC exists
        idx = np.flatnonzero(vis[i])
        if idx.size < min_points:
            continue
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            P[idx], kp[i, idx], Kf, None, iterationsCount=iterations,
            reprojectionError=float(threshold_px), confidence=0.999, flags=cv2.SOLVEPNP_AP3P)
        if not ok or inl is None or len(inl) < min_points:
            continue
        rvecs[i], tvecs[i] = rvec.reshape(3), tvec.reshape(3)
        inlier[i, idx[inl.reshape(-1)]] = True
    done = np.flatnonzero(inlier.any(axis=1))
    if done.size:
        # RANSAC's own polish is EPnP on the inliers; least squares on them is the
        # maximum-likelihood orientation (halves the median error on noisy keypoints).
        R_cam_obj, t_cam_obj = refine_pnp(rotation_from_axis_angle(rvecs[done]), tvecs[done],
                                          P, kp[done], inlier[done], Kf)
        T_cam_obj = np.zeros((done.size, 4, 4))
        T_cam_obj[:, :3, :3], T_cam_obj[:, :3, 3], T_cam_obj[:, 3, 3] = R_cam_obj, t_cam_obj, 1
        out[done] = T_world_cam @ T_cam_obj
    return out


def refine_pnp(R_cam_obj: np.ndarray, t_cam_obj: np.ndarray, model_points: np.ndarray,
               keypoints: np.ndarray, mask: np.ndarray, K: np.ndarray, iterations: int = 4,
               damping: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares single-view poses of B detections at once (damped Gauss-Newton).

    Minimises the squared reprojection error of each detection's ``mask``-ed keypoints,
    what ``cv2.solvePnPRefineLM`` does per call, for the whole batch in a few array ops
    (the OpenCV call costs ~0.5 ms each however few points it gets).

    Args:
        R_cam_obj: (B, 3, 3) and t_cam_obj: (B, 3) mm, the starting poses.
        model_points: (N, 3) object frame, mm.
        keypoints: (B, N, 2) px; mask: (B, N) bool, the points to fit.
        K: (3, 3) intrinsics.
        iterations: Gauss-Newton steps.
        damping: Levenberg-Marquardt term, relative to the mean of diag(JᵀJ).

    Returns:
        (R_cam_obj (B, 3, 3), t_cam_obj (B, 3)) refined.
    """
    R = np.array(R_cam_obj, dtype=np.float64)
    t = np.array(t_cam_obj, dtype=np.float64)
    P = np.asarray(model_points, dtype=np.float64)
    uv_obs = np.asarray(keypoints, dtype=np.float64)
    w = np.asarray(mask, dtype=bool).astype(np.float64)
    uv_obs = np.where(w[..., None] > 0, uv_obs, 0.0)
    fx, fy, cx, cy, sk = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    for _ in range(iterations):
        Rp = np.einsum("bij,nj->bni", R, P)  # (B, N, 3)
        X = Rp + t[:, None]
        z = np.where(X[..., 2] > 1e-9, X[..., 2], 1e-9)
        x, y = X[..., 0] / z, X[..., 1] / z
        r = np.stack([fx * x + sk * y + cx, fy * y + cy], axis=-1) - uv_obs  # (B, N, 2)
        # d(uv)/dX (B, N, 2, 3); for X' = exp(w) Rp + t, d(uv)/dw = d(uv)/dX (-[Rp]x),
        # whose rows are Rp x (rows of d(uv)/dX), and d(uv)/dt = d(uv)/dX.
        dudX = np.zeros(X.shape[:2] + (2, 3))
        dudX[..., 0, 0], dudX[..., 0, 1] = fx / z, sk / z
        dudX[..., 0, 2] = -(fx * x + sk * y) / z
        dudX[..., 1, 1], dudX[..., 1, 2] = fy / z, -fy * y / z
        J = np.concatenate([np.cross(Rp[:, :, None], dudX), dudX], axis=-1)
        J = J.reshape(len(R), -1, 6)  # (B, 2N, 6)
        Jw = J * np.repeat(w, 2, axis=1)[..., None]
        H = np.matmul(Jw.transpose(0, 2, 1), J)
        g = np.matmul(Jw.transpose(0, 2, 1), r.reshape(len(R), -1, 1))[..., 0]
        lam = damping * np.trace(H, axis1=1, axis2=2)[:, None] / 6.0 + 1e-12
        step = -np.linalg.solve(H + lam[..., None] * np.eye(6), g[..., None])[..., 0]
        R = rotation_from_axis_angle(step[:, :3]) @ R
        t = t + step[:, 3:]
    return R, t


def _traces(R_ref: np.ndarray, R_cand: np.ndarray, G: np.ndarray, paired: bool
            ) -> np.ndarray:
    """``trace((R_cand · G_m)ᵀ R_ref)`` = 1 + 2 cos(angle): (A, B, M), or (P, M) for
    ``paired`` rows (R_ref[p] against R_cand[p])."""
    if paired:
        return np.einsum("pik,mkj,pij->pm", R_cand, G, R_ref)
    return np.einsum("bik,mkj,aij->abm", R_cand, G, R_ref)


def orientation_agreement(
    R_ref: np.ndarray, R_cand: np.ndarray, element_rotations: np.ndarray, gate_deg: float,
    nearest: bool = False, veto: bool = True, paired: bool = False,
) -> np.ndarray:
    """(A, B, M) bool: candidate b relabelled by element m agrees with reference a.

    ``R_cand[b] · G_m`` is compared with ``R_ref[a]``: the angle of the relative rotation
    must be at most ``gate_deg``. Unknown (NaN) orientations agree with everything.

    Args:
        R_ref: (A, 3, 3) reference orientations (a track's labelling).
        R_cand: (B, 3, 3) candidate detections' orientations (their own labelling).
        element_rotations: (M, 3, 3) rotation parts of the group (row m = relabelling m).
        gate_deg: largest angle, degrees.
        nearest: only the element nearest to the reference may agree (the orientation, not
            the keypoint distances, then picks the relabelling).
        veto: a pair with no element within the gate disagrees; False = such a pair is
            left to the keypoint distances alone (every element agrees), so a detection
            whose single-view orientation is grossly wrong can still join.
        paired: R_ref and R_cand are (P, 3, 3) pairs, row p against row p: (P, M).
    """
    tr = _traces(R_ref, R_cand, element_rotations, paired)
    cos_gate = np.cos(np.radians(gate_deg))
    with np.errstate(invalid="ignore"):
        ok = (tr - 1.0) / 2.0 >= cos_gate
        if nearest:
            ok &= tr >= np.max(tr, axis=-1, keepdims=True)
    ok |= ~np.isfinite(tr)
    if not veto:
        ok |= ~np.any(ok, axis=-1, keepdims=True)
    return ok


def reference_orientation(members: dict[int, int], relabeling: dict[int, int],
                          orientations, element_rotations: np.ndarray,
                          order: list[int] | None = None, skip: int | None = None
                          ) -> np.ndarray:
    """(3, 3) a track's orientation in its own labelling: ``R_w · G_m`` of the first member
    (in ``order``, else insertion order; view ``skip`` left out) whose orientation is known;
    NaN when none is."""
    views = list(order or []) + [w for w in members if w not in (order or [])]
    for w in views:
        if w == skip or w not in members:
            continue
        R = orientations[w][members[w]]
        if np.all(np.isfinite(R)):
            return R @ element_rotations[relabeling.get(w, 0)]
    return np.full((3, 3), np.nan)


class OrientationCue:
    """What the matcher asks of the orientations: does candidate (view w, instances) under
    each relabelling agree with a reference, and what is a track's reference.

    Args:
        orientations: per view, (I_v, 3, 3) ``R_world_obj`` of its detections (NaN unknown).
        element_rotations: (M, 3, 3) rotation parts of the group, row m = relabelling m
            (the identity alone without symmetries).
        gate_deg: the agreement angle, degrees.
        nearest, veto: see :func:`orientation_agreement`.
    """

    def __init__(self, orientations, element_rotations: np.ndarray, gate_deg: float,
                 nearest: bool = False, veto: bool = True) -> None:
        self.orientations = [np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
                             for R in orientations]
        self.G = np.asarray(element_rotations, dtype=np.float64).reshape(-1, 3, 3)
        self.gate_deg = float(gate_deg)
        self.nearest = bool(nearest)
        self.veto = bool(veto)
        self.calibrated = False  # :meth:`calibrate` was called (once per matching)

    def pair_angles(self, u: int, inst_u: np.ndarray, v: int, inst_v: np.ndarray
                    ) -> np.ndarray:
        """(P,) degrees between detection pairs' orientations, to the nearest element
        (NaN where one is unknown): the orientation noise when the pairs are true."""
        tr = _traces(self.orientations[u][inst_u], self.orientations[v][inst_v], self.G,
                     paired=True)
        with np.errstate(invalid="ignore"):
            return np.degrees(np.arccos(np.clip((tr.max(axis=1) - 1.0) / 2.0, -1.0, 1.0)))

    def calibrate(self, angles_deg: np.ndarray, factor: float, lo: float, hi: float,
                  min_pairs: int = 3) -> bool:
        """Gate = max(lo, factor x median of ``angles_deg``) (unchanged with fewer than
        ``min_pairs`` finite angles). Returns False when that exceeds ``hi``: orientations
        this noisy carry no usable cue (the caller drops it)."""
        self.calibrated = True
        a = np.asarray(angles_deg, dtype=np.float64)
        a = a[np.isfinite(a)]
        if a.size < min_pairs:
            return True
        gate = factor * float(np.median(a))
        self.gate_deg = max(float(lo), gate)
        return gate <= hi

    def agree(self, R_ref: np.ndarray, w: int, instances: np.ndarray, paired: bool = False,
              veto: bool | None = None) -> np.ndarray:
        """(A, B, M) bool for references (A, 3, 3) and view w's ``instances`` (B,); (P, M)
        with ``paired`` (reference p against instance p). ``veto`` None = the cue's own."""
        return orientation_agreement(R_ref, self.orientations[w][instances], self.G,
                                     self.gate_deg, self.nearest,
                                     self.veto if veto is None else veto, paired)

    def of(self, w: int, instances: np.ndarray) -> np.ndarray:
        """(B, 3, 3) the orientations of view w's ``instances`` in their own labelling."""
        return self.orientations[w][instances]

    def track(self, track, skip: int | None = None) -> np.ndarray:
        """(3, 3) the track's reference orientation (seed views first; view ``skip`` out)."""
        return reference_orientation(track.members, track.relabeling, self.orientations,
                                     self.G, order=list(track.seed_views), skip=skip)

    def tracks(self, tracks, skip: int | None = None) -> np.ndarray:
        """(T, 3, 3) :meth:`track` of each track."""
        return np.stack([self.track(t, skip) for t in tracks]).reshape(-1, 3, 3)
