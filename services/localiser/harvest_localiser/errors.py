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
BAD_SCORE = "bad_score"  # a detection score outside [0, 1] or NaN
BAD_BOX = "bad_box"  # a box that is not finite, inverted or outside the frame
BAD_OCCLUSION = "bad_occlusion"  # an occlusion ratio that is neither -1 (unknown) nor in [0, 1]

# Reasons a whole mask message is refused (counted once per message, not per instance).
TOO_MANY_INSTANCES = "too_many_instances"  # more instances than max_instances: refused before any mask decodes
OVER_BUDGET = "over_budget"  # its localisation ran past message_budget_s: abandoned, the loop goes on
PENDING_FULL = "pending_full"  # max_pending messages already wait for their frame: the oldest is dropped

# Reasons a frame is not cached (counted on the rgbd stream).
BAD_FRAME = "bad_frame"  # intrinsics that do not make a camera model
WRONG_SIZE = "wrong_size"  # the frame's size disagrees with its intrinsics or with the configured camera size
WRONG_CAMERA = "wrong_camera"  # a camera id other than the one whose key the localiser subscribes to
RATE_LIMITED = "rate_limited"  # more frames of this camera (and size) a second than max_frame_rate_hz
TOO_MANY_CAMERAS = "too_many_cameras"  # further camera ids beyond the cache's max_cameras
