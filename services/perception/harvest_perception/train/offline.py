"""Keep Ultralytics fully offline: no font, weight, pip or telemetry downloads.

Ultralytics reads these settings when it is first imported, so :func:`configure_offline` must run before any
``import ultralytics``; ``harvest_perception.train`` calls it on import.
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path

__all__ = ["configure_offline", "default_config_dir"]

LOG = logging.getLogger(__name__)

# Ultralytics looks for these names in $YOLO_CONFIG_DIR/Ultralytics and downloads them when missing.
_FONT_NAMES = ("Arial.ttf", "Arial.Unicode.ttf")


def default_config_dir() -> Path:
    """A per-user directory we control for Ultralytics' settings and fonts."""
    return Path(os.environ.get("HARVEST_YOLO_CONFIG_DIR", Path(tempfile.gettempdir()) / f"harvest-yolo-{os.getuid()}"))


def _local_font() -> Path:
    import matplotlib

    font = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    if not font.is_file():
        raise FileNotFoundError(f"matplotlib's DejaVuSans.ttf not found at {font}; cannot run Ultralytics offline")
    return font


def configure_offline(config_dir: Path | None = None) -> Path:
    """Set the Ultralytics offline environment and install a local font; return the Ultralytics settings dir.

    An existing ``YOLO_CONFIG_DIR`` is respected. Calling this after Ultralytics was imported still installs the
    font into the directory Ultralytics already chose.
    """
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "False"
    if config_dir is not None:
        os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
    else:
        os.environ.setdefault("YOLO_CONFIG_DIR", str(default_config_dir()))
    settings_dir = Path(os.environ["YOLO_CONFIG_DIR"]) / "Ultralytics"
    if "ultralytics" in sys.modules:
        from ultralytics.utils import USER_CONFIG_DIR

        settings_dir = Path(USER_CONFIG_DIR)
    settings_dir.mkdir(parents=True, exist_ok=True)
    font = None
    for name in _FONT_NAMES:
        target = settings_dir / name
        if not target.exists():
            font = font or _local_font()
            shutil.copyfile(font, target)
            LOG.debug("installed %s as %s", font, target)
    return settings_dir
