"""`harvest experiment` / `harvest demo` refuse a stack that cannot give the trials asked for."""

from __future__ import annotations

import json

import pytest

from harvest.v1 import harvester_pb2
from harvest_bringup.experiment import HarvestExperiment, StackMismatch
from harvest_core.keys import HARVESTER_CONTROL, alive_key, config_key, queryable_key

zenoh = pytest.importorskip("zenoh")


class FakeServices:
    """Liveliness tokens and config queryables of services, with the given configs."""

    def __init__(self, session, robot: str, configs: dict[str, dict], harvester: int | None = 1) -> None:
        """``harvester``: the HarvesterState a fake harvester's control queryable replies (None: no harvester)."""
        self.closers = []
        if harvester is not None:
            reply = harvester_pb2.HarvesterControlReply(accepted=True, state=harvester).SerializeToString()
            hk = queryable_key(robot, HARVESTER_CONTROL)
            hq = session.declare_queryable(hk, lambda query: query.reply(hk, reply))
            self.closers.append(hq.undeclare)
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


@pytest.mark.parametrize(
    ("state", "match"),
    [(None, "no harvester answered.*harvest run harvester"), (4, "HARVESTER_STATE_PICKING.*harvest harvester stop")],
)
def test_refuses_a_stack_without_an_idle_harvester(client_session, experiment, state, match):
    """The trials are picked by the harvester: none, or one busy with a run, is refused with the fix."""
    cfgs = {"sim": {"n_fruits": 1, "gt_masks": True}, "perception": {"mode": "oracle"}}
    fake = FakeServices(client_session, "chk", cfgs, harvester=state)
    try:
        with pytest.raises(StackMismatch, match=match):
            experiment("oracle").check_stack()
    finally:
        fake.close()


def test_refuses_a_localiser_with_another_depth_strategy(client_session, experiment):
    """The paper-depth row of Table III must not silently run on the robust localiser."""
    configs = {
        "sim": {"n_fruits": 1, "gt_masks": True},
        "perception": {"mode": "model"},
        "localiser": {"localisation": {"depth_strategy": "robust"}},
    }
    fake = FakeServices(client_session, "chk", configs)
    try:
        with pytest.raises(StackMismatch, match="--depth-strategy paper but the running localiser uses 'robust'"):
            experiment("model").check_stack(depth_strategy="paper")
        assert experiment("model").check_stack(depth_strategy="robust")["perception"]["mode"] == "model"
    finally:
        fake.close()


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["--levels", "zero,extreme"], "levels"),
        (["--trials-per-level", "0"], "trials_per_level"),
        (["--perception", "magic"], "perception"),
        (["--perception", "oracle", "--model", "x.onnx"], "model"),
        (["--depth-strategy", "median"], "depth_strategy"),
        (["--input-size", "300"], "input_size"),
        (["--input-size", "near"], "input_size"),
        (["--perception", "oracle", "--input-size", "depth"], "input_size"),
        (["--pick-timeout", "-1"], "pick_timeout_s"),
    ],
)
def test_a_bad_trial_flag_exits_2_naming_the_field(argv, field, tmp_path, caplog):
    from harvest_core.cli import main

    assert main(["experiment", *argv, "--run-dir", str(tmp_path / "r")]) == 2
    assert f"config field '{field}'" in caplog.text and not (tmp_path / "r").exists()


def test_trial_flags_env_and_toml_reach_the_experiment_config(tmp_path, monkeypatch):
    from harvest_bringup.cli import _config
    from harvest_bringup.trial_config import ExperimentConfig
    from harvest_core.cli import build_parser

    toml = tmp_path / "exp.toml"
    toml.write_text('[experiment]\nlevels = ["zero", "high"]\nseed = 100\n')
    monkeypatch.setenv("HARVEST_EXPERIMENT__SEED", "7")
    args = build_parser().parse_args(["experiment", "-c", str(toml), "--depth-strategy", "paper", "-o", "x"])
    cfg = _config(ExperimentConfig, "experiment", args)
    assert (cfg.levels, cfg.seed, cfg.trials_per_level, cfg.depth_strategy) == (("zero", "high"), 7, 54, "paper")
    assert str(cfg.out) == "x" and cfg.robot == "panda0"


def test_the_input_size_reaches_perception_as_overrides():
    from harvest_bringup.trial_config import ExperimentConfig

    assert ExperimentConfig().perception_overrides() == []
    assert ExperimentConfig(input_size="depth").perception_overrides() == ["input_size_from_depth=true"]
    assert ExperimentConfig(input_size="320").perception_overrides() == [
        "input_size=320",
        "input_size_from_depth=false",
    ]


def test_a_fixed_input_model_runs_the_demo_at_its_own_size(tmp_path):
    """The demo manifest asks perception for input_size_from_depth; a fixed-size --model must not stop the start."""
    pytest.importorskip("onnx")
    from harvest_bringup.cli import _fixed_input
    from tests.perception.seg_models import MODELS_DIR, fixed_input_copy

    packaged = MODELS_DIR / "gda-yolo11n.onnx"
    if not packaged.is_file():
        pytest.skip("no packaged model")
    assert not _fixed_input(str(packaged))
    assert _fixed_input(str(fixed_input_copy(packaged, (480, 480), tmp_path / "fixed.onnx")))


def test_demo_refuses_oracle_when_the_manifest_starts_no_simulator(tmp_path, caplog):
    from harvest_core.cli import main

    manifest = tmp_path / "no-sim.toml"
    manifest.write_text(
        '[launch]\nname = "x"\nrobot_id = "chk"\n\n[[process]]\nname = "perception"\ncmd = ["harvest", "run", "perception"]\n'
    )
    rc = main(["demo", "--perception", "oracle", "--manifest", str(manifest), "-o", str(tmp_path)])
    assert rc == 2
    assert "starts no simulator" in caplog.text
