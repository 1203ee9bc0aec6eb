"""Amodal instance segmentation for the harvesting pipeline (GDA-YOLO11 on onnxruntime)."""

__version__ = "0.1.0"
