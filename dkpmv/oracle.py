"""Ground-truth keypoint oracle: the keypoints a perfect (or controllably degraded)
KeypointNet-SAT would predict, for measuring everything downstream of the network.

:class:`OracleKeypointSource` implements the pipeline's scene-aware hook
(:class:`dkpmv.pipeline.SceneKeypointSource`): ``predict_view(image, detections, view,
context)`` returns, for each detection of view ``v``, the N model keypoints
(``obj.keypoints(N)``, object frame, mm) projected with the instance's ground-truth pose.

Labels are exactly a SAT-trained network's: the pose projected is the SAT canonical pose
``obj.canonical_pose(T_cam_world[v] @ T_world_obj).T_canon`` of each view (the call the
training labels of :class:`dkpmv.data.crops.KeypointCropDataset` make), so the views of a
symmetric object label different symmetry elements; ``sat=False`` projects the raw pose.

Visibility (``visible``), evaluated at the true projection:
- ``roi``: inside the crop window the network would see (the box enlarged ``enlarge`` x
  into a square, :func:`dkpmv.geometry.crop.crop_window_from_box`, as the predictor does)
  and in front of the camera;
- ``occlusion`` (default): roi, and the keypoint is seen: some pixel within
  ``mask_tolerance_px`` (Chebyshev) of its pixel belongs to the instance in the render's
  instance mask (``context.masks``) *and* is not in front of the keypoint by more than
  ``depth_tolerance_mm`` in the render's depth image (``context.extra["depths"]``), which
  rejects self-occluded keypoints. The render's own depth is used rather than z-buffering
  the mesh: it is one PNG read per view instead of one rasterisation per instance, and it
  is the very depth the masks were composed from (no second renderer to disagree with).
  Views without depth use the mask alone (no self-occlusion test); views without a mask
  fall back to ``roi``.

Degradation, each from its own generator seeded by ``(seed, context.seed, view, instance
id)`` (so turning one on does not change the draws of another):
- ``rot_deg`` / ``trans_mm``: a per-view pose error of exact magnitude, applied to the
  (canonical) pose before projection like a single-view network's error: a rotation about a
  uniformly random axis through the object origin, a translation in a uniformly random
  camera-frame direction;
- ``sigma_px``: Gaussian pixel noise per image coordinate;
- ``outlier_fraction``: each keypoint with this probability is replaced by a uniform
  position in the crop window (like a wrong coarse code);
- ``dropout``: each visible keypoint with this probability is marked invisible.

False detections (``gt_instance_id`` None): keypoints uniform in the crop window, all
visible, like a network on a false box. Confidence is 1 for every keypoint.

Frames and units: ``T_cam_world`` world -> camera, ``T_world_obj`` object -> world, mm;
OpenCV cameras, image pixels with integer pixel centres. The module does not need the
network (no ``dkpmv.models``); SAT labels of a symmetric object import
``dkpmv.data.crops`` (and with it torch) for the training labels' own canonicalisation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from dkpmv.configs import mutable_schema
from dkpmv.detection.base import Detection, DetectionContext
from dkpmv.geometry.camera import project_points
from dkpmv.geometry.crop import crop_window_from_box, crops_to_image, images_to_crops
from dkpmv.geometry.transforms import rotation_from_axis_angle
from dkpmv.objects.symmetry import CONTINUOUS_STEPS

__all__ = [
    "VISIBILITY_MODES",
    "OracleConfig",
    "OracleKeypointsNode",
    "NetworkKeypointsNode",
    "OraclePrediction",
    "OracleKeypointSource",
    "oracle_label",
    "register_configs",
]

VISIBILITY_MODES = ("occlusion", "roi")
#: Crop side (px) of the ``keypoints_crop`` the oracle reports (the network's default).
CROP_SIZE = 256
# Independent random streams of one detection (their order is part of the seeding rule).
_POSE, _NOISE, _OUTLIER, _DROPOUT, _OUTLIER_UV = range(5)


@dataclass(frozen=True)
class OracleConfig:
    """Options of :class:`OracleKeypointSource` (``configs/keypoints/oracle.yaml``).

    Fields:
        sat: label each view with its SAT-canonical pose (as a ``sat=true`` network);
            False = the raw pose.
        num_keypoints: N, the object's FPS keypoints ``obj.keypoints(N)``.
        sigma_px: std of the Gaussian noise per image coordinate, px (>= 0).
        outlier_fraction: probability that a keypoint is replaced by a uniform position in
            the crop window, in [0, 1].
        dropout: probability that a visible keypoint is marked invisible, in [0, 1].
        rot_deg: per-view rotation error, degrees (exact magnitude, random axis), >= 0.
        trans_mm: per-view translation error, mm (exact magnitude, random direction), >= 0.
        visibility: ``"occlusion"`` (mask + depth, see the module doc) or ``"roi"``.
        seed: base seed of the degradation (combined with the scene seed, view, instance).
        enlarge: crop window side = enlarge x max(box w, box h) (the predictor's enlarge).
        mask_tolerance_px: Chebyshev radius (px) around a keypoint's pixel searched for
            instance pixels (silhouette-edge keypoints), >= 0.
        depth_tolerance_mm: a keypoint is self-occluded when the surface at every searched
            instance pixel is more than this in front of it, mm, >= 0.
        n_continuous: steps per continuous symmetry axis when an object has more than one
            (``CropConfig.n_continuous``; one axis is solved in closed form).
    """

    sat: bool = True
    num_keypoints: int = 256
    sigma_px: float = 1.0
    outlier_fraction: float = 0.0
    dropout: float = 0.0
    rot_deg: float = 0.0
    trans_mm: float = 0.0
    visibility: str = "occlusion"
    seed: int = 0
    enlarge: float = 1.5
    mask_tolerance_px: int = 1
    depth_tolerance_mm: float = 2.0
    n_continuous: int = CONTINUOUS_STEPS

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ValueError:
            return ValueError(f"OracleConfig.{name}: expected {expected}, got "
                              f"{getattr(self, name)!r}")

        if not isinstance(self.sat, bool | np.bool_):
            raise bad("sat", "a bool")
        for name in ("num_keypoints", "mask_tolerance_px", "seed", "n_continuous"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer):
                raise bad(name, "an integer")
        if self.num_keypoints < 1:
            raise bad("num_keypoints", ">= 1")
        if self.n_continuous < 1:
            raise bad("n_continuous", ">= 1")
        if self.seed < 0:
            raise bad("seed", ">= 0")
        if self.mask_tolerance_px < 0:
            raise bad("mask_tolerance_px", ">= 0")
        for name in ("sigma_px", "rot_deg", "trans_mm", "depth_tolerance_mm"):
            v = getattr(self, name)
            if isinstance(v, bool) or not np.isfinite(float(v)) or float(v) < 0:
                raise bad(name, "a finite value >= 0")
        for name in ("outlier_fraction", "dropout"):
            v = getattr(self, name)
            if isinstance(v, bool) or not 0.0 <= float(v) <= 1.0:
                raise bad(name, "a probability in [0, 1]")
        if not self.enlarge > 0:
            raise bad("enlarge", "> 0")
        if self.visibility not in VISIBILITY_MODES:
            raise bad("visibility", f"one of {VISIBILITY_MODES}")

    @classmethod
    def from_node(cls, node) -> OracleConfig:
        """From a ``configs/keypoints/oracle.yaml`` node or dict (``name`` is ignored);
        an unknown key raises ``ValueError`` naming it."""
        d = dict(node)
        d.pop("name", None)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"keypoints: unknown oracle option(s) {unknown}; known: "
                             f"{sorted(known)}")
        return cls(**d)

    @property
    def label(self) -> str:
        """Short description for table titles, e.g. ``oracle σ3px 20%out 10%drop 2°/2mm``."""
        return oracle_label(self)


def oracle_label(cfg: OracleConfig) -> str:
    """``oracle σ<σ>px`` plus the non-zero degradations and non-default labelling."""
    parts = [f"oracle σ{cfg.sigma_px:g}px"]
    if cfg.outlier_fraction:
        parts.append(f"{100 * cfg.outlier_fraction:g}%out")
    if cfg.dropout:
        parts.append(f"{100 * cfg.dropout:g}%drop")
    if cfg.rot_deg or cfg.trans_mm:
        parts.append(f"{cfg.rot_deg:g}°/{cfg.trans_mm:g}mm")
    if not cfg.sat:
        parts.append("no-SAT")
    if cfg.visibility != "occlusion":
        parts.append(f"vis={cfg.visibility}")
    return " ".join(parts)


# ------------------------------------------------------------------------ Hydra nodes
def _node_schema() -> type:
    """``name`` plus :class:`OracleConfig`'s fields and defaults, as a plain (mutable)
    dataclass for Hydra (one source of truth for the fields)."""
    return mutable_schema(
        OracleConfig, "OracleKeypointsNode", extra=[("name", str, field(default="oracle"))],
        module=__name__,
        doc=("Schema of ``configs/keypoints/oracle.yaml``: ``name`` plus :class:`OracleConfig`'s "
             "fields (a typo fails at composition; values are validated by "
             ":class:`OracleConfig`)."))


OracleKeypointsNode = _node_schema()


@dataclass
class NetworkKeypointsNode:
    """Schema of ``configs/keypoints/network.yaml``: the trained KeypointNet-SAT checkpoint
    (``checkpoint`` / ``checkpoints_dir`` of the evaluation pick it).

    ``decoding``: ``expectation`` / ``hard`` overrides how the network's bits become
    locations (:class:`dkpmv.models.KeypointNetConfig` ``decoding``); null keeps the
    checkpoint's. ``tta``, ``tta_shift``, ``tta_scales``: test-time augmentation
    (:class:`dkpmv.models.TestTimeAugmentation` ``pattern``, ``shift``, ``scales``;
    ``none`` = one crop per detection)."""

    name: str = "network"
    decoding: str | None = None
    tta: str = "none"
    tta_shift: float = 0.1
    tta_scales: list[float] = field(default_factory=lambda: [1.0])


def register_configs() -> None:
    """Register ``keypoints/oracle_schema`` and ``keypoints/network_schema``."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(group="keypoints", name="oracle_schema", node=OracleKeypointsNode)
    cs.store(group="keypoints", name="network_schema", node=NetworkKeypointsNode)


# ------------------------------------------------------------------------------ source
@dataclass
class OraclePrediction:
    """The oracle's output for M detections and N keypoints (the fields of
    :class:`dkpmv.models.KeypointPrediction`, without torch).

    Fields:
        keypoints: (M, N, 2) float64 image px (finite; see ``visible``).
        visible: (M, N) bool.
        roi_prob: (M, N) float32, 1 where the true projection is inside the crop and in
            front of the camera (the ROI bit a network is trained on), else 0.
        confidence: (M, N) float32, all 1.
        keypoints_crop: (M, N, 2) float32 crop px of a :data:`CROP_SIZE` crop.
        windows: (M, 4) float64 crop windows (cx, cy, side, size).
        gt_instance_ids: (M,) int64 instance id each detection was labelled from, -1 for
            false detections.
        T_cam_obj: (M, 4, 4) the pose whose keypoints were projected (the labelled pose
            with its pose error), camera frame, mm; NaN for false detections.
    """

    keypoints: np.ndarray
    visible: np.ndarray
    roi_prob: np.ndarray
    confidence: np.ndarray
    keypoints_crop: np.ndarray
    windows: np.ndarray
    gt_instance_ids: np.ndarray
    T_cam_obj: np.ndarray

    def __len__(self) -> int:
        return self.keypoints.shape[0]


class OracleKeypointSource:
    """Ground-truth keypoints of every detection (see the module doc).

    Args:
        obj: the :class:`dkpmv.objects.ObjectModel` evaluated.
        config: :class:`OracleConfig`.

    Attributes:
        keypoints_3d: (N, 3) model keypoints, mm, object frame, in prediction order.
        object_name: the object's short name (like ``KeypointPredictor.object_name``).
        sat: whether the labels are SAT-canonical (``config.sat`` and a symmetric object).
    """

    def __init__(self, obj, config: OracleConfig | None = None) -> None:
        self.config = config or OracleConfig()
        self.object_name = obj.name
        self.keypoints_3d = np.asarray(obj.keypoints(self.config.num_keypoints), np.float64)
        self.sat = bool(self.config.sat and obj.symmetric)
        self._obj = obj

    def canonical(self, T_cam_obj: np.ndarray) -> np.ndarray:
        """The labelled pose of (B, 4, 4) camera-frame poses: SAT-canonical when
        :attr:`sat` (``ObjectModel.canonical_pose``, the training labels' call),
        else the poses themselves."""
        T = np.asarray(T_cam_obj, dtype=np.float64)
        if not self.config.sat:
            return T
        return self._obj.canonical_pose(T, self.config.n_continuous).T_canon

    def predict(self, image: np.ndarray, boxes: np.ndarray):
        raise TypeError("OracleKeypointSource needs the scene: call predict_view(image, "
                        "detections, view, context) (the pipeline does)")

    # -- helpers ----------------------------------------------------------------------
    def _streams(self, context_seed: int, view: int, ident: tuple[int, int]
                 ) -> list[np.random.Generator]:
        seq = np.random.SeedSequence([self.config.seed, int(context_seed), int(view), *ident])
        return [np.random.default_rng(s) for s in seq.spawn(5)]

    def _pose_error(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(R_err (3, 3) object frame, t_err (3,) camera frame mm) of exact magnitudes."""
        axes = rng.normal(size=(2, 3))
        axes /= np.linalg.norm(axes, axis=1, keepdims=True)
        R = rotation_from_axis_angle(axes[0] * np.deg2rad(self.config.rot_deg))
        return R, axes[1] * self.config.trans_mm

    def _occlusion_visible(self, uv: np.ndarray, z: np.ndarray, mask: np.ndarray,
                           mask_ids: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
        """(M, N) bool: some instance pixel within the tolerance radius, not in front of
        the keypoint by more than the depth tolerance (when ``depth`` is given)."""
        H, W = mask.shape
        r = self.config.mask_tolerance_px
        d = np.arange(-r, r + 1)
        offsets = np.stack(np.meshgrid(d, d, indexing="ij"), axis=-1).reshape(-1, 2)  # (O, 2)
        finite = np.all(np.isfinite(uv), axis=-1)
        p = np.rint(np.where(finite[..., None], uv, -10.0 * (r + 1))).astype(np.int64)
        q = p[:, :, None, :] + offsets[None, None, :, ::-1]  # (M, N, O, 2) as (u, v)
        inside = (q[..., 0] >= 0) & (q[..., 0] < W) & (q[..., 1] >= 0) & (q[..., 1] < H)
        qu = np.clip(q[..., 0], 0, W - 1)
        qv = np.clip(q[..., 1], 0, H - 1)
        hit = inside & (mask[qv, qu] == mask_ids[:, None, None])
        if depth is not None:
            hit &= depth[qv, qu] + self.config.depth_tolerance_mm >= z[..., None]
        return finite & hit.any(axis=-1)

    # -- the hook ---------------------------------------------------------------------
    def predict_view(self, image: np.ndarray, detections: Sequence[Detection], view: int,
                     context: DetectionContext) -> OraclePrediction:
        """Keypoints of view ``view``'s detections (see the module doc).

        Args:
            image: (H, W) or (H, W, 3) image of the view (only its size is used).
            detections: the view's M detections; those with ``gt_instance_id`` get the
                ground truth of that instance, the others uniform keypoints.
            view: index of the view in the context's K / T_cam_world / masks.
            context: the scene's :class:`DetectionContext` (K, T_cam_world, T_world_obj,
                instance_ids, optional masks / mask_ids and ``extra["depths"]``).
        """
        cfg = self.config
        N = len(self.keypoints_3d)
        M = len(detections)
        H, W = np.asarray(image).shape[:2]
        windows = np.array([crop_window_from_box(d.box_xyxy, CROP_SIZE, cfg.enlarge).as_array()
                            for d in detections], dtype=np.float64).reshape(M, 4)
        gid = np.array([-1 if d.gt_instance_id is None else int(d.gt_instance_id)
                        for d in detections], dtype=np.int64)
        true = np.flatnonzero(gid >= 0)
        streams = [self._streams(context.seed, view, (1, int(gid[m])) if gid[m] >= 0
                                 else (0, m)) for m in range(M)]

        # uniform crop positions: false detections, outliers
        def uniform_crop(rng: np.random.Generator) -> np.ndarray:
            return rng.uniform(-0.5, CROP_SIZE - 0.5, size=(N, 2))

        kp_crop = np.stack([uniform_crop(s[_OUTLIER_UV]) for s in streams]) if M else \
            np.zeros((0, N, 2))
        uniform_img = crops_to_image(kp_crop, windows)
        keypoints = uniform_img.copy()
        visible = np.ones((M, N), dtype=bool)
        roi = np.ones((M, N), dtype=bool)
        T_used = np.full((M, 4, 4), np.nan)

        if len(true):
            keypoints[true], visible[true], roi[true], T_used[true] = self._true_keypoints(
                gid[true], [streams[m] for m in true], view, context, windows[true], (W, H))
            # gross outliers (a wrong coarse code): uniform in the crop window
            out = np.stack([streams[m][_OUTLIER].random(N) < cfg.outlier_fraction
                            for m in true])
            keypoints[true] = np.where(out[..., None], uniform_img[true], keypoints[true])
        crop = images_to_crops(keypoints, windows)
        return OraclePrediction(
            keypoints=keypoints, visible=visible, roi_prob=roi.astype(np.float32),
            confidence=np.ones((M, N), np.float32), keypoints_crop=crop.astype(np.float32),
            windows=windows, gt_instance_ids=gid, T_cam_obj=T_used)

    def _true_keypoints(self, gid: np.ndarray, streams: list[list[np.random.Generator]],
                        view: int, context: DetectionContext, windows: np.ndarray,
                        image_size: tuple[int, int]
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(keypoints (T, N, 2), visible (T, N), roi (T, N), projected pose (T, 4, 4)) of
        T true detections."""
        cfg = self.config
        missing = [n for n in ("K", "T_cam_world", "T_world_obj", "instance_ids")
                   if getattr(context, n) is None]
        if missing:
            raise ValueError(f"context: the oracle needs {', '.join(missing)} for detections "
                             "with a gt_instance_id")
        ids = np.asarray(context.instance_ids, dtype=np.int64).reshape(-1)
        lookup = {int(i): g for g, i in enumerate(ids)}
        unknown = sorted({int(i) for i in gid} - set(lookup))
        if unknown:
            raise ValueError(f"detections: gt_instance_id {unknown} not in "
                             f"context.instance_ids {ids.tolist()}")
        g = np.array([lookup[int(i)] for i in gid], dtype=np.int64)
        K = np.asarray(context.K, dtype=np.float64)[view]
        T_cam_obj = (np.asarray(context.T_cam_world, dtype=np.float64)[view]
                     @ np.asarray(context.T_world_obj, dtype=np.float64)[g])  # (T, 4, 4)
        T_label = self.canonical(T_cam_obj).reshape(-1, 4, 4)
        P = self.keypoints_3d
        x_true = np.einsum("tij,nj->tni", T_label[:, :3, :3], P) + T_label[:, None, :3, 3]
        uv_true, z = project_points(K, x_true)

        # visibility at the true projection: crop window, in front, (occlusion)
        x0 = windows[:, None, 0] - windows[:, None, 2] / 2.0
        y0 = windows[:, None, 1] - windows[:, None, 2] / 2.0
        side = windows[:, None, 2]
        u1, v1 = uv_true[..., 0] + 0.5, uv_true[..., 1] + 0.5
        with np.errstate(invalid="ignore"):
            roi = (u1 >= x0) & (u1 < x0 + side) & (v1 >= y0) & (v1 < y0 + side) & (z > 0)
        visible = roi.copy()
        mask = None
        if cfg.visibility == "occlusion" and context.masks is not None and view < len(
                context.masks):
            mask = context.masks[view]
        if mask is not None:
            mask = np.asarray(mask)
            mids = ids if context.mask_ids is None else np.asarray(context.mask_ids, np.int64)
            depths = (context.extra or {}).get("depths")
            depth = None
            if depths is not None and view < len(depths) and depths[view] is not None:
                depth = np.asarray(depths[view], dtype=np.float64)
                if depth.shape != mask.shape:
                    raise ValueError(f"context.extra['depths'][{view}]: shape {depth.shape} "
                                     f"differs from the mask's {mask.shape}")
            visible &= self._occlusion_visible(uv_true, z, mask, mids[g], depth)

        # degradation: pose error (before projection), pixel noise, dropout
        T_used = T_label.copy()
        if cfg.rot_deg or cfg.trans_mm:
            errs = [self._pose_error(s[_POSE]) for s in streams]
            T_used[:, :3, :3] = T_label[:, :3, :3] @ np.stack([e[0] for e in errs])
            T_used[:, :3, 3] += np.stack([e[1] for e in errs])
            x = np.einsum("tij,nj->tni", T_used[:, :3, :3], P) + T_used[:, None, :3, 3]
            uv, _ = project_points(K, x)
        else:
            uv = uv_true
        if cfg.sigma_px:
            uv = uv + np.stack([s[_NOISE].normal(0.0, cfg.sigma_px, size=(len(P), 2))
                                for s in streams])
        if cfg.dropout:
            visible &= ~np.stack([s[_DROPOUT].random(len(P)) < cfg.dropout for s in streams])
        # points behind the camera: a finite position outside the crop
        outside = np.stack([x0 - side, y0 - side], axis=-1)
        uv = np.where(np.isfinite(uv), uv, outside)
        return uv, visible, roi, T_used
