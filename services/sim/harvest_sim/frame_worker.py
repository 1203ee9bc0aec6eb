"""The camera off the physics thread: frames render from a snapshot of the MuJoCo state in their own thread.

On a CPU (llvmpipe) one RGB-D frame takes 30-500 ms; rendered on the physics thread it stops the joint stream
for that long, and a robot-side deadman sized for real hardware (250 ms) trips. The physics thread copies the
state (``mj_copyData``, microseconds) at the capture time and hands the copy to :class:`FrameWorker`, which owns
its own GL context and renderer, renders RGB + depth (and, when asked, the ground-truth amodal/visible masks of
the same state for the oracle perception), and calls the publish callback. MuJoCo releases the GIL while it
renders, so the physics loop keeps its rate.

By default the rendering itself runs in a child process (``subprocess=True``): the worker thread sends the model
once per scene and then, per frame, only the state (``qpos`` and mocap poses, a few kB), and the child rebuilds
the kinematics, renders and sends back RGB, depth and the fruit views. In a thread, the render code shared the
physics thread's GIL: a render thread descheduled while it held the GIL stalled the physics thread (priority
inversion, 245 ms measured), and at the physics thread's real-time priority its llvmpipe threads took both CPUs
of a 2-core machine in 100 ms round-robin slices. The child leaves the real-time policy (rendering is best
effort) and can run ``nice`` steps lower; the parent keeps only short GIL holds (sending a state, receiving a
frame, publishing it). The model must not change between resets (a new scene gets a new ``scene_id``).
A new scene's renderer is built inside the reset (:meth:`FrameWorker.prepare`), whose pause is by design, not at
the first frame after it.

One frame is in flight at a time: :meth:`FrameWorker.submit` refuses a new capture while the previous one is
still rendering (the caller retries on its next step, so a frame is captured late rather than queued). The
frame's stamp is its capture time, never its publish time.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING

import numpy as np

from harvest_sim.camera import R_MUJOCOCAM_OPTICAL, Intrinsics
from harvest_sim.depth import apply_depth_noise
from harvest_sim.occlusion import FruitView, ViewMeter

if TYPE_CHECKING:
    from harvest_sim.render import SceneRenderer  # imported when first needed: it loads the GL backend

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


def drop_realtime_policy() -> bool:
    """Run the calling thread (and the GL worker threads it starts) under the normal policy when the process was
    started under a real-time one (the demo manifest's ``chrt --rr``): rendering is best effort. Under SCHED_RR the
    render thread and its llvmpipe threads took both CPUs of a 2-core machine in 100 ms round-robin slices, and the
    physics thread, at the same priority, waited one slice: a 100 ms pause in the joint stream (the joint-stream
    test, CI). True when the policy was changed."""
    try:
        if os.sched_getscheduler(0) not in (os.SCHED_RR, os.SCHED_FIFO):
            return False
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # pid 0: this thread only (Linux)
        return True
    except (AttributeError, OSError) as exc:
        log.warning("could not move the render thread off the real-time policy: %s", exc)
        return False


def _render_state(renderer, meter, data, intrinsics, camera_id, noise_cfg, noise_seed, with_truth):
    """RGB, noisy depth (mm), the fruit views (when ``with_truth``) and t_base_camera of one state: the same
    steps in the render thread and in the render process."""
    rgb, depth_m = renderer.render_rgb_depth(data)
    depth_mm = apply_depth_noise(depth_m, intrinsics, noise_cfg, np.random.default_rng(noise_seed))
    t_base_camera = camera_pose(data, camera_id)
    views = meter.measure(data, t_base_camera) if with_truth else None
    return rgb, depth_mm, views, t_base_camera


class FrameWorker:
    """Renders captures off the caller's thread (in a child process by default, see the module docstring) and
    hands each result to ``publish``, called on the worker thread."""

    def __init__(self, publish: Callable[[RenderedFrame], None], nice: int = 0, subprocess: bool = True) -> None:
        self._publish = publish
        self._nice = nice
        self._remote: _RenderProcess | None = _RenderProcess(nice) if subprocess else None
        self._cond = threading.Condition()
        self._pending: Capture | None = None
        self._busy = False
        self._stop = False
        self._renderer: SceneRenderer | None = None
        self._meter: ViewMeter | None = None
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
        if self._remote is None:
            self._lower_this_thread()
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._pending is not None or self._stop)
                    if self._stop:
                        return
                    cap, self._pending, self._busy = self._pending, None, True
                    assert cap is not None  # the wait ends on a pending capture when not stopping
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

    def _lower_this_thread(self) -> None:
        drop_realtime_policy()
        if self._nice:  # rendering is best effort; the physics thread (joint stream) comes first
            try:
                tid = threading.get_native_id()
                os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + self._nice)
            except (AttributeError, OSError) as exc:
                log.warning("could not lower the render thread's priority: %s", exc)

    def _free(self) -> None:
        if self._remote is not None:
            self._remote.close()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _ensure_renderer(self, cap: Capture) -> None:
        from harvest_sim.render import SceneRenderer

        if self._remote is not None:
            self._remote.prepare(cap)
            return
        if self._scene_id != cap.scene_id:
            self._free()
            intr = cap.intrinsics
            self._renderer = SceneRenderer(cap.model, cap.camera_name, intr.width, intr.height, shadows=cap.shadows)
            self._meter = ViewMeter(cap.model, self._renderer, intr, cap.fruit_handles)
            self._scene_id = cap.scene_id

    def _render(self, cap: Capture) -> RenderedFrame:
        if self._remote is not None:
            return self._remote.render(cap)
        self._ensure_renderer(cap)
        rgb, depth_mm, views, t_base_camera = _render_state(
            self._renderer, self._meter, cap.data, cap.intrinsics, cap.camera_id, cap.noise_cfg, cap.noise_seed,
            cap.with_truth,
        )  # fmt: skip
        return RenderedFrame(cap, rgb, depth_mm, views, t_base_camera)


# ---- the render process ---------------------------------------------------------------------------------------
def _state(data) -> dict[str, np.ndarray]:
    """What rendering needs of a state: the kinematics follow from it (``mj_forward`` in the child)."""
    return {"qpos": data.qpos.copy(), "mocap_pos": data.mocap_pos.copy(), "mocap_quat": data.mocap_quat.copy()}


class _RenderProcess:
    """The parent's end of the render child: one request at a time, restarted after it dies."""

    def __init__(self, nice: int) -> None:
        self._nice = nice
        self._proc: BaseProcess | None = None
        self._conn: Connection | None = None
        self._scene_id: int | None = None

    def _start(self) -> None:
        ctx = multiprocessing.get_context("spawn")  # never fork a process that holds a Zenoh session
        self._conn, child = ctx.Pipe()
        proc = ctx.Process(target=_render_server, args=(child, self._nice), name="sim-render", daemon=True)
        proc.start()
        self._proc = proc
        child.close()
        self._scene_id = None

    def _call(self, request: tuple):
        if self._proc is None or not self._proc.is_alive():
            if self._proc is not None:
                log.warning("the render process exited (code %s): starting a new one", self._proc.exitcode)
            self._start()
        assert self._conn is not None  # _start opened it
        try:
            self._conn.send(request)
            ok, value = self._conn.recv()
        except (EOFError, OSError, BrokenPipeError) as exc:
            self._scene_id = None
            raise RuntimeError(f"the render process died: {exc}") from exc
        if not ok:
            raise RuntimeError(f"the render process failed: {value}")
        return value

    def prepare(self, cap: Capture) -> None:
        if self._scene_id != cap.scene_id or self._proc is None or not self._proc.is_alive():
            if self._proc is None or not self._proc.is_alive():
                self._scene_id = None
            self._call(("scene", cap.model, cap.camera_name, cap.intrinsics, cap.shadows, cap.fruit_handles))
            self._scene_id = cap.scene_id

    def render(self, cap: Capture) -> RenderedFrame:
        self.prepare(cap)
        meta = (cap.camera_id, cap.noise_cfg, cap.noise_seed, cap.with_truth)
        rgb, depth_mm, views, t_base_camera = self._call(("frame", _state(cap.data), meta))
        return RenderedFrame(cap, rgb, depth_mm, views, t_base_camera)

    def close(self) -> None:
        if self._proc is None or self._conn is None:  # never started: both are set together
            return
        try:
            if self._proc.is_alive():
                self._conn.send(None)
            self._proc.join(5.0)
        except (OSError, BrokenPipeError):
            pass
        if self._proc.is_alive():
            self._proc.kill()
        self._conn.close()
        self._proc = None


def _render_server(conn, nice: int) -> None:
    """The child: owns its GL context; answers ``("scene", ...)`` and ``("frame", state, meta)`` requests."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent ends this child
    drop_realtime_policy()
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    import mujoco

    from harvest_sim.render import SceneRenderer

    renderer = meter = data = model = intr = None
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            break
        if req is None:
            break
        try:
            if req[0] == "scene":
                _, model, camera_name, intr, shadows, fruit_handles = req
                if renderer is not None:
                    renderer.close()
                renderer = SceneRenderer(model, camera_name, intr.width, intr.height, shadows=shadows)
                meter = ViewMeter(model, renderer, intr, fruit_handles)
                data = mujoco.MjData(model)
                conn.send((True, None))
            else:
                _, state, (camera_id, noise_cfg, noise_seed, with_truth) = req
                for name, value in state.items():
                    getattr(data, name)[:] = value
                mujoco.mj_forward(model, data)
                frame = _render_state(renderer, meter, data, intr, camera_id, noise_cfg, noise_seed, with_truth)
                conn.send((True, frame))
        except Exception as exc:  # reported to the parent, which counts the failure; the child lives on
            log.exception("render request failed")
            try:
                conn.send((False, f"{type(exc).__name__}: {exc}"))
            except (OSError, BrokenPipeError):
                break
    if renderer is not None:
        renderer.close()
