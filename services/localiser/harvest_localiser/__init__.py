"""Amodal Harvest localiser: picking points in the robot base frame from amodal masks, depth and joint state.

Pure modules (no Zenoh): ``picking`` (EDT argmax, paper eq. 12), ``camera`` (pinhole projection and
back-projection, eq. 13), ``kinematics`` (pinocchio forward kinematics of the Panda), ``depth`` (the
``paper`` and ``robust`` depth strategies), ``localise`` (the per-instance pipeline), ``sync`` (bounded frame
cache and joint-state history). ``service`` wires them to Zenoh. The evaluation harness over sim + perception (``harvest eval-localiser``)
lives in harvest_bringup.localiser_eval.
"""

__version__ = "0.1.0"
