"""A small CenterNet-style detector for bins of identical parts (torch only, CPU-fast).

Conventions:

- Input: (B, C, H, W) float32 images normalised by :func:`preprocess_images` (C = 1 for
  grayscale, the Ensenso's kind; colour images are converted), H and W multiples of
  ``CenterNetConfig.size_divisor`` (32: the images are zero-padded bottom/right).
- Output grid: stride R = 4. Output cell (i, j) covers the input pixels
  [jR - 0.5, (j+1)R - 0.5) x [iR - 0.5, (i+1)R - 0.5) (pixel centres at integers, as in
  :mod:`dkpmv.data.boxes`); an image point x lies at the continuous grid coordinate
  f = (x + 0.5) / R, its cell is floor(f) and its *offset* f - floor(f) in [0, 1).
- Heads at stride 4 (:class:`CenterNetOutput`): per class a centre heatmap (logits); the
  box size as log(w / R), log(h / R); the sub-pixel offset of the centre in its cell.
- Targets (:func:`encode_targets`): one elliptical Gaussian per object, peak exactly 1 at
  its centre cell, sigma = ``gaussian_alpha`` x (box side / R) / 6 per axis (TTFNet's
  box-sized Gaussians; CenterNet's radius rule gives similar widths), element-wise max
  over objects. Size and offset are regressed, as in TTFNet, at every cell where an
  object's Gaussian is at least ``reg_level`` (the cell belongs to the object whose
  Gaussian is highest there), weighted by that Gaussian: the offset target of a cell is
  the vector from the cell to the object's centre in cells (in [0, 1) at the centre cell,
  the one decoding reads), so one object gives ~10 regression samples instead of
  CenterNet's one. Objects passed as *ignore* boxes (heavily occluded parts) zero the
  heatmap loss around their centres (where their Gaussian exceeds ``ignore_level``), so
  the network is neither rewarded nor punished for firing on them.
- Loss (:func:`centernet_loss`): CenterNet's penalty-reduced focal loss on the heatmap
  (alpha 2, beta 4) normalised by the number of objects, and L1 on log-size and offset
  weighted by the regression weights and normalised by their sum.
- Decoding (:func:`decode_output`): sigmoid, 3x3 max-pool peak NMS, top-k, score
  threshold, boxes xyxy in input pixels, optional greedy box NMS (touching parts whose
  peaks survive both) via :func:`box_nms`.

Modules: :mod:`.config` (configs), :mod:`.network` (:class:`CenterNet`, about 0.12 M
parameters), :mod:`.targets` (target encoding and the loss), :mod:`.decode` (decoding and
NMS), :mod:`.inputs` (preprocessing), :mod:`.checkpoint` (checkpoints); this package
exports their public names.
"""

from dkpmv.detection.centernet.checkpoint import (
    CHECKPOINT_KIND,
    LoadedDetector,
    checkpoint_entries,
    load_detector_checkpoint,
)
from dkpmv.detection.centernet.config import (
    OUTPUT_STRIDE,
    CenterNetConfig,
    PreprocessConfig,
    config_dict,
)
from dkpmv.detection.centernet.decode import (
    DecodedBoxes,
    box_nms,
    decode_output,
    flip_input,
    merge_flipped,
)
from dkpmv.detection.centernet.inputs import PreparedBatch, preprocess_images
from dkpmv.detection.centernet.network import CenterNet, CenterNetOutput
from dkpmv.detection.centernet.targets import (
    CenterNetLosses,
    CenterNetTargets,
    centernet_loss,
    encode_targets,
)

__all__ = [
    "CenterNetConfig",
    "PreprocessConfig",
    "CenterNet",
    "CenterNetOutput",
    "CenterNetTargets",
    "CenterNetLosses",
    "DecodedBoxes",
    "encode_targets",
    "centernet_loss",
    "decode_output",
    "flip_input",
    "merge_flipped",
    "box_nms",
    "preprocess_images",
    "PreparedBatch",
    "config_dict",
    "checkpoint_entries",
    "load_detector_checkpoint",
    "LoadedDetector",
    "CHECKPOINT_KIND",
    "OUTPUT_STRIDE",
]
