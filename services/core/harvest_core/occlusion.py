"""Occlusion levels (paper, Section III-A): the enum, its names and the ratio thresholds, for every service.

Occlusion ratio: 1 - visible pixels / amodal pixels, both inside the image. Levels: zero (<= ``zero_tolerance``,
default 1 %: a 2 mm stem crossing a fruit is "fully visible" to an annotator), low (up to 20 %), medium
(20-50 %), high (over 50 %). Values equal harvest.v1.OcclusionLevel (sim.proto).
"""

from __future__ import annotations

import enum

ZERO_TOLERANCE = 0.01
LOW_MAX = 0.20
MEDIUM_MAX = 0.50


class OcclusionLevel(enum.IntEnum):
    """Values equal harvest.v1.OcclusionLevel (``OCCLUSION_ZERO`` ... ``OCCLUSION_HIGH``)."""

    ZERO = 1
    LOW = 2
    MEDIUM = 3
    HIGH = 4

    @property
    def label(self) -> str:
        return self.name.lower()

    @classmethod
    def parse(cls, value: str | int | OcclusionLevel) -> OcclusionLevel:
        """A level from its name (any case) or its number; ValueError names the accepted ones."""
        if isinstance(value, str):
            try:
                return cls[value.upper()]
            except KeyError:
                raise ValueError(f"unknown occlusion level {value!r}; use {', '.join(LEVEL_NAMES)}") from None
        return cls(int(value))


LEVEL_NAMES: tuple[str, ...] = tuple(lv.label for lv in OcclusionLevel)  # zero, low, medium, high


def level_bounds(level: OcclusionLevel, zero_tolerance: float = ZERO_TOLERANCE) -> tuple[float, float]:
    """(exclusive low, inclusive high) ratio bounds of a level; zero is [0, tolerance]."""
    return {
        OcclusionLevel.ZERO: (-1.0, zero_tolerance),
        OcclusionLevel.LOW: (zero_tolerance, LOW_MAX),
        OcclusionLevel.MEDIUM: (LOW_MAX, MEDIUM_MAX),
        OcclusionLevel.HIGH: (MEDIUM_MAX, 1.0),
    }[level]


def occlusion_level(ratio: float, zero_tolerance: float = ZERO_TOLERANCE) -> OcclusionLevel:
    """The level of an occlusion ratio."""
    if ratio <= zero_tolerance:
        return OcclusionLevel.ZERO
    if ratio <= LOW_MAX:
        return OcclusionLevel.LOW
    if ratio <= MEDIUM_MAX:
        return OcclusionLevel.MEDIUM
    return OcclusionLevel.HIGH
