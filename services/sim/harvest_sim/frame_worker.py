"""The camera off the physics thread: frames render from a snapshot of the MuJoCo state in their own thread.

On a CPU (llvmpipe) one RGB-D frame takes 30-500 ms; rendered on the physics thread it stops the joint stream
for that long, and a robot-side deadman sized for real hardware (250 ms) trips. The physics thread copies the
state (``mj_copyData``, microseconds) at the capture time and hands the copy to :class:`FrameWorker`, which owns
its own GL context and renderer, renders RGB + depth (and, when asked, the ground-truth amodal/visible masks of
the same state for the oracle perception), and calls the publish callback. MuJoCo releases the GIL while it
renders, so the physics loop keeps its rate.

The render thread can run ``nice`` steps below the physics thread (Linux per-thread priority, inherited by
llvmpipe's worker threads); the sim leaves it at 0, because a descheduled render thread that holds the GIL stalls
the physics thread (priority inversion). A new scene's renderer is built inside the
reset (:meth:`FrameWorker.prepare`), whose pause is by design, not at the first frame after it.

One frame is in flight at a time: :meth:`FrameWorker.submit` refuses a new capture while the previous one is
still rendering (the caller retries on its next step, so a frame is captured late rather than queued). The
frame's stamp is its capture time, never its publish time.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from harvest_sim.camera import R_MUJOCOCAM_OPTICAL, Intrinsics
from harvest_sim.depth import apply_depth_noise
from harvest_sim.occlusion import FruitView, ViewMeter

log = logging.getLogger(__name__)


@dataclass
class Capture:
    """One frame to render: a private copy of the state and its bookkeeping."""

    scene_id: int  # changes on every reset: the worker rebuilds its renderer for the new model
    model: object
    data: object  # mujoco.MjData owned by this capture
    camera_name: str
    camera_id: int
    intrinsics: Intrinsics
    shadows: bool
    fruit_handles: list
    noise_cfg: object
    noise_seed: tuple[int, ...]  # depth-noise rng seed: (scene seed, 3, frame index) as HarvestScene uses
    stamp_ns: int
    seq: int
    with_truth: bool


@dataclass
class RenderedFrame:
    capture: Capture
    rgb: np.ndarray
    depth_mm: np.ndarray
    views: list[FruitView] | None  # per fruit, when ``with_truth``
    t_base_camera: np.ndarray


def camera_pose(data, camera_id: int) -> np.ndarray:
    """t_base_camera of the optical frame in ``data`` (same as ``HarvestScene.camera_pose_base``)."""
    t = np.eye(4)
    t[:3, :3] = data.cam_xmat[camera_id].reshape(3, 3) @ R_MUJOCOCAM_OPTICAL
    t[:3, 3] = data.cam_xpos[camera_id]
    return t


class FrameWorker:
    """Renders captures in a daemon thread and hands each result to ``publish`` (called on that thread)."""

    def __init__(self, publish: Callable[[RenderedFrame], None], nice: int = 0) -> None:
        self._publish = publish
        self._nice = nice
        self._cond = threading.Condition()
        self._pending: Capture | None = None
        self._busy = False
        self._stop = False
        self._renderer = None
        self._meter = None
        self._scene_id: int | None = None
        self.frames = 0
        self.failures = 0
        self._thread = threading.Thread(target=self._loop, name="sim-render", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        with self._cond:
            return self._busy or self._pending is not None

    def submit(self, capture: Capture) -> bool:
        """Hand over a capture; False (nothing taken) while the previous frame is still rendering."""
        with self._cond:
            if self._busy or self._pending is not None or self._stop:
                return False
            self._pending = capture
            self._cond.notify_all()
            return True

    def prepare(self, capture: Capture, timeout_s: float = 60.0) -> None:
        """Build the renderer for a new scene now and wait for it (call it inside a reset, which pauses the
        physics anyway: building a GL context holds the GIL for 0.2-0.5 s, which would pause the joint stream)."""
        self.wait_idle(timeout_s)
        with self._cond:
            self._pending = replace(capture, data=None)
            self._cond.notify_all()
        self.wait_idle(timeout_s)

    def wait_idle(self, timeout_s: float | None = None) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: not self._busy and self._pending is None, timeout_s)

    def close(self, timeout_s: float = 5.0) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout_s)

    # ---- render thread ---------------------------------------------------------------------------------
    def _loop(self) -> None:
        if self._nice:  # rendering is best effort; the physics thread (joint stream) comes first
            try:
                tid = threading.get_native_id()
                os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + self._nice)
            except (AttributeError, OSError) as exc:
                log.warning("could not lower the render thread's priority: %s", exc)
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._pending is not None or self._stop)
                    if self._stop:
                        return
                    cap, self._pending, self._busy = self._pending, None, True
                try:
                    if cap.data is None:  # prepare(): the renderer only
                        self._ensure_renderer(cap)
                        continue
                    self._publish(self._render(cap))
                    self.frames += 1
                except Exception:  # one bad frame must not end the stream
                    self.failures += 1
                    log.exception("rendering frame %d failed", cap.seq)
                finally:
                    with self._cond:
                        self._busy = False
                        self._cond.notify_all()
        finally:
            self._free()

    def _free(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _ensure_renderer(self, cap: Capture) -> None:
        from harvest_sim.render import SceneRenderer

        if self._scene_id != cap.scene_id:
            self._free()
            intr = cap.intrinsics
            self._renderer = SceneRenderer(cap.model, cap.camera_name, intr.width, intr.height, shadows=cap.shadows)
            self._meter = ViewMeter(cap.model, self._renderer, intr, cap.fruit_handles)
            self._scene_id = cap.scene_id

    def _render(self, cap: Capture) -> RenderedFrame:
        self._ensure_renderer(cap)
        rgb, depth_m = self._renderer.render_rgb_depth(cap.data)
        depth_mm = apply_depth_noise(depth_m, cap.intrinsics, cap.noise_cfg, np.random.default_rng(cap.noise_seed))
        t_base_camera = camera_pose(cap.data, cap.camera_id)
        views = self._meter.measure(cap.data, t_base_camera) if cap.with_truth else None
        return RenderedFrame(cap, rgb, depth_mm, views, t_base_camera)
