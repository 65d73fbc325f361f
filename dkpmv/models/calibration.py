"""Confidence calibration: the keypoint network's confidence turned into solver weights.

The network's per-keypoint confidence (ROI probability x bit certainty,
:func:`dkpmv.models.keypoint_net.bit_confidence`) orders keypoints well by their error but
is not a variance: on a 60-minute ``model=tiny`` Zigzag network it spans only 0.3-0.84,
while the median error of the least and the most confident tenth differ 4x (13.4 vs 3.1
px). Used directly as weights it barely separates good keypoints from wrong coarse bits.

:func:`fit_confidence_calibration` measures, on held-out crops with known labels, the noise
scale sigma(c) (px per coordinate, crop pixels) as a non-increasing function of the
confidence c; :meth:`ConfidenceCalibration.weights` then gives inverse-variance weights
``(sigma_best / sigma(c))²`` in (0, 1], what weighted least squares expects. The fit is
stored in the checkpoint (``confidence_calibration``) by training and by
``scripts/export_weights.py``; :class:`~dkpmv.models.predictor.KeypointPredictor` applies
it. NumPy only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ConfidenceCalibration", "fit_confidence_calibration", "isotonic_decreasing"]

# Median of the chi distribution with 2 degrees of freedom (Rayleigh): median error =
# 1.1774 sigma for isotropic Gaussian pixel noise of sigma per coordinate.
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


def isotonic_decreasing(y: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares non-increasing fit of ``y`` (B,) (pool adjacent violators)."""
    y = np.asarray(y, dtype=np.float64)
    w = np.ones_like(y) if w is None else np.asarray(w, dtype=np.float64)
    values: list[float] = []
    weights: list[float] = []
    counts: list[int] = []
    for yi, wi in zip(y, w):
        values.append(float(yi))
        weights.append(float(wi))
        counts.append(1)
        while len(values) > 1 and values[-2] < values[-1]:  # a violation of "non-increasing"
            wsum = weights[-2] + weights[-1]
            merged = (values[-2] * weights[-2] + values[-1] * weights[-1]) / wsum
            values[-2:] = [merged]
            weights[-2:] = [wsum]
            counts[-2:] = [counts[-2] + counts[-1]]
    return np.repeat(values, counts)


@dataclass(frozen=True)
class ConfidenceCalibration:
    """Noise scale as a function of the network's confidence.

    Attributes:
        confidence: (B,) increasing knots: the median confidence of each fitting bin.
        sigma_px: (B,) non-increasing noise scale at the knots, px per coordinate, in crop
            pixels (linear in between, constant beyond the ends).
        num_keypoints: how many labelled keypoints the fit used.
    """

    confidence: np.ndarray
    sigma_px: np.ndarray
    num_keypoints: int = 0

    def __post_init__(self) -> None:
        c = np.asarray(self.confidence, dtype=np.float64).reshape(-1)
        s = np.asarray(self.sigma_px, dtype=np.float64).reshape(-1)
        if c.shape != s.shape or c.size < 1:
            raise ValueError(
                f"ConfidenceCalibration: expected confidence and sigma_px of one shape (B,), "
                f"B >= 1, got {c.shape} and {s.shape}"
            )
        if np.any(np.diff(c) < 0) or not np.all(np.isfinite(c)):
            raise ValueError("ConfidenceCalibration.confidence: expected finite, increasing knots")
        if not np.all(s > 0) or np.any(np.diff(s) > 1e-9 * s.max()):
            raise ValueError("ConfidenceCalibration.sigma_px: expected positive, non-increasing")
        object.__setattr__(self, "confidence", c)
        object.__setattr__(self, "sigma_px", s)

    def sigma(self, confidence: np.ndarray) -> np.ndarray:
        """Noise scale (crop px per coordinate) at ``confidence`` (any shape)."""
        return np.interp(np.asarray(confidence, dtype=np.float64), self.confidence, self.sigma_px)

    def weights(self, confidence: np.ndarray) -> np.ndarray:
        """Inverse-variance weights in (0, 1] (1 at the most reliable confidence), same shape."""
        return (self.sigma_px[-1] / self.sigma(confidence)) ** 2

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, for checkpoints and manifests."""
        return {"confidence": [round(float(v), 6) for v in self.confidence],
                "sigma_px": [round(float(v), 6) for v in self.sigma_px],
                "num_keypoints": int(self.num_keypoints)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ConfidenceCalibration:
        """Inverse of :meth:`to_dict`; a missing field raises a KeyError naming it."""
        for key in ("confidence", "sigma_px"):
            if key not in data:
                raise KeyError(f"confidence_calibration: missing field {key!r}")
        return cls(np.asarray(data["confidence"]), np.asarray(data["sigma_px"]),
                   int(data.get("num_keypoints", 0)))


def fit_confidence_calibration(
    confidence: np.ndarray, errors_px: np.ndarray, bins: int = 10, min_per_bin: int = 50
) -> ConfidenceCalibration | None:
    """Fit sigma(confidence) on labelled keypoints.

    Args:
        confidence: (K,) the network's confidence of K labelled keypoints.
        errors_px: (K,) their Euclidean errors against the labels, crop px (for a
            symmetric object: against the symmetry-aware label set).
        bins: equal-count confidence bins (fewer when there are not ``min_per_bin``
            keypoints per bin).
        min_per_bin: keypoints a bin needs.

    Returns:
        The calibration (bin scale = median error / Rayleigh median, made non-increasing
        in the confidence by isotonic regression), or None with fewer than ``min_per_bin``
        finite pairs.
    """
    c = np.asarray(confidence, dtype=np.float64).reshape(-1)
    e = np.asarray(errors_px, dtype=np.float64).reshape(-1)
    if c.shape != e.shape:
        raise ValueError(
            f"confidence and errors_px: expected one shape, got {c.shape} and {e.shape}")
    ok = np.isfinite(c) & np.isfinite(e)
    c, e = c[ok], e[ok]
    n_bins = min(int(bins), len(c) // max(int(min_per_bin), 1))
    if n_bins < 1:
        return None
    order = np.argsort(c, kind="stable")
    c, e = c[order], e[order]
    parts = np.array_split(np.arange(len(c)), n_bins)
    knots = np.array([np.median(c[p]) for p in parts])
    sigma = np.array([np.median(e[p]) for p in parts]) / _RAYLEIGH_MEDIAN
    sigma = np.maximum(sigma, 1e-3)  # a perfect bin still has a positive scale
    sigma = isotonic_decreasing(sigma, np.array([len(p) for p in parts], dtype=np.float64))
    return ConfidenceCalibration(knots, sigma, num_keypoints=len(c))
