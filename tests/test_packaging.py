"""A plain ``pip install .`` (no extras) can read a ROBI scene: every module-level import of
``dkpmv.data`` (cv2 included) is a core dependency of pyproject.toml.

Slow (a fresh virtual environment, no system site-packages, installed from the machine's
package index / wheel folder as configured for pip, offline here): ``make test-all``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import numpy as np
import pytest
from integration_helpers import make_scene, write_robi_scene

REPO = Path(__file__).resolve().parents[1]

READ_SCENE = """
import sys
from pathlib import Path
import dkpmv, dkpmv.data.robi as robi
assert not Path(dkpmv.__file__).is_relative_to(Path(sys.argv[2])), dkpmv.__file__
scene = robi.read_robi_scene(Path(sys.argv[1]), "ensenso")
print(len(scene.views), len(scene.instances), scene.views[0].load_image().shape)
"""


_SKIP_ANYWHERE = shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "__pycache__")


def _ignore_outputs(folder: str, names: list[str]) -> set[str]:
    """What the copy leaves out: VCS/venv/build folders anywhere, and the top level's
    rendered data and run outputs (``data/`` there, not the package's ``dkpmv/data/``)."""
    skipped = set(_SKIP_ANYWHERE(folder, names))
    if Path(folder) == REPO:
        skipped |= {"data", "outputs", "multirun"} & set(names)
    return skipped


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_install_without_extras_reads_a_robi_scene(tmp_path):
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, system_site_packages=False, clear=True).create(env_dir)
    py = env_dir / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    # torch first, pinned to the local CPU build (as the Makefile does); then the package.
    subprocess.run([str(py), "-m", "pip", "install", "-q", "torch==2.13.0"], check=True,
                   env=env, cwd=tmp_path)
    # a copy of the sources: pip builds in-tree (build/, *.egg-info) and must not touch REPO
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=_ignore_outputs)
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(src)], check=True, env=env,
                   cwd=tmp_path)
    scene = make_scene(2, 3, np.random.default_rng(0))
    scene_dir = write_robi_scene(tmp_path / "robi", "Gear", scene)
    out = subprocess.run([str(py), "-c", READ_SCENE, str(scene_dir), str(src)], env=env,
                         cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    views, instances, _ = out.stdout.split(" ", 2)
    assert (int(views), int(instances)) == (3, 2), out.stdout
    assert sys.executable != str(py)
