"""Agreement between two sets of instance masks on the same frames (recorded vs re-inferred).

Per frame, instances are paired one-to-one greedily by descending IoU (pairs need IoU > 0). Reported:
- ``matched``: pairs with IoU >= the threshold; precision = matched / new instances, recall = matched /
  recorded instances (the recorded masks are the reference);
- IoU mean / median / p10 over all pairs;
- ``frame_iou_mean``: per frame, the sum of pair IoUs over max(#recorded, #new) (1 when both are empty), averaged
  over frames -- one number that is 1.0 exactly when every frame's masks agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest_core.masks import greedy_pairs, iou_matrix  # noqa: F401  (re-exported)


@dataclass
class Agreement:
    iou_threshold: float = 0.5
    frames: int = 0
    recorded: int = 0
    new: int = 0
    matched: int = 0
    pair_ious: list[float] = field(default_factory=list)
    frame_ious: list[float] = field(default_factory=list)

    def add_frame(self, recorded: list[np.ndarray], new: list[np.ndarray]) -> float:
        """Add one frame's masks; returns the frame's agreement."""
        pairs = greedy_pairs(iou_matrix(recorded, new))
        self.frames += 1
        self.recorded += len(recorded)
        self.new += len(new)
        self.matched += sum(1 for _, _, v in pairs if v >= self.iou_threshold)
        self.pair_ious.extend(v for _, _, v in pairs)
        denom = max(len(recorded), len(new))
        frame = 1.0 if denom == 0 else sum(v for _, _, v in pairs) / denom
        self.frame_ious.append(frame)
        return frame

    def to_dict(self) -> dict:
        ious = np.asarray(self.pair_ious)
        return {
            "iou_threshold": self.iou_threshold,
            "frames_compared": self.frames,
            "instances_recorded": self.recorded,
            "instances_new": self.new,
            "matched": self.matched,
            "precision": self.matched / self.new if self.new else (1.0 if not self.recorded else 0.0),
            "recall": self.matched / self.recorded if self.recorded else (1.0 if not self.new else 0.0),
            "iou_mean": float(ious.mean()) if ious.size else 0.0,
            "iou_median": float(np.median(ious)) if ious.size else 0.0,
            "iou_p10": float(np.percentile(ious, 10)) if ious.size else 0.0,
            "frame_iou_mean": float(np.mean(self.frame_ious)) if self.frame_ious else 0.0,
        }
