"""Arm service of Amodal Harvest: the paper's harvesting primitive on a Franka Panda.

Pure modules (no Zenoh): ``kinematics`` (pinocchio FK / DLS IK), ``limits`` (Franka's limits, the safety
check), ``planning`` (ruckig joint moves, IK-tracked Cartesian lines), ``primitive`` (the state machine),
``targets`` (best fresh target), ``safety`` (workspace box, e-stop latch), ``executive`` (commands, queue,
results), ``gripper_serial`` (serial gripper line protocol). ``backends`` hold the robots (sim over Zenoh,
in-process sim, Franka); ``service`` wires it all to Zenoh.
"""

__version__ = "0.1.0"
