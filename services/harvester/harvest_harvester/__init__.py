"""Amodal Harvest harvester: the task service that decides what the arm picks, where it looks and when the tree
is done (docs/harvester.md)."""

__version__ = "0.1.0"
