"""Fixtures for the training tools: a tiny dataset, and one short offline training run shared by the tests."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

import harvest_perception.train  # noqa: F401  (sets the offline environment before Ultralytics loads)
from tests.perception.train.tiny_dataset import make_tiny_dataset

IMGSZ = 64


class NetworkAttempts(list):
    """Addresses a blocked socket.connect was asked for."""


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    return make_tiny_dataset(tmp_path_factory.mktemp("tiny-citrus"), size=IMGSZ)


@pytest.fixture(scope="session")
def offline_run(tiny_data, tmp_path_factory):
    """One GDA training iteration (8 images, batch 8, 1 epoch) with every socket connection refused."""
    from harvest_perception.train.config import TrainConfig
    from harvest_perception.train.trainer import run_training

    attempts = NetworkAttempts()
    criteria: list[str] = []
    original_connect = socket.socket.connect

    def refuse(self, address):  # pragma: no cover - only runs if something tries the network
        attempts.append(address)
        raise OSError(f"network disabled in tests (connect to {address!r})")

    socket.socket.connect = refuse
    try:
        cfg = TrainConfig(
            model="gda-yolo11n-seg.yaml",
            data=tiny_data,
            model_id="gda-tiny",
            epochs=1,
            imgsz=IMGSZ,
            batch=8,
            workers=0,
            threads=1,
            plots=True,
            project=tmp_path_factory.mktemp("runs"),
        )
        run = run_training(
            cfg, callbacks={"on_train_batch_end": lambda t: criteria.append(type(t.model.criterion).__name__)}
        )
    finally:
        socket.socket.connect = original_connect
    return run, attempts, criteria
