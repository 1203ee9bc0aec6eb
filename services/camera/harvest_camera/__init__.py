"""Amodal Harvest camera service: RealSense and folder frame sources behind one interface."""

__version__ = "0.1.0"
