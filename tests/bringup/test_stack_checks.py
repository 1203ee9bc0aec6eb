"""`harvest experiment` / `harvest demo` refuse a stack that cannot give the trials asked for."""

from __future__ import annotations

import json

import pytest

from harvest_bringup.experiment import HarvestExperiment, StackMismatch
from harvest_core.keys import alive_key, config_key

zenoh = pytest.importorskip("zenoh")


class FakeServices:
    """Liveliness tokens and config queryables of services, with the given configs."""

    def __init__(self, session, robot: str, configs: dict[str, dict]) -> None:
        self.closers = []
        for name, cfg in configs.items():
            tok = session.liveliness().declare_token(alive_key(robot, name))
            body = json.dumps(cfg).encode()
            key = config_key(robot, name)
            q = session.declare_queryable(key, lambda query, key=key, body=body: query.reply(key, body))
            self.closers += [tok.undeclare, q.undeclare]

    def close(self) -> None:
        for c in self.closers:
            c()


@pytest.fixture
def experiment(client_session):
    made = []

    def make(perception: str = "model") -> HarvestExperiment:
        e = HarvestExperiment(client_session, "chk", perception=perception, query_timeout_s=2.0)
        made.append(e)
        return e

    yield make
    for e in made:
        e.close()


def test_refuses_without_a_simulator(experiment):
    with pytest.raises(StackMismatch, match="no simulator answered.*simulation only"):
        experiment("oracle").check_stack()


@pytest.mark.parametrize(
    ("perception", "sim", "per", "match"),
    [
        ("model", {"n_fruits": 6, "gt_masks": True}, {"mode": "model"}, "one target fruit per trial.*n_fruits=1"),
        ("oracle", {"n_fruits": 1, "gt_masks": True}, {"mode": "model"}, "running perception is in mode 'model'"),
        ("model", {"n_fruits": 1, "gt_masks": True}, {"mode": "oracle"}, "mode 'oracle'"),
        ("oracle", {"n_fruits": 1, "gt_masks": False}, {"mode": "oracle"}, "--gt-masks"),
    ],
)
def test_refuses_a_mismatched_stack(client_session, experiment, perception, sim, per, match):
    fake = FakeServices(client_session, "chk", {"sim": sim, "perception": per})
    try:
        with pytest.raises(StackMismatch, match=match):
            experiment(perception).check_stack()
    finally:
        fake.close()


def test_accepts_the_stack_it_was_asked_for(client_session, experiment):
    fake = FakeServices(
        client_session, "chk", {"sim": {"n_fruits": 1, "gt_masks": True}, "perception": {"mode": "oracle"}}
    )
    try:
        found = experiment("oracle").check_stack()
        assert found["perception"]["mode"] == "oracle"
    finally:
        fake.close()


def test_demo_refuses_oracle_when_the_manifest_starts_no_simulator(tmp_path, caplog):
    from harvest_core.cli import main

    manifest = tmp_path / "no-sim.toml"
    manifest.write_text(
        '[launch]\nname = "x"\nrobot_id = "chk"\n\n[[process]]\nname = "perception"\ncmd = ["harvest", "run", "perception"]\n'
    )
    rc = main(["demo", "--perception", "oracle", "--manifest", str(manifest), "-o", str(tmp_path)])
    assert rc == 2
    assert "starts no simulator" in caplog.text
