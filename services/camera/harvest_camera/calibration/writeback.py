"""Write a calibrated ``t_hand_camera`` into the localiser's TOML config (``[localiser.localisation.hand_eye]``).

Only that table is replaced (or appended); everything else in the file is kept byte for byte. The result is
parsed back and compared before the file is replaced, so a failed write never leaves a broken config.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np

from ..errors import CameraError

TABLE = "localiser.localisation.hand_eye"


def quaternion_xyzw(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix."""
    r = np.asarray(r, dtype=float)
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2
    y = math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2
    z = math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2
    x = math.copysign(x, r[2, 1] - r[1, 2])
    y = math.copysign(y, r[0, 2] - r[2, 0])
    z = math.copysign(z, r[1, 0] - r[0, 1])
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return x / n, y / n, z / n, w / n


def _table_text(t: np.ndarray, comment: str) -> str:
    tr = [round(float(v), 6) for v in t[:3, 3]]
    q = [round(v, 9) for v in quaternion_xyzw(t[:3, :3])]
    lines = [f"# {line}" for line in comment.splitlines() if line.strip()]
    return "\n".join([f"[{TABLE}]", *lines, f"translation_m = {tr}", f"quaternion_xyzw = {q}", ""])


def _get(tree: dict, dotted: str) -> dict | None:
    for part in dotted.split("."):
        if not isinstance(tree, dict) or part not in tree:
            return None
        tree = tree[part]
    return tree


def write_hand_eye(path: str | Path, t_hand_camera: np.ndarray, comment: str = "") -> Path:
    path = Path(path)
    text = path.read_text() if path.exists() else ""
    block = _table_text(t_hand_camera, comment)
    header = re.compile(rf"^\[{re.escape(TABLE)}\][^\n]*\n", re.M)
    m = header.search(text)
    if m:
        nxt = re.compile(r"^\[", re.M).search(text, m.end())
        end = nxt.start() if nxt else len(text)
        new = text[: m.start()] + block + ("\n" if nxt else "") + text[end:]
    else:
        new = text + ("" if not text or text.endswith("\n") else "\n") + ("\n" if text else "") + block
    try:
        got = _get(tomllib.loads(new), TABLE)
    except tomllib.TOMLDecodeError as exc:
        raise CameraError(f"{path}: writing the hand-eye table would break the file: {exc}") from exc
    if got is None or not np.allclose(got["translation_m"], t_hand_camera[:3, 3], atol=1e-6):
        raise CameraError(f"{path}: the hand-eye table did not read back")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(new)
    os.replace(tmp, path)
    return path
