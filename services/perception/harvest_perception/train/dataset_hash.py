"""A stable fingerprint of a YOLO-format dataset, recorded in checkpoints, ONNX metadata and model cards."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import yaml

from harvest_core.digest import file_sha256

__all__ = ["dataset_hash"]


def _ready_hash(root: Path) -> str | None:
    # The dataset generator writes READY (JSON with a sha256) next to data.yaml when it is complete.
    ready = root / "READY"
    if not ready.is_file():
        return None
    try:
        info = json.loads(ready.read_text())
    except json.JSONDecodeError:
        return None
    value = info.get("sha256") if isinstance(info, dict) else None
    return f"sha256:{value}" if isinstance(value, str) and value else None


def dataset_hash(data_yaml: Path) -> str:
    """The generator's READY sha256 when present, else a sha256 over every file under the dataset root."""
    data_yaml = Path(data_yaml)
    spec = yaml.safe_load(data_yaml.read_text()) or {}
    root = Path(spec.get("path") or data_yaml.parent)
    if not root.is_absolute():
        root = (data_yaml.parent / root).resolve()
    for candidate in (root, data_yaml.parent):
        if value := _ready_hash(candidate):
            return value
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and p.suffix != ".cache"):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(bytes.fromhex(file_sha256(path)))
    return f"sha256:{digest.hexdigest()}"
