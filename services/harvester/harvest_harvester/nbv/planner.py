"""The looking state's view planner: the next-best-view decision of :mod:`.look` with the arm's reachability.

Pure apart from :meth:`ViewPlanner.from_configs`, which builds the arm's pinocchio model (:class:`~.views.PandaReach`,
the ``nbv`` extra): unit tests give a plain reach function instead.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from harvest_core.robot import HOME_SEED_RAD, HOME_TCP_M, PAPER_RPY_RAD, T_HAND_CAMERA
from harvest_core.transforms import rpy_matrix, transform_from

from .exposure import DepthView
from .fusion import FusedEstimate, ViewEstimate, fuse
from .look import PlanSettings, plan_views
from .views import PandaReach, ViewCandidate

log = logging.getLogger(__name__)

DEFAULT_WORKSPACE = ((0.05, -0.75, 0.15), (0.90, 0.60, 1.00))  # the arm's defaults (its config query unanswered)


class ViewPlanner:
    """Plans the extra views of one fruit: candidates around it, predicted exposure from the depth image of the
    view it was seen in, reachability by ``reach`` (the arm's IK, limits and workspace box), the most exposing
    reachable ones first."""

    def __init__(
        self,
        settings: PlanSettings,
        reach: Callable[[ViewCandidate], np.ndarray | str],
        workspace: tuple[Sequence[float], Sequence[float]] = DEFAULT_WORKSPACE,
        t_hand_camera: np.ndarray = T_HAND_CAMERA,
    ) -> None:
        self.settings = settings
        self.reach = reach
        self._lo = np.asarray(workspace[0], dtype=float)
        self._hi = np.asarray(workspace[1], dtype=float)
        self.t_hand_camera = np.asarray(t_hand_camera, dtype=float)

    def inside(self, p: np.ndarray) -> bool:
        return bool(np.all(np.asarray(p) >= self._lo) and np.all(np.asarray(p) <= self._hi))

    def plan(
        self, dv: DepthView, centre_m: np.ndarray, radius_m: float, n: int
    ) -> tuple[list[ViewCandidate], list[ViewCandidate]]:
        """All candidates and up to ``n`` chosen (each with its joint positions ``q``)."""
        return plan_views(
            dv, np.asarray(centre_m, dtype=float), radius_m, n, self.settings, self.reach, self.t_hand_camera
        )

    @classmethod
    def from_configs(cls, settings: PlanSettings, arm: dict | None, localiser: dict | None) -> ViewPlanner:
        """The planner of a live robot: the arm's workspace box, position margin and home (as the arm solves it)
        from its config query, the camera from the localiser's hand-eye; defaults where one did not answer.
        Builds the arm's pinocchio model (the ``nbv`` extra): ImportError without it."""
        arm = arm or {}
        hand_eye = (localiser or {}).get("localisation", {}).get("hand_eye", {})
        t_hand_camera = (
            transform_from(hand_eye["translation_m"], hand_eye["quaternion_xyzw"])
            if hand_eye.get("translation_m") and hand_eye.get("quaternion_xyzw")
            else T_HAND_CAMERA
        )
        workspace = (
            arm.get("workspace_min_m", DEFAULT_WORKSPACE[0]),
            arm.get("workspace_max_m", DEFAULT_WORKSPACE[1]),
        )
        reach = PandaReach(*workspace, position_margin_rad=float(arm.get("position_margin_rad", 0.01)))
        if arm.get("home_q_rad"):
            reach.seed_q = np.asarray(arm["home_q_rad"], dtype=float)
        else:  # as the arm solves its home (primitive._solve_home)
            rot = rpy_matrix(*arm.get("tcp_rpy_rad", PAPER_RPY_RAD))
            kin: Any = reach.kin  # harvest_arm's PandaKinematics (imported by PandaReach, not here)
            home = kin.ik(arm.get("home_tcp_m", HOME_TCP_M), rot, arm.get("home_seed_rad", HOME_SEED_RAD), restarts=0)
            reach.seed_q = home.q
        return cls(settings, reach, workspace, t_hand_camera)


def fuse_estimates(estimates: Sequence[ViewEstimate], agree_m: float) -> FusedEstimate | None:
    """:func:`~.fusion.fuse` of the estimates with a fitted sphere; None when there is none."""
    usable = [e for e in estimates if e.radius_m > 0]
    return fuse(usable, agree_m) if usable else None
