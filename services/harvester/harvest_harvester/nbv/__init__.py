"""Next-best-view, the pure part (docs/next-best-view.md): candidate camera poses around a fruit (``views``),
their exposure predicted from one depth image (``exposure``), the fusion of a fruit's estimates across views
(``fusion``), the ``harvest.v1.ViewDecision`` message (``decision``) and the decision's pieces on localiser
targets (``look``). Numpy and protobuf only; reachability (:class:`~.views.PandaReach`) builds the arm's
pinocchio model when it is constructed, from the ``nbv`` extra (``harvest-arm``), never at import.
"""


def reach_available() -> bool:
    """Is the arm's kinematics (the ``nbv`` extra, harvest-arm) installed? Without it there is no IK to check a
    view's reachability with: the harvester looks with its fixed offsets instead (docs/harvester.md)."""
    import importlib.util

    try:
        return importlib.util.find_spec("harvest_arm.kinematics") is not None
    except ModuleNotFoundError:
        return False
