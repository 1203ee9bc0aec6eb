"""MJCF (MuJoCo XML) of the harvesting cell: floor, backdrop, the tree of ``tree.TreeLayout``, fruits on
weld "fixtures", an occluder-leaf pool, a basket and optionally the Panda of ``robot``.

Naming is the interface the rest of the package relies on: fruit bodies ``fruit_<i>`` with geom
``fruit_<i>_geom`` and equality ``fixture_<i>``, canopy leaves ``leaf_<j>``, pool leaves ``occluder_<k>``,
the dataset camera ``view_cam`` (a free camera in the world), the robot camera ``hand_camera``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Annotated

import numpy as np

from harvest_core.rules import OneOf, Range, check_fields
from harvest_sim.camera import Intrinsics
from harvest_sim.tree import TreeLayout

HIDDEN_POS = (0.0, 0.0, -50.0)  # where unused pool leaves wait (below the floor, out of every view)


@dataclass(frozen=True)
class SceneStyle:
    """Appearance of the cell (randomised per tree by the dataset generator)."""

    backdrop: Annotated[str, OneOf(("lab", "orchard", "none"))] = (
        "lab"  # "lab" (grey wall, as the paper's lab), "orchard", "none"
    )
    sky_top_rgb: tuple[float, float, float] = (0.45, 0.62, 0.85)
    sky_bottom_rgb: tuple[float, float, float] = (0.88, 0.90, 0.92)
    ground_rgb: tuple[float, float, float] = (0.42, 0.38, 0.30)
    wall_rgb: tuple[float, float, float] = (0.78, 0.78, 0.76)
    backdrop_seed: int = 0
    n_occluder_leaves: Annotated[int, Range(ge=0, le=1000)] = 48
    basket: bool = True

    def __post_init__(self) -> None:
        check_fields(self, "style.")  # the declared ranges


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


def leaf_mesh_arrays(
    length: float, width: float, n: int = 9, fold: float = 0.18, thickness: float = 0.0006
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of a pointed, slightly V-folded citrus leaf, two-sided.

    Local frame: length along x, width along y, upper side +z. Top and bottom sheets have their own
    vertices so MuJoCo's averaged vertex normals light both sides correctly.
    """
    xs = np.linspace(-0.5, 0.5, n + 2)[1:-1] * length
    s = xs / (0.5 * length)
    half_w = 0.5 * width * np.clip(1 - s**2, 0, None) ** 0.75 * (1 + 0.12 * s)
    outline = [(-0.5 * length, 0.0, 0.0)]
    for x, w in zip(xs, half_w, strict=True):
        outline += [(x, 0.0, 0.0), (x, w, fold * w), (x, -w, fold * w)]
    outline.append((0.5 * length, 0.0, 0.0))
    top = np.array(outline)
    bottom = top - np.array([0.0, 0.0, thickness])
    tris: list[tuple[int, int, int]] = []
    mid = lambda i: 1 + 3 * i  # noqa: E731 - index helpers read clearer inline
    left = lambda i: 2 + 3 * i  # noqa: E731
    right = lambda i: 3 + 3 * i  # noqa: E731
    tip = len(top) - 1
    tris += [(0, left(0), mid(0)), (0, mid(0), right(0))]
    for i in range(n - 1):
        tris += [
            (mid(i), left(i), left(i + 1)),
            (mid(i), left(i + 1), mid(i + 1)),
            (mid(i), mid(i + 1), right(i + 1)),
            (mid(i), right(i + 1), right(i)),
        ]
    tris += [(mid(n - 1), left(n - 1), tip), (mid(n - 1), tip, right(n - 1))]
    faces = np.array(tris)
    # Upper sheet faces +z (counter-clockwise seen from above); lower sheet reversed.
    a, b, c = top[faces[:, 0]], top[faces[:, 1]], top[faces[:, 2]]
    flip = np.cross(b - a, c - a)[:, 2] < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    verts = np.vstack([top, bottom])
    faces = np.vstack([faces, faces[:, [0, 2, 1]] + len(top)])
    return verts, faces


def leaf_mesh_texcoords(verts: np.ndarray, length: float, width: float) -> np.ndarray:
    """(V, 2) texture coordinates of :func:`leaf_mesh_arrays`' vertices: u from base (0) to tip (1), v across the
    blade with the midrib at 0.5; both sheets alike, so a leaf texture shows on its upper and lower side."""
    u = np.clip(verts[:, 0] / length + 0.5, 0.0, 1.0)
    v = np.clip(verts[:, 1] / width + 0.5, 0.0, 1.0)
    return np.stack([u, v], axis=1)


PEEL_TEXTURE_POOL = 4  # peel textures in the model: fruits of one view get different ones


def _sub(parent: ET.Element, tag: str, **attrs) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrs.items() if v is not None})


def _assets(root: ET.Element, layout: TreeLayout, style: SceneStyle) -> None:
    asset = root.find("asset")
    if asset is None:
        asset = _sub(root, "asset")
    _sub(
        asset,
        "texture",
        name="sky",
        type="skybox",
        builtin="gradient",
        rgb1=_fmt(style.sky_top_rgb),
        rgb2=_fmt(style.sky_bottom_rgb),
        width=256,
        height=256,
    )
    _sub(
        asset,
        "texture",
        name="ground_tex",
        type="2d",
        builtin="flat",
        width=512,
        height=512,
        rgb1=_fmt(style.ground_rgb),
        mark="random",
        random=0.25,
        markrgb=_fmt(np.array(style.ground_rgb) * 0.7),
    )
    _sub(asset, "material", name="ground", texture="ground_tex", texrepeat="6 6", reflectance=0)
    # Peel: white with darker oil-gland dots, tinted per fruit by the material colour. peel_tex_1.. are the pool
    # the `texture` domain factor redraws per view (harvest_sim.domain.randomise_textures); unused otherwise.
    for k in range(PEEL_TEXTURE_POOL):
        _sub(
            asset,
            "texture",
            name="peel_tex" if k == 0 else f"peel_tex_{k}",
            type="cube",
            builtin="flat",
            width=256,
            height=256,
            rgb1="1 1 1",
            rgb2="1 1 1",
            mark="random",
            random=0.12,
            markrgb="0.80 0.76 0.70",
        )
    _sub(
        asset,
        "texture",
        name="bark_tex",
        type="cube",
        builtin="flat",
        width=128,
        height=128,
        rgb1="0.36 0.27 0.18",
        rgb2="0.36 0.27 0.18",
        mark="random",
        random=0.3,
        markrgb="0.25 0.19 0.12",
    )
    _sub(asset, "material", name="bark", texture="bark_tex", specular=0.05, shininess=0.1)
    # White, so a leaf's colour is its geom colour; the `leaf_texture` domain factor draws veins into it per view
    _sub(asset, "texture", name="leaf_tex", type="2d", builtin="flat", width=128, height=64, rgb1="1 1 1", rgb2="1 1 1")
    _sub(asset, "material", name="leaf", texture="leaf_tex", specular=0.35, shininess=0.6)
    _sub(asset, "material", name="wall", rgba=_fmt((*style.wall_rgb, 1)), specular=0.0)
    _sub(asset, "material", name="basket", rgba="0.25 0.30 0.55 1", specular=0.1)
    for i, f in enumerate(layout.fruits):
        _sub(
            asset,
            "material",
            name=f"peel_{i}",
            texture="peel_tex",
            rgba=_fmt((*f.rgb, 1.0)),
            specular=0.3,
            shininess=0.35,
        )
    for m, (length, width) in enumerate(layout.leaf_mesh_sizes):
        verts, faces = leaf_mesh_arrays(float(length), float(width))
        _sub(
            asset,
            "mesh",
            name=f"leaf_mesh_{m}",
            vertex=_fmt(verts),
            texcoord=_fmt(leaf_mesh_texcoords(verts, float(length), float(width))),
            face=" ".join(map(str, faces.ravel())),
            inertia="shell",
        )


def _backdrop(world: ET.Element, style: SceneStyle) -> None:
    rng = np.random.default_rng(style.backdrop_seed)
    if style.backdrop == "lab":
        _sub(
            world,
            "geom",
            name="wall_back",
            type="box",
            pos="2.4 0 1.5",
            size="0.02 3 1.5",
            material="wall",
            contype=0,
            conaffinity=0,
        )
        _sub(
            world,
            "geom",
            name="wall_side",
            type="box",
            pos="0.8 2.6 1.5",
            size="2 0.02 1.5",
            material="wall",
            contype=0,
            conaffinity=0,
        )
    elif style.backdrop == "orchard":
        for i in range(14):  # neighbouring trees: large, dark, out-of-focus-looking crowns
            pos = (rng.uniform(2.2, 5.0), rng.uniform(-3.5, 3.5), rng.uniform(0.9, 1.6))
            size = (rng.uniform(0.5, 0.9), rng.uniform(0.6, 1.2), rng.uniform(0.6, 1.1))
            rgb = np.array([0.10, 0.25, 0.07]) * rng.uniform(0.6, 1.3)
            _sub(
                world,
                "geom",
                name=f"far_tree_{i}",
                type="ellipsoid",
                pos=_fmt(pos),
                size=_fmt(size),
                rgba=_fmt((*rgb, 1)),
                contype=0,
                conaffinity=0,
            )


def _tree(world: ET.Element, layout: TreeLayout) -> None:
    tree = _sub(world, "body", name="tree")
    _sub(
        tree,
        "geom",
        name="trunk",
        type="capsule",
        fromto=_fmt(layout.trunk_fromto),
        size=f"{layout.trunk_radius:.4f}",
        material="bark",
        contype=1,
        conaffinity=1,
    )
    for i, (ft, r) in enumerate(zip(layout.branch_fromto, layout.branch_radius, strict=True)):
        # Branches are visual only: the paper keeps the approach path free of obstacles (Section IV).
        _sub(
            tree,
            "geom",
            name=f"branch_{i}",
            type="capsule",
            fromto=_fmt(ft),
            size=f"{r:.4f}",
            material="bark",
            contype=0,
            conaffinity=0,
        )
    canopy = _sub(world, "body", name="canopy")
    for j in range(len(layout.leaf_pos)):
        _sub(
            canopy,
            "geom",
            name=f"leaf_{j}",
            type="mesh",
            mesh=f"leaf_mesh_{layout.leaf_mesh[j]}",
            pos=_fmt(layout.leaf_pos[j]),
            quat=_fmt(layout.leaf_quat[j]),
            material="leaf",
            rgba=_fmt((*layout.leaf_rgb[j], 1)),
            contype=0,
            conaffinity=0,
            mass=0,
        )


def _occluders(world: ET.Element, layout: TreeLayout, style: SceneStyle) -> None:
    pool = _sub(world, "body", name="occluders")
    n_mesh = len(layout.leaf_mesh_sizes)
    for k in range(style.n_occluder_leaves):
        _sub(
            pool,
            "geom",
            name=f"occluder_{k}",
            type="mesh",
            mesh=f"leaf_mesh_{k % n_mesh}",
            pos=_fmt(HIDDEN_POS),
            material="leaf",
            rgba="0.12 0.34 0.07 1",
            contype=0,
            conaffinity=0,
            mass=0,
        )


def _fruits(world: ET.Element, equality: ET.Element, layout: TreeLayout) -> None:
    for i, f in enumerate(layout.fruits):
        body = _sub(world, "body", name=f"fruit_{i}", pos=_fmt(f.centre), quat=_fmt(f.quat_wxyz))
        _sub(body, "freejoint", name=f"fruit_{i}_free")
        # Citrus density ~0.9 g/cm^3; condim 4 adds torsional friction so a grasped fruit does not spin.
        vol = 4.0 / 3.0 * math.pi * float(np.prod(f.radii))
        _sub(
            body,
            "geom",
            name=f"fruit_{i}_geom",
            type="ellipsoid",
            size=_fmt(f.radii),
            material=f"peel_{i}",
            mass=f"{900.0 * vol:.4f}",
            friction="1.2 0.02 0.001",
            condim=4,
            solref="0.004 1",
            priority=1,
        )
        stem_local = np.array([0.0, 0.0, f.radii[2]])
        _sub(
            body,
            "geom",
            name=f"fruit_{i}_calyx",
            type="cylinder",
            pos=_fmt(stem_local),
            size=_fmt((0.006, 0.002)),
            rgba="0.30 0.36 0.12 1",
            contype=0,
            conaffinity=0,
            mass=0,
        )
        # The fixture: a weld to the world at the initial pose. The scene releases it above a force threshold.
        # The weld point (``anchor``, in body2 = world coordinates) must be the fruit centre: at the default
        # world origin, rotation errors would swing the fruit about a point a metre away.
        _sub(equality, "weld", name=f"fixture_{i}", body1=f"fruit_{i}", anchor=_fmt(f.centre), solref="0.01 1")
        # Stem from the calyx up to the fixture point, part of the tree (stays when the fruit is picked).
        top = f.centre + _rot(f.quat_wxyz) @ stem_local
        _sub(
            world,
            "geom",
            name=f"stem_{i}",
            type="capsule",
            fromto=_fmt(np.concatenate([top + [0, 0, 0.003], f.stem_top])),
            size="0.0022",
            rgba="0.28 0.33 0.12 1",
            contype=0,
            conaffinity=0,
        )


def _rot(q: np.ndarray) -> np.ndarray:
    from harvest_core.transforms import matrix_from_quat_wxyz as matrix_from_quat

    return matrix_from_quat(q)


BASKET_CENTRE = (0.30, -0.50, 0.0)
BASKET_HALF = (0.15, 0.15, 0.10)


def _basket(world: ET.Element) -> None:
    cx, cy, _ = BASKET_CENTRE
    hx, hy, hz = BASKET_HALF
    body = _sub(world, "body", name="basket", pos=f"{cx} {cy} 0")
    t = 0.008
    _sub(body, "geom", name="basket_floor", type="box", pos=f"0 0 {t}", size=f"{hx} {hy} {t}", material="basket")
    for name, pos, size in (
        ("basket_px", (hx, 0, hz), (t, hy, hz)),
        ("basket_nx", (-hx, 0, hz), (t, hy, hz)),
        ("basket_py", (0, hy, hz), (hx, t, hz)),
        ("basket_ny", (0, -hy, hz), (hx, t, hz)),
    ):
        _sub(body, "geom", name=name, type="box", pos=_fmt(pos), size=_fmt(size), material="basket")


def build_scene_xml(
    layout: TreeLayout,
    style: SceneStyle,
    intrinsics: Intrinsics,
    robot_root: ET.Element | None = None,
    timestep_s: float = 0.002,
) -> str:
    """The complete MJCF. ``robot_root`` is the robot document from ``robot.panda_mjcf`` (mutated)."""
    root = robot_root if robot_root is not None else ET.Element("mujoco", model="harvest_cell")
    root.set("model", "harvest_cell")
    compiler = root.find("compiler")
    if compiler is None:
        compiler = _sub(root, "compiler")
    compiler.set("angle", "radian")
    option = root.find("option")
    if option is None:
        option = _sub(root, "option")
    option.set("timestep", f"{timestep_s:g}")
    option.set("integrator", "implicitfast")
    option.set("cone", "elliptic")
    option.set("impratio", "10")
    # MuJoCo looks up options by element order; <statistic>/<visual> may sit anywhere.
    _sub(root, "statistic", extent="2", center="0.6 0 0.5")
    visual = _sub(root, "visual")
    _sub(visual, "global", offwidth=intrinsics.width, offheight=intrinsics.height, fovy=f"{intrinsics.fovy_deg:.6f}")
    # No MSAA: 4x multisampling triples llvmpipe frame time and would blur the segmentation ids; 40x28
    # facets keep the fruit outline within 0.3 px of the true ellipse at 50 px radius.
    _sub(visual, "quality", shadowsize=2048, offsamples=0, numslices=40, numstacks=28)
    _sub(visual, "map", znear="0.01", zfar="30")
    _sub(visual, "headlight", ambient="0.25 0.25 0.25", diffuse="0.35 0.35 0.35", specular="0.1 0.1 0.1")
    _assets(root, layout, style)
    world = root.find("worldbody")
    if world is None:
        world = _sub(root, "worldbody")
    equality = root.find("equality")
    if equality is None:
        equality = _sub(root, "equality")
    _sub(world, "geom", name="floor", type="plane", size="6 6 0.1", material="ground", contype=1, conaffinity=1)
    _sub(
        world,
        "light",
        name="sun",
        directional="true",
        pos="0 0 4",
        dir=_fmt((0.4, 0.2, -1.0)),
        diffuse="0.65 0.63 0.6",
        specular="0.2 0.2 0.2",
        castshadow="true",
    )  # drawn only when the renderer enables shadows
    _sub(
        world,
        "light",
        name="fill",
        directional="true",
        pos="0 0 4",
        dir=_fmt((1.0, -0.3, -0.4)),
        diffuse="0.25 0.25 0.27",
        specular="0 0 0",
        castshadow="false",
    )
    # A free camera for dataset views; the scene moves it by writing model.cam_pos / cam_quat.
    _sub(world, "camera", name="view_cam", pos="0 0 0.5", quat="0 1 0 0", fovy=f"{intrinsics.fovy_deg:.6f}")
    _backdrop(world, style)
    _tree(world, layout)
    _occluders(world, layout, style)
    _fruits(world, equality, layout)
    if style.basket:
        _basket(world)
    return ET.tostring(root, encoding="unicode")
