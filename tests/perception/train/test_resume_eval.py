"""An interrupted run resumes from last.pt; `harvest eval` and the model card work on the result."""

from __future__ import annotations

import csv
import json
import shutil

import pytest

from tests.perception.train.conftest import IMGSZ

pytestmark = pytest.mark.slow  # trains and evaluates small models (about 50 s)


class Interrupted(Exception):
    pass


def _epochs_logged(run) -> list[int]:
    with open(run / "results.csv", newline="") as f:
        return [int(float(row["epoch"].strip() if "epoch" in row else row[" epoch"])) for row in csv.DictReader(f)]


def _tiny_config(tiny_data, project, model_id: str, **fields):
    """A GDA run of one epoch on the tiny set, one thread, no plots; ``fields`` on top (model, epochs, weights ...)."""
    from harvest_perception.train.config import TrainConfig

    defaults = dict(model="gda-yolo11n-seg.yaml", epochs=1, imgsz=IMGSZ, threads=1, plots=False, close_mosaic=0)
    return TrainConfig(data=tiny_data, project=project, model_id=model_id, **{**defaults, **fields})


def _interrupted_after_one_of_two_epochs(tiny_data, project, model_id: str) -> None:
    """A B-model run of 2 epochs that stops (raises) after its first epoch, as a killed job would."""
    from harvest_perception.train.trainer import run_training

    def stop_after_first_epoch(trainer):
        if trainer.epoch == 0:
            raise Interrupted

    cfg = _tiny_config(tiny_data, project, model_id, model="yolo11n-seg.yaml", epochs=2)
    with pytest.raises(Interrupted):
        run_training(cfg, callbacks={"on_fit_epoch_end": stop_after_first_epoch})


def test_interrupted_run_resumes_to_completion(tiny_data, tmp_path):
    from harvest_perception.train.trainer import resume_training

    _interrupted_after_one_of_two_epochs(tiny_data, tmp_path, "b-tiny")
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
    assert "; from scratch;" in card and "warm-up" not in card

    # A continued or fine-tuned run says where its weights began, and its own schedule (it once said "from scratch").
    continued = tmp_path / "continued"
    continued.mkdir()
    shutil.copy(run / "results.csv", continued / "results.csv")
    info = json.loads((run / "harvest_run.json").read_text())
    info["init_weights"] = "lab/training/v2/m/portable.pt"
    info["config"].update(lrf=0.05, warmup_epochs=0.0)
    (continued / "harvest_run.json").write_text(json.dumps(info))
    card = render_model_card(
        ModelCardInputs(model_id="m", onnx=onnx, run_dir=continued, eval_json=json_path, eval_name="onnx")
    )
    assert "from the weights of `lab/training/v2/m/portable.pt`" in card and "from scratch" not in card
    assert "lrf 0.05, 0 warm-up epochs;" in card


def test_portable_checkpoint_resumes_in_a_new_run_directory(tiny_data, tmp_path):
    """The committed portable.pt (no optimizer state) continues a run on another machine: a fresh folder."""
    import shutil

    import torch

    from harvest_perception.train.trainer import PORTABLE, resume_training

    _interrupted_after_one_of_two_epochs(tiny_data, tmp_path / "machine-a", "b-port")
    portable = tmp_path / "machine-a" / "b-port" / "weights" / PORTABLE
    last = portable.with_name("last.pt")
    ckpt = torch.load(portable, map_location="cpu", weights_only=False)
    assert ckpt["optimizer"] is None and ckpt["epoch"] == 0 and ckpt["ema"] is not None
    assert portable.stat().st_size < 0.6 * last.stat().st_size
    committed = tmp_path / "repo" / "b-port.pt"
    committed.parent.mkdir()
    shutil.copy(portable, committed)
    shutil.rmtree(tmp_path / "machine-a")  # the new machine has only the committed file and the data
    run = resume_training(committed, threads=1, data=tiny_data, save_dir=tmp_path / "machine-b" / "b-port")
    assert run == (tmp_path / "machine-b" / "b-port").resolve()
    assert _epochs_logged(run) == [2]
    assert (run / "weights" / PORTABLE).is_file()


def test_fine_tune_from_weights(offline_run, tiny_data, tmp_path):
    """`--weights` starts from a checkpoint: the first batch's weights are the checkpoint's, not random."""
    import torch

    from harvest_perception.train.config import TrainConfig
    from harvest_perception.train.trainer import run_training

    src = offline_run[0] / "weights" / "best.pt"
    seen = {}

    def grab(trainer):
        if "w" not in seen:
            seen["w"] = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}

    cfg = _tiny_config(tiny_data, tmp_path, "ft", weights=src, lr0=1e-9)
    run = run_training(cfg, callbacks={"on_train_start": grab})
    ck = torch.load(src, map_location="cpu", weights_only=False)
    ref = (ck.get("ema") or ck["model"]).float().state_dict()
    key = next(k for k in ref if k.endswith("conv.weight"))
    assert torch.allclose(seen["w"][key].float(), ref[key], atol=1e-3)
    info = json.loads((run / "harvest_run.json").read_text())
    assert info["init_weights"] == str(src)
    from harvest_perception.train.config import ExportConfig
    from harvest_perception.train.export import export_onnx, read_onnx_metadata

    onnx = export_onnx(ExportConfig(weights=run / "weights" / "best.pt", output=tmp_path / "ft.onnx", model_id="ft"))
    lineage = json.loads(read_onnx_metadata(onnx)["lineage"])
    assert lineage["from"] == "best.pt" and len(lineage["from_sha256"]) == 64 and lineage["epochs"] == 1
    from harvest_core.errors import ConfigError

    with pytest.raises(ConfigError, match="'weights'"):
        TrainConfig(weights=tmp_path / "x.onnx")


def test_freeze_trains_the_head_alone(offline_run, tiny_data, tmp_path):
    """`--freeze 24` (lab/scripts/train-head-mixed.sh): the backbone and neck, BatchNorm statistics included, end the
    epoch as the checkpoint gave them; the Segment head (layer 24) learns."""
    import torch

    from harvest_perception.train.config import TrainConfig
    from harvest_perception.train.trainer import run_training

    src = offline_run[0] / "weights" / "best.pt"
    seen = {}

    def grab(event):
        def callback(trainer):
            seen[event] = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}

        return callback

    cfg = _tiny_config(tiny_data, tmp_path, "head", weights=src, lr0=0.05, warmup_epochs=0, freeze=24)
    run_training(cfg, callbacks={"on_train_start": grab("start"), "on_train_epoch_end": grab("end")})
    start, end = seen["start"], seen["end"]
    body = [k for k in start if not k.startswith("model.24.") and start[k].is_floating_point()]
    assert any("running_mean" in k for k in body)
    assert all(torch.equal(start[k], end[k]) for k in body)
    head = [k for k in start if k.startswith("model.24.") and k.endswith("conv.weight") and ".dfl." not in k]
    assert any(not torch.equal(start[k], end[k]) for k in head)
    from harvest_core.errors import ConfigError

    with pytest.raises(ConfigError, match="'freeze'"):
        TrainConfig(freeze=-1)


def test_coco_exports_convert_to_yolo_seg(tiny_data, tmp_path):
    """A Roboflow-style COCO export (train/ and valid/ with _annotations.coco.json) converts to YOLO-seg."""
    import shutil

    import cv2
    import numpy as np
    import yaml

    from harvest_perception.train.datasets import prepare_data

    root = tmp_path / "roboflow"
    for split, sub in (("train", "train"), ("val", "valid")):
        (root / sub).mkdir(parents=True)
        images, anns = [], []
        for k, img in enumerate(sorted((tiny_data.parent / "images" / split).glob("*.png"))):
            shutil.copy(img, root / sub / img.name)
            h, w = cv2.imread(str(img)).shape[:2]
            images.append({"id": k, "file_name": img.name, "width": w, "height": h})
            lab = (tiny_data.parent / "labels" / split / img.name).with_suffix(".txt")
            for j, line in enumerate(lab.read_text().splitlines()):
                xy = np.array(line.split()[1:], float).reshape(-1, 2) * [w, h]
                anns.append(
                    {
                        "id": 100 * k + j,
                        "image_id": k,
                        "category_id": 1,
                        "segmentation": [xy.ravel().tolist()],
                        "bbox": [*xy.min(0).tolist(), *(xy.max(0) - xy.min(0)).tolist()],
                        "iscrowd": 0,
                    }
                )
        # Roboflow's unused super-category 0 must not become a class
        cats = [
            {"id": 0, "name": "fruits", "supercategory": "none"},
            {"id": 1, "name": "orange", "supercategory": "fruits"},
        ]
        (root / sub / "_annotations.coco.json").write_text(
            json.dumps({"images": images, "annotations": anns, "categories": cats})
        )
    data = prepare_data(root, tmp_path / "cache")
    doc = yaml.safe_load(data.read_text())
    assert doc["names"] == {0: "orange"} and doc["val"] == "images/val"
    src = sorted((tiny_data.parent / "labels" / "train").glob("*.txt"))[0]
    conv = sorted((data.parent / "labels" / "train").glob(f"{src.stem}_*.txt"))[0]
    a = np.array(src.read_text().split()[1:], float)
    b = np.array(conv.read_text().split()[1:], float)
    assert np.allclose(a[: len(b)], b, atol=1e-5)
    assert prepare_data(root, tmp_path / "cache") == data  # converted once
    from harvest_core.errors import ConfigError

    with pytest.raises(ConfigError, match="config field 'data'"):
        prepare_data(
            tmp_path / "cache" / "nothing-here" if (tmp_path / "cache" / "nothing-here").mkdir() is None else None
        )


def test_training_time_adds_resumed_segments():
    """results.csv's time column restarts at zero when a run resumes; the card must not report only the last
    segment (a 40-epoch run resumed at epoch 36 was shown as 2 min of training)."""
    from harvest_perception.train.model_card import training_seconds

    assert training_seconds([]) == 0.0
    assert training_seconds([100.0, 200.0, 300.0]) == 300.0
    assert training_seconds([100.0, 8935.0, 136.0, 400.0]) == 8935.0 + 400.0
    assert training_seconds([50.0, 10.0, 5.0, 20.0]) == 50.0 + 10.0 + 20.0
