"""Make our layers visible to Ultralytics' YAML parser without editing Ultralytics.

``ultralytics.nn.tasks.parse_model`` resolves a YAML module name with ``globals()[name]`` of ``tasks``, so a
module attribute is all it needs. Unknown modules get their YAML arguments verbatim and keep the channel count.
"""

from __future__ import annotations

from torch import nn

from harvest_perception.train.modules import GAM

CUSTOM_MODULES: tuple[type[nn.Module], ...] = (GAM,)


def register_modules() -> None:
    """Register every custom layer on ``ultralytics.nn.tasks`` (idempotent)."""
    from ultralytics.nn import tasks

    for module in CUSTOM_MODULES:
        existing = getattr(tasks, module.__name__, None)
        if existing is not None and existing is not module:
            raise RuntimeError(f"ultralytics.nn.tasks already defines {module.__name__}; refusing to shadow it")
        setattr(tasks, module.__name__, module)
