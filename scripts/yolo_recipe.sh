#!/bin/sh
# Train the paper's off-the-shelf detector (Ultralytics YOLO11n) for one object, on CPU.
#
#   scripts/yolo_recipe.sh [OBJECT] [MINUTES]        # defaults: gear 20
#   YOLO_VENV=/path/to/venv scripts/yolo_recipe.sh zigzag 60
#
# What it does:
#   a. exports <repo>/data/synthetic/<Obj>_synthetic in YOLO format with the project's
#      exporter (scripts/export_yolo.py, images symlinked) to outputs/yolo/<object>/data;
#   b. trains YOLO11n FROM ITS MODEL YAML (yolo11n.yaml: random init, no pretrained
#      weights) as one class (single_cls), imgsz 640 (the renders are 640x512), on CPU,
#      workers=0, ONE thread, for MINUTES of training (ultralytics' `time=`, in hours:
#      it re-estimates the epoch count after the first epoch), into
#      outputs/yolo/<object>/train/yolo11n;
#   c. prints where best.pt is. Evaluate it with
#      python scripts/eval_robi.py object=<object> views=4 checkpoint=pretrained \
#        detector=yolo detector.config.weights=<best.pt> detector.config.imgsz=640 \
#        detector.config.device=cpu
#      (a single-class model's boxes take the scene's class, dkpmv.detection.yolo).
#
# What it needs: the renders (scripts/render_synthetic.py object=<object> split=train) and
# a venv OUTSIDE the project's .venv (ultralytics needs torchvision, which the project venv
# must not get) holding torch + torchvision, ultralytics and dkpmv:
#   python3.11 -m venv /work/yolo-venv
#   /work/yolo-venv/bin/pip install torch==2.14.1 torchvision==0.29.1
#   /work/yolo-venv/bin/pip install ultralytics
#   /work/yolo-venv/bin/pip install --no-deps -e .
#   /work/yolo-venv/bin/pip install numpy scipy 'hydra-core>=1.3,<1.4' 'omegaconf>=2.3,<2.4' \
#     tqdm tensorboard pillow trimesh shapely mapbox-earcut manifold3d pybullet \
#     pyrender==0.1.45 PyOpenGL pytest hypothesis pytest-timeout   # pyproject deps less torch
#   /work/yolo-venv/bin/pip install poselib   # eval_robi's baseline solvers (cv2: ultralytics)
# Nothing is downloaded while it runs: YOLO_OFFLINE=1, no AMP check (amp=False, CPU),
# plots=False, the font fetch of ultralytics' dataset check is stubbed out, and any DNS
# lookup of a non-local host is refused and printed as "[yolo_recipe] blocked network".
#
# How long (one core of the 2-core x86_64 dev machine, two other jobs running): the export
# of Gear's 800 frames takes seconds; training takes MINUTES plus the final validation
# (~15 s). An epoch (720 images, batch 8) is ~3.7 s/iteration, ~5.5 min + ~15 s val, so
# MINUTES=20 gives 4 epochs (val mAP50 0.19 for gear): enough to exercise the path, far
# from a converged detector, which wants hours here (or a GPU).
set -e

OBJ=${1:-gear}
MINUTES=${2:-20}
YOLO_VENV=${YOLO_VENV:-/work/yolo-venv}
REPO=$(cd "$(dirname "$0")/.." && pwd)
PY="$YOLO_VENV/bin/python"
OUT="$REPO/outputs/yolo/$OBJ"

# One thread everywhere (torch, OpenMP, BLAS, OpenCV through ultralytics' NUM_THREADS).
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMEXPR_MAX_THREADS=1
# No online checks, settings sync or analytics; settings live with the run.
export YOLO_OFFLINE=1 YOLO_CONFIG_DIR="$OUT/ultralytics_config"

if ! "$PY" -c "import ultralytics, torchvision, dkpmv" 2>/dev/null; then
    echo "yolo_recipe: $PY cannot import ultralytics, torchvision and dkpmv; see the header" >&2
    exit 1
fi
mkdir -p "$OUT" "$YOLO_CONFIG_DIR"

echo "== export $OBJ -> $OUT/data"
"$PY" "$REPO/scripts/export_yolo.py" \
    synthetic_root="$REPO/data/synthetic" out_dir="$OUT/data" "objects=[$OBJ]" \
    link=symlink hydra.run.dir="$OUT/export_hydra"

echo "== train yolo11n.yaml for $MINUTES min (CPU, 1 thread)"
"$PY" - "$OUT" "$MINUTES" <<'EOF'
import socket
import sys
import time

out, minutes = sys.argv[1], float(sys.argv[2])
_getaddrinfo = socket.getaddrinfo


def _local_only(host, *args, **kwargs):
    if host not in (None, "", "localhost", "127.0.0.1", "::1"):
        print(f"[yolo_recipe] blocked network lookup of {host!r}", flush=True)
        raise OSError(f"yolo_recipe: no network ({host})")
    return _getaddrinfo(host, *args, **kwargs)


socket.getaddrinfo = _local_only

import torch  # noqa: E402

torch.set_num_threads(1)
torch.set_num_interop_threads(1)
import ultralytics.data.utils as data_utils  # noqa: E402
import ultralytics.utils.torch_utils as torch_utils  # noqa: E402
from ultralytics import YOLO  # noqa: E402

torch_utils.NUM_THREADS = 1  # select_device(cpu) calls torch.set_num_threads(NUM_THREADS)
data_utils.check_font = lambda *a, **k: None  # it would fetch Arial.ttf; plots=False

t0 = time.time()
model = YOLO("yolo11n.yaml")  # architecture only, random initialisation
model.train(
    data=f"{out}/data/data.yaml",
    single_cls=True,
    imgsz=640,
    epochs=1000,  # upper bound; `time` decides
    time=minutes / 60.0,
    batch=8,
    warmup_epochs=1,
    device="cpu",
    workers=0,
    pretrained=False,
    amp=False,
    plots=False,
    project=f"{out}/train",
    name="yolo11n",
    exist_ok=True,
    seed=0,
    verbose=True,
)
tr = model.trainer
print(f"[yolo_recipe] trained {tr.epoch + 1} epochs in {(time.time() - t0) / 60:.1f} min "
      f"(incl. final val); best: {tr.best}")
EOF

BEST="$OUT/train/yolo11n/weights/best.pt"
test -f "$BEST"
echo "best.pt: $BEST"
