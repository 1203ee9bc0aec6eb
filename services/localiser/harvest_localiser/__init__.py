"""Amodal Harvest localiser: picking points in the robot base frame from amodal masks, depth and joint state.

Pure modules (no Zenoh): ``picking`` (EDT argmax, paper eq. 12), ``kinematics`` (forward kinematics of the
Panda on harvest_core.robot; the camera model and eq. 13 are harvest_core.camera), ``depth`` (the
``paper`` and ``robust`` depth strategies), ``localise`` (the per-instance pipeline), ``sync`` (bounded frame
cache and joint-state history). ``service`` wires them to Zenoh. The evaluation harness over sim + perception (``harvest eval-localiser``)
lives in harvest_bringup.localiser_eval.
"""

__version__ = "0.1.0"
