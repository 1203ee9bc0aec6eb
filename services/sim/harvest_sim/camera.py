"""The exact image of an ellipsoid under the pinhole model (:class:`harvest_core.camera.PinholeCamera`) (a conic), used for amodal ground truth.

Pixel coordinates follow OpenCV: the centre of pixel (row v, column u) is at (u, v); the image spans
[-0.5, W - 0.5] x [-0.5, H - 0.5]. MuJoCo renders with a symmetric frustum, so its principal point is
((W - 1) / 2, (H - 1) / 2) in this convention and fx = fy = (H / 2) / tan(fovy / 2).

Why geometry rather than renders for amodal masks: a quadric projects to a conic exactly (Hartley &
Zisserman, sec. 8.3), so the amodal mask of every fruit costs microseconds and is free of the tessellation
and anti-aliasing of a render. Visible masks come from the segmentation render intersected with it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from harvest_core.camera import PinholeCamera

# MuJoCo cameras look along their -z with y up; OpenCV optical frames look along +z with y down.
R_MUJOCOCAM_OPTICAL = np.diag([1.0, -1.0, -1.0])


# The sim's camera model is the one every service uses (an ideal lens: no distortion).
Intrinsics = PinholeCamera


def look_at_optical(
    eye: np.ndarray,
    target: np.ndarray,
    up: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 1.0),
    roll_rad: float = 0.0,
) -> np.ndarray:
    """4x4 t_world_camera of an optical frame at ``eye`` whose +z points at ``target``, image up ~ ``up``."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=float)
    x = np.cross(z, up)  # image x (right) = forward x up (image y points down)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=1)
    if roll_rad:
        c, s = math.cos(roll_rad), math.sin(roll_rad)
        r = r @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = eye
    return t


@dataclass(frozen=True)
class Ellipse:
    """An image ellipse: centre (px), semi-axes (px), and the axis directions as columns."""

    centre: np.ndarray
    semi_axes: np.ndarray
    axes: np.ndarray

    def polygon(self, n: int = 72) -> np.ndarray:
        t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
        circle = np.stack([np.cos(t), np.sin(t)], axis=0) * self.semi_axes[:, None]
        return (self.axes @ circle).T + self.centre


class EllipsoidNotInFront(ValueError):
    """The ellipsoid reaches behind the camera's near plane, so its image is not a bounded ellipse."""


def ellipsoid_conic(
    center_cam: np.ndarray, rot_cam: np.ndarray, radii: np.ndarray, intrinsics: Intrinsics, near_m: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """Point conic C (x^T C x = 0 on the outline, negative inside) and dual conic C* of an ellipsoid.

    The ellipsoid is {p : (p - c)^T A (p - c) <= 1}, A = R diag(1/r^2) R^T, all in the optical frame.
    """
    c = np.asarray(center_cam, dtype=float)
    r = np.asarray(rot_cam, dtype=float)
    radii = np.asarray(radii, dtype=float)
    # Lowest z reached by the ellipsoid: c_z - sqrt(e_z^T A^-1 e_z).
    a_inv = r @ np.diag(radii**2) @ r.T
    if c[2] - math.sqrt(a_inv[2, 2]) <= near_m:
        raise EllipsoidNotInFront(f"ellipsoid at z={c[2]:.3f} m reaches z <= {near_m} m")
    # Dual quadric of the ellipsoid: Q* = T diag(A^-1, -1) T^T with T the translation to c.
    t = np.eye(4)
    t[:3, 3] = c
    q_dual = t @ np.block([[a_inv, np.zeros((3, 1))], [np.zeros((1, 3)), -np.ones((1, 1))]]) @ t.T
    p = intrinsics.k @ np.hstack([np.eye(3), np.zeros((3, 1))])
    c_dual = p @ q_dual @ p.T
    conic = np.linalg.inv(c_dual)
    # Orient the sign so the image of the centre (always inside the outline) evaluates negative.
    uc = intrinsics.k @ c
    if uc @ conic @ uc > 0:
        conic = -conic
    return conic, c_dual


def conic_ellipse(conic: np.ndarray) -> Ellipse:
    m = conic[:2, :2]
    centre = np.linalg.solve(m, -conic[:2, 2])
    hc = np.append(centre, 1.0)
    f0 = float(hc @ conic @ hc)  # negative inside
    eigval, eigvec = np.linalg.eigh(m)
    semi = np.sqrt(-f0 / eigval)
    return Ellipse(centre=centre, semi_axes=semi, axes=eigvec)


def conic_bbox(c_dual: np.ndarray) -> tuple[float, float, float, float]:
    """Tight (u_min, v_min, u_max, v_max) of the conic from its tangent lines u = const, v = const."""
    out = []
    for i in (0, 1):
        # Line l = (e_i, -s): l^T C* l = 0  ->  C*_ii - 2 s C*_i2 + s^2 C*_22 = 0.
        a, b, c = c_dual[2, 2], -2.0 * c_dual[i, 2], c_dual[i, i]
        disc = math.sqrt(max(b * b - 4 * a * c, 0.0))
        out.append(sorted(((-b - disc) / (2 * a), (-b + disc) / (2 * a))))
    (u0, u1), (v0, v1) = out
    return u0, v0, u1, v1


def rasterize_conic(conic: np.ndarray, c_dual: np.ndarray, width: int, height: int) -> np.ndarray:
    """Boolean HxW mask of the pixels whose centres lie inside the conic, clipped to the image."""
    mask = np.zeros((height, width), dtype=bool)
    u0, v0, u1, v1 = conic_bbox(c_dual)
    x0, x1 = max(int(math.floor(u0)), 0), min(int(math.ceil(u1)), width - 1)
    y0, y1 = max(int(math.floor(v0)), 0), min(int(math.ceil(v1)), height - 1)
    if x0 > x1 or y0 > y1:
        return mask
    u = np.arange(x0, x1 + 1, dtype=float)[None, :]
    v = np.arange(y0, y1 + 1, dtype=float)[:, None]
    a, b, c = conic[0, 0], conic[0, 1], conic[1, 1]
    d, e, f = conic[0, 2], conic[1, 2], conic[2, 2]
    val = a * u * u + 2 * b * u * v + c * v * v + 2 * d * u + 2 * e * v + f
    mask[y0 : y1 + 1, x0 : x1 + 1] = val <= 0.0
    return mask


def clip_polygon_to_rect(poly: np.ndarray, x_min: float, y_min: float, x_max: float, y_max: float) -> np.ndarray:
    """Sutherland-Hodgman clipping of a polygon (N, 2) to an axis-aligned rectangle."""

    def clip(points: list[np.ndarray], axis: int, bound: float, keep_less: bool) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        n = len(points)
        for i in range(n):
            cur, nxt = points[i], points[(i + 1) % n]
            cur_in = cur[axis] <= bound if keep_less else cur[axis] >= bound
            nxt_in = nxt[axis] <= bound if keep_less else nxt[axis] >= bound
            if cur_in:
                out.append(cur)
            if cur_in != nxt_in:
                t = (bound - cur[axis]) / (nxt[axis] - cur[axis])
                out.append(cur + t * (nxt - cur))
        return out

    pts = [np.asarray(p, dtype=float) for p in poly]
    for axis, bound, keep_less in ((0, x_min, False), (0, x_max, True), (1, y_min, False), (1, y_max, True)):
        if not pts:
            break
        pts = clip(pts, axis, bound, keep_less)
    return np.array(pts, dtype=float).reshape(-1, 2)


@dataclass(frozen=True)
class AmodalProjection:
    """The exact image of one ellipsoid: mask (pixel centres inside), polygon clipped to the image."""

    mask: np.ndarray  # bool HxW
    polygon_px: np.ndarray  # (N, 2) in continuous image coordinates [0, W] x [0, H] (pixel corner origin)
    ellipse: Ellipse  # unclipped, pixel-centre coordinates
    bbox: tuple[float, float, float, float]  # unclipped (u_min, v_min, u_max, v_max), pixel-centre coords

    @functools.cached_property
    def area_px(self) -> int:
        return int(np.count_nonzero(self.mask))


def project_ellipsoid(
    t_camera_world: np.ndarray,
    center_world: np.ndarray,
    rot_world: np.ndarray,
    radii: np.ndarray,
    intrinsics: Intrinsics,
    n_vertices: int = 72,
) -> AmodalProjection:
    """Amodal mask and polygon of an ellipsoid given in world coordinates."""
    r_cw = t_camera_world[:3, :3]
    c_cam = r_cw @ np.asarray(center_world, dtype=float) + t_camera_world[:3, 3]
    conic, c_dual = ellipsoid_conic(c_cam, r_cw @ rot_world, radii, intrinsics)
    mask = rasterize_conic(conic, c_dual, intrinsics.width, intrinsics.height)
    ellipse = conic_ellipse(conic)
    # Pixel-centre coordinates -> continuous coordinates with the image corner at (0, 0), as YOLO labels use.
    poly = ellipse.polygon(n_vertices) + 0.5
    poly = clip_polygon_to_rect(poly, 0.0, 0.0, float(intrinsics.width), float(intrinsics.height))
    return AmodalProjection(mask=mask, polygon_px=poly, ellipse=ellipse, bbox=conic_bbox(c_dual))
