"""The folder backend: a recorded or hand-made sequence of RGB + 16-bit depth PNGs, for users without a camera.

Layout (``harvest_camera.folder.write_folder`` writes it)::

    DIR/intrinsics.json     {"width", "height", "fx", "fy", "cx", "cy", "distortion_model"?, "distortion"?}
    DIR/rgb/<name>.png      8-bit colour (any name; pairs sorted by name)
    DIR/depth/<name>.png    16-bit single channel, millimetres, 0 = no data, registered to the colour image

Frames are replayed at ``fps`` and stamped when read (the robot clock: UTC wall time by default).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from harvest_core.camera import CameraModelError, PinholeCamera

from .config import CameraConfig
from .errors import CameraError, DeviceNotFound, FrameTimeout, SourceExhausted
from .source import Capture, FrameSource


def _cv2():
    import cv2

    return cv2


def read_intrinsics(path: Path) -> PinholeCamera:
    try:
        d = json.loads(path.read_text())
        return PinholeCamera(
            int(d["width"]),
            int(d["height"]),
            float(d["fx"]),
            float(d["fy"]),
            float(d["cx"]),
            float(d["cy"]),
            distortion=tuple(float(c) for c in d.get("distortion", ())),
            distortion_model=d.get("distortion_model", "none"),
        )
    except (OSError, ValueError, KeyError, TypeError, CameraModelError) as exc:
        raise CameraError(f"{path}: not a valid intrinsics file ({type(exc).__name__}: {exc})") from exc


def write_folder(path: Path, frames: list[tuple[np.ndarray, np.ndarray]], intr: PinholeCamera) -> Path:
    """Write ``(rgb, depth_mm)`` pairs in the folder layout (used by tests and to export captures)."""
    cv2 = _cv2()
    path = Path(path)
    (path / "rgb").mkdir(parents=True, exist_ok=True)
    (path / "depth").mkdir(parents=True, exist_ok=True)
    for i, (rgb, depth) in enumerate(frames):
        cv2.imwrite(str(path / "rgb" / f"{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(path / "depth" / f"{i:06d}.png"), depth.astype(np.uint16))
    meta = {k: getattr(intr, k) for k in ("width", "height", "fx", "fy", "cx", "cy")}
    meta["distortion_model"] = intr.distortion_model
    meta["distortion"] = list(intr.distortion)
    (path / "intrinsics.json").write_text(json.dumps(meta, indent=2) + "\n")
    return path


class FolderSource(FrameSource):
    def __init__(
        self,
        cfg: CameraConfig,
        clock_ns: Callable[[], int] = time.time_ns,
        sleep: Callable[[float], object] = time.sleep,
    ) -> None:
        self.cfg = cfg
        self.root = Path(cfg.folder.path)
        self._clock_ns = clock_ns
        self._sleep = sleep
        self._pairs: list[tuple[Path, Path]] = []
        self._index = 0
        self._next_due = 0.0
        self.intrinsics: PinholeCamera | None = None

    @property
    def description(self) -> str:
        return f"folder {self.root}"

    def open(self) -> None:
        if not self.root.is_dir():
            raise DeviceNotFound(f"folder {self.root} does not exist")
        self.intrinsics = read_intrinsics(self.root / "intrinsics.json")
        rgb = {p.stem: p for p in (self.root / "rgb").glob("*.png")}
        depth = {p.stem: p for p in (self.root / "depth").glob("*.png")}
        names = sorted(rgb.keys() & depth.keys())
        if not names:
            raise DeviceNotFound(f"folder {self.root} has no rgb/NAME.png + depth/NAME.png pairs")
        self._pairs = [(rgb[n], depth[n]) for n in names]
        self._index = 0
        self._next_due = time.monotonic()

    def _intr(self) -> PinholeCamera:
        if self.intrinsics is None:
            raise FrameTimeout("source is not open")
        return self.intrinsics

    def __len__(self) -> int:
        return len(self._pairs)

    def _load(self, rgb_path: Path, depth_path: Path) -> tuple[np.ndarray, np.ndarray]:
        cv2 = _cv2()
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        if bgr is None or depth is None:
            raise CameraError(f"{rgb_path.name}: unreadable PNG")
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise CameraError(
                f"{depth_path}: depth must be a 16-bit single-channel PNG, got {depth.dtype} {depth.shape}"
            )
        intr = self._intr()
        if bgr.shape[:2] != depth.shape or depth.shape != (intr.height, intr.width):
            raise CameraError(
                f"{rgb_path.name}: rgb {bgr.shape[1]}x{bgr.shape[0]}, depth {depth.shape[1]}x{depth.shape[0]}, "
                f"intrinsics {intr.width}x{intr.height} disagree"
            )
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth

    def read(self, timeout_s: float) -> Capture:
        if not self._pairs:
            raise FrameTimeout("source is not open")
        if self._index >= len(self._pairs):
            if not self.cfg.folder.loop:
                raise SourceExhausted(f"{self.root}: all {len(self._pairs)} frames published")
            self._index = 0
        delay = self._next_due - time.monotonic()
        if delay > timeout_s:
            self._sleep(timeout_s)
            raise FrameTimeout(f"next frame due in {delay:.3f} s")
        if delay > 0:
            self._sleep(delay)
        self._next_due = max(self._next_due + 1.0 / self.cfg.fps, time.monotonic() - 1.0 / self.cfg.fps)
        index = self._index
        self._index += 1
        rgb, depth = self._load(*self._pairs[index])
        return Capture(rgb, depth, self._intr(), self._clock_ns(), index, {"stamp_source": "read"})

    def close(self) -> None:
        self._pairs = []
