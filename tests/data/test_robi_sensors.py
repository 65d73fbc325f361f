import numpy as np
import pytest
import yaml

from dkpmv.data.sensors import SENSOR_NAMES, get_sensor, scale_intrinsics, sensor_config_dir


@pytest.mark.parametrize("name", SENSOR_NAMES)
def test_sensor_matches_yaml(name):
    data = yaml.safe_load((sensor_config_dir() / f"{name}.yaml").read_text())
    spec = get_sensor(name)
    for key, value in data.items():
        assert getattr(spec, key) == value, key
    K = spec.K()
    assert K[0, 0] == data["fx"] and K[1, 1] == data["fy"]
    assert K[0, 2] == data["cx"] and K[1, 2] == data["cy"]
    assert spec.image_size() == (data["width"], data["height"])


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
