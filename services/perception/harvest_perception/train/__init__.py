"""Training, export and evaluation of GDA-YOLO11 and the YOLO11n-seg baseline (the ``[train]`` extra).

Importing this package sets Ultralytics' offline environment before Ultralytics itself is imported; the modules
that need torch or Ultralytics are imported lazily by the CLI handlers. The perception runtime never imports
this package.
"""

from harvest_perception.train.offline import configure_offline

configure_offline()

__all__ = ["configure_offline"]
