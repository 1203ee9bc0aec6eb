"""A stand-in for ``panda_py.libfranka`` (panda-python 1.1.1, libfranka 0.9.2) with the surface the ``panda``
backend uses: libfranka 0.9's callback loop (``Robot.control_joint_position(callback, controller_mode,
limit_rate)``, the callback returning ``JointPositions`` once per 1 ms cycle, ``motion_finished`` ending it),
``k``-prefixed enums (``ControllerMode.kJointImpedance``, ``RobotMode.kUserStopped``) and every libfranka error
raised as a plain ``RuntimeError`` carrying libfranka's text, as this binding does.

The simulated Control unit behind it is tests/arm/fake_pylibfranka.py's, with a FER's joint ranges and velocity
limits (harvest_core.robot.PANDA_LIMITS). ``tests/arm/test_panda.py::test_stand_in_matches_the_real_panda_py``
checks the names and call shapes against the installed wheel.

Installed by the tests as ``sys.modules["panda_py"]`` and ``sys.modules["panda_py.libfranka"]``.
"""

from __future__ import annotations

import sys
import time
import types

from harvest_core.robot import PANDA_LIMITS

from . import fake_pylibfranka as plf

__version__ = "1.1.1"
LIBFRANKA_VERSION = "0.9.2"
CONTROL_UNITS = plf.CONTROL_UNITS
Duration, Errors, RobotState, JointPositions, GripperState = (
    plf.Duration,
    plf.Errors,
    plf.RobotState,
    plf.JointPositions,
    plf.GripperState,
)


class _Enum(plf._Enum):
    pass


class ControllerMode(_Enum):
    pass


ControllerMode.kJointImpedance = ControllerMode("kJointImpedance", 0)
ControllerMode.kCartesianImpedance = ControllerMode("kCartesianImpedance", 1)


class RealtimeConfig(_Enum):
    pass


RealtimeConfig.kEnforce = RealtimeConfig("kEnforce", 0)
RealtimeConfig.kIgnore = RealtimeConfig("kIgnore", 1)


class RobotMode(_Enum):
    pass


for _n, _m in vars(plf.RobotMode).items():
    if isinstance(_m, plf.RobotMode):
        setattr(RobotMode, f"k{_n}", RobotMode(f"k{_n}", _m.value))
_MODE = {plf.RobotMode(n.removeprefix("k"), m.value): m for n, m in vars(RobotMode).items() if isinstance(m, _Enum)}


def _state(s: plf.RobotState) -> plf.RobotState:
    s.robot_mode = _MODE.get(s.robot_mode, s.robot_mode)
    return s


def _plain(call, *args):
    """libfranka's exceptions reach Python through this binding as RuntimeError with libfranka's text."""
    try:
        return call(*args)
    except RuntimeError as exc:
        if type(exc) is RuntimeError:
            raise
        raise RuntimeError(str(exc)) from None
    except plf.FrankaException as exc:
        raise RuntimeError(str(exc)) from None


def unit(ip: str) -> plf.ControlUnit:
    """A simulated FER Control unit at ``ip`` (register it in ``CONTROL_UNITS``)."""
    u = plf.ControlUnit(ip)
    u.q_min, u.q_max, u.dq_max = list(PANDA_LIMITS.q_min), list(PANDA_LIMITS.q_max), list(PANDA_LIMITS.v_max)
    return u


class Robot:
    def __init__(self, franka_address: str, realtime_config=RealtimeConfig.kIgnore, log_size: int = 50) -> None:
        self._r = _plain(plf.Robot, franka_address)
        self.realtime_config = realtime_config

    def read_once(self):
        return _state(_plain(self._r.read_once))

    def control_joint_position(
        self, motion_generator_callback, controller_mode=ControllerMode.kJointImpedance, limit_rate=True, cutoff=100.0
    ) -> None:
        if not isinstance(controller_mode, ControllerMode):
            raise TypeError("control_joint_position(): incompatible function arguments (controller_mode)")
        ctrl = _plain(self._r.start_joint_position_control, plf.ControllerMode.JointImpedance)
        # The period handed to the callback is the robot's clock (whole 1 ms ticks of real time, as a Control
        # unit's is), not the gap between two returns of the simulated read: summed, it is the time that passed.
        t0, tick = time.monotonic(), None
        try:
            while True:
                state, _ = _plain(ctrl.readOnce)
                now_tick = round((time.monotonic() - t0) / 0.001)
                ticks = 0 if tick is None else max(1, now_tick - tick)
                tick = now_tick if tick is None else tick + ticks
                ctrl._period = max(ticks, 1) * 0.001  # the command covers the robot's period
                cmd = motion_generator_callback(_state(state), Duration(ticks * 0.001))
                if not isinstance(cmd, JointPositions):
                    raise TypeError("Unable to cast Python instance to C++ type JointPositions")
                _plain(ctrl.writeOnce, cmd)
                if cmd.motion_finished:
                    return
        finally:
            self._r.stop()

    def automatic_error_recovery(self) -> None:
        _plain(self._r.automatic_error_recovery)

    def set_collision_behavior(self, lower_torque, upper_torque, lower_force, upper_force) -> None:
        if (len(lower_torque), len(upper_torque), len(lower_force), len(upper_force)) != (7, 7, 6, 6):
            raise TypeError("set_collision_behavior(): incompatible function arguments")
        self._r.set_collision_behavior(lower_torque, upper_torque, lower_force, upper_force)

    def stop(self) -> None:
        self._r.stop()

    def server_version(self) -> int:
        return 5


class Gripper:
    def __init__(self, franka_address: str) -> None:
        self._g = _plain(plf.Gripper, franka_address)

    def grasp(self, width, speed, force, epsilon_inner=0.005, epsilon_outer=0.005) -> bool:
        return _plain(self._g.grasp, width, speed, force, epsilon_inner, epsilon_outer)

    def move(self, width, speed) -> bool:
        return _plain(self._g.move, width, speed)

    def homing(self) -> bool:
        return _plain(self._g.homing)

    def read_once(self):
        return self._g.read_once()

    def stop(self) -> bool:
        return True

    def server_version(self) -> int:
        return 3


def install(monkeypatch) -> types.ModuleType:
    """Put this stand-in where ``from panda_py import libfranka`` finds it."""
    pkg = types.ModuleType("panda_py")
    pkg.__version__ = __version__
    mod = sys.modules[__name__]
    pkg.libfranka = mod
    monkeypatch.setitem(sys.modules, "panda_py", pkg)
    monkeypatch.setitem(sys.modules, "panda_py.libfranka", mod)
    return mod
