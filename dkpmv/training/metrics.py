"""Keypoint validation metrics of KeypointNet-SAT: :func:`evaluate_keypoints` and the
TensorBoard panels of its first crops (:func:`draw_keypoint_panels`).

Errors are measured in crop pixels and image pixels against the training labels and,
for a symmetric object, against the symmetry-aware minimum over every equivalent label
set (:func:`symmetric_labels`, via :func:`dkpmv.pose.symmetry.project_symmetric_points`),
so ``sat=true`` and ``sat=false`` runs of a symmetric object are comparable.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch
from torch import nn

from dkpmv.geometry.crop import crops_contain, images_to_crops
from dkpmv.models.calibration import ConfidenceCalibration, fit_confidence_calibration
from dkpmv.pose.symmetry import project_symmetric_points
from dkpmv.training.distributed import unwrap_ddp

__all__ = ["KeypointMetrics", "draw_keypoint_panels", "evaluate_keypoints", "symmetric_labels"]


@dataclass
class KeypointMetrics:
    """Keypoint accuracy of a model on a set of crops.

    Errors are Euclidean distances between the predicted keypoint (the decoded cell
    centre) and its label, over the keypoints whose label lies inside the crop (ROI bit
    1). ``*_img_px`` are the same errors in image pixels (crop px x side / size). "Within
    k cells" counts errors <= k x cell, with cell = crop_size / 2^L the finest grid cell.

    The ``sym_*`` fields measure the same errors against the symmetry-aware labels: for
    each crop the keypoints are re-projected under ``T_cam_obj_raw @ S`` for every
    symmetry S of the object (and the training labels themselves, one such set), and the
    label set with the smallest mean error is kept. They equal
    the plain fields for an object without symmetries trained with the raw pose, and
    are what makes a ``sat=false`` and a ``sat=true`` run comparable (their training
    labels differ, the symmetric minimum does not). None when no symmetries were given.

    Attributes:
        num_crops: crops evaluated.
        num_keypoints: keypoints with label inside the crop (error denominators).
        err_px_mean, err_px_median: crop-pixel error vs the training labels.
        err_img_px_mean, err_img_px_median: image-pixel error vs the training labels.
        within_1_cell, within_2_cells: fraction of errors <= 1 and <= 2 cells.
        roi_accuracy: fraction of all (crop, keypoint) ROI bits predicted correctly.
        bit_accuracy: per level, fraction of x and y bits correct (ROI keypoints only).
        sym_err_px_mean, sym_err_px_median, sym_err_img_px_mean, sym_err_img_px_median,
        sym_within_1_cell, sym_within_2_cells: as above, vs the symmetry-aware minimum.
        sym_roi_accuracy: ROI accuracy against the chosen symmetric label set.
        calibration: noise scale vs the network's confidence, fitted on the keypoints
            labelled and predicted inside the crop (symmetry-aware errors where available;
            :mod:`dkpmv.models.calibration`); not part of :meth:`scalars`.
        panels: when asked for, the first crops' "image" (P,3,S,S), "true" / "pred"
            (P,N,2) crop px, "roi_true" / "roi_pred" (P,N) bool, for
            :func:`draw_keypoint_panels`; None otherwise (not part of :meth:`scalars`).
    """

    num_crops: int
    num_keypoints: int
    err_px_mean: float
    err_px_median: float
    err_img_px_mean: float
    err_img_px_median: float
    within_1_cell: float
    within_2_cells: float
    roi_accuracy: float
    bit_accuracy: list[float]
    sym_err_px_mean: float | None = None
    sym_err_px_median: float | None = None
    sym_err_img_px_mean: float | None = None
    sym_err_img_px_median: float | None = None
    sym_within_1_cell: float | None = None
    sym_within_2_cells: float | None = None
    sym_roi_accuracy: float | None = None
    panels: dict[str, np.ndarray] | None = field(default=None, repr=False, compare=False)
    calibration: ConfidenceCalibration | None = field(default=None, repr=False, compare=False)

    def scalars(self) -> dict[str, float]:
        """Flat name -> float (levels as ``bit_accuracy/l<i>``), Nones left out."""
        out: dict[str, float] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None or f.name in ("panels", "calibration"):
                continue
            if isinstance(v, list):
                out.update({f"{f.name}/l{i}": float(x) for i, x in enumerate(v)})
            else:
                out[f.name] = float(v)
        return out

    @property
    def selection_error(self) -> float:
        """The error best.pt minimises: symmetry-aware when available, else plain."""
        return self.sym_err_px_mean if self.sym_err_px_mean is not None else self.err_px_mean


def symmetric_labels(keypoints_3d: np.ndarray, symmetries: np.ndarray, T_cam_obj: np.ndarray,
                     K: np.ndarray, crops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The keypoint labels of every symmetry-equivalent pose, in crop pixels.

    Args:
        keypoints_3d: (N, 3) model keypoints, mm (object frame).
        symmetries: (M, 4, 4) the object's symmetry group (identity included).
        T_cam_obj: (B, 4, 4) each crop's raw (not canonicalised) object pose.
        K: (B, 3, 3) each crop's camera intrinsics.
        crops: (B, 4) each crop's window as :meth:`CropWindow.as_array`.

    Returns:
        ``(uv, inside)``: (B, M, N, 2) crop pixels of the keypoints under
        ``T_cam_obj @ S`` (NaN behind the camera) and the (B, M, N) mask of those in front
        of the camera and inside the crop's extent.
    """
    uv_img, _ = project_symmetric_points(keypoints_3d, np.asarray(symmetries, np.float64),
                                         T_cam_obj, K)
    B, M, N = uv_img.shape[:3]
    uv = images_to_crops(uv_img.reshape(B, M * N, 2), crops)
    return uv.reshape(B, M, N, 2), crops_contain(uv, crops).reshape(B, M, N)


@torch.no_grad()
def evaluate_keypoints(
    model: nn.Module,
    loader: Any,
    *,
    keypoints_3d: np.ndarray | torch.Tensor | None = None,
    symmetries: np.ndarray | torch.Tensor | None = None,
    device: torch.device | str | None = None,
    max_crops: int | None = None,
    panels: int = 0,
) -> KeypointMetrics:
    """Keypoint accuracy of ``model`` over the contract-4 batches of ``loader``.

    Args:
        model: a contract-5 network (``KeypointNetSAT`` or DDP around it); run in eval
            mode and restored to its previous mode afterwards.
        loader: iterable of dicts with "image" (B,3,S,S), "keypoints" (B,N,2), "roi"
            (B,N), "codes" (B,N,2,L), "crop" (B,4), "K" (B,3,3), "T_cam_obj_raw" (B,4,4).
        keypoints_3d: (N, 3) mm model keypoints; with ``symmetries`` enables ``sym_*``.
        symmetries: (M, 4, 4) the object's symmetry group (identity included).
        device: where to run; None = the model's device.
        max_crops: stop after this many crops (None = all).
        panels: also keep the first ``panels`` crops' images, labels and predictions in
            ``KeypointMetrics.panels`` (for :func:`draw_keypoint_panels`).
    """
    net = unwrap_ddp(model)
    was_training = net.training
    net.eval()
    if device is None:
        device = next(net.parameters()).device
    device = torch.device(device)
    use_sym = keypoints_3d is not None and symmetries is not None
    if use_sym:
        kp3 = np.asarray(torch.as_tensor(keypoints_3d).cpu(), dtype=np.float64)
        sym = np.asarray(torch.as_tensor(symmetries).cpu(), dtype=np.float64)
        if kp3.ndim != 2 or kp3.shape[1] != 3:
            raise ValueError(f"keypoints_3d: expected shape (N, 3), got {kp3.shape}")
        if sym.ndim != 3 or sym.shape[1:] != (4, 4):
            raise ValueError(f"symmetries: expected shape (M, 4, 4), got {sym.shape}")

    errs, errs_img, sym_errs, sym_errs_img = [], [], [], []
    cal_conf, cal_err, cal_sym_conf, cal_sym_err = [], [], [], []
    roi_hits = roi_total = sym_roi_hits = 0
    bit_hits: torch.Tensor | None = None
    bit_total = 0
    cell = None
    n_crops = 0
    panel_parts: dict[str, list[np.ndarray]] = {k: [] for k in
                                                ("image", "true", "pred", "roi_true", "roi_pred")}
    try:
        for batch in loader:
            if max_crops is not None and n_crops >= max_crops:
                break
            images = batch["image"].to(device)
            out = net(images, None)
            pred = out.keypoints_crop.detach().double().cpu()            # (B,N,2)
            roi_pred = (out.roi_logits.detach().float().cpu() > 0)        # (B,N)
            conf = out.confidence.detach().float().cpu()                  # (B,N)
            bits_pred = (out.bit_logits.detach().float().cpu() > 0)       # (B,N,2,L')
            true = batch["keypoints"].double()
            roi_true = batch["roi"] > 0.5
            codes = batch["codes"] > 0.5                                   # (B,N,2,L)
            crop = batch["crop"].double()
            B, N, _, L = codes.shape
            size, side = crop[:, 3], crop[:, 2]
            if cell is None:
                cell = float(size[0]) / 2**L
            img_per_crop = (side / size)[:, None]                          # (B,1)

            err = torch.linalg.norm(pred - true, dim=-1)                   # (B,N)
            errs.append(err[roi_true])
            errs_img.append((err * img_per_crop)[roi_true])
            cal_conf.append(conf[roi_true & roi_pred])
            cal_err.append(err[roi_true & roi_pred])
            roi_hits += int((roi_pred == roi_true).sum())
            roi_total += roi_true.numel()
            Lp = min(L, bits_pred.shape[-1])
            hit = (bits_pred[..., :Lp] == codes[..., :Lp]) & roi_true[..., None, None]
            hits_l = hit.sum(dim=(0, 1, 2))
            bit_hits = hits_l if bit_hits is None else bit_hits + hits_l
            bit_total += int(roi_true.sum()) * 2

            if use_sym:
                uv_s, in_s = symmetric_labels(kp3, sym, batch["T_cam_obj_raw"].numpy(),
                                              batch["K"].numpy(), crop.numpy())
                uv_s, in_s = torch.from_numpy(uv_s), torch.from_numpy(in_s)
                # The training labels are one of the equivalent label sets (exactly, also
                # for a continuous axis solved in closed form): include them.
                uv_s = torch.cat([true[:, None], uv_s], dim=1)              # (B,1+M,N,2)
                in_s = torch.cat([roi_true[:, None], in_s], dim=1)
                e_s = torch.linalg.norm(pred[:, None] - uv_s, dim=-1)       # (B,M,N)
                cnt = in_s.sum(-1)
                e_in = torch.where(in_s, e_s, torch.zeros_like(e_s))  # NaN behind the camera
                mean_s = torch.where(cnt > 0, e_in.sum(-1) / cnt.clamp_min(1),
                                     torch.full_like(e_s[..., 0], math.inf))
                best = mean_s.argmin(dim=1)                                 # (B,)
                ar = torch.arange(B)
                e_b, in_b = e_s[ar, best], in_s[ar, best]                   # (B,N)
                sym_errs.append(e_b[in_b])
                sym_errs_img.append((e_b * img_per_crop)[in_b])
                cal_sym_conf.append(conf[in_b & roi_pred])
                cal_sym_err.append(e_b[in_b & roi_pred])
                sym_roi_hits += int((roi_pred == in_b).sum())

            if panels and sum(len(p) for p in panel_parts["image"]) < panels:
                k = panels - sum(len(p) for p in panel_parts["image"])
                panel_parts["image"].append(batch["image"][:k].float().numpy())
                panel_parts["true"].append(true[:k].numpy())
                panel_parts["pred"].append(pred[:k].numpy())
                panel_parts["roi_true"].append(roi_true[:k].numpy())
                panel_parts["roi_pred"].append(roi_pred[:k].numpy())
            n_crops += B
    finally:
        net.train(was_training)

    if n_crops == 0:
        raise ValueError("loader: yielded no batches to evaluate")

    def _stats(e: list[torch.Tensor], e_img: list[torch.Tensor]) -> dict[str, float]:
        a = torch.cat(e).numpy() if e else np.zeros(0)
        b = torch.cat(e_img).numpy() if e_img else np.zeros(0)
        if a.size == 0:
            nan = float("nan")
            return dict(mean=nan, median=nan, mean_img=nan, median_img=nan, w1=nan, w2=nan,
                        n=0)
        return dict(mean=float(a.mean()), median=float(np.median(a)),
                    mean_img=float(b.mean()), median_img=float(np.median(b)),
                    w1=float((a <= cell).mean()), w2=float((a <= 2 * cell).mean()), n=a.size)

    s = _stats(errs, errs_img)
    metrics = KeypointMetrics(
        num_crops=n_crops, num_keypoints=int(s["n"]),
        err_px_mean=s["mean"], err_px_median=s["median"],
        err_img_px_mean=s["mean_img"], err_img_px_median=s["median_img"],
        within_1_cell=s["w1"], within_2_cells=s["w2"],
        roi_accuracy=roi_hits / max(roi_total, 1),
        bit_accuracy=(bit_hits.double() / max(bit_total, 1)).tolist(),
    )
    if use_sym:
        ss = _stats(sym_errs, sym_errs_img)
        metrics = dataclasses.replace(
            metrics, sym_err_px_mean=ss["mean"], sym_err_px_median=ss["median"],
            sym_err_img_px_mean=ss["mean_img"], sym_err_img_px_median=ss["median_img"],
            sym_within_1_cell=ss["w1"], sym_within_2_cells=ss["w2"],
            sym_roi_accuracy=sym_roi_hits / max(roi_total, 1))
    c, e = (cal_sym_conf, cal_sym_err) if use_sym else (cal_conf, cal_err)
    if c:
        metrics.calibration = fit_confidence_calibration(torch.cat(c).numpy(),
                                                         torch.cat(e).numpy())
    if panels and panel_parts["image"]:
        metrics.panels = {k: np.concatenate(v)[:panels] for k, v in panel_parts.items()}
    return metrics


def draw_keypoint_panels(image: np.ndarray, true: np.ndarray, pred: np.ndarray,
                         roi_true: np.ndarray, roi_pred: np.ndarray, upscale: int = 2
                         ) -> np.ndarray:
    """Crops with labels and error-coloured predictions, drawn by
    :func:`dkpmv.visualize.draw_keypoint_errors` (as ``scripts/show_keypoints.py`` does).

    Labels are cyan rings, predictions dots joined to their labels, coloured by the error
    on the fixed scale of :data:`dkpmv.visualize.ERROR_BOUNDS_CELLS` (<= 1 grid cell green,
    <= 2 yellow, < 4 orange, >= 4 red); each panel's caption is its median error. The cell
    (S / 2^L) is read off the predictions, which are decoded cell centres
    (:func:`dkpmv.visualize.decoded_cell_px`); S / 32 when they are not.

    Args:
        image: (P, 3, S, S) network input (normalised as ``to_network_input``).
        true, pred: (P, N, 2) crop pixels. roi_true, roi_pred: (P, N) bool; a keypoint is
            drawn where its label (ring) or prediction (dot) is inside the crop, and
            scored where both are.
        upscale: integer zoom of the drawn panels.

    Returns:
        (P, S*upscale, S*upscale, 3) uint8 RGB.
    """
    from dkpmv.data.image_ops import INPUT_MEAN, INPUT_STD
    from dkpmv.visualize import decoded_cell_px, draw_keypoint_errors

    if image.ndim != 4 or image.shape[1] != 3:
        raise ValueError(f"image: expected shape (P, 3, S, S), got {image.shape}")
    rgb = np.clip(np.rint((image * INPUT_STD + INPUT_MEAN) * 255.0), 0, 255).astype(np.uint8)
    rgb = np.ascontiguousarray(rgb.transpose(0, 2, 3, 1))
    size = rgb.shape[1]
    cell = decoded_cell_px(pred, size) or size / 32
    return np.stack([draw_keypoint_errors(rgb[p], true[p], pred[p], roi_true[p], roi_pred[p],
                                          cell, upscale) for p in range(rgb.shape[0])])
