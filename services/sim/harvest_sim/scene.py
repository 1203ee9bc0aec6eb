"""The harvesting scene: Panda with position servos and a wide gripper, the eye-in-hand RGB-D camera, a citrus
tree whose fruits hang on release-on-pull fixtures, controlled occlusion, a basket. Pure (no Zenoh): the
service and other engineers' tests drive it directly.

    scene = HarvestScene.from_seed(7, occlusion_levels=["zero", "high"])
    scene.set_joint_targets(scene.home_q)
    scene.step(500)                               # 1 s of sim time at 2 ms
    rgb, depth_mm, intrinsics = scene.render_rgbd()
    gt = scene.ground_truth()

Fixtures (paper Section IV: "low-resistance metal fixtures"): each fruit is welded to the world; when the
weld carries more than ``fixture_release_force_n`` for ``fixture_release_time_s`` (the gripper pulling or
pushing it) the weld is switched off for good and the fruit is a free body. Its own weight (~1.6 N) is
well below the default 6 N, so untouched fruits hold.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Annotated

import numpy as np

from harvest_core.robot import HOME_SEED_RAD, HOME_TCP_M
from harvest_core.rules import Range, check_fields
from harvest_sim.camera import R_MUJOCOCAM_OPTICAL, Intrinsics
from harvest_sim.depth import DepthNoiseConfig, apply_depth_noise
from harvest_sim.kinematics import PAPER_TCP_ROTATION, solve_site_ik
from harvest_sim.mjcf import BASKET_CENTRE, BASKET_HALF, HIDDEN_POS, SceneStyle, build_scene_xml
from harvest_sim.occlusion import (
    FruitHandle,
    FruitView,
    OcclusionController,
    OcclusionLevel,
    ViewMeter,
    occlusion_level,
)
from harvest_sim.render import SceneRenderer
from harvest_sim.robot import ARM_JOINTS, FINGER_JOINTS, FINGER_MAX_M, Q_MAX, Q_MIN, panda_mjcf
from harvest_sim.trajectory import JointTrajectory
from harvest_sim.tree import Box3, TreeConfig, generate_tree
from harvest_sim.validation import require

log = logging.getLogger(__name__)

# Seed for the home IK: Franka's ready pose pitched by 90 deg at joint 6, which is the paper orientation.
_HOME_IK_SEED = np.array(HOME_SEED_RAD)


# Where the default harvest tree hangs its fruits: reachable with the paper orientation (pinocchio/MuJoCo IK,
# tests/sim/test_robot.py) AND inside the hand camera's view from the home pose (camera at ~(0.29, 0, 0.67)).
HOME_VIEW_FRUIT_BOX = Box3(x=(0.52, 0.72), y=(-0.16, 0.16), z=(0.56, 0.76))
# A canopy wider than one view (the harvester's scan): the same depth and heights, twice as wide, so that fruit
# hang left and right of the home view's edges and only the scan's turned poses see them.
WIDE_FRUIT_BOX = Box3(x=(0.52, 0.72), y=(-0.34, 0.34), z=(0.56, 0.76))
FRUIT_BOXES = {"home_view": HOME_VIEW_FRUIT_BOX, "wide": WIDE_FRUIT_BOX}


@dataclass(frozen=True)
class CameraConfig:
    width: Annotated[int, Range(ge=16, le=4096)] = 640
    height: Annotated[int, Range(ge=16, le=4096)] = 480
    # RealSense D415 depth FOV is 65 x 40 deg; colour 69 x 42 deg
    hfov_deg: Annotated[float, Range(ge=10.0, le=150.0)] = 65.0

    def __post_init__(self) -> None:
        check_fields(self, "camera.")  # the declared ranges

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_hfov(self.width, self.height, self.hfov_deg)


@dataclass(frozen=True)
class SceneConfig:
    seed: int = 0
    tree: TreeConfig = field(default_factory=lambda: TreeConfig(n_fruits=6, fruit_box=HOME_VIEW_FRUIT_BOX))
    style: SceneStyle = field(default_factory=SceneStyle)
    camera: CameraConfig = field(default_factory=CameraConfig)
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    shadows: bool = False
    timestep_s: Annotated[float, Range(ge=1e-4, le=0.01)] = 0.002
    fixture_release_force_n: Annotated[float, Range(ge=0.1, le=1000.0)] = 6.0
    fixture_release_time_s: Annotated[float, Range(ge=0.0, le=10.0)] = 0.02
    home_tcp_m: tuple[float, float, float] = HOME_TCP_M
    # Requested occlusion class per fruit (fruit 0, 1, ...), applied in the home camera view.
    occlusion_levels: tuple[OcclusionLevel, ...] = ()
    occlusion_max_iterations: int = 16
    robot_model: str = "panda"  # the arm drawn: "panda" (example-robot-data) | "fr3" (franky-sim's, harvest_sim.fr3)

    def __post_init__(self) -> None:
        check_fields(self, "scene.")  # the declared ranges
        require(len(self.home_tcp_m) == 3, "scene.home_tcp_m", "must be (x, y, z)")
        levels = tuple(OcclusionLevel.parse(lv) for lv in self.occlusion_levels)
        object.__setattr__(self, "occlusion_levels", levels)
        require(
            len(levels) <= self.tree.n_fruits,
            "scene.occlusion_levels",
            f"{len(levels)} levels for {self.tree.n_fruits} fruits",
        )


@dataclass
class JointStateSample:
    stamp_ns: int
    names: tuple[str, ...]
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    effort_nm: np.ndarray
    gripper_width_m: float
    gripper_grasped: bool


@dataclass
class FruitTruth:
    fruit_id: int
    position_base: np.ndarray  # (3,) m
    quat_xyzw: np.ndarray  # (4,) REP 103 order
    radii_m: np.ndarray
    attached: bool
    in_basket: bool
    occlusion_ratio: float  # -1 when not in view
    occlusion_level: OcclusionLevel | None
    amodal_mask: np.ndarray | None  # bool HxW in the current camera view
    visible_mask: np.ndarray | None
    fixture_peak_force_n: float = 0.0  # largest force the fixture carried so far
    released_at_s: float = -1.0  # sim time the fixture let go, -1 while attached


@dataclass
class GroundTruthSample:
    stamp_ns: int
    t_base_camera: np.ndarray
    fruits: list[FruitTruth]
    t_base_tcp: np.ndarray | None = None
    gripper_width_m: float = 0.0


class HarvestScene:
    """MuJoCo model + data + hand-camera renderer + controllers of one harvesting cell."""

    def __init__(self, cfg: SceneConfig) -> None:
        import mujoco

        self._mj = mujoco
        self.cfg = cfg
        self.intrinsics = cfg.camera.intrinsics
        self.rng = np.random.default_rng([cfg.seed, 7])
        self.layout = generate_tree(cfg.tree, np.random.default_rng([cfg.seed, 1]))
        if cfg.robot_model == "fr3":
            from harvest_sim.fr3 import fr3_urdf_text

            robot = panda_mjcf(self.intrinsics.fovy_deg, urdf_text=fr3_urdf_text())
        else:
            robot = panda_mjcf(self.intrinsics.fovy_deg)
        xml = build_scene_xml(self.layout, cfg.style, self.intrinsics, robot_root=robot, timestep_s=cfg.timestep_s)
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ARM_JOINTS]
        self._arm_qadr = np.array([m.jnt_qposadr[j] for j in jid])
        self._arm_dadr = np.array([m.jnt_dofadr[j] for j in jid])
        fid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in FINGER_JOINTS]
        self._finger_qadr = np.array([m.jnt_qposadr[j] for j in fid])
        act = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)  # noqa: E731
        self._arm_act = np.array([act(f"{n}_servo") for n in ARM_JOINTS])
        self._finger_act = np.array([act(f"{n}_servo") for n in FINGER_JOINTS])
        geom = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        n_fruits = len(self.layout.fruits)
        self.fruit_handles = [
            FruitHandle(i, geom(f"fruit_{i}_geom"), (geom(f"fruit_{i}_geom"), geom(f"fruit_{i}_calyx")))
            for i in range(n_fruits)
        ]
        self._fruit_body = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"fruit_{i}") for i in range(n_fruits)]
        )
        self._fixture_eq = np.array(
            [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"fixture_{i}") for i in range(n_fruits)]
        )
        self._pads = {geom("harvest_pad_left"), geom("harvest_pad_right")}
        # Leaves and branches may be removed from a line of sight (artificial tree, visual-only geoms).
        self._leaf_ids = [geom(f"leaf_{j}") for j in range(len(self.layout.leaf_pos))] + [
            geom(f"branch_{b}") for b in range(len(self.layout.branch_fromto))
        ]
        self._pool_ids = [geom(f"occluder_{k}") for k in range(cfg.style.n_occluder_leaves)]
        self.camera_name = "hand_camera"
        self._cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, self.camera_name)
        self._tcp_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self._renderer: SceneRenderer | None = None
        self._meter: ViewMeter | None = None
        self._controller: OcclusionController | None = None
        self._frame_index = 0
        self._over_force_steps = np.zeros(n_fruits, dtype=int)
        self._peak_force_n = np.zeros(n_fruits)
        self._released_at_s = np.full(n_fruits, -1.0)
        self.home_q, err = solve_site_ik(
            m,
            self.data,
            "tcp",
            self._arm_qadr,
            self._arm_dadr,
            np.asarray(cfg.home_tcp_m),
            PAPER_TCP_ROTATION,
            _HOME_IK_SEED,
            Q_MIN,
            Q_MAX,
        )
        if err > 1e-5:
            raise ValueError(
                f"scene.home_tcp_m: {cfg.home_tcp_m} not reachable with the paper orientation (IK error {err:.2e})"
            )
        self._reset_robot()
        if cfg.occlusion_levels:
            self.apply_occlusion(dict(enumerate(cfg.occlusion_levels)))

    # --- construction -------------------------------------------------------------------------------------
    @classmethod
    def from_seed(
        cls, seed: int, occlusion_levels: Sequence[str | int | OcclusionLevel] = (), **overrides
    ) -> HarvestScene:
        cfg = SceneConfig(seed=seed, **overrides)
        if occlusion_levels:
            tree = (
                cfg.tree
                if cfg.tree.n_fruits >= len(occlusion_levels)
                else replace(cfg.tree, n_fruits=len(occlusion_levels))
            )
            cfg = replace(cfg, tree=tree, occlusion_levels=tuple(OcclusionLevel.parse(lv) for lv in occlusion_levels))
        return cls(cfg)

    def _reset_robot(self) -> None:
        mj = self._mj
        d = self.data
        d.qpos[self._arm_qadr] = self.home_q
        d.qvel[:] = 0.0
        d.qpos[self._finger_qadr] = FINGER_MAX_M
        d.ctrl[self._finger_act] = FINGER_MAX_M
        d.ctrl[self._arm_act] = self.home_q
        self._trajectory = JointTrajectory.hold(self.home_q)
        self._trajectory_start_s = 0.0
        self._trajectory_start_q = self.home_q.copy()
        self._gripper_target_m = 2 * FINGER_MAX_M
        self._gripper_speed_m_s = 0.1
        self._gripper_setpoint_m = 2 * FINGER_MAX_M
        mj.mj_forward(self.model, d)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> HarvestScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- time ---------------------------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return float(self.data.time)

    @property
    def time_ns(self) -> int:
        return int(round(self.data.time * 1e9))

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    # --- commands -----------------------------------------------------------------------------------------
    def set_joint_targets(self, q: Sequence[float]) -> None:
        """Hold the arm at ``q`` (7 joint positions, rad)."""
        self.set_trajectory(JointTrajectory.hold(np.asarray(q, dtype=float)))

    def set_trajectory(self, trajectory: JointTrajectory, start_time_s: float | None = None) -> None:
        """Replace the trajectory in progress. Its time 0 is ``start_time_s`` (sim time: the sender's stamp, so
        the robot follows the reference the sender tracks, however late the message arrived), or now."""
        if trajectory.positions.shape[1] != len(ARM_JOINTS):
            raise ValueError(f"trajectory has {trajectory.positions.shape[1]} joints, expected {len(ARM_JOINTS)}")
        if np.any(trajectory.positions < Q_MIN - 1e-9) or np.any(trajectory.positions > Q_MAX + 1e-9):
            raise ValueError("trajectory outside the Panda joint limits")
        self._trajectory_start_q = self.data.qpos[self._arm_qadr].copy()
        self._trajectory = trajectory
        now = self.time_s
        # a start in the past (delivery delay) is honoured; one in the future or before this scene is not
        self._trajectory_start_s = now if start_time_s is None or not 0.0 <= start_time_s <= now else start_time_s

    def trajectory_running(self) -> bool:
        """Whether the arm's reference still moves (a trajectory in progress, not a hold or its end)."""
        return self._trajectory.running(self.time_s - self._trajectory_start_s, self._trajectory_start_q)

    def set_gripper(self, width_m: float, speed_m_s: float = 0.1, force_n: float = 40.0) -> None:
        """Move the fingers towards ``width_m`` (0-0.12 m) at ``speed_m_s``, pushing with at most ``force_n``."""
        if not (math.isfinite(width_m) and math.isfinite(speed_m_s) and math.isfinite(force_n)):
            raise ValueError("gripper command has a non-finite value")
        self._gripper_target_m = float(np.clip(width_m, 0.0, 2 * FINGER_MAX_M))
        self._gripper_speed_m_s = float(np.clip(speed_m_s if speed_m_s > 0 else 0.1, 1e-3, 0.5))
        f = float(np.clip(force_n if force_n > 0 else 40.0, 1.0, 140.0)) / 2.0  # per finger
        self.model.actuator_forcerange[self._finger_act] = [-f, f]

    # --- stepping -----------------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (``timestep_s`` each): servos, gripper ramp, fixtures."""
        mj = self._mj
        d = self.data
        for _ in range(n):
            t_rel = self.time_s - self._trajectory_start_s
            q_ref, _ = self._trajectory.sample(t_rel, self._trajectory_start_q)
            d.ctrl[self._arm_act] = q_ref
            err = self._gripper_target_m - self._gripper_setpoint_m
            dmax = self._gripper_speed_m_s * self.timestep_s
            self._gripper_setpoint_m += float(np.clip(err, -dmax, dmax))
            d.ctrl[self._finger_act] = self._gripper_setpoint_m / 2.0
            mj.mj_step(self.model, d)
            self._update_fixtures()

    def _update_fixtures(self) -> None:
        d = self.data
        if d.nefc == 0:
            return
        eq_rows = np.nonzero(d.efc_type == self._mj.mjtConstraint.mjCNSTR_EQUALITY)[0]
        need = max(1, int(round(self.cfg.fixture_release_time_s / self.timestep_s)))
        for i, eq in enumerate(self._fixture_eq):
            if not d.eq_active[eq]:
                continue
            rows = eq_rows[d.efc_id[eq_rows] == eq][:3]
            force = float(np.linalg.norm(d.efc_force[rows])) if len(rows) else 0.0
            self._peak_force_n[i] = max(self._peak_force_n[i], force)
            self._over_force_steps[i] = self._over_force_steps[i] + 1 if force > self.cfg.fixture_release_force_n else 0
            if self._over_force_steps[i] >= need:
                d.eq_active[eq] = 0
                self._released_at_s[i] = self.time_s
                log.info("fruit %d released from its fixture at t=%.3f s (%.1f N)", i, self.time_s, force)

    # --- state --------------------------------------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self._arm_qadr].copy()

    def gripper_width_m(self) -> float:
        return float(np.sum(self.data.qpos[self._finger_qadr]))

    def gripper_contacts(self) -> dict[int, set[int]]:
        """Fruit index -> pads touching it."""
        d = self.data
        fruit_of = {h.geom_id: h.index for h in self.fruit_handles}
        out: dict[int, set[int]] = {}
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            for pad, other in ((g1, g2), (g2, g1)):
                if pad in self._pads and other in fruit_of:
                    out.setdefault(fruit_of[other], set()).add(pad)
        return out

    def gripper_grasped(self) -> bool:
        """Both pads on the same fruit and the fingers stopped short of their target."""
        both = any(len(p) == 2 for p in self.gripper_contacts().values())
        return both and self.gripper_width_m() > self._gripper_target_m + 0.002

    def joint_state(self) -> JointStateSample:
        d = self.data
        return JointStateSample(
            stamp_ns=self.time_ns,
            names=ARM_JOINTS,
            position_rad=d.qpos[self._arm_qadr].copy(),
            velocity_rad_s=d.qvel[self._arm_dadr].copy(),
            effort_nm=d.actuator_force[self._arm_act].copy(),
            gripper_width_m=self.gripper_width_m(),
            gripper_grasped=self.gripper_grasped(),
        )

    def tcp_pose_base(self) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = self.data.site_xmat[self._tcp_site].reshape(3, 3)
        t[:3, 3] = self.data.site_xpos[self._tcp_site]
        return t

    def camera_pose_base(self) -> np.ndarray:
        """t_base_camera of the optical frame (x right, y down, z forward)."""
        t = np.eye(4)
        t[:3, :3] = self.data.cam_xmat[self._cam_id].reshape(3, 3) @ R_MUJOCOCAM_OPTICAL
        t[:3, 3] = self.data.cam_xpos[self._cam_id]
        return t

    def fruit_attached(self, i: int) -> bool:
        return bool(self.data.eq_active[self._fixture_eq[i]])

    def fruit_in_basket(self, i: int) -> bool:
        p = self.data.xpos[self._fruit_body[i]]
        return bool(
            abs(p[0] - BASKET_CENTRE[0]) < BASKET_HALF[0]
            and abs(p[1] - BASKET_CENTRE[1]) < BASKET_HALF[1]
            and p[2] < 2 * BASKET_HALF[2]
        )

    @property
    def n_fruits(self) -> int:
        return len(self.layout.fruits)

    # --- camera -------------------------------------------------------------------------------------------
    def _ensure_renderer(self) -> tuple[SceneRenderer, ViewMeter, OcclusionController]:
        """The renderer and what measures with it, made on first use."""
        if self._renderer is None:
            intr = self.intrinsics
            self._renderer = SceneRenderer(
                self.model, self.camera_name, intr.width, intr.height, shadows=self.cfg.shadows
            )
            self._meter = ViewMeter(self.model, self._renderer, intr, self.fruit_handles)
            self._controller = OcclusionController(
                self.model, self._meter, self._leaf_ids, self._pool_ids, HIDDEN_POS, min_camera_distance_m=0.1
            )
        assert self._renderer is not None and self._meter is not None and self._controller is not None
        return self._renderer, self._meter, self._controller

    def render_rgbd(self) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
        """RGB uint8 HxWx3, depth uint16 mm HxW (D415-like noise, 0 = no data), intrinsics."""
        renderer, _, _ = self._ensure_renderer()
        rgb, depth_m = renderer.render_rgb_depth(self.data)
        assert depth_m is not None  # asked with depth
        rng = np.random.default_rng(list(self.next_noise_seed()))
        depth_mm = apply_depth_noise(depth_m, self.intrinsics, self.cfg.depth_noise, rng)
        return rgb, depth_mm, self.intrinsics

    def snapshot(self):
        """A private copy of the MuJoCo state (``mj_copyData``): what a frame worker renders from."""
        d = self._mj.MjData(self.model)
        self._mj.mj_copyData(d, self.model, self.data)
        return d

    def next_noise_seed(self) -> tuple[int, int, int]:
        """The depth-noise seed of the next frame (the same sequence as :meth:`render_rgbd` uses)."""
        seed = (self.cfg.seed, 3, self._frame_index)
        self._frame_index += 1
        return seed

    @property
    def camera_id(self) -> int:
        return self._cam_id

    def measure_view(self) -> list[FruitView]:
        _, meter, _ = self._ensure_renderer()
        return meter.measure(self.data, self.camera_pose_base())

    def ground_truth(self, include_masks: bool = True) -> GroundTruthSample:
        """Fruit poses and states, and (for the current camera view) amodal/visible masks and ratios."""
        views = self.measure_view() if include_masks else None
        fruits = []
        for i in range(self.n_fruits):
            b = self._fruit_body[i]
            w, x, y, z = self.data.xquat[b]
            v = views[i] if views is not None else None
            ratio = v.ratio if v is not None else -1.0
            fruits.append(
                FruitTruth(
                    fruit_id=i,
                    position_base=self.data.xpos[b].copy(),
                    quat_xyzw=np.array([x, y, z, w]),
                    radii_m=self.model.geom_size[self.fruit_handles[i].geom_id].copy(),
                    attached=self.fruit_attached(i),
                    in_basket=self.fruit_in_basket(i),
                    occlusion_ratio=ratio,
                    occlusion_level=occlusion_level(ratio) if ratio >= 0 else None,
                    amodal_mask=None if v is None or v.amodal is None else v.amodal.mask,
                    visible_mask=None if v is None else v.visible,
                    fixture_peak_force_n=float(self._peak_force_n[i]),
                    released_at_s=float(self._released_at_s[i]),
                )
            )
        return GroundTruthSample(
            stamp_ns=self.time_ns,
            t_base_camera=self.camera_pose_base(),
            fruits=fruits,
            t_base_tcp=self.tcp_pose_base(),
            gripper_width_m=self.gripper_width_m(),
        )

    # --- occlusion control --------------------------------------------------------------------------------
    def apply_occlusion(self, levels: dict[int, OcclusionLevel | str | int]) -> dict[int, float]:
        """Place/remove leaves so fruit i reaches levels[i] in the *current* camera view.

        Returns the measured ratio per requested fruit; fruits out of view get -1 and a warning."""
        _, _, controller = self._ensure_renderer()
        targets = {int(i): OcclusionLevel.parse(lv) for i, lv in levels.items()}
        for i in targets:
            require(0 <= i < self.n_fruits, "occlusion_levels", f"fruit {i} does not exist")
        rng = np.random.default_rng([self.cfg.seed, 5])
        views = controller.control(
            self.data, targets, self.camera_pose_base(), rng, max_iterations=self.cfg.occlusion_max_iterations
        )
        result = {i: views[i].ratio for i in targets}
        for i, lvl in targets.items():
            if views[i].amodal is None:
                log.warning("fruit %d is not in the camera view; occlusion %s not applied", i, lvl.label)
            elif not controller.in_class(views[i].ratio, lvl):
                log.warning("fruit %d: requested %s occlusion, reached %.3f", i, lvl.label, views[i].ratio)
        return result
