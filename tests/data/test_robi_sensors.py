import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from config_helpers import compose_config

from dkpmv.data.sensors import (
    SENSOR_NAMES,
    get_sensor,
    register_configs,
    scale_intrinsics,
    sensor_spec,
)

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", SENSOR_NAMES)
def test_composed_sensor_group_is_the_full_spec(name, tmp_path):
    """configs/sensor/<name>.yaml composes to every SensorSpec field with the packaged
    values; a field override reaches the spec; a typo fails at composition."""
    shutil.copytree(REPO / "configs" / "sensor", tmp_path / "sensor")
    (tmp_path / "app.yaml").write_text("defaults:\n  - sensor: ensenso\n  - _self_\n")

    def compose(overrides):
        return compose_config("app", overrides, register=register_configs, config_dir=tmp_path)

    assert sensor_spec(compose([f"sensor={name}"]).sensor) == get_sensor(name)
    spec = sensor_spec(compose([f"sensor={name}", "sensor.cx=400.5"]).sensor)
    assert spec.cx == 400.5 and spec.K()[0, 2] == 400.5 and spec.fx == get_sensor(name).fx
    with pytest.raises(Exception, match="cxx"):
        compose([f"sensor={name}", "sensor.cxx=1"])


def test_sensors_need_no_configs_folder(tmp_path):
    """get_sensor reads no file: a copy of the package without the repository's configs/
    (as an installed package has) gives the same specs."""
    shutil.copytree(REPO / "dkpmv", tmp_path / "dkpmv",
                    ignore=shutil.ignore_patterns("__pycache__"))
    code = ("from dkpmv.data.sensors import get_sensor; import dkpmv; print(dkpmv.__file__); "
            "print(get_sensor('realsense').cx, get_sensor('ensenso').fx)")
    run = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                         text=True, env={"PYTHONPATH": str(tmp_path), "PATH": ""})
    assert run.returncode == 0, run.stderr[-2000:]
    file, values = run.stdout.splitlines()
    assert Path(file).parent == tmp_path / "dkpmv" and not (tmp_path / "configs").exists()
    assert values == f"{get_sensor('realsense').cx} {get_sensor('ensenso').fx}"


def test_design_values():
    """DESIGN.md §5 intrinsics and folders."""
    e, r = get_sensor("Ensenso"), get_sensor("realsense")
    assert (e.folder, e.image_dir, e.image_prefix, e.grayscale) == ("Ensenso", "Stereo", "LEFT_",
                                                                    True)
    assert (r.folder, r.image_dir, r.image_prefix, r.grayscale) == ("RealSense", "Color", "RGB_",
                                                                    False)
    assert e.image_size() == (1280, 1024) and r.image_size() == (1280, 720)
    np.testing.assert_allclose([e.fx, e.cx, e.cy], [1083.097046, 379.326874, 509.437195])
    np.testing.assert_allclose([r.fx, r.cx, r.cy], [923.844666, 644.324097, 361.015259])


def test_unknown_sensor_lists_valid():
    with pytest.raises(ValueError, match="ensenso"):
        get_sensor("kinect")
    with pytest.raises(ValueError, match="missing fields \\['cx'"):
        sensor_spec({k: v for k, v in vars(get_sensor("ensenso")).items() if k != "cx"})
    with pytest.raises(ValueError, match=r"sensor: unknown key\(s\) \['cxx'\]"):
        sensor_spec({**vars(get_sensor("ensenso")), "cxx": 1.0})


@pytest.mark.parametrize("scale", [0.5, 0.25, 0.1])
def test_scaled_intrinsics_follow_resize(scale):
    """A point's pixel in the resized image = the resize map of its full-res pixel."""
    spec = get_sensor("ensenso")
    x = np.array([12.0, -30.0, 400.0])
    uv_full = (spec.K() @ x)[:2] / x[2]
    uv_small = (spec.K(scale) @ x)[:2] / x[2]
    np.testing.assert_allclose(uv_small, (uv_full + 0.5) * scale - 0.5)
    w, h = spec.image_size(scale)
    assert (w, h) == (round(1280 * scale), round(1024 * scale))
    with pytest.raises(ValueError, match="scale"):
        scale_intrinsics(spec.K(), 0.0)
