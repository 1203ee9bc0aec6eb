"""The dataset fingerprint recorded in checkpoints and model cards: a generated dataset's READY hash, a hash of the
READY hashes for a data.yaml that combines generated datasets (dataset v2 + the close-range set), else the files."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from harvest_perception.train.dataset_hash import dataset_hash


def _generated(root: Path, sha: str) -> Path:
    for split in ("train", "val"):
        (root / "images" / split).mkdir(parents=True)
        (root / "images" / split / "a.jpg").write_bytes(sha.encode())
    (root / "READY").write_text(json.dumps({"sha256": sha}))
    (root / "data.yaml").write_text(yaml.safe_dump({"path": str(root), "train": "images/train", "val": "images/val"}))
    return root


def _combined(top: Path, train: list[str], val: str) -> Path:
    path = top / "combined.yaml"
    path.write_text(yaml.safe_dump({"path": str(top), "train": train, "val": val, "names": {0: "citrus"}}))
    return path


def test_a_generated_dataset_is_its_ready_hash(tmp_path):
    assert dataset_hash(_generated(tmp_path / "v2", "ab" * 32) / "data.yaml") == "sha256:" + "ab" * 32


def test_a_combined_yaml_hashes_the_ready_hashes_of_its_datasets(tmp_path):
    _generated(tmp_path / "v2", "11" * 32)
    _generated(tmp_path / "close", "22" * 32)
    (tmp_path / "unrelated").mkdir()
    (tmp_path / "unrelated" / "big.bin").write_bytes(b"x")
    both = dataset_hash(_combined(tmp_path, ["v2/images/train", "close/images/train"], "v2/images/val"))
    # files beside the datasets do not enter it; a dataset whose READY hash changes does
    (tmp_path / "unrelated" / "big.bin").write_bytes(b"y")
    assert dataset_hash(_combined(tmp_path, ["v2/images/train", "close/images/train"], "v2/images/val")) == both
    (tmp_path / "close" / "READY").write_text(json.dumps({"sha256": "33" * 32}))
    assert dataset_hash(_combined(tmp_path, ["v2/images/train", "close/images/train"], "v2/images/val")) != both
    assert both != "sha256:" + "11" * 32


def test_a_combined_yaml_with_a_plain_folder_hashes_the_files(tmp_path):
    _generated(tmp_path / "v2", "11" * 32)
    (tmp_path / "mine" / "images").mkdir(parents=True)
    (tmp_path / "mine" / "images" / "b.jpg").write_bytes(b"mine")
    path = _combined(tmp_path, ["v2/images/train", "mine/images"], "v2/images/val")
    before = dataset_hash(path)
    (tmp_path / "mine" / "images" / "b.jpg").write_bytes(b"changed")
    assert dataset_hash(path) != before
