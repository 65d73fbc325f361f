"""Physics piles: instances of one part dropped into a bin and settled with pybullet.

Geometry is in mm everywhere in the project; pybullet runs in metres (its default
tolerances and gravity are tuned for SI), so lengths are converted at this boundary only.
The bin is a floor at z = 0 (world frame) plus four walls; its inner floor is centred on
the world origin. Concave parts collide through a convex decomposition (pybullet's V-HACD),
computed once per mesh and cached on disk by mesh hash.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from dkpmv.data.synthetic.config import SceneConfig
from dkpmv.geometry.transforms import make_transform, random_rotation
from dkpmv.io import atomic_path

__all__ = ["BinGeometry", "PileResult", "bin_geometry", "convex_decomposition", "simulate_pile"]

MM = 1.0e-3  # metres per mm


@dataclass(frozen=True)
class BinGeometry:
    """The bin as axis-aligned boxes in the world frame.

    Attributes:
        boxes_center: (5, 3) box centres, mm (floor first, then 4 walls).
        boxes_extent: (5, 3) full box sizes, mm.
        inner: (2,) inner floor size (x, y), mm; the floor top is z = 0.
        wall_height: wall height above the floor top, mm.
    """

    boxes_center: np.ndarray
    boxes_extent: np.ndarray
    inner: np.ndarray
    wall_height: float

    def meshes(self) -> list[trimesh.Trimesh]:
        """One box mesh per part (mm, world frame)."""
        out = []
        for c, e in zip(self.boxes_center, self.boxes_extent):
            out.append(trimesh.creation.box(extents=e, transform=make_transform(np.eye(3), c)))
        return out


@dataclass(frozen=True)
class PileResult:
    """A settled pile.

    Attributes:
        T_world_obj: (N, 4, 4) object -> world poses, mm, of the instances that ended inside
            the bin (instances that escaped are dropped).
        bin: the bin geometry.
        steps: physics steps simulated in total.
    """

    T_world_obj: np.ndarray
    bin: BinGeometry
    steps: int


def bin_geometry(config: SceneConfig, diameter: float) -> BinGeometry:
    """Floor and four walls for ``config`` (floor top at z = 0, centred at the origin).

    ``diameter`` (mm) of the part scales the bin when ``config.bin_units == "diameter"``.
    """
    unit = diameter if config.bin_units == "diameter" else 1.0
    ix, iy, h = (config.bin_inner_x * unit, config.bin_inner_y * unit,
                 config.bin_wall_height * unit)
    t = config.bin_wall_thickness
    ox, oy = ix + 2 * t, iy + 2 * t
    centers = np.array([
        [0.0, 0.0, -t / 2],
        [-(ix + t) / 2, 0.0, h / 2],
        [(ix + t) / 2, 0.0, h / 2],
        [0.0, -(iy + t) / 2, h / 2],
        [0.0, (iy + t) / 2, h / 2],
    ])
    extents = np.array([
        [ox, oy, t],
        [t, oy, h],
        [t, oy, h],
        [ix, t, h],
        [ix, t, h],
    ])
    return BinGeometry(centers, extents, np.array([ix, iy]), float(h))


def _mesh_hash(mesh: trimesh.Trimesh) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def default_cache_dir() -> Path:
    """``$DKPMV_CACHE`` or ``~/.cache/dkpmv``."""
    return Path(os.environ.get("DKPMV_CACHE", Path.home() / ".cache" / "dkpmv"))


def convex_decomposition(mesh: trimesh.Trimesh, method: str = "vhacd",
                         cache_dir: Path | None = None) -> Path:
    """An OBJ file (metres) of convex parts of ``mesh`` (mm) for pybullet, cached by hash.

    ``method="vhacd"`` runs pybullet's V-HACD (seconds, once per mesh); ``"hull"`` writes
    the single convex hull (exact for convex parts, an approximation for concave ones).
    Safe under concurrent workers: the file is written to a temp name and renamed.
    """
    import pybullet as p

    if method not in ("vhacd", "hull"):
        raise ValueError(f"method: expected 'vhacd' or 'hull', got {method!r}")
    cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    cache_dir = cache_dir / "collision"
    cache_dir.mkdir(parents=True, exist_ok=True)
    out = cache_dir / f"{_mesh_hash(mesh)}_{method}.obj"
    if out.is_file():
        return out
    scaled = mesh.copy()
    scaled.apply_scale(MM)
    with tempfile.TemporaryDirectory(dir=cache_dir) as tmp, atomic_path(out) as tmp_out:
        if method == "hull":
            scaled.convex_hull.export(tmp_out, file_type="obj")
        else:
            src = Path(tmp) / "in.obj"
            scaled.export(src)
            cid = p.connect(p.DIRECT)
            try:
                with _silence_stdout():
                    p.vhacd(str(src), str(tmp_out), str(Path(tmp) / "log.txt"),
                            physicsClientId=cid)
            finally:
                p.disconnect(cid)
            if not tmp_out.is_file() or tmp_out.stat().st_size == 0:
                raise RuntimeError(f"V-HACD produced no output for mesh {out.stem}")
    return out


@contextlib.contextmanager
def _silence_stdout():
    """Silence C-level stdout (V-HACD prints progress bars from C++)."""
    import sys

    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


def _add_bin(p, cid: int, geom: BinGeometry, config: SceneConfig) -> None:
    for c, e in zip(geom.boxes_center, geom.boxes_extent):
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=(e * MM / 2).tolist(),
                                       physicsClientId=cid)
        body = p.createMultiBody(0.0, shape, basePosition=(c * MM).tolist(),
                                 physicsClientId=cid)
        p.changeDynamics(body, -1, lateralFriction=config.friction,
                         restitution=config.restitution, physicsClientId=cid)


def simulate_pile(mesh: trimesh.Trimesh, config: SceneConfig, rng: np.random.Generator,
                  num_instances: int | None = None, cache_dir: Path | None = None) -> PileResult:
    """Drop instances of ``mesh`` (mm, object frame) into the bin in batches and settle them.

    Each batch starts at random orientations and x/y positions over the bin, stacked in
    height so they do not overlap; it is simulated until every body has settled
    (``config.settle_speed``/``settle_spin``) or ``max_steps_per_batch``. Deterministic
    given ``rng`` (pybullet's solver is deterministic for a fixed input).
    """
    import pybullet as p

    if num_instances is None:
        num_instances = int(rng.integers(config.min_instances, config.max_instances + 1))
    if num_instances < 1:
        raise ValueError(f"num_instances: expected >= 1, got {num_instances}")
    collision_file = convex_decomposition(mesh, config.decomposition, cache_dir)
    # Offset of the mesh's centre of mass: pybullet bodies live at their inertial frame.
    com = np.asarray(mesh.center_mass if mesh.is_watertight else mesh.centroid, dtype=float)
    radius = float(np.linalg.norm(mesh.vertices - com, axis=1).max())
    volume_m3 = float(abs(mesh.volume) if mesh.is_watertight else mesh.convex_hull.volume) * MM**3
    geom = bin_geometry(config, 2.0 * radius)
    mass = max(volume_m3 * 7800.0, 1e-3)  # steel-like density; only ratios matter

    cid = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(config.time_step, physicsClientId=cid)
        _add_bin(p, cid, geom, config)
        shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(collision_file),
                                       collisionFramePosition=(-com * MM).tolist(),
                                       physicsClientId=cid)
        bodies: list[int] = []
        steps = 0
        margin = min(radius, 0.25 * float(geom.inner.min()))
        half = np.maximum(geom.inner / 2 - margin, 1.0)
        for start in range(0, num_instances, config.drop_batch):
            n = min(config.drop_batch, num_instances - start)
            R = random_rotation(rng, n)
            xy = rng.uniform(-half, half, size=(n, 2))
            top = _pile_top(p, cid, bodies, geom)
            z = top + config.drop_height + radius + 2.0 * radius * np.arange(n)
            new = []
            for k in range(n):
                q = _quat_xyzw(R[k])
                b = p.createMultiBody(mass, shape, basePosition=(np.r_[xy[k], z[k]] * MM).tolist(),
                                      baseOrientation=q, physicsClientId=cid)
                p.changeDynamics(b, -1, lateralFriction=config.friction,
                                 restitution=config.restitution, linearDamping=0.05,
                                 angularDamping=0.05, physicsClientId=cid)
                new.append(b)
            bodies.extend(new)
            steps += _settle(p, cid, bodies, config)
        poses = []
        for b in bodies:
            pos, quat = p.getBasePositionAndOrientation(b, physicsClientId=cid)
            R_world_com = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
            t_world_com = np.asarray(pos) / MM
            # body frame = object frame shifted by com: x_world = R (x_obj - com) + t
            poses.append(make_transform(R_world_com, t_world_com - R_world_com @ com))
    finally:
        p.disconnect(cid)
    T = np.stack(poses)
    inside = _inside_bin(T, com, geom)
    return PileResult(T_world_obj=T[inside], bin=geom, steps=steps)


def _quat_xyzw(R: np.ndarray) -> list[float]:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat().tolist()  # scipy order is (x, y, z, w)


def _pile_top(p, cid: int, bodies: list[int], geom: BinGeometry) -> float:
    """Highest point (mm) of the bodies placed so far, or the bin rim."""
    top = geom.wall_height
    for b in bodies:
        lo, hi = p.getAABB(b, physicsClientId=cid)
        top = max(top, hi[2] / MM)
    return top


def _settle(p, cid: int, bodies: list[int], config: SceneConfig) -> int:
    check_every = 20
    min_steps = 60
    for step in range(1, config.max_steps_per_batch + 1):
        p.stepSimulation(physicsClientId=cid)
        if step >= min_steps and step % check_every == 0:
            moving = False
            for b in bodies:
                v, w = p.getBaseVelocity(b, physicsClientId=cid)
                if (np.linalg.norm(v) / MM > config.settle_speed
                        or np.linalg.norm(w) > config.settle_spin):
                    moving = True
                    break
            if not moving:
                return step
    return config.max_steps_per_batch


def _inside_bin(T_world_obj: np.ndarray, com: np.ndarray, geom: BinGeometry) -> np.ndarray:
    c = T_world_obj[:, :3, :3] @ com + T_world_obj[:, :3, 3]
    half = geom.inner / 2
    return (np.abs(c[:, 0]) <= half[0]) & (np.abs(c[:, 1]) <= half[1]) & (c[:, 2] > -1.0) & (
        c[:, 2] < geom.wall_height * 3)
