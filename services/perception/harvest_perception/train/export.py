"""ONNX export of a trained checkpoint with the metadata the perception service reads.

Ultralytics' exporter writes its own metadata (``names``, ``imgsz``, ``stride``, ``task``, ``args`` ...), so
``ultralytics.YOLO(model.onnx)`` still loads the file. We rewrite ``names`` and ``imgsz`` as JSON (still readable
by Ultralytics' ``ast.literal_eval``) and add ``nm``, ``model_id``, ``data_hash``, ``params`` and ``gflops``.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from typing import Any

from harvest_perception.train.config import ExportConfig
from harvest_perception.train.dataset_hash import dataset_hash
from harvest_perception.train.trainer import RUN_INFO

__all__ = ["REQUIRED_METADATA", "export_models", "export_onnx", "export_summary", "read_onnx_metadata"]

LOG = logging.getLogger(__name__)
REQUIRED_METADATA = ("names", "imgsz", "nm", "model_id", "data_hash", "task", "stride")


def _data_hash(cfg: ExportConfig, train_args: dict[str, Any]) -> str:
    if cfg.data is not None:
        return dataset_hash(cfg.data)
    run_info = cfg.weights.parent.parent / RUN_INFO
    if run_info.is_file():
        return json.loads(run_info.read_text())["data_hash"]
    data = train_args.get("data")
    if data and Path(data).is_file():
        return dataset_hash(Path(data))
    raise ValueError(f"cannot tell which dataset {cfg.weights} was trained on; pass ExportConfig.data")


def _lineage(cfg: ExportConfig, train_args: dict[str, Any]) -> str:
    """Where the weights came from: from scratch, or fine-tuned from which checkpoint (name and sha256)."""
    import hashlib

    run_info = cfg.weights.parent.parent / RUN_INFO
    info = json.loads(run_info.read_text()) if run_info.is_file() else {}
    init = info.get("init_weights") or (
        train_args.get("pretrained") if isinstance(train_args.get("pretrained"), str) else None
    )
    out: dict[str, Any] = {"from": "scratch" if not init else Path(init).name, "command": info.get("command")}
    if init and Path(init).is_file():
        out["from_sha256"] = hashlib.sha256(Path(init).read_bytes()).hexdigest()
    out["epochs"] = info.get("config", {}).get("epochs", train_args.get("epochs"))
    return json.dumps(out)


def _write_metadata(path: Path, extra: dict[str, str]) -> None:
    import onnx

    model = onnx.load(str(path))
    props = {p.key: p.value for p in model.metadata_props}
    props.update(extra)
    del model.metadata_props[:]
    for key, value in props.items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(path))


def read_onnx_metadata(path: Path) -> dict[str, str]:
    """The custom metadata map of an ONNX file, as onnxruntime reports it."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return dict(session.get_modelmeta().custom_metadata_map)


def onnx_input_shape(path: Path) -> list[int | str]:
    """The first input's dims: ints, or the names of dynamic ones (``"height"``)."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    dims = model.graph.input[0].type.tensor_type.shape.dim
    return [d.dim_value if d.HasField("dim_value") else (d.dim_param or "?") for d in dims]


def export_onnx(cfg: ExportConfig) -> Path:
    """Export ``cfg.weights`` to ``cfg.output`` and return the output path.

    The input is 1x3xHxW, fixed at ``imgsz`` or, with ``cfg.dynamic``, of any H and W (multiples of 32; the
    metadata ``imgsz`` is then the default size the service letterboxes to).
    """
    import torch
    from ultralytics import YOLO

    from harvest_perception.train.complexity import model_complexity

    if not cfg.weights.is_file():
        raise FileNotFoundError(f"ExportConfig.weights: {cfg.weights} does not exist")
    if cfg.weights.suffix != ".pt":
        raise ValueError(f"ExportConfig.weights: {cfg.weights} is not a .pt checkpoint")
    assert cfg.output is not None  # ExportConfig sets it for a .pt
    yolo = YOLO(str(cfg.weights), task="segment")
    model = yolo.model  # a torch module once loaded from a .pt (Ultralytics annotates it as a str too)
    assert isinstance(model, torch.nn.Module), type(model)
    train_args = dict(getattr(model, "args", None) or {})
    imgsz = cfg.imgsz or int(train_args.get("imgsz", 640))
    head = model.model[-1]
    complexity = model_complexity(model)
    data_hash = _data_hash(cfg, train_args)
    exported = Path(
        yolo.export(
            format="onnx", imgsz=imgsz, opset=cfg.opset, simplify=cfg.simplify, dynamic=cfg.dynamic, device="cpu"
        )
    )
    names = {str(k): v for k, v in model.names.items()}
    _write_metadata(
        exported,
        {
            "names": json.dumps(names),
            "imgsz": json.dumps([imgsz, imgsz]),
            "nm": str(int(head.nm)),
            "model_id": cfg.model_id,
            "data_hash": data_hash,
            "task": "segment",
            "params": str(complexity.params),
            "gflops": f"{complexity.gflops_640:.3f}",
            "opset": str(cfg.opset),
            "lineage": _lineage(cfg, train_args),
        },
    )
    cfg.output.parent.mkdir(parents=True, exist_ok=True)
    if exported.resolve() != cfg.output.resolve():
        shutil.move(str(exported), cfg.output)
    LOG.info("%s", export_summary(cfg.weights, cfg.output, imgsz, cfg.dynamic, int(head.nm), data_hash))
    return cfg.output


def export_summary(weights: Path, output: Path, imgsz: int, dynamic: bool, nm: int, data_hash: str) -> str:
    """The line `harvest export` logs: the model's own sha256 (what a reader compares with a deployed file),
    and the training dataset's hash named as such."""
    from harvest_core.digest import file_sha256

    return (
        f"exported {weights} -> {output} (model sha256:{file_sha256(output)}; imgsz {imgsz}"
        f"{', dynamic input' if dynamic else ''}, nm {nm}; training dataset hash {data_hash})"
    )


def export_models(cfg: ExportConfig) -> list[Path]:
    """``harvest export``: the float ONNX of a ``.pt`` (skipped when ``weights`` is an exported ``.onnx``), then
    with ``cfg.int8`` its INT8 model beside it. Returns the paths written."""
    from harvest_perception.train.quantize import calibration_images, quantize_int8

    written = [] if cfg.weights.suffix == ".onnx" else [export_onnx(cfg)]
    if cfg.int8:
        assert cfg.output is not None
        if not cfg.output.is_file():
            raise FileNotFoundError(f"ExportConfig.weights: {cfg.output} does not exist")
        images = calibration_images(cfg.calibration_data, cfg.calibration_images)
        written.append(quantize_int8(cfg.output, images).path)
    return written
