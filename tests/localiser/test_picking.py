"""The picking pixel is the EDT argmax of paper eq. 12, checked against a brute-force evaluation of it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvest_localiser.errors import EMPTY_MASK, Rejected
from harvest_localiser.picking import picking_pixel, picking_pixel_crop


def disc(h: int, w: int, cu: float, cv: float, r: float) -> np.ndarray:
    v, u = np.mgrid[0:h, 0:w]
    return (u - cu) ** 2 + (v - cv) ** 2 <= r * r


def brute_force_eq12(mask: np.ndarray) -> tuple[float, set[tuple[int, int]]]:
    """max over M of the distance to the nearest background pixel of the image, and the argmax set (u, v)."""
    fg = np.argwhere(mask)
    bg = np.argwhere(~mask).astype(float)
    d = np.sqrt(((fg[:, None, :] - bg[None, :, :]) ** 2).sum(-1)).min(axis=1)
    best = d.max()
    return float(best), {(int(c), int(r)) for r, c in fg[d >= best - 1e-9]}


def test_disc_gives_its_centre() -> None:
    u, v, clearance = picking_pixel(disc(120, 160, 71.0, 52.0, 20.0))
    assert (u, v) == (71.0, 52.0)
    assert 20.0 < clearance <= 21.0  # the nearest background pixel lies just beyond the radius


def test_disc_between_pixels_gives_its_subpixel_centre() -> None:
    u, v, _ = picking_pixel(disc(100, 100, 40.5, 60.5, 15.3))
    assert (u, v) == (40.5, 60.5)


@pytest.mark.parametrize(
    "name, mask",
    [
        ("clipped at the left border", disc(80, 100, 5.0, 40.0, 25.0)),
        ("clipped at a corner", disc(80, 100, 95.0, 75.0, 30.0)),
        (
            "L shape",
            np.pad(np.ones((30, 30), bool), ((5, 25), (5, 25))) & ~np.pad(np.ones((20, 20), bool), ((5, 35), (15, 25))),
        ),
        ("crescent (concave)", disc(90, 90, 45.0, 45.0, 30.0) & ~disc(90, 90, 58.0, 45.0, 24.0)),
        ("two discs, the larger wins", disc(60, 120, 25.0, 30.0, 12.0) | disc(60, 120, 85.0, 30.0, 18.0)),
    ],
)
def test_matches_brute_force_eq12(name: str, mask: np.ndarray) -> None:
    best, argmax = brute_force_eq12(mask)
    u, v, clearance = picking_pixel(mask)
    assert clearance == pytest.approx(best, abs=1e-4), name
    assert mask[int(round(v)), int(round(u))], f"{name}: the picking pixel must lie on the mask"
    if float(u).is_integer() and float(v).is_integer():
        assert (int(u), int(v)) in argmax, name
    else:  # a plateau's centroid: every tied pixel around it is an argmax
        assert (int(round(u)), int(round(v))) in argmax, name


def test_clipped_disc_is_pulled_towards_the_border_as_eq12_says() -> None:
    # The image border is not background: the point moves towards the hidden part, off the visible centroid.
    mask = disc(80, 100, 5.0, 40.0, 25.0)
    u, _, _ = picking_pixel(mask)
    centroid_u = np.argwhere(mask)[:, 1].mean()
    assert u < centroid_u


def test_crop_with_offset_equals_full_frame() -> None:
    mask = disc(200, 300, 150.0, 90.0, 22.0) & ~disc(200, 300, 165.0, 80.0, 10.0)
    rows, cols = np.nonzero(mask)
    y0, x0 = rows.min(), cols.min()
    crop = mask[y0 : rows.max() + 1, x0 : cols.max() + 1]
    p = picking_pixel_crop(crop, int(x0), int(y0), (300, 200))
    assert (p.u, p.v, p.clearance_px) == pytest.approx(picking_pixel(mask))


def test_ring_plateau_is_broken_deterministically_on_the_mask() -> None:
    ring = disc(101, 101, 50.0, 50.0, 40.0) & ~disc(101, 101, 50.0, 50.0, 20.0)
    first = picking_pixel(ring)
    assert all(picking_pixel(ring.copy()) == first for _ in range(3))
    u, v, clearance = first
    # Every pixel of the mid-circle (radius 30) is an argmax; the centroid (the hole) is not in the mask, so the
    # tie-break takes the argmax pixel nearest it: a whole pixel of the ring, midway between its two edges.
    assert u == int(u) and v == int(v) and ring[int(v), int(u)]
    assert math.hypot(u - 50.0, v - 50.0) == pytest.approx(30.0, abs=0.5)
    assert 10.0 <= clearance <= 10.5  # half the ring width, plus the distance to the nearest background pixel


def test_empty_and_full_masks_are_rejected() -> None:
    with pytest.raises(Rejected) as exc:
        picking_pixel(np.zeros((10, 10), bool))
    assert exc.value.reason == EMPTY_MASK
    with pytest.raises(Rejected):
        picking_pixel(np.ones((10, 10), bool))
