"""An interrupted run resumes from last.pt; `harvest eval` and the model card work on the result."""

from __future__ import annotations

import csv
import json

import pytest

from tests.perception.train.conftest import IMGSZ


class Interrupted(Exception):
    pass


def _epochs_logged(run) -> list[int]:
    with open(run / "results.csv", newline="") as f:
        return [int(float(row["epoch"].strip() if "epoch" in row else row[" epoch"])) for row in csv.DictReader(f)]


def test_interrupted_run_resumes_to_completion(tiny_data, tmp_path):
    from harvest_perception.train.config import TrainConfig
    from harvest_perception.train.trainer import resume_training, run_training

    def stop_after_first_epoch(trainer):
        if trainer.epoch == 0:
            raise Interrupted

    cfg = TrainConfig(
        model="B",
        data=tiny_data,
        model_id="b-tiny",
        epochs=2,
        imgsz=IMGSZ,
        threads=1,
        plots=False,
        project=tmp_path,
        close_mosaic=0,
    )
    cfg.model = "yolo11n-seg.yaml"
    with pytest.raises(Interrupted):
        run_training(cfg, callbacks={"on_fit_epoch_end": stop_after_first_epoch})
    run = tmp_path / "b-tiny"
    assert _epochs_logged(run) == [1]
    resume_training(run, threads=1)
    assert _epochs_logged(run) == [1, 2]


def test_eval_report_and_model_card(offline_run, tiny_data, tmp_path):
    from harvest_perception.train.config import EvalConfig, ExportConfig
    from harvest_perception.train.evaluate import evaluate_all
    from harvest_perception.train.export import export_onnx
    from harvest_perception.train.model_card import ModelCardInputs, render_model_card
    from harvest_perception.train.report import write_report

    run = offline_run[0]
    onnx = export_onnx(ExportConfig(weights=run / "weights" / "best.pt", output=tmp_path / "m.onnx", model_id="m"))
    cfg = EvalConfig(
        models={"pt": run / "weights" / "best.pt", "onnx": onnx},
        data=tiny_data,
        subsets={"low": tiny_data},
        output=tmp_path / "eval",
    )
    results = evaluate_all(cfg)
    assert [(r.model, r.dataset) for r in results] == [("pt", "test"), ("pt", "low"), ("onnx", "test"), ("onnx", "low")]
    pt, ox = results[0], results[2]
    assert pt.params == ox.params and pt.images == 2 and pt.split == "test"
    assert (tmp_path / "eval" / "pt-test" / "MaskPR_curve.png").is_file()
    json_path, md_path = write_report(results, cfg.output, "harvest eval ...")
    assert "| M | P | R | @50 | @50:95 |" in md_path.read_text()
    assert len(json.loads(json_path.read_text())["results"]) == 4
    assert (cfg.output / "mask_pr_curves.png").is_file() and len(pt.mask_pr_curve) == 101
    card = render_model_card(
        ModelCardInputs(model_id="m", onnx=onnx, run_dir=run, eval_json=json_path, eval_name="onnx")
    )
    assert run.joinpath("harvest_run.json").is_file() and "sha256:" in card and "| low | test |" in card
