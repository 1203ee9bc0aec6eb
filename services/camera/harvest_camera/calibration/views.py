"""Hand-eye views on disk, so the solver runs the same on recorded robot data as in simulation.

Layout (``harvest calibrate hand-eye --sim --save-views DIR`` writes it; on the robot, save a frame and the
joint state at each pose)::

    DIR/intrinsics.json        the folder backend's format (fx, fy, cx, cy, distortion)
    DIR/view_<i>.png           the camera image at pose i
    DIR/view_<i>.json          {"t_base_hand": 4x4 row-major}  or  {"q": [7 joint angles, rad]}

``q`` is turned into ``t_base_hand`` by the localiser's forward kinematics (pinocchio, harvest-localiser).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import CameraError
from ..folder import read_intrinsics
from .board import BoardNotFound, CharucoSpec, detect
from .handeye import METHODS, HandEyeSolution, solve

log = logging.getLogger(__name__)


def write_view(folder: Path, index: int, rgb: np.ndarray, t_base_hand: np.ndarray) -> None:
    import cv2

    cv2.imwrite(str(folder / f"view_{index:02d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    (folder / f"view_{index:02d}.json").write_text(json.dumps({"t_base_hand": np.asarray(t_base_hand).tolist()}))


@dataclass
class FolderCalibration:
    solutions: list[HandEyeSolution]
    views_used: int
    views_skipped: list[str] = field(default_factory=list)
    reprojection_px: float = 0.0

    @property
    def best(self) -> HandEyeSolution:
        return self.solutions[0]


def _hand_pose(meta: dict, fk) -> np.ndarray:
    if "t_base_hand" in meta:
        t = np.asarray(meta["t_base_hand"], dtype=float)
        if t.shape != (4, 4):
            raise CameraError(f"t_base_hand must be 4x4, got {t.shape}")
        return t
    if "q" in meta:
        return fk(np.asarray(meta["q"], dtype=float))
    raise CameraError("a view needs t_base_hand or q")


def calibrate_from_folder(
    folder: str | Path, spec: CharucoSpec = CharucoSpec(), methods: tuple[str, ...] = METHODS
) -> FolderCalibration:
    import cv2

    folder = Path(folder)
    intr = read_intrinsics(folder / "intrinsics.json")
    k = np.array([[intr.fx, 0, intr.cx], [0, intr.fy, intr.cy], [0, 0, 1.0]])
    dist = np.array(intr.distortion, dtype=float) if intr.distortion_model != "none" else None
    fk = None
    hands, boards, skipped, rms = [], [], [], []
    for png in sorted(folder.glob("view_*.png")):
        meta_path = png.with_suffix(".json")
        if not meta_path.exists():
            skipped.append(f"{png.name}: no {meta_path.name}")
            continue
        meta = json.loads(meta_path.read_text())
        if "t_base_hand" not in meta and fk is None:
            from harvest_localiser.kinematics import HandKinematics

            fk = HandKinematics().t_base_hand
        img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
        if img is None:
            skipped.append(f"{png.name}: unreadable")
            continue
        try:
            pose = detect(img, spec, k, dist)
        except BoardNotFound as exc:
            skipped.append(f"{png.name}: {exc}")
            continue
        hands.append(_hand_pose(meta, fk))
        boards.append(pose.t_camera_board)
        rms.append(pose.reprojection_px)
    for s in skipped:
        log.info("%s", s)
    return FolderCalibration(solve(hands, boards, methods), len(hands), skipped, float(np.mean(rms)) if rms else 0.0)
