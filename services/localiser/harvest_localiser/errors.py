"""Errors of the localiser, rooted in harvest_core's HarvestError."""

from __future__ import annotations

from harvest_core.errors import HarvestError


class LocaliserError(HarvestError):
    """Root of the errors the localiser raises on purpose."""


class Rejected(LocaliserError):
    """An instance yields no target; ``reason`` is the counter name reported on the health queryable."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


# Reasons an instance or a whole mask message yields no target (counted per reason, never silent).
NO_FRAME = "no_frame"  # the frame the masks came from is not (or no longer) cached
NO_JOINT_STATE = "no_joint_state"  # no joint state within joint_window_s of the capture stamp
BAD_JOINT_STATE = "bad_joint_state"  # a joint state lacks an arm joint or has non-finite positions
BAD_MASK = "bad_mask"  # the mask does not decode or does not fit the frame
EMPTY_MASK = "empty_mask"  # too few pixels
LOW_SCORE = "low_score"  # detection score below min_score
NO_DEPTH = "no_depth"  # no valid depth near the picking pixel / on the fruit's visible surface
OUT_OF_WORKSPACE = "out_of_workspace"  # the point lies outside the configured workspace box
