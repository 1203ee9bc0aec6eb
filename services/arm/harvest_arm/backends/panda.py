"""The paper's robot, a Franka Emika Robot ("Panda", FER), through panda-python (the ``[panda]`` extra; imported
only when this backend connects).

A FER's system image (4.2.x) speaks only libfranka < 0.10; pylibfranka (the ``franka`` backend) embeds libfranka
0.21 and cannot connect to it. panda-python 1.1.1's cp311 wheel embeds libfranka 0.9.2 (robot server version 5,
Franka's compatibility table) and binds libfranka's own ``Robot`` and ``Gripper`` as ``panda_py.libfranka``:
this backend drives them and nothing else of panda-python (not its C++ controllers, not Desk).

Everything but the loop's call shape is the ``franka`` backend's (:class:`FrankaBackend`): the same checks of
every trajectory against the robot model's published limits (the Panda's), the same 1 kHz cycle
(:meth:`FrankaBackend._cycle`: the trajectory on the robot's clock, the stall hold, the robot-side watchdog),
the same reflex and error mapping (:mod:`franka_errors`), the same recovery (hold, no motion until the next
trajectory), the Franka Hand in a child process. libfranka 0.9 has no ``readOnce`` / ``writeOnce``: its
``Robot.control_joint_position`` calls back once per 1 ms cycle with the state and the period, and the callback
returns the next command (``motion_finished`` ends the loop on disconnect). libfranka 0.9 raises its errors as
plain ``RuntimeError`` through this binding: the mapping reads libfranka's text and the state's error flags.
"""

from __future__ import annotations

import time

from harvest_arm.backends.franka import STALL_HOLD_S, FrankaBackend
from harvest_arm.errors import BackendError

LIBFRANKA_VERSION = "0.9.2"  # embedded in the panda-python 1.1.1 wheel
ROBOT_SERVER_VERSION = 5  # what libfranka 0.9 asks the Control unit for (Franka's compatibility table)

CONNECT_FIXES = (
    (
        "Incompatible library version",
        f"the robot's system image needs another libfranka than panda-python's {LIBFRANKA_VERSION} (robot server "
        f"version {ROBOT_SERVER_VERSION}, system image 4.2.x of a FER Panda): on a FER install the image 4.2.x or "
        "the panda-python build whose libfranka its table lists "
        "(frankarobotics.github.io/docs/libfranka/docs/compatibility_with_images.html); a Franka Research 3 "
        "runs backend = 'franka' (docs/hardware.md, versions)",
    ),
    (
        "incorrect object size",
        f"the server speaks a newer libfranka protocol than {LIBFRANKA_VERSION} (an FR3 image, or franky-sim, "
        "which serves libfranka 0.10+'s protocol version 10 only): a Franka Research 3 runs backend = 'franka'; "
        "a FER Panda needs system image 4.2.x (docs/hardware.md, versions)",
    ),
    (
        "refused",
        "activate FCI in Desk (and install the FCI feature), release the user stop and unlock the joints; check "
        "franka_ip (docs/hardware.md, Panda bring-up)",
    ),
    (
        "Realtime",
        "run on a PREEMPT_RT kernel with real-time priority for the user (docs/hardware.md, real-time needs); "
        "franka_realtime = false only against a simulator",
    ),
    (
        "",
        "check franka_ip, the direct Ethernet link to the Control unit and that FCI is active in Desk "
        "(docs/hardware.md, Panda bring-up)",
    ),
)


def _module():
    try:
        from panda_py import libfranka
    except ImportError as exc:
        raise BackendError("backend 'panda' needs panda-python: pip install 'harvest-arm[panda]'") from exc
    return libfranka


class PandaBackend(FrankaBackend):
    name = "panda"
    library = "panda_py.libfranka"
    connect_fixes = CONNECT_FIXES

    def __init__(
        self,
        robot_ip: str,
        use_hand: bool = True,
        realtime: bool = True,
        watchdog_s: float = 0.5,
        stall_s: float = STALL_HOLD_S,
        robot_model: str = "panda",
    ) -> None:
        super().__init__(robot_ip, use_hand, realtime, watchdog_s, stall_s, robot_model)

    def _load_library(self):
        return _module()

    def _control(self) -> None:
        """libfranka 0.9's 1 kHz loop (a callback per cycle); returns on disconnect, raises what libfranka
        raises."""
        plf = self._plf
        self._start_cycles()

        def cycle(state, period):
            cmd = plf.JointPositions(self._cycle(state, period.to_sec(), time.monotonic()).tolist())
            if not self._running.is_set():
                cmd.motion_finished = True  # the last command: libfranka ends the motion and returns
            return cmd

        # limit_rate off: the robot side plays the checked samples exactly, as the franka backend does
        self.robot.control_joint_position(cycle, plf.ControllerMode.kJointImpedance, False)
