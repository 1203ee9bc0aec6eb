"""The rows of the paper's Table I and the model ids we ship."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["MODEL_IDS", "TABLE_I", "Architecture", "architecture"]


@dataclass(frozen=True)
class Architecture:
    """One Table I row: its YAML and the paper's size (Ultralytics 8.3 fused summary, GFLOPs at 640)."""

    row: str
    config: str
    paper_params_m: float
    paper_gflops: float
    description: str


TABLE_I: dict[str, Architecture] = {
    a.row: a
    for a in (
        Architecture("B", "yolo11n-seg.yaml", 2.83, 10.2, "YOLO11n-seg baseline"),
        Architecture("G-v1", "gv1-yolo11n-seg.yaml", 2.83, 10.2, "+ GAM at the end of the neck"),
        Architecture("G-v2", "gv2-yolo11n-seg.yaml", 2.60, 10.0, "two GAMs (C2PSA replaced)"),
        Architecture("G-v3", "gv3-yolo11n-seg.yaml", 2.60, 10.0, "two GAMs + SPPF k7"),
        Architecture("GD-v1", "gdv1-yolo11n-seg.yaml", 3.34, 20.5, "two GAMs + deep head"),
        Architecture("GD-v2", "gdv2-yolo11n-seg.yaml", 3.34, 20.5, "two GAMs + SPPF k7 + deep head"),
        Architecture("GDA", "gda-yolo11n-seg.yaml", 3.34, 20.5, "GD-v2 + asymmetric mask loss"),
    )
}

# Model ids of the committed ONNX files and the Table I row each one is.
MODEL_IDS: dict[str, str] = {"gda-yolo11n": "GDA", "yolo11n": "B"}


def architecture(name: str) -> Architecture:
    """Look up a Table I row (``GDA``) or a shipped model id (``gda-yolo11n``)."""
    row = MODEL_IDS.get(name, name)
    for key, arch in TABLE_I.items():
        if key.lower() == row.lower():
            return arch
    raise KeyError(
        f"unknown architecture {name!r}; choose a Table I row {list(TABLE_I)} or a model id {list(MODEL_IDS)}"
    )
