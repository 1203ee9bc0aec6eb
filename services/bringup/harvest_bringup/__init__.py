"""Closed-loop bring-up of the harvest stack: launch the services, run harvesting trials, report."""
