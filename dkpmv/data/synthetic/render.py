"""Offscreen rendering of a pile (pyrender, EGL): image, depth, instance mask, visibility.

One :class:`PileRenderer` per process (it owns an EGL context). For every view it renders
the full scene (shaded image + depth) and then each instance alone (depth only); a pixel
belongs to instance i when i's solo depth matches the scene depth there. That gives the
instance mask, the unoccluded silhouette of every instance and its visibility fraction
(visible px / silhouette px, both inside the image) from the same rasterisation, so mask
and visibility are consistent by construction.

Camera conventions: OpenCV intrinsics with pixel centres at integer coordinates are
converted once here to pyrender's OpenGL camera (its pixel centres sit at +0.5).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
np.inf = np.inf  # pyrender 0.1.45 still uses the alias removed in NumPy 2
import pyrender  # noqa: E402
import trimesh  # noqa: E402

from dkpmv.data.synthetic.config import RenderConfig  # noqa: E402
from dkpmv.geometry.camera import check_intrinsics  # noqa: E402
from dkpmv.geometry.transforms import check_transforms  # noqa: E402

__all__ = ["RenderOutput", "PileRenderer", "boxes_from_mask"]

# OpenCV camera (x right, y down, z forward) -> OpenGL camera (x right, y up, z backward).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class RenderOutput:
    """One rendered view of a pile with N instances.

    Attributes:
        image: (H, W) uint8 grayscale or (H, W, 3) uint8 RGB.
        depth: (H, W) float32 depth along the optical axis, mm; 0 where nothing was hit.
        mask: (H, W) uint16 instance ids, 1..N for instance index 0..N-1, 0 = bin/background.
        visible_pixels: (N,) pixels of each instance in ``mask``.
        silhouette_pixels: (N,) pixels of each instance rendered alone (inside the image).
        visibility: (N,) visible_pixels / silhouette_pixels, 0 where the silhouette is empty.
        boxes_visible: (N, 4) xyxy box of the visible mask (pixel edges, i.e. centres
            +-0.5), NaN where invisible.
        boxes_full: (N, 4) xyxy box of the unoccluded silhouette, NaN where empty.
    """

    image: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    visible_pixels: np.ndarray
    silhouette_pixels: np.ndarray
    visibility: np.ndarray
    boxes_visible: np.ndarray
    boxes_full: np.ndarray


def boxes_from_mask(mask: np.ndarray, n: int) -> np.ndarray:
    """(n, 4) xyxy boxes (pixel edges) of ids 1..n in ``mask`` (H, W); NaN rows if absent."""
    boxes = np.full((n, 4), np.nan)
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return boxes
    ids = mask[ys, xs].astype(np.int64) - 1
    keep = (ids >= 0) & (ids < n)
    ids, xs, ys = ids[keep], xs[keep], ys[keep]
    present = np.bincount(ids, minlength=n) > 0
    big = np.iinfo(np.int64).max
    x0 = np.full(n, big)
    y0 = np.full(n, big)
    x1 = np.full(n, -1)
    y1 = np.full(n, -1)
    np.minimum.at(x0, ids, xs)
    np.minimum.at(y0, ids, ys)
    np.maximum.at(x1, ids, xs)
    np.maximum.at(y1, ids, ys)
    boxes[present] = np.stack([x0, y0, x1, y1], axis=1)[present] + np.array(
        [-0.5, -0.5, 0.5, 0.5])
    return boxes


@dataclass
class _Appearance:
    part_material: pyrender.MetallicRoughnessMaterial
    bin_material: pyrender.MetallicRoughnessMaterial
    table_material: pyrender.MetallicRoughnessMaterial
    ambient: float
    lights: list[tuple[np.ndarray, float, np.ndarray]]  # (position mm, intensity, colour)
    headlight: float


def _sample_appearance(config: RenderConfig, rng: np.random.Generator,
                       bin_top: float) -> _Appearance:
    metal = rng.uniform() < config.metal_probability
    gray = rng.uniform(*config.base_gray)
    tint = 1.0 + rng.uniform(-0.05, 0.05, size=3)
    color = np.clip(gray * tint, 0, 1)
    if metal:
        rough, metallic = rng.uniform(*config.metal_roughness), rng.uniform(*config.metal_metalness)
    else:
        rough, metallic = rng.uniform(*config.plastic_roughness), 0.0
    part = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=[*color, 1.0], metallicFactor=float(metallic),
        roughnessFactor=float(rough))
    bg = rng.uniform(*config.bin_gray)
    bin_color = np.clip(bg * (1.0 + rng.uniform(-0.15, 0.15, size=3)), 0, 1)
    bin_mat = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=[*bin_color, 1.0], metallicFactor=0.0,
        roughnessFactor=float(rng.uniform(0.5, 1.0)))
    tg = rng.uniform(0.1, 0.7)
    table_mat = pyrender.MetallicRoughnessMaterial(
        baseColorFactor=[tg, tg, tg, 1.0], metallicFactor=0.0,
        roughnessFactor=float(rng.uniform(0.6, 1.0)))
    lights = []
    for _ in range(int(rng.integers(config.num_lights[0], config.num_lights[1] + 1))):
        pos = np.r_[rng.uniform(-400, 400, size=2), bin_top + rng.uniform(300, 900)]
        intensity = float(rng.uniform(*config.light_intensity))
        lcol = np.clip(1.0 + rng.uniform(-0.1, 0.1, size=3), 0, 1)
        lights.append((pos, intensity, lcol))
    headlight = float(rng.uniform(0.0, 0.5) * config.light_intensity[1])
    ambient = float(rng.uniform(*config.ambient))
    return _Appearance(part, bin_mat, table_mat, ambient, lights, headlight)


class PileRenderer:
    """Renders piles at a fixed image size (width, height) in pixels; reuse across scenes.

    Keep one alive per process and :meth:`close` it before making another: pyrender's EGL
    platform terminates the shared EGL display when a renderer is deleted, which breaks
    any other live renderer of the process.
    """

    def __init__(self, width: int, height: int):
        if width < 1 or height < 1:
            raise ValueError(f"width, height: expected positive, got {width}, {height}")
        self.width, self.height = int(width), int(height)
        self._renderer = pyrender.OffscreenRenderer(self.width, self.height)

    def close(self) -> None:
        """Release the EGL context."""
        if self._renderer is not None:
            self._renderer.delete()
            self._renderer = None

    def render_views(self, mesh: trimesh.Trimesh, T_world_obj: np.ndarray,
                     bin_meshes: list[trimesh.Trimesh], K: np.ndarray, T_world_cam: np.ndarray,
                     config: RenderConfig, rng: np.random.Generator,
                     grayscale: bool) -> list[RenderOutput]:
        """Render V views of one pile (one appearance sample shared by its views).

        Args:
            mesh: the part, mm, object frame.
            T_world_obj: (N, 4, 4) instance poses (object -> world), mm.
            bin_meshes: bin parts in the world frame, mm.
            K: (3, 3) OpenCV intrinsics at this renderer's resolution.
            T_world_cam: (V, 4, 4) camera -> world poses (OpenCV axes).
            config: appearance and noise randomisation.
            rng: drives appearance, lights and noise.
            grayscale: output (H, W) luminance instead of (H, W, 3) RGB.
        """
        T_world_obj = check_transforms(T_world_obj, "T_world_obj")
        T_world_cam = check_transforms(T_world_cam, "T_world_cam")
        K = check_intrinsics(K)
        if T_world_obj.ndim != 3 or T_world_cam.ndim != 3 or K.shape != (3, 3):
            raise ValueError("T_world_obj: expected (N, 4, 4), T_world_cam (V, 4, 4), K (3, 3)")
        n = len(T_world_obj)
        bin_top = max(float(m.bounds[1, 2]) for m in bin_meshes) if bin_meshes else 0.0
        app = _sample_appearance(config, rng, bin_top)

        scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 1.0], ambient_light=[app.ambient] * 3)
        part_mesh = pyrender.Mesh.from_trimesh(mesh, material=app.part_material, smooth=False)
        obj_nodes = [scene.add(part_mesh, pose=T) for T in T_world_obj]
        # Environment (bin, table): drawn in the full pass, hidden in the solo passes.
        env = []
        if bin_meshes:
            env.append(pyrender.Mesh.from_trimesh(bin_meshes, material=app.bin_material,
                                                  smooth=False))
            if config.table:
                z0 = min(float(m.bounds[0, 2]) for m in bin_meshes)
                table = trimesh.creation.box(extents=[3000.0, 3000.0, 1.0])
                table.apply_translation([0.0, 0.0, z0 - 0.5])
                env.append(pyrender.Mesh.from_trimesh(table, material=app.table_material,
                                                      smooth=False))
        for m in env:
            scene.add(m)
        for pos, intensity, col in app.lights:
            T = np.eye(4)
            T[:3, 3] = pos
            scene.add(pyrender.PointLight(color=col, intensity=intensity), pose=T)
        # Scene extent bounds the clipping planes: cameras are 300-600 mm from the bin.
        cam = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5,
                                        znear=10.0, zfar=5000.0)
        cam_node = scene.add(cam, pose=np.eye(4))
        head = scene.add(pyrender.PointLight(intensity=app.headlight), pose=np.eye(4))

        # Bounding sphere per instance to skip solo renders of instances outside the view.
        corners_obj = trimesh.bounds.corners(mesh.bounds)  # (8, 3) object-frame box
        W, H = self.width, self.height
        center_obj = mesh.bounding_sphere.primitive.center
        radius = float(mesh.bounding_sphere.primitive.radius)
        centers_world = T_world_obj[:, :3, :3] @ center_obj + T_world_obj[:, :3, 3]

        outputs = []
        for T_wc in T_world_cam:
            T_gl = T_wc @ _CV_TO_GL
            scene.set_pose(cam_node, T_gl)
            scene.set_pose(head, T_gl)
            for node in obj_nodes:
                node.mesh.is_visible = True
            for m in env:
                m.is_visible = True
            color, depth = self._renderer.render(scene)
            depth = depth.astype(np.float32)
            # Solo passes: one instance at a time, bin hidden.
            for m in env:
                m.is_visible = False
            for node in obj_nodes:
                scene.remove_node(node)
            solo = scene.add(part_mesh, pose=np.eye(4))
            mask = np.zeros((self.height, self.width), np.uint16)
            best = np.full((self.height, self.width), np.inf, np.float32)
            sil = np.zeros(n, np.int64)
            full_boxes = np.full((n, 4), np.nan)
            T_cw = np.linalg.inv(T_wc)
            c_cam = centers_world @ T_cw[:3, :3].T + T_cw[:3, 3]
            in_view = self._sphere_in_view(c_cam, radius, K)
            tol = np.float32(config.depth_tolerance)
            for i in np.flatnonzero(in_view):
                # Solo passes render only the instance's projected box (a crop camera with
                # the same rays): llvmpipe's cost is mostly per pixel, not per triangle.
                crop = self._crop_box(corners_obj, T_cw @ T_world_obj[i], K)
                if crop is None:
                    continue
                x0, y0, x1, y1 = crop
                self._renderer.viewport_width = x1 - x0 + 1
                self._renderer.viewport_height = y1 - y0 + 1
                cam.cx, cam.cy = K[0, 2] + 0.5 - x0, K[1, 2] + 0.5 - y0
                scene.set_pose(solo, T_world_obj[i])
                d_i = self._renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
                ys, xs = np.nonzero(d_i)
                if len(xs) == 0:
                    continue
                dv = d_i[ys, xs]
                ys, xs = ys + y0, xs + x0
                sil[i] = len(xs)
                full_boxes[i] = [xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5]
                ok = (dv <= depth[ys, xs] * (1 + tol)) & (dv < best[ys, xs])
                best[ys[ok], xs[ok]] = dv[ok]
                mask[ys[ok], xs[ok]] = i + 1
            self._renderer.viewport_width, self._renderer.viewport_height = W, H
            cam.cx, cam.cy = K[0, 2] + 0.5, K[1, 2] + 0.5
            scene.remove_node(solo)
            for node, T in zip(obj_nodes, T_world_obj):
                scene.add_node(node)
                scene.set_pose(node, T)
            vis_px = np.bincount(mask.ravel(), minlength=n + 1)[1:n + 1].astype(np.int64)
            with np.errstate(invalid="ignore", divide="ignore"):
                visibility = np.where(sil > 0, vis_px / np.maximum(sil, 1), 0.0)
            image = self._finish_image(color, config, rng, grayscale)
            outputs.append(RenderOutput(
                image=image, depth=depth, mask=mask, visible_pixels=vis_px,
                silhouette_pixels=sil, visibility=np.clip(visibility, 0.0, 1.0),
                boxes_visible=boxes_from_mask(mask, n), boxes_full=full_boxes))
        return outputs

    def _crop_box(self, corners_obj: np.ndarray, T_cam_obj: np.ndarray,
                  K: np.ndarray) -> tuple[int, int, int, int] | None:
        """Inclusive pixel box (x0, y0, x1, y1) bounding the projection of the object's
        bounding box (whole image if it reaches the near plane), None if off-image."""
        x = corners_obj @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
        if np.any(x[:, 2] <= 10.0):
            return 0, 0, self.width - 1, self.height - 1
        u = K[0, 0] * x[:, 0] / x[:, 2] + K[0, 1] * x[:, 1] / x[:, 2] + K[0, 2]
        v = K[1, 1] * x[:, 1] / x[:, 2] + K[1, 2]
        x0 = max(int(np.floor(u.min())) - 1, 0)
        y0 = max(int(np.floor(v.min())) - 1, 0)
        x1 = min(int(np.ceil(u.max())) + 1, self.width - 1)
        y1 = min(int(np.ceil(v.max())) + 1, self.height - 1)
        if x0 > x1 or y0 > y1:
            return None
        return x0, y0, x1, y1

    def _sphere_in_view(self, c_cam: np.ndarray, radius: float, K: np.ndarray) -> np.ndarray:
        """(N,) whether bounding spheres (camera frame, mm) may touch the image."""
        z = c_cam[:, 2]
        front = z + radius > 10.0
        zc = np.maximum(z, 1e-3)
        u = K[0, 0] * c_cam[:, 0] / zc + K[0, 2]
        v = K[1, 1] * c_cam[:, 1] / zc + K[1, 2]
        r_px = K[0, 0] * radius / np.maximum(z - radius, 1e-3)
        near = z - radius < 10.0  # sphere reaches the near plane: keep, be conservative
        inside = ((u + r_px >= -0.5) & (u - r_px <= self.width - 0.5)
                  & (v + r_px >= -0.5) & (v - r_px <= self.height - 0.5))
        return front & (inside | near)

    @staticmethod
    def _finish_image(color: np.ndarray, config: RenderConfig, rng: np.random.Generator,
                      grayscale: bool) -> np.ndarray:
        """Sensor model: optional defocus blur, additive Gaussian noise, quantisation."""
        import cv2

        img = color.astype(np.float32)
        if grayscale:
            img = img @ np.array([0.299, 0.587, 0.114], np.float32)
        if rng.uniform() < config.blur_probability:
            img = cv2.GaussianBlur(img, (3, 3), float(rng.uniform(0.3, 1.0)))
        std = float(rng.uniform(*config.noise_std))
        if std > 0:
            img = img + rng.normal(0.0, std, size=img.shape).astype(np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
