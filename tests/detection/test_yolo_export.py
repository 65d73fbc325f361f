"""YOLO export of a hand-written synthetic-layout fixture (and the Hydra script)."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from dkpmv.detection.yolo_export import YoloExportConfig, export_yolo_dataset, yolo_label_lines

REPO = Path(__file__).resolve().parents[2]


def write_frame(obj_dir: Path, stem: str, mask: np.ndarray, instances: dict) -> None:
    """A synthetic frame as DESIGN.md §5 describes it (mask ids in OpenCV channel 2)."""
    obj_dir.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(obj_dir / f"{stem}_Left.png"), (mask * 40).astype(np.uint8))
    bgr = np.zeros(mask.shape + (3,), np.uint8)
    bgr[..., 2] = mask
    bgr[..., 0] = 255 - mask  # distractor channel
    cv2.imwrite(str(obj_dir / f"{stem}_Mask.png"), bgr)
    cv2.imwrite(str(obj_dir / f"{stem}_Depth.png"), np.zeros(mask.shape, np.uint16))
    data = {"T_world2cam": np.eye(4).ravel().tolist()}
    for key, (mask_id, vis) in instances.items():
        data[key] = {
            "visibility": vis,
            "mask_id": mask_id,
            "T_world2obj": np.eye(4).ravel().tolist(),
        }
    (obj_dir / f"{stem}.json").write_text(json.dumps(data))


@pytest.fixture
def synthetic_root(tmp_path):
    root = tmp_path / "robi"
    for k in range(5):
        mask = np.zeros((50, 100), np.uint8)
        mask[10:30, 20:60] = 1  # box xyxy (19.5, 9.5, 59.5, 29.5)
        mask[40:45, 0:10] = 2
        # Object_3: mask id 3 has no pixels; Object_4: hidden (visibility 0).
        mask[0:5, 90:100] = 4
        write_frame(
            root / "Gear_synthetic",
            f"{k}",
            mask,
            {
                "Object_2": (1, 0.9),
                "Object_5": (2, 0.5),
                "Object_3": (3, 0.7),
                "Object_4": (4, 0.0),
            },
        )
    (root / "Gear_synthetic" / "9.json").write_text("{")  # incomplete frame: skipped
    return root


def test_label_line_normalisation():
    line = yolo_label_lines(np.array([[19.5, 9.5, 59.5, 29.5]]), np.array([3]), (100, 50))
    assert line == "3 0.400000 0.400000 0.400000 0.400000\n"
    assert yolo_label_lines(np.zeros((0, 4)), np.zeros(0), (10, 10)) == ""


def test_export_writes_images_labels_and_data_yaml(synthetic_root, tmp_path):
    out = tmp_path / "yolo"
    s = export_yolo_dataset(
        YoloExportConfig(
            synthetic_root=str(synthetic_root), out_dir=str(out), val_fraction=0.2, seed=1
        )
    )
    assert s.images == {"gear": {"train": 4, "val": 1}}
    assert s.boxes == {"gear": {"train": 8, "val": 2}}
    labels = sorted((out / "labels").rglob("*.txt"))
    images = sorted((out / "images").rglob("*.png"))
    assert len(labels) == len(images) == 5
    assert {p.stem for p in labels} == {p.stem for p in images} == {f"Gear_{k}" for k in range(5)}
    rows = [r.split() for r in labels[0].read_text().splitlines()]
    gear_class = "3"  # BOP obj_id 4 - 1
    assert sorted(rows) == sorted(
        [
            [gear_class, "0.400000", "0.400000", "0.400000", "0.400000"],
            [gear_class, "0.050000", "0.850000", "0.100000", "0.100000"],
        ]
    )
    y = s.data_yaml.read_text()
    assert "train: images/train" in y and "val: images/val" in y and "3: Gear" in y
    assert "0: Tube_fitting" in y and "6: DSub_connector" in y
    assert not list(out.rglob(".*.tmp"))
    with pytest.raises(FileNotFoundError, match="_synthetic"):
        export_yolo_dataset(
            YoloExportConfig(synthetic_root=str(tmp_path / "none"), out_dir=str(out))
        )


def test_export_script(synthetic_root, tmp_path):
    out = tmp_path / "yolo_script"
    r = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "export_yolo.py"),
            f"synthetic_root={synthetic_root}",
            f"out_dir={out}",
            "objects=[gear]",
            "link=symlink",
            f"hydra.run.dir={tmp_path / 'hydra'}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "gear: 5 train / 0 val images" in r.stdout  # round(0.1 * 5) = 0
    assert (out / "data.yaml").is_file()
    assert all(p.is_symlink() for p in (out / "images").rglob("*.png"))
