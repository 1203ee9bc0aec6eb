"""Amodal Harvest recorder: harvest streams to MCAP and back (record, replay, offline re-inference)."""

__version__ = "0.1.0"
