"""Procedural CAD models of the seven ROBI parts (trimesh + shapely + manifold3d).

Real ROBI meshes cannot be downloaded here, so each part is rebuilt from extrusions,
revolutions and booleans with the shape and size (mm) of the real part. Every builder is
deterministic and returns a watertight mesh in the object frame: centred at its
bounding-box centre, symmetry axis (if any) along z. The tessellation of every round
feature is chosen to be invariant under the declared discrete symmetries (section counts
are multiples of the rotation order, polygons start at angle 0), so the symmetries in
:mod:`dkpmv.objects.catalog` hold exactly for the discrete part.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from shapely.geometry import LineString, Polygon, box

__all__ = ["BUILDERS", "build_procedural_mesh"]


# --------------------------------------------------------------------------- primitives


def _ngon(radius: float, n: int, phase: float = 0.0) -> np.ndarray:
    """(n, 2) vertices of a regular n-gon, first vertex at angle ``phase``."""
    a = phase + 2.0 * np.pi * np.arange(n) / n
    return radius * np.column_stack([np.cos(a), np.sin(a)])


def _extrude(poly: Polygon, z0: float, z1: float) -> trimesh.Trimesh:
    """Extrude a 2D polygon (x, y) from z0 to z1."""
    mesh = trimesh.creation.extrude_polygon(poly, z1 - z0)
    mesh.apply_translation([0.0, 0.0, z0])
    return mesh


def _revolve(profile: np.ndarray, sections: int) -> trimesh.Trimesh:
    """Revolve a closed (radius, z) profile about z; returns a watertight solid."""
    profile = np.asarray(profile, dtype=np.float64)
    if not np.allclose(profile[0], profile[-1]) and (profile[0, 0] > 0 or profile[-1, 0] > 0):
        profile = np.vstack([profile, profile[:1]])
    return trimesh.creation.revolve(profile, sections=sections)


def _rings_profile(r_major: float, r_minor: float, z0: float, z1: float, pitch: float):
    """(radius, z) profile of a threaded shank approximated by V-shaped rings (solid, from
    the axis), running from z0 to z1."""
    n = max(1, int(round((z1 - z0) / pitch)))
    zs = np.linspace(z0, z1, 2 * n + 1)
    radii = np.where(np.arange(2 * n + 1) % 2 == 0, r_minor, r_major)
    radii[0] = radii[-1] = r_minor
    pts = [(0.0, z0)] + list(zip(radii, zs)) + [(0.0, z1)]
    return np.array(pts)


def _union(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.union(list(meshes), engine="manifold")


def _difference(a: trimesh.Trimesh, *b: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.difference([a, *b], engine="manifold")


def _intersection(a: trimesh.Trimesh, b: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.boolean.intersection([a, b], engine="manifold")


def _chamfered_hex(af: float, z0: float, z1: float, sections: int, top: bool = True,
                   bottom: bool = True, angle_deg: float = 30.0) -> trimesh.Trimesh:
    """Hexagonal prism (``af`` across flats, vertex at angle 0) from z0 to z1 with the
    usual 30° conical chamfer of nut/bolt-head corners at the chosen ends."""
    rc = af / np.sqrt(3.0)  # corner radius
    prism = _extrude(Polygon(_ngon(rc, 6)), z0, z1)
    r_out, r_in = rc + 0.2, 0.95 * af / 2.0
    dz = (r_out - r_in) * np.tan(np.radians(angle_deg))
    lo = [(0.0, z0), (r_in, z0), (r_out, z0 + dz)] if bottom else [(0.0, z0 - 0.1),
                                                                   (r_out, z0 - 0.1)]
    hi = [(r_out, z1 - dz), (r_in, z1), (0.0, z1)] if top else [(r_out, z1 + 0.1),
                                                               (0.0, z1 + 0.1)]
    return _intersection(prism, _revolve(np.array(lo + hi), sections))


def _finish(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Centre at the bounding-box centre (the object frame origin). The manifold output
    is kept as is: re-merging its near-coincident vertices can break watertightness."""
    mesh = trimesh.Trimesh(mesh.vertices - mesh.bounds.mean(axis=0), mesh.faces.copy(),
                           process=False)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _rot(axis: str, deg: float) -> np.ndarray:
    vec = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}[axis]
    return trimesh.transformations.rotation_matrix(np.radians(deg), vec)


# ------------------------------------------------------------------------------ parts


def gear(teeth: int = 14, module: float = 2.5, width: float = 8.0, bore: float = 8.0,
         hub_d: float = 16.0, hub_len: float = 2.5) -> trimesh.Trimesh:
    """Spur gear, ~40 mm tip diameter: ``teeth`` trapezoidal teeth (involute-like taper),
    a central bore and a hub protruding equally on both faces (so the gear is symmetric
    front/back). Symmetry: dihedral D_teeth (rotations 2π/teeth about z, flips about x)."""
    r_pitch = module * teeth / 2.0
    r_tip, r_root = r_pitch + module, r_pitch - 1.25 * module
    pitch_angle = 2.0 * np.pi / teeth
    # Tooth half-angles at root, pitch and tip radius (an involute-like bulged taper, tooth
    # thickness ~ half the circular pitch on the pitch circle). Each tooth is centred on
    # angle k·pitch_angle, so the outline is mirror-symmetric about the x axis.
    flank = ((r_root, 0.30), (r_pitch, 0.25), (r_tip, 0.15))
    pts = []
    for k in range(teeth):
        c = k * pitch_angle
        side = [(r, -h * pitch_angle) for r, h in flank]
        side += [(r, h * pitch_angle) for r, h in reversed(flank)]
        pts += [(r * np.cos(c + a), r * np.sin(c + a)) for r, a in side]
        # Root arc between this tooth and the next, one midpoint.
        m = c + pitch_angle / 2.0
        pts.append((r_root * np.cos(m), r_root * np.sin(m)))
    segs = 4 * teeth
    body = Polygon(pts, holes=[_ngon(bore / 2.0, segs)])
    hub = Polygon(_ngon(hub_d / 2.0, segs), holes=[_ngon(bore / 2.0, segs)])
    mesh = _union(
        _extrude(body, -width / 2.0, width / 2.0),
        _extrude(hub, -width / 2.0 - hub_len, width / 2.0 + hub_len),
    )
    return _finish(mesh)


def chrome_screw(d: float = 8.0, length: float = 30.0, head_af: float = 13.0,
                 head_h: float = 5.3, pitch: float = 1.25) -> trimesh.Trimesh:
    """Hex-head screw M8x30: a chamfered hexagonal head (13 mm across flats), a washer face
    and a shank whose thread is approximated by rotationally symmetric V rings.
    Symmetry: 6-fold about z (the head is hexagonal; one-sided, so no flip)."""
    sections = 48  # multiple of 6
    r_maj, r_min = d / 2.0, d / 2.0 - 0.6134 * pitch
    shank_len_plain = 4.0
    shank = _revolve(np.array([
        (0.0, -0.5), (r_maj, -0.5), (r_maj, shank_len_plain), (0.0, shank_len_plain)
    ]), sections)
    thread = _revolve(_rings_profile(r_maj, r_min, shank_len_plain - 0.1, length - 0.6, pitch),
                      sections)
    tip = _revolve(np.array([(0.0, length - 0.7), (r_min, length - 0.7), (r_min - 0.6, length),
                             (0.0, length)]), sections)
    head = _chamfered_hex(head_af, -head_h, 0.0, sections, top=False, bottom=True)
    washer = _revolve(np.array([(0.0, -0.6), (head_af / 2.0 - 0.3, -0.6),
                                (head_af / 2.0 - 0.3, 0.0), (0.0, 0.0)]), sections)
    mesh = _union(head, washer, shank, thread, tip)
    return _finish(mesh)


def eye_bolt(ring_d: float = 30.0, wire: float = 7.0, d: float = 8.0, length: float = 22.0,
             pitch: float = 1.25) -> trimesh.Trimesh:
    """Eye bolt M8: a torus ring (outer diameter ~30 mm) in the x-z plane on a collar and
    a threaded shank along z. Symmetry: 180° about z (ring plane maps onto itself)."""
    sections = 48
    r_major = (ring_d - wire) / 2.0
    ring = trimesh.creation.torus(r_major, wire / 2.0, major_sections=48, minor_sections=24)
    ring.apply_transform(_rot("x", 90.0))  # axis along y, ring in the x-z plane
    ring.apply_translation([0.0, 0.0, r_major])
    collar_top = 1.5
    collar = _revolve(np.array([(0.0, -2.5), (7.0, -2.5), (7.0, -1.0), (4.5, collar_top),
                                (0.0, collar_top)]), sections)
    r_min = d / 2.0 - 0.6134 * pitch
    shank = _revolve(_rings_profile(d / 2.0, r_min, -2.5 - length, -2.4, pitch), sections)
    mesh = _union(ring, collar, shank)
    return _finish(mesh)


def tube_fitting(hex_af: float = 14.0, hex_len: float = 10.0, tube_d: float = 10.0,
                 tube_len: float = 11.0, bore: float = 6.0, pitch: float = 1.0) -> trimesh.Trimesh:
    """Straight tube fitting: chamfered hexagonal body (14 mm across flats), equal threaded
    spigots on both ends and a through bore. Symmetry: D6 (60° about z, flips about x)."""
    sections = 48
    hex_body = _chamfered_hex(hex_af, -hex_len / 2.0, hex_len / 2.0, sections)
    r_min = tube_d / 2.0 - 0.6 * pitch
    top = _revolve(_rings_profile(tube_d / 2.0, r_min, hex_len / 2.0 - 0.1,
                                  hex_len / 2.0 + tube_len, pitch), sections)
    bottom = top.copy()
    bottom.apply_transform(_rot("x", 180.0))
    bore_cyl = _revolve(np.array([(0.0, -40.0), (bore / 2.0, -40.0), (bore / 2.0, 40.0),
                                  (0.0, 40.0)]), sections)
    mesh = _difference(_union(hex_body, top, bottom), bore_cyl)
    return _finish(mesh)


def zigzag(thickness: float = 2.5, width: float = 14.0, hole_d: float = 5.0) -> trimesh.Trimesh:
    """Zigzag bent sheet-metal part: a plate bent three times with legs of different
    lengths (in the x-z plane, extruded along y), one mounting hole and one slot.
    No symmetry."""
    path = LineString([(-22.0, 0.0), (-8.0, 0.0), (0.0, 12.0), (10.0, 12.0), (18.0, 4.0)])
    profile = path.buffer(thickness / 2.0, cap_style="flat", join_style="mitre")
    plate = _extrude(profile, -width / 2.0, width / 2.0)
    plate.apply_transform(_rot("x", 90.0))  # profile plane x-y -> x-z, extrusion along y
    hole = trimesh.creation.cylinder(radius=hole_d / 2.0, height=20.0, sections=32)
    hole.apply_translation([-15.0, 2.0, 0.0])
    slot = trimesh.creation.box(extents=[5.0, 3.0, 10.0])
    slot.apply_translation([5.0, 2.5, 12.0])
    mesh = _difference(plate, hole, slot)
    return _finish(mesh)


def din_connector(barrel_d: float = 16.0, barrel_len: float = 14.0) -> trimesh.Trimesh:
    """Circular DIN connector (plastic, panel socket): a cylindrical barrel with a keying
    groove and a pin cavity, a square flange with two diagonal mounting holes and one
    chamfered corner, and an off-centre rear housing with a cable tab. No symmetry."""
    sections = 48
    barrel = _revolve(np.array([(0.0, 0.0), (barrel_d / 2.0, 0.0), (barrel_d / 2.0, barrel_len),
                                (0.0, barrel_len)]), sections)
    cavity = _revolve(np.array([(0.0, 4.0), (5.8, 4.0), (5.8, barrel_len + 1.0),
                                (0.0, barrel_len + 1.0)]), sections)
    key = trimesh.creation.box(extents=[2.5, 3.0, barrel_len])
    key.apply_translation([0.0, barrel_d / 2.0 - 0.8, barrel_len / 2.0 + 2.0])
    pins = []
    # Five pins on a 240° arc (DIN 41524), the gap facing the key.
    for a in np.radians(np.linspace(-30.0, 210.0, 5) + 180.0):
        pin = trimesh.creation.cylinder(radius=0.6, height=7.0, sections=12)
        pin.apply_translation([3.5 * np.cos(a), 3.5 * np.sin(a), 4.0 + 3.0])
        pins.append(pin)
    flange_poly = Polygon([(-11, -11), (11, -11), (11, 7), (7, 11), (-11, 11)])
    flange = _extrude(flange_poly, -2.0, 0.0)
    holes = []
    for x, y in ((-8.0, -8.0), (8.0, 6.0)):
        h = trimesh.creation.cylinder(radius=1.5, height=10.0, sections=16)
        h.apply_translation([x, y, -1.0])
        holes.append(h)
    rear = trimesh.creation.box(extents=[14.0, 12.0, 9.0])
    rear.apply_translation([1.5, -2.0, -6.5])
    tab = trimesh.creation.box(extents=[5.0, 6.0, 4.0])
    tab.apply_translation([4.0, -6.0, -13.0])
    body = _union(barrel, key, flange, rear, tab)
    body = _difference(body, cavity, *holes)
    mesh = _union(body, *pins)
    return _finish(mesh)


def dsub_connector(flange_w: float = 31.0, flange_h: float = 12.5, flange_t: float = 1.0,
                   shell_depth: float = 6.0, wall: float = 0.6) -> trimesh.Trimesh:
    """D-sub (DE-9 size) connector: a flat flange with two mounting holes and a hollow
    trapezoidal (D) shell; the shell is the same on both faces of the flange (a
    gender-changer-like body), so the part is symmetric under 180° about z, the axis of
    mirror symmetry of the D in the flange plane. Frame: flange in the y-z plane, shell
    along ±x, D wide along y, its long side at +z."""
    # D outline in (y, z): long side 16.9 mm at top, short 14.0 mm at bottom, 8.3 mm high.
    def trapezoid(top: float, bottom: float, h: float) -> Polygon:
        return Polygon([(-bottom / 2, -h / 2), (bottom / 2, -h / 2), (top / 2, h / 2),
                        (-top / 2, h / 2)])

    outer = trapezoid(16.9, 14.0, 8.3)
    inner = trapezoid(16.9 - 2 * wall, 14.0 - 2 * wall, 8.3 - 2 * wall)
    shell_ring = outer.difference(inner)
    flange_poly = box(-flange_w / 2, -flange_h / 2, flange_w / 2, flange_h / 2)
    flange_poly = flange_poly.difference(inner)  # open window through the flange
    for y in (-12.5, 12.5):
        flange_poly = flange_poly.difference(Polygon(_ngon(1.6, 16) + [y, 0.0]))
    parts = [
        _extrude(flange_poly, -flange_t / 2, flange_t / 2),
        _extrude(shell_ring, flange_t / 2 - 0.05, flange_t / 2 + shell_depth),
        _extrude(shell_ring, -flange_t / 2 - shell_depth, -flange_t / 2 + 0.05),
    ]
    # Insulator block inside the shell on both sides (same on both: keeps the symmetry).
    insert = inner.buffer(-0.4, join_style="mitre")
    parts.append(_extrude(insert, -shell_depth + 1.5, shell_depth - 1.5))
    mesh = _union(*parts)
    # Local (y, z, x) -> object (x = mating axis, y = width, z = D symmetry axis).
    to_obj = np.array([[0, 0, 1, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=float)
    mesh.apply_transform(to_obj)
    return _finish(mesh)


BUILDERS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "tube_fitting": tube_fitting,
    "chrome_screw": chrome_screw,
    "eye_bolt": eye_bolt,
    "gear": gear,
    "zigzag": zigzag,
    "din_connector": din_connector,
    "dsub_connector": dsub_connector,
}


def build_procedural_mesh(name: str) -> trimesh.Trimesh:
    """Build the procedural mesh of object ``name`` (short name); watertight, mm."""
    if name not in BUILDERS:
        raise ValueError(f"name: unknown object {name!r}; valid: {', '.join(BUILDERS)}")
    mesh = BUILDERS[name]()
    if not mesh.is_watertight:
        raise RuntimeError(f"procedural mesh of {name!r} is not watertight")
    return mesh
