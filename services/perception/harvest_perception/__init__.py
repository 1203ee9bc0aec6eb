"""Amodal instance segmentation for the harvesting pipeline (GDA-YOLO11 on onnxruntime)."""
