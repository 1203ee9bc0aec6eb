"""Domain randomisation aimed at real orchard photos, one switchable factor at a time.

Real handheld orchard photos (``../shared/real-citrus``) differ from a clean MuJoCo render in ways a
detector trained on renders is sensitive to: hard sunlight from any side, backlight with veiling glare and
lens flare, deep-orange saturated fruit, yellow-green sunlit leaves, shiny leaf cuticles, camera exposure and
white balance, motion blur, sensor noise and JPEG compression. Each is a factor here, switchable by name, so
that its effect on the real-photo check can be measured with the others held fixed.

Every factor draws from its own random stream (seeded from one draw of the view's generator), so switching
one factor off changes no other factor's values: the contact sheet and the per-factor ablation compare like
with like.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Annotated

import cv2
import numpy as np

from harvest_core.rules import UNIT, check_fields
from harvest_sim.tree import fruit_colour
from harvest_sim.validation import require

SCENE_FACTORS = ("sun", "backlight", "fruit_colour", "leaf_colour", "specular")
IMAGE_FACTORS = ("flare", "blur", "exposure", "white_balance", "colour_grading", "noise", "jpeg")
# A factor's random stream is seeded by its position here: new factors go at the end, so that the older ones
# keep their draws (dataset v2, made before `texture` existed, is `--domain all,-texture` byte for byte).
FACTORS = SCENE_FACTORS + IMAGE_FACTORS + ("texture", "leaf_texture", "sunlit_leaves")
# Factors outside `all` until measured to help (docs/domain-randomisation.md): named to be used (`all,leaf_texture`),
# so `all` and every dataset made with it keep their bytes.
OPT_IN_FACTORS = ("leaf_texture", "sunlit_leaves")
DEFAULT_FACTORS = frozenset(FACTORS) - frozenset(OPT_IN_FACTORS)
FACTOR_HELP = {
    "sun": "sun direction (any azimuth, 10-85 deg), intensity 0.35-1.3 and colour temperature",
    "backlight": "p 0.25: the sun behind the tree, facing the camera (leaf edges lit, fruit in shade)",
    "fruit_colour": "peel from green to deep orange, skewed ripe, brightness jitter",
    "leaf_colour": "canopy hue/brightness per tree and per leaf, yellow-green young leaves",
    "specular": "leaf and peel specular strength and shininess (waxy cuticle highlights)",
    "flare": "p 0.3: sun glow, veiling glare and flare ghosts along the line through the image centre",
    "blur": "lens blur sigma 0.3-1.4 px, p 0.2 motion blur 3-9 px",
    "exposure": "exposure -0.8..+0.7 EV, gamma 0.85-1.15, clipped highlights",
    "white_balance": "per-channel gains 0.85-1.15",
    "colour_grading": "saturation x0.85-1.5 and contrast x0.85-1.3 (phone-camera processing)",
    "noise": "sensor noise sigma 0.5-6 (8-bit levels), signal-dependent",
    "jpeg": "JPEG compression, quality 30-95",
    "texture": "peel texture per fruit (oil-gland dots, mottling, blemishes: wind scars, russet, sooty mould), "
    "bark and ground texture",
    "leaf_texture": "leaf blade texture per view: light midrib and lateral veins, the two halves of the fold shaded "
    "apart, mottling, with p 0.3 brown spots (not in 'all': name it)",
    "sunlit_leaves": "5-40 % of the leaves yellow-green and bright, as sunlit and backlit citrus leaves look in "
    "photos: the colour of unripe fruit on something that is not fruit (not in 'all': name it)",
}


def parse_factors(spec: str | Iterable[str], field_name: str = "domain.factors") -> frozenset[str]:
    """``"all"``, ``"none"``, ``"sun,jpeg"`` or ``"all,-flare"`` -> a validated set of factor names."""
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    out: set[str] = set()
    for it in items:
        if it == "all":
            out |= DEFAULT_FACTORS
        elif it == "none":
            out.clear()
        elif it.startswith("-"):
            require(it[1:] in FACTORS, field_name, f"unknown factor {it[1:]!r}; known: {', '.join(FACTORS)}")
            out.discard(it[1:])
        else:
            require(it in FACTORS, field_name, f"unknown factor {it!r}; known: {', '.join(FACTORS)}")
            out.add(it)
    return frozenset(out)


@dataclass(frozen=True)
class DomainRandomisation:
    """Which factors are on (default: all). ``off`` = a clean render, as the first dataset version."""

    factors: frozenset[str] = field(
        default_factory=lambda: DEFAULT_FACTORS,
        metadata={
            "help": "domain-randomisation factors: 'all' (default), 'none', a list ('sun,jpeg') or 'all,-flare'; "
            "known: "
            + ", ".join(FACTORS)
            + "; 'all' leaves out "
            + ", ".join(OPT_IN_FACTORS)
            + " (see docs/domain-randomisation.md)"
        },
    )
    backlight_probability: Annotated[float, UNIT] = 0.25
    flare_probability: Annotated[float, UNIT] = 0.3
    fruit_ripeness_min: Annotated[float, UNIT] = field(
        default=0.0,
        metadata={
            "help": "fruit_colour: the least ripe peel drawn (0 green, 0.33 yellow-green, 0.67 orange, 1 deep "
            "orange); the draws are mapped into [this, 1], so 0 renders as before"
        },
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "factors", parse_factors(self.factors))
        check_fields(self, "domain.")  # the declared ranges

    def on(self, name: str) -> bool:
        return name in self.factors


class FactorStreams:
    """One independent generator per factor, all derived from a single draw of the view's generator."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._seed = int(rng.integers(1 << 62))

    def __call__(self, name: str) -> np.random.Generator:
        return np.random.default_rng([self._seed, FACTORS.index(name)])


@dataclass
class SceneHandles:
    """MuJoCo ids the scene-level factors change (filled by the view scene)."""

    sun_light: int
    leaf_geoms: np.ndarray
    leaf_material: int
    bark_material: int
    peel_materials: np.ndarray
    base_geom_rgba: np.ndarray  # model.geom_rgba at compile time
    base_mat_rgba: np.ndarray
    base_mat_specular: np.ndarray
    base_mat_shininess: np.ndarray
    peel_textures: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # the peel texture pool
    bark_texture: int = -1
    ground_texture: int = -1
    leaf_texture: int = -1
    base_tex_data: np.ndarray | None = None  # model.tex_data at compile time
    base_mat_texid: np.ndarray | None = None  # model.mat_texid at compile time


def randomise_scene(
    dr: DomainRandomisation,
    model,
    h: SceneHandles,
    streams: FactorStreams,
    eye: np.ndarray,
    look_dir: np.ndarray,
    default_sun_dir: np.ndarray,
    default_sun_rgb: np.ndarray,
) -> dict:
    """Apply the scene-level factors to ``model`` (restored to its base values first). Returns what was drawn;
    ``drawn["textures"]`` lists the texture ids whose pixels changed, which the renderer must upload again."""
    m = model
    m.geom_rgba[h.leaf_geoms] = h.base_geom_rgba[h.leaf_geoms]
    m.mat_rgba[:] = h.base_mat_rgba
    m.mat_specular[:] = h.base_mat_specular
    m.mat_shininess[:] = h.base_mat_shininess
    drawn: dict = {}
    sun_dir, sun_rgb = np.asarray(default_sun_dir, float), np.asarray(default_sun_rgb, float)
    if dr.on("sun"):
        r = streams("sun")
        el = math.radians(r.uniform(10.0, 85.0))
        az = r.uniform(0, 2 * math.pi)
        sun_dir = -np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
        warm = r.uniform(-0.08, 0.22)  # morning/evening sun is warm; overcast slightly blue
        sun_rgb = r.uniform(0.35, 1.3) * np.array([1 + warm, 1.0 + 0.3 * warm, 1 - warm])
        drawn["sun_elevation_deg"] = math.degrees(el)
    if dr.on("backlight"):
        r = streams("backlight")
        if r.random() < dr.backlight_probability:
            # The sun in front of the camera, low, slightly off the optical axis: light travels towards it.
            d = np.asarray(look_dir, float)
            d = d / (np.linalg.norm(d) + 1e-9)
            side = np.cross(d, [0.0, 0.0, 1.0])
            side /= np.linalg.norm(side) + 1e-9
            towards_sun = d * r.uniform(0.6, 1.0) + side * r.uniform(-0.5, 0.5) + [0, 0, r.uniform(0.2, 0.9)]
            sun_dir = -towards_sun / np.linalg.norm(towards_sun)
            sun_rgb = r.uniform(0.9, 1.4) * np.array([1.1, 1.0, 0.85])
            drawn["backlit"] = True
    m.light_dir[h.sun_light] = sun_dir
    m.light_diffuse[h.sun_light] = sun_rgb
    if dr.on("fruit_colour"):
        r = streams("fruit_colour")
        n = len(h.peel_materials)
        ripeness = np.where(r.random(n) < 0.8, r.beta(3.0, 1.0, n), r.random(n))
        if dr.fruit_ripeness_min > 0:  # same draws, mapped (0 stays byte for byte)
            ripeness = dr.fruit_ripeness_min + (1.0 - dr.fruit_ripeness_min) * ripeness
        rgb = np.array([fruit_colour(float(t)) for t in ripeness]).reshape(n, 3)
        rgb *= r.uniform(0.8, 1.15, (n, 1)) * r.uniform(0.94, 1.06, (n, 3))
        m.mat_rgba[h.peel_materials, :3] = np.clip(rgb, 0, 1)
    if dr.on("leaf_colour"):
        r = streams("leaf_colour")
        ids = h.leaf_geoms
        base = h.base_geom_rgba[ids, :3]
        tree_tint = np.array([r.uniform(0.75, 1.6), r.uniform(0.8, 1.35), r.uniform(0.6, 1.3)])
        per_leaf = r.uniform(0.75, 1.3, (len(ids), 1))
        rgb = base * tree_tint * per_leaf
        young = r.random(len(ids)) < r.uniform(0.0, 0.25)  # pale yellow-green new growth
        rgb[young] = rgb[young] * 0.5 + np.array([0.35, 0.5, 0.12]) * 0.5
        m.geom_rgba[ids, :3] = np.clip(rgb, 0.01, 1)
        m.mat_rgba[h.bark_material, :3] = np.clip(h.base_mat_rgba[h.bark_material, :3] * r.uniform(0.6, 1.4, 3), 0, 1)
    if dr.on("sunlit_leaves"):
        # In the photos the most fruit-like false positives are leaves in the sun: bright yellow-green, the colour
        # of unripe peel (docs/real-photo-check.md, the contact sheets). Renders' leaves stay darker green.
        r = streams("sunlit_leaves")
        ids = h.leaf_geoms
        lit = ids[r.random(len(ids)) < r.uniform(0.05, 0.4)]
        k = len(lit)
        target = np.column_stack([r.uniform(0.45, 0.75, k), r.uniform(0.55, 0.8, k), r.uniform(0.04, 0.18, k)])
        w = r.uniform(0.5, 0.95, (k, 1))
        m.geom_rgba[lit, :3] = np.clip(m.geom_rgba[lit, :3] * (1 - w) + target * w, 0.01, 1)
        drawn["sunlit_leaves"] = k
    drawn["textures"] = randomise_textures(dr.on("texture"), m, h, streams("texture"))
    drawn["textures"] += randomise_leaf_texture(dr.on("leaf_texture"), m, h, streams("leaf_texture"))
    if dr.on("specular"):
        r = streams("specular")
        m.mat_specular[h.leaf_material] = r.uniform(0.1, 0.9)
        m.mat_shininess[h.leaf_material] = r.uniform(0.2, 0.95)
        m.mat_specular[h.peel_materials] = r.uniform(0.1, 0.7)
        m.mat_shininess[h.peel_materials] = r.uniform(0.2, 0.8)
    return drawn


# --- textures ----------------------------------------------------------------------------------------------
# Blemishes of citrus peel (as multipliers of the tinted peel colour): wind scar (pale grey-brown), russet
# (rust mite, brown), sooty mould (near black), green regreening patch.
BLEMISH_RGB = np.array([[0.78, 0.72, 0.62], [0.55, 0.40, 0.28], [0.22, 0.22, 0.20], [0.55, 0.85, 0.45]])


def _texture_view(m, texid: int, data: np.ndarray | None = None) -> np.ndarray:
    """The texture's pixels as a writable (H, W, C) uint8 view into ``model.tex_data`` (cube: six faces stacked),
    or into ``data``, a copy of it (the compiled textures)."""
    adr, h, w, c = int(m.tex_adr[texid]), int(m.tex_height[texid]), int(m.tex_width[texid]), int(m.tex_nchannel[texid])
    return (m.tex_data if data is None else data)[adr : adr + h * w * c].reshape(h, w, c)


def _smooth_noise(r: np.random.Generator, shape: tuple[int, int], scale_px: float) -> np.ndarray:
    """Band-limited noise in [0, 1]: coarse white noise upsampled (cheap, no external noise library)."""
    h, w = shape
    small = r.random((max(2, int(h / scale_px)), max(2, int(w / scale_px)))).astype(np.float32)
    up = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return np.clip(up, 0.0, 1.0)


def peel_texture(r: np.random.Generator, height: int, width: int) -> np.ndarray:
    """One procedural peel (H, W, 3) uint8, near white so that the material colour tints it: oil-gland dots of
    random density and contrast, large-scale mottling, and with p 0.5 one to six blemishes."""
    img = np.ones((height, width, 3), np.float32)
    img *= 1.0 - r.uniform(0.0, 0.18) * _smooth_noise(r, (height, width), r.uniform(12, 48))[..., None]
    glands = r.random((height, width)) < r.uniform(0.02, 0.2)
    img[glands] *= 1.0 - r.uniform(0.05, 0.3)
    if r.random() < 0.5:
        for _ in range(int(r.integers(1, 7))):
            mask: np.ndarray = np.zeros((height, width), np.float32)
            centre = (int(r.integers(width)), int(r.integers(height)))
            axes = (int(r.uniform(0.03, 0.25) * width), int(r.uniform(0.03, 0.2) * height))
            cv2.ellipse(mask, centre, axes, float(r.uniform(0, 180)), 0, 360, 1.0, -1)
            rough = _smooth_noise(r, (height, width), r.uniform(3, 10))
            mask = cv2.GaussianBlur(mask, (0, 0), r.uniform(1.0, 4.0)) * (0.5 + 0.5 * rough)
            colour = BLEMISH_RGB[int(r.integers(len(BLEMISH_RGB)))]
            strength = r.uniform(0.4, 1.0) * mask[..., None]
            img = img * (1.0 - strength) + img * colour * strength
    return np.clip(img * 255.0, 0, 255).astype(np.uint8)


def _noise_texture(r: np.random.Generator, shape: tuple[int, int], base_rgb: np.ndarray, contrast: float) -> np.ndarray:
    h, w = shape
    n = 0.6 * _smooth_noise(r, (h, w), r.uniform(2, 8)) + 0.4 * _smooth_noise(r, (h, w), r.uniform(10, 40))
    img = base_rgb[None, None, :] * (1.0 + contrast * (n[..., None] - 0.5) * 2.0)
    return np.clip(img, 0, 255).astype(np.uint8)


def _restore_compiled(m, base_tex_data: np.ndarray, texids: list[int]) -> list[int]:
    """Put the compiled pixels back into the textures that a factor changed; returns those (to upload again)."""
    changed = [t for t in texids if not np.array_equal(_texture_view(m, t), _texture_view(m, t, base_tex_data))]
    for t in changed:
        _texture_view(m, t)[:] = _texture_view(m, t, base_tex_data)
    return changed


def randomise_textures(on: bool, m, h: SceneHandles, r: np.random.Generator) -> list[int]:
    """With ``on``: new peel textures (one of the pool per fruit), bark and ground noise. Off: the compiled ones.
    Returns the texture ids whose pixels differ from what the renderer last uploaded."""
    if h.base_tex_data is None or h.base_mat_texid is None or len(h.peel_textures) == 0:
        return []
    texids = [int(t) for t in (*h.peel_textures, h.bark_texture, h.ground_texture) if t >= 0]
    m.mat_texid[:] = h.base_mat_texid
    if not on:
        return _restore_compiled(m, h.base_tex_data, texids)
    for t in h.peel_textures:
        px = _texture_view(m, int(t))
        face_w = px.shape[1]
        face = peel_texture(r, face_w, face_w)
        px[:] = np.tile(face, (px.shape[0] // face_w, 1, 1))[..., : px.shape[2]]  # the same peel on each face
    role = 1  # mjTEXROLE_RGB
    m.mat_texid[h.peel_materials, role] = h.peel_textures[r.integers(len(h.peel_textures), size=len(h.peel_materials))]
    for t, contrast in ((h.bark_texture, r.uniform(0.2, 0.6)), (h.ground_texture, r.uniform(0.1, 0.5))):
        if t < 0:
            continue
        px = _texture_view(m, t)
        base = _texture_view(m, t, h.base_tex_data).reshape(-1, px.shape[2]).mean(axis=0) * r.uniform(
            0.75, 1.25, px.shape[2]
        )
        px[:] = _noise_texture(r, px.shape[:2], base, contrast)
    return texids


def leaf_texture(r: np.random.Generator, height: int, width: int) -> np.ndarray:
    """One procedural leaf blade (H, W, 3) uint8 in the leaf mesh's texture space (u along the blade: columns,
    base to tip; v across it: rows, midrib in the middle), mostly 0.7-0.9 so that the midrib and veins can be
    lighter than the blade; the geom colour tints it. Real citrus leaves show a pale midrib, pale lateral veins
    at 40-60 deg to it, a darker and a lighter half where the blade folds, and blotches."""
    img = np.full((height, width), r.uniform(0.72, 0.88), np.float32)
    mid = height // 2
    img[:mid] *= r.uniform(0.8, 1.0)  # one half of the fold turned away from the light
    img *= 1.0 - r.uniform(0.05, 0.25) * _smooth_noise(r, (height, width), r.uniform(4, 16))
    vein: np.ndarray = np.zeros((height, width), np.float32)
    cv2.line(vein, (0, mid), (width - 1, mid), 1.0, int(r.integers(1, 4)))
    angle = np.deg2rad(r.uniform(40, 60))
    spacing = int(r.uniform(6, 14))
    for x0 in range(int(r.integers(2, spacing + 2)), width, spacing):
        run = int(mid / np.tan(angle))
        for sign in (-1, 1):
            cv2.line(vein, (x0, mid), (min(width - 1, x0 + run), mid + sign * mid), 1.0, 1)
    vein = cv2.GaussianBlur(vein, (0, 0), r.uniform(0.4, 1.0))
    img = img + (1.0 - img) * vein * r.uniform(0.3, 0.9)
    rgb = np.repeat(img[..., None], 3, axis=2)
    if r.random() < 0.3:  # brown spots (canker, sunburn, leaf miner)
        for _ in range(int(r.integers(1, 5))):
            mask: np.ndarray = np.zeros((height, width), np.float32)
            centre = (int(r.integers(width)), int(r.integers(height)))
            cv2.circle(mask, centre, int(r.uniform(1, 5)), 1.0, -1)
            mask = cv2.GaussianBlur(mask, (0, 0), 1.0)[..., None]
            rgb = rgb * (1.0 - mask) + rgb * np.array([1.3, 0.9, 0.4]) * 0.6 * mask
    return np.clip(rgb * 255.0, 0, 255).astype(np.uint8)


def randomise_leaf_texture(on: bool, m, h: SceneHandles, r: np.random.Generator) -> list[int]:
    """With ``on``: a new leaf blade texture for every leaf of the view. Off: the compiled (white) one. Returns
    the texture ids whose pixels differ from what the renderer last uploaded."""
    t = h.leaf_texture
    if t < 0 or h.base_tex_data is None:
        return []
    if not on:
        return _restore_compiled(m, h.base_tex_data, [t])
    px = _texture_view(m, t)
    px[:] = leaf_texture(r, px.shape[0], px.shape[1])[..., : px.shape[2]]
    return [t]


# --- image-level factors -----------------------------------------------------------------------------------
def _flare(img: np.ndarray, r: np.random.Generator) -> np.ndarray:
    h, w = img.shape[:2]
    # Sun position: in or just outside the upper part of the frame.
    sx, sy = r.uniform(-0.2, 1.2) * w, r.uniform(-0.3, 0.45) * h
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d2 = (xx - sx) ** 2 + (yy - sy) ** 2
    s = r.uniform(0.08, 0.3) * max(h, w)
    glow = np.exp(-d2 / (2 * s * s))[..., None] * r.uniform(120, 260) * np.array([1.0, 0.97, 0.88], np.float32)
    veil = r.uniform(10, 60)  # veiling glare lifts the blacks and lowers contrast everywhere
    out = img * r.uniform(0.75, 0.95) + glow + veil
    # Ghosts: discs along the line from the sun through the image centre.
    cx, cy = (w - 1) / 2, (h - 1) / 2
    for _ in range(int(r.integers(2, 6))):
        t = r.uniform(0.4, 1.9)
        gx, gy = sx + (cx - sx) * t, sy + (cy - sy) * t
        rad = r.uniform(0.015, 0.08) * max(h, w)
        ghost = np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2 * rad * rad))[..., None]
        out = out + ghost * r.uniform(15, 60) * r.uniform(0.7, 1.0, 3).astype(np.float32)
    # A thin streak through the sun (a phone lens' starburst).
    if r.random() < 0.5:
        ang = r.uniform(0, math.pi)
        dist = np.abs((xx - sx) * math.sin(ang) - (yy - sy) * math.cos(ang))
        out = out + (np.exp(-dist / r.uniform(1.5, 4.0)) * np.exp(-np.sqrt(d2) / (0.6 * max(h, w))))[..., None] * 120
    return out


def _motion_kernel(r: np.random.Generator) -> np.ndarray:
    n = int(r.integers(3, 10))
    k: np.ndarray = np.zeros((n, n), np.float32)
    k[n // 2, :] = 1.0
    rot = cv2.getRotationMatrix2D(((n - 1) / 2, (n - 1) / 2), r.uniform(0, 180), 1.0)
    k = cv2.warpAffine(k, rot, (n, n))
    return k / max(k.sum(), 1e-6)


def postprocess_image(dr: DomainRandomisation, rgb: np.ndarray, streams: FactorStreams) -> np.ndarray:
    """Apply the image-level factors in camera order: optics, exposure, processing, sensor noise, codec."""
    img: np.ndarray = rgb.astype(np.float32)
    if dr.on("flare"):
        r = streams("flare")
        if r.random() < dr.flare_probability:
            img = _flare(img, r)
    if dr.on("blur"):
        r = streams("blur")
        img = cv2.GaussianBlur(img, (0, 0), r.uniform(0.3, 1.4))
        if r.random() < 0.2:
            img = cv2.filter2D(img, -1, _motion_kernel(r))
    if dr.on("exposure"):
        r = streams("exposure")
        gain = 2.0 ** r.uniform(-0.8, 0.7)
        img = 255.0 * np.power(np.clip(img * gain / 255.0, 0, 1), r.uniform(0.85, 1.15))
    if dr.on("white_balance"):
        r = streams("white_balance")
        img = img * r.uniform(0.85, 1.15, 3).astype(np.float32)
    if dr.on("colour_grading"):
        r = streams("colour_grading")
        mean = img.mean(axis=(0, 1), keepdims=True)
        img = (img - mean) * r.uniform(0.85, 1.3) + mean
        grey = img.mean(axis=2, keepdims=True)
        img = grey + (img - grey) * r.uniform(0.85, 1.5)
    if dr.on("noise"):
        r = streams("noise")
        sigma = r.uniform(0.5, 6.0)
        shot = np.sqrt(np.clip(img, 0, 255) / 255.0) * 0.7 + 0.3
        img = img + r.normal(scale=sigma, size=img.shape).astype(np.float32) * shot
    out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    if dr.on("jpeg"):
        r = streams("jpeg")
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(r.integers(30, 96))])
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if decoded is not None:
            out = np.ascontiguousarray(decoded[..., ::-1])
    return out
