"""dkpmv.io: atomic writes leave either the old file or the new one, never a part."""

import json
import os
import stat

import pytest
from omegaconf import OmegaConf

from dkpmv.io import (
    atomic_path,
    atomic_torch_save,
    atomic_write_json,
    atomic_write_text,
    to_container,
)


def test_write_creates_folder_and_leaves_no_temporary(tmp_path):
    out = atomic_write_text(tmp_path / "a" / "b.txt", "hello")
    assert out.read_text() == "hello"
    assert sorted(p.name for p in out.parent.iterdir()) == ["b.txt"]
    assert stat.S_IMODE(os.stat(out).st_mode) == 0o644


def test_error_keeps_the_old_file_and_removes_the_temporary(tmp_path):
    target = tmp_path / "t.json"
    atomic_write_json(target, {"v": 1})
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert json.loads(target.read_text()) == {"v": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["t.json"]


def test_json_keeps_nan_and_ends_with_newline(tmp_path):
    text = atomic_write_json(tmp_path / "n.json", {"x": float("nan")}).read_text()
    assert text.endswith("\n") and "NaN" in text


def test_torch_save_round_trip(tmp_path):
    torch = pytest.importorskip("torch")
    path = atomic_torch_save({"w": torch.arange(3)}, tmp_path / "m.pt")
    assert torch.load(path)["w"].tolist() == [0, 1, 2]


def test_to_container_resolves_and_passes_plain_values_through():
    cfg = OmegaConf.create({"a": 2, "b": "${a}", "c": [1, {"d": "${a}"}]})
    assert to_container(cfg) == {"a": 2, "b": 2, "c": [1, {"d": 2}]}
    assert to_container(cfg.c) == [1, {"d": 2}]
    plain = {"k": 1}
    assert to_container(plain) is plain

