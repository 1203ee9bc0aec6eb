"""Amodal Harvest core: what every service shares (messages, key expressions, Zenoh scaffolding)."""

__version__ = "0.1.0"
