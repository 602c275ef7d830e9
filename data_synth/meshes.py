"""Procedural meshes (trimesh), mm: the outdoor units of the catalogue and the things
around them on the line.

A product is a list of Parts in its object frame (cell.md): origin at the top plate's
bottom-left corner, x along the width, y along the depth (to the back), z up; the body
lies at z < 0. The top plate's flat top face is exactly [0, W] x [0, D] at z = 0, so
its corners are the labelled corners TL (0, D, 0), TR (W, D, 0), BR (W, 0, 0),
BL (0, 0, 0). Around it the sheet bends down with the configured edge radius into a
lip that overhangs the body by that radius, as a real folded top cover does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from mixline import se3
from mixline.config import Face, FaceFeature, Product


@dataclass(frozen=True)
class Part:
    """One piece of a scene's geometry.

    name: what it is ("top", "body", "fan_grilles[0].blade", ...).
    mesh: its triangles in the owner's frame (object frame for a product), mm.
    kind: which material it takes: "paint", "top", "top_face", "dark", "plastic", "grille",
        "label", "sticker", "metal", "cardboard", "rubber", "belt", "floor", "rail".
    uv: (V, 2) texture coordinates per vertex for textured kinds, or None: the renderer
        then projects textures onto the mesh's faces at texture_mm per repeat.
    """

    name: str
    mesh: trimesh.Trimesh
    kind: str
    uv: np.ndarray | None = None


# -- building blocks ----------------------------------------------------------------------


def box(lo_mm, hi_mm) -> trimesh.Trimesh:
    """Axis-aligned box between corners lo_mm (3,) and hi_mm (3,)."""
    return trimesh.creation.box(bounds=np.array([lo_mm, hi_mm], dtype=float))


def quad(width_mm: float, height_mm: float) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A width x height rectangle centred at the origin in the xy plane, facing +z, with
    texture coordinates that show a texture upright: its first row at +y, first column
    at -x (pyrender puts an image's last row at t = 0)."""
    w, h = width_mm / 2, height_mm / 2
    vertices = np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    return trimesh.Trimesh(vertices, faces, process=False), uv


def tube(path_mm: np.ndarray, radius_mm: float, sections: int = 8) -> trimesh.Trimesh:
    """A tube of radius_mm along the polyline path_mm (N, 3), open at the ends."""
    path = np.asarray(path_mm, float)
    tangents = np.gradient(path, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0])
    if np.all(np.abs(tangents @ ref) > 0.9):
        ref = np.array([1.0, 0.0, 0.0])
    angles = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    rings = []
    normal = np.cross(tangents[0], ref)
    for t, p in zip(tangents, path, strict=True):
        normal = normal - (normal @ t) * t  # carry the previous normal along (no twist)
        if np.linalg.norm(normal) < 1e-6:
            normal = np.cross(t, ref)
        normal /= np.linalg.norm(normal)
        binormal = np.cross(t, normal)
        rings.append(
            p + radius_mm * (np.cos(angles)[:, None] * normal + np.sin(angles)[:, None] * binormal)
        )
    vertices = np.concatenate(rings)
    faces = []
    for i in range(len(path) - 1):
        for j in range(sections):
            a, b = i * sections + j, i * sections + (j + 1) % sections
            c, d = a + sections, b + sections
            faces += [[a, b, d], [a, d, c]]
    return trimesh.Trimesh(vertices, np.array(faces), process=False)


def rounded_slab(lo_mm, hi_mm, radius_mm: float) -> trimesh.Trimesh:
    """The box [lo, hi] grown by radius_mm on its four sides, its top and bottom staying
    at hi[2] and lo[2]: the convex hull of spheres at the corners of the box shrunk by
    the radius vertically. Its flat top face is exactly [lo.x, hi.x] x [lo.y, hi.y] at z = hi.z."""
    lo, hi = np.asarray(lo_mm, float), np.asarray(hi_mm, float)
    r = float(radius_mm)
    if r <= 0:
        return box(lo, hi)
    sphere = trimesh.creation.uv_sphere(radius=r, count=[8, 12]).vertices
    centres = [
        [x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2] + r, hi[2] - r)
    ]
    points = np.concatenate([sphere + c for c in centres])
    return trimesh.convex.convex_hull(points)


def face_frame(product: Product, face: Face, uv_mm, out_mm: float = 0.0) -> np.ndarray:
    """T_object_face (4, 4): a frame on one face of the body at its (u, v) coordinates
    (mixline.config.FACE_AXES), x to the right and y up as seen from outside, z out of
    the face, lifted out_mm from the face."""
    W, D = product.width_mm, product.depth_mm
    u, v = uv_mm
    origin, normal = {
        "front": ([u, 0.0, v], [0.0, -1.0, 0.0]),
        "back": ([u, D, v], [0.0, 1.0, 0.0]),
        "left": ([0.0, u, v], [-1.0, 0.0, 0.0]),
        "right": ([W, u, v], [1.0, 0.0, 0.0]),
    }[face]
    z = np.array(normal)
    y = np.array([0.0, 0.0, 1.0])
    R = np.column_stack([np.cross(y, z), y, z])
    return se3.make_T(R, np.array(origin) + out_mm * z)


def _on_face(mesh: trimesh.Trimesh, T_object_face: np.ndarray) -> trimesh.Trimesh:
    out = mesh.copy()
    out.apply_transform(T_object_face)
    return out


# -- the product ---------------------------------------------------------------------------


def product_parts(product: Product) -> list[Part]:
    """Every part of one outdoor unit, in its object frame (module docstring)."""
    W, D, H = product.width_mm, product.depth_mm, product.height_mm
    lip = max(product.top_plate.lip_mm, 1.0)
    r = min(product.top_plate.edge_radius_mm, lip / 2)
    base_h = min(50.0, H / 8)
    top, top_uv = quad(W, D)  # textured with the plate's marks (textures.top_face)
    parts = [
        Part("top", top.apply_translation([W / 2, D / 2, 0.0]), "top_face", top_uv),
        Part("top_plate", _without_top_face(rounded_slab([0, 0, -lip], [W, D, 0], r)), "top"),
        Part("body", box([0, 0, -H + base_h], [W, D, -lip / 2]), "paint"),
        Part("base", box([-8, 10, -H], [W + 8, D - 10, -H + base_h]), "dark"),
    ]
    for i, grille in enumerate(product.fan_grilles):
        parts += _fan_grille(
            product,
            grille.face,
            grille.centre_mm,
            grille.diameter_mm,
            grille.blades,
            f"fan_grilles[{i}]",
        )
    side = product.side_panel
    (u0, u1), (v0, v1) = product.face_extent(side.face)
    T = face_frame(product, side.face, [(u0 + u1) / 2, (v0 + v1) / 2 - base_h / 2])
    panel = box(
        [-(u1 - u0) / 2 + 12, -(v1 - v0 - base_h) / 2 + 15, 0],
        [(u1 - u0) / 2 - 12, (v1 - v0 - base_h) / 2 - 20, 1.0],
    )
    parts.append(Part("side_panel", _on_face(panel, T), "paint"))
    parts.append(_face_box(product, side.valve_cover, 22.0, "side_panel.valve_cover", "paint"))
    for i, handle in enumerate(product.handles):
        parts.append(_face_box(product, handle, 10.0, f"handles[{i}]", "dark"))
    lab = product.label
    mesh, uv = quad(*lab.size_mm)
    parts.append(
        Part(
            "label", _on_face(mesh, face_frame(product, lab.face, lab.centre_mm, 0.8)), "label", uv
        )
    )
    return parts


def sticker_parts(product: Product, side_mm: float = 40.0) -> list[Part]:
    """A circle-and-axes sticker (textures.sticker) on every target: centred on it, its
    axes along the target's x and y, on the face just outside the unit (the target's z
    points into the unit)."""
    parts = []
    for target in product.targets:
        T_object_target = target.T_object_target.T
        mesh, uv = quad(side_mm, side_mm)
        # The quad faces +z and shows the texture's right along +x, its rows down -y;
        # turn it to face -z_target with the texture's x along x_target, rows along y_target.
        flip = se3.make_T(se3.Rx(np.pi), [0.0, 0.0, -1.2])
        mesh.apply_transform(se3.compose(T_object_target, flip))
        parts.append(Part(f"sticker:{target.name}", mesh, "sticker", uv))
    return parts


def merged_by_kind(parts: list[Part]) -> list[Part]:
    """Parts of the same kind joined into one (fewer draw calls); textured parts with their
    own uv stay as they are. The top face stays a part of its own."""
    out, groups = [], {}
    for p in parts:
        if p.uv is not None or p.name == "top":
            out.append(p)
        else:
            groups.setdefault(p.kind, []).append(p)
    for kind, group in groups.items():
        mesh = trimesh.util.concatenate([p.mesh for p in group])
        out.append(Part("+".join(p.name for p in group), mesh, kind))
    return out


def _without_top_face(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The mesh minus its facets lying in z = max z with normal +z (drawn as its own part)."""
    z_top = mesh.vertices[:, 2].max()
    on_top = np.all(np.abs(mesh.vertices[mesh.faces][:, :, 2] - z_top) < 1e-9, axis=1)
    keep = ~(on_top & (mesh.face_normals[:, 2] > 0.999))
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)


def _face_box(product: Product, feat: FaceFeature, depth_mm: float, name: str, kind: str) -> Part:
    w, h = feat.size_mm
    mesh = box([-w / 2, -h / 2, 0.0], [w / 2, h / 2, depth_mm])
    return Part(name, _on_face(mesh, face_frame(product, feat.face, feat.centre_mm)), kind)


def _fan_grille(product, face, centre_mm, diameter_mm, blades, name) -> list[Part]:
    R = diameter_mm / 2
    T = face_frame(product, face, centre_mm)
    parts = [
        Part(
            f"{name}.opening",
            trimesh.creation.cylinder(R, 1.0, sections=48).apply_translation([0, 0, 0.5]),
            "dark",
        ),
        Part(
            f"{name}.bezel",
            trimesh.creation.annulus(R, R + 12.0, 6.0, sections=48).apply_translation([0, 0, 3.0]),
            "plastic",
        ),
        Part(
            f"{name}.hub",
            trimesh.creation.cylinder(0.16 * R, 30.0, sections=24).apply_translation([0, 0, 15.0]),
            "plastic",
        ),
    ]
    blade = box([0.1 * R, -0.16 * R, 8.0], [0.92 * R, 0.16 * R, 10.0])
    for k in range(blades):
        rot = se3.make_T(se3.Rz(2 * np.pi * k / blades) @ se3.Rx(0.35), [0.0, 0.0, 0.0])
        parts.append(Part(f"{name}.blade{k}", blade.copy().apply_transform(rot), "plastic"))
    rings = [
        trimesh.creation.annulus(rr - 2.0, rr, 3.0, sections=48).apply_translation([0, 0, 34.0])
        for rr in np.linspace(0.25 * R, R, 6)
    ]
    bars = [box([-R, -2.0, 32.5], [R, 2.0, 35.5]), box([-2.0, -R, 32.5], [2.0, R, 35.5])]
    parts.append(Part(f"{name}.guard", trimesh.util.concatenate(rings + bars), "grille"))
    return [Part(p.name, _on_face(p.mesh, T), p.kind) for p in parts]


# -- things around the unit ------------------------------------------------------------------


def carton(rng: np.random.Generator) -> Part:
    """A cardboard box standing on z = 0, centred on the origin."""
    w, d, h = rng.uniform([120, 100, 60], [520, 420, 380])
    return Part("carton", box([-w / 2, -d / 2, 0], [w / 2, d / 2, h]), "cardboard")


def cable(rng: np.random.Generator, length_mm: float = 1400.0, hanging: bool = False) -> Part:
    """A cable lying in loose curves on z = radius, or hanging in a sag from above."""
    radius = rng.uniform(4.0, 12.0)
    t = np.linspace(-0.5, 0.5, 40)
    if hanging:
        sag = rng.uniform(100.0, 500.0)
        path = np.column_stack(
            [t * length_mm, rng.uniform(-30, 30) * np.sin(3 * t), sag * (4 * t**2 - 1)]
        )
    else:
        bends = rng.uniform(40.0, 250.0, 3)
        path = np.column_stack(
            [
                t * length_mm,
                bends[0] * np.sin(2 * np.pi * (t + bends[1] / 500)) + bends[2] * np.sin(5 * t),
                np.full_like(t, radius),
            ]
        )
    return Part("cable", tube(path, radius), "rubber")


def tool(rng: np.random.Generator) -> Part:
    """A hand tool lying flat on z = 0: a wrench or a screwdriver."""
    if rng.random() < 0.5:
        L = rng.uniform(150, 320)
        handle = box([-L / 2, -10, 0], [L / 2, 10, 7])
        head = trimesh.creation.annulus(10, 24, 7, sections=24).apply_translation(
            [L / 2 + 14, 0, 3.5]
        )
        mesh = trimesh.util.concatenate([handle, head])
    else:
        grip = trimesh.creation.cylinder(14, 100, sections=16)
        grip.apply_transform(se3.make_T(se3.Ry(np.pi / 2), [-50, 0, 14]))
        shaft = trimesh.creation.cylinder(3, 150, sections=8)
        shaft.apply_transform(se3.make_T(se3.Ry(np.pi / 2), [75, 0, 14]))
        mesh = trimesh.util.concatenate([grip, shaft])
    return Part("tool", mesh, "metal")


def floor_clutter(rng: np.random.Generator) -> Part:
    """Something on the floor: a barrel, a pallet or a stack of cartons."""
    k = rng.integers(3)
    if k == 0:
        r, h = rng.uniform(200, 320), rng.uniform(500, 900)
        mesh = trimesh.creation.cylinder(r, h, sections=24).apply_translation([0, 0, h / 2])
        return Part("barrel", mesh, "plastic")
    if k == 1:
        slats = [box([-600, y - 50, 100], [600, y + 50, 125]) for y in np.linspace(-340, 340, 5)]
        blocks = [box([x - 50, -400, 0], [x + 50, 400, 100]) for x in (-550, 0, 550)]
        return Part("pallet", trimesh.util.concatenate(slats + blocks), "cardboard")
    stack = []
    z = 0.0
    for _ in range(rng.integers(1, 4)):
        w, d, h = rng.uniform([300, 250, 200], [700, 500, 450])
        stack.append(box([-w / 2, -d / 2, z], [w / 2, d / 2, z + h]))
        z += h
    return Part("cartons", trimesh.util.concatenate(stack), "cardboard")
