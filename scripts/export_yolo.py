"""Write the synthetic training set in YOLO format, to train the paper's off-the-shelf detector.

    python scripts/export_yolo.py synthetic_root=data/robi out_dir=data/yolo
    python scripts/export_yolo.py objects=[gear,zigzag] val_fraction=0.2 link=symlink
    yolo detect train data=data/yolo/data.yaml model=yolo11s.pt imgsz=1280   # needs ultralytics

Reads ``<synthetic_root>/<Obj>_synthetic`` (dkpmv.data.robi), boxes from the instance masks;
see dkpmv.detection.yolo_export for the layout; options: its YoloExportConfig.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from dkpmv.detection.yolo_export import export_yolo_dataset, register_configs, yolo_export_config

register_configs()


@hydra.main(version_base=None, config_name="export_yolo")
def main(cfg: DictConfig) -> None:
    summary = export_yolo_dataset(yolo_export_config(cfg))
    for name, per in summary.images.items():
        print(
            f"{name}: {per['train']} train / {per['val']} val images, "
            f"{summary.boxes[name]['train'] + summary.boxes[name]['val']} boxes"
        )
    print(f"wrote {summary.data_yaml}")


if __name__ == "__main__":
    main()
