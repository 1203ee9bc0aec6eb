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


def _split_entries(spec: dict) -> list[str]:
    out: list[str] = []
    for split in ("train", "val", "test"):
        value = spec.get(split)
        out.extend([value] if isinstance(value, str) else [v for v in value or () if isinstance(v, str)])
    return out


def _generated_root(path: Path, stop: Path) -> Path | None:
    """The nearest folder at or above ``path`` (not above ``stop``) that holds a generator's READY."""
    for candidate in (path, *path.parents):
        if (candidate / "READY").is_file():
            return candidate
        if candidate == stop:
            return None
    return None


def _combined_hash(root: Path, spec: dict) -> str | None:
    """A data.yaml whose splits point into several generated datasets (e.g. dataset v2 plus the close-range
    set): a sha256 over the datasets' names and READY hashes, or None unless every split entry is in one."""
    roots: set[Path] = set()
    for entry in _split_entries(spec):
        found = _generated_root((root / entry).resolve(), root)
        if found is None:
            return None
        roots.add(found)
    if len(roots) < 2:
        return None
    digest = hashlib.sha256()
    for r in sorted(roots):
        value = _ready_hash(r)
        if value is None:
            return None
        digest.update(f"{r.relative_to(root).as_posix()}={value}\n".encode())
    return f"sha256:{digest.hexdigest()}"


def dataset_hash(data_yaml: Path) -> str:
    """The generator's READY sha256 when present (for a data.yaml combining several generated datasets, a hash
    of their READY hashes), else a sha256 over every file under the dataset root."""
    data_yaml = Path(data_yaml)
    spec = yaml.safe_load(data_yaml.read_text()) or {}
    root = Path(spec.get("path") or data_yaml.parent)
    if not root.is_absolute():
        root = (data_yaml.parent / root).resolve()
    for candidate in (root, data_yaml.parent):
        if value := _ready_hash(candidate):
            return value
    if value := _combined_hash(root, spec):
        return value
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file() and p.suffix != ".cache"):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(bytes.fromhex(file_sha256(path)))
    return f"sha256:{digest.hexdigest()}"
