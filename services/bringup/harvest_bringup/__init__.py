"""Closed-loop bring-up of the harvest stack: launch the services, run harvesting trials, report."""

__version__ = "0.1.0"
