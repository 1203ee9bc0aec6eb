"""Test models and images for the perception runtime tests.

Models: the trained ONNX files of ``harvest_perception/models/`` when they exist; otherwise (and for the layout
variants) YOLO-seg models built from Ultralytics' YAML and exported here, offline, once per machine: they are cached
under the ignored ``runs/test-cache/perception/`` keyed by the Ultralytics version and the variant. A freshly built
network gives the same near-zero output for every image (its BatchNorm statistics are the identity) and scores every
anchor ~1e-4, so before export we estimate BatchNorm statistics on synthetic scenes and give the class convolutions
seeded random weights and a calibrated bias: the model then gives a spread of scores, overlapping boxes and
non-trivial masks that change with the image -- meaningless as fruit detections, but a real test of NMS and mask
assembly.

Exporting needs the ``[train]`` extra (torch, ultralytics, onnx): without it :func:`export_variant` raises
ImportError and the conftest fixtures skip. ``benchmarks/bench_perception.py`` reuses this module.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
MODELS_DIR = REPO / "services/perception/harvest_perception/models"
DATASET_TEST_IMAGES = REPO / "data/citrus-amodal/images/test"
CACHE = Path(os.environ.get("HARVEST_TEST_CACHE", REPO / "runs/test-cache")) / "perception"


@dataclass(frozen=True)
class Variant:
    """A YOLO-seg layout to export: classes, mask coefficients, input size (h, w), YAML family."""

    nc: int = 1
    nm: int = 32
    imgsz: tuple[int, int] = (320, 320)
    family: str = "11"  # Ultralytics cfg/models/<family>/yolo<family>-seg.yaml
    seed: int = 0
    keep_fraction: float = 0.02  # anchors scoring above 0.25 on the calibration images

    @property
    def name(self) -> str:
        h, w = self.imgsz
        calib = "data" if DATASET_TEST_IMAGES.is_dir() else "synthetic"
        return f"yolo{self.family}n-seg-nc{self.nc}-nm{self.nm}-{h}x{w}-s{self.seed}-k{self.keep_fraction:g}-{calib}"


def _offline_ultralytics(workdir: Path) -> None:
    """Ultralytics offline: no font download, no pip, no hub (see docs/model.md)."""
    import onnx  # noqa: F401  (ImportError without the train extra)
    import torch  # noqa: F401

    cfg_dir = workdir / "yolo-config"
    settings = cfg_dir / "Ultralytics"
    settings.mkdir(parents=True, exist_ok=True)
    import matplotlib

    font = Path(matplotlib.get_data_path()) / "fonts/ttf/DejaVuSans.ttf"
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        if not (settings / name).exists():
            shutil.copyfile(font, settings / name)
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_AUTOINSTALL"] = "False"
    os.environ.setdefault("YOLO_CONFIG_DIR", str(cfg_dir))


def _give_untrained_model_a_spread(net, v: Variant) -> None:
    """Make an untrained network's outputs depend on the image, with ~``v.keep_fraction`` anchors above 0.25.

    BatchNorm statistics are estimated on calibration images -- the dataset's test images when present, else
    synthetic scenes -- so features propagate instead of collapsing; the class convolutions get seeded random
    weights, and their bias is set so that the wanted fraction passes conf 0.25 on those images.
    """
    import torch

    from harvest_perception.preprocess import Letterbox

    h, w = v.imgsz
    scenes = [im for _, im in load_test_images(8, synthetic=False)]  # the dataset when present
    scenes = scenes or [synthetic_scene(480, 640, seed=100 + i) for i in range(8)]
    letterbox = Letterbox((h, w))
    x = torch.from_numpy(np.concatenate([letterbox(im)[0].copy() for im in scenes]))  # the inference input
    gen = torch.Generator().manual_seed(v.seed)
    head = net.model[-1]
    with torch.no_grad():
        for branch in head.cv3:  # the class-score branches, one per stride
            conv = branch[-1]
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=gen) * 0.3 / conv.weight[0].numel() ** 0.5)
            conv.bias.zero_()
        for mod in net.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.reset_running_stats()
                mod.momentum = None  # cumulative average over the calibration batch
        net.train()
        net(x)
        net.eval()
        det = net(x)[0][0]  # (B, 4 + nc + nm, anchors)
        p = det[:, 4 : 4 + v.nc].amax(1).clamp(1e-6, 1 - 1e-6)
        logits = torch.log(p / (1 - p)).flatten()
        bias = float(np.log(0.25 / 0.75) - torch.quantile(logits, 1 - v.keep_fraction))
        for branch in head.cv3:
            branch[-1].bias.fill_(bias)


def export_variant(v: Variant, cache: Path = CACHE) -> Path:
    """Export (or reuse) the ONNX file of ``v``."""
    _offline_ultralytics(cache)
    import ultralytics

    out = cache / ultralytics.__version__ / f"{v.name}.onnx"
    if out.is_file():
        return out
    import torch
    import yaml
    from ultralytics import YOLO

    out.parent.mkdir(parents=True, exist_ok=True)
    src = Path(ultralytics.__file__).parent / f"cfg/models/{v.family}/yolo{v.family}-seg.yaml"
    cfg = yaml.safe_load(src.read_text())
    cfg["nc"], cfg["scale"] = v.nc, "n"
    last = cfg["head"][-1]
    assert last[2] == "Segment", last
    last[3] = ["nc", v.nm, *last[3][2:]]
    work = out.parent / f"{v.name}.work"
    work.mkdir(exist_ok=True)
    yaml_path = work / f"yolo{v.family}n-seg-{v.name}.yaml"
    yaml_path.write_text(yaml.safe_dump(cfg))
    torch.manual_seed(v.seed)
    model = YOLO(str(yaml_path), task="segment")
    _give_untrained_model_a_spread(model.model, v)
    exported = Path(model.export(format="onnx", imgsz=list(v.imgsz), simplify=True, verbose=False))
    shutil.move(str(exported), out)
    shutil.rmtree(work, ignore_errors=True)
    return out


def synthetic_scene(h: int, w: int, seed: int) -> np.ndarray:
    """An RGB orchard-like image: foliage texture, orange discs, leaves over some of them."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (60, 100 + rng.integers(0, 40), 50)
    noise = rng.normal(0, 18, (h // 8 + 1, w // 8 + 1, 3))
    img = np.clip(img + cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)
    for _ in range(rng.integers(3, 9)):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        r = int(rng.integers(min(h, w) // 16, min(h, w) // 6))
        cv2.circle(img, c, r, (int(rng.integers(200, 255)), int(rng.integers(110, 170)), 20), -1, cv2.LINE_AA)
    for _ in range(rng.integers(4, 12)):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(10, w // 8)), int(rng.integers(5, h // 14)))
        cv2.ellipse(img, c, axes, float(rng.uniform(0, 180)), 0, 360, (40, int(rng.integers(110, 160)), 40), -1)
    return img


SYNTHETIC_SIZES = [(480, 640), (640, 480), (360, 640), (300, 301), (720, 1280), (123, 457)]


def load_test_images(n_dataset: int = 4, synthetic: bool = True) -> list[tuple[str, np.ndarray]]:
    """Up to ``n_dataset`` dataset test images (RGB) when the dataset exists, plus synthetic scenes of awkward sizes
    (portrait, odd, tiny, larger than the input) that exercise every letterbox and mask-upsampling branch."""
    import cv2

    files = sorted(DATASET_TEST_IMAGES.glob("*.jpg"))[:n_dataset] if DATASET_TEST_IMAGES.is_dir() else []
    out = []
    for f in files:
        bgr = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if bgr is not None:
            out.append((f.name, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
    if synthetic or not out:
        for i, (h, w) in enumerate(SYNTHETIC_SIZES):
            out.append((f"synthetic_{i}_{w}x{h}.png", synthetic_scene(h, w, seed=i)))
    return out


def sim_images(n: int) -> list[tuple[str, np.ndarray]]:
    """Eye-in-hand views of the simulated tree at the home pose (realistic input when the dataset is absent)."""
    from harvest_sim.scene import HarvestScene

    out = []
    for seed in range(n):
        scene = HarvestScene.from_seed(seed, occlusion_levels=["zero", "low", "medium", "high"][: 1 + seed % 4])
        try:
            out.append((f"sim_seed{seed}.png", scene.render_rgbd()[0]))
        finally:
            scene.close()
    return out


def trained_models() -> list[Path]:
    """The committed float models (their INT8 files are checked against them in test_backend_parity.py)."""
    files = sorted(MODELS_DIR.glob("*.onnx")) if MODELS_DIR.is_dir() else []
    return [f for f in files if not f.name.endswith(".int8.onnx")]


def make_constant_onnx(
    path: Path,
    outputs: dict[str, np.ndarray | tuple[int, ...]],
    input_shape: tuple | list = (1, 3, 64, 64),
    metadata: dict[str, str] | None = None,
    input_type: int | None = None,
) -> Path:
    """A tiny ONNX model whose outputs are constants: a known answer for the post-processing, or a bad layout.

    An output given as a shape is filled with zeros. The input (``images``) is declared but not used.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes, outs = [], []
    for name, value in outputs.items():
        arr = np.zeros(value, np.float32) if isinstance(value, tuple) else np.asarray(value, np.float32)
        nodes.append(helper.make_node("Constant", [], [name], value=numpy_helper.from_array(arr, name + "_value")))
        outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, list(arr.shape)))
    inp = helper.make_tensor_value_info("images", input_type or TensorProto.FLOAT, list(input_shape))
    graph = helper.make_graph(nodes, "constant-yolo-seg", [inp], outs)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    for key, value in (metadata or {}).items():
        model.metadata_props.add(key=key, value=value)
    onnx.save(model, str(path))
    return path


def fixed_input_copy(path: Path, hw: tuple[int, int], out: Path) -> Path:
    """A dynamic-input ONNX file's graph with its input fixed at 1x3xHxW (``onnx``, shapes re-inferred)."""
    import onnx

    model = onnx.load(str(path))
    dims = model.graph.input[0].type.tensor_type.shape.dim
    for d, v in zip(dims, (1, 3, *hw), strict=True):
        d.Clear()
        d.dim_value = v
    for o in model.graph.output:
        o.type.tensor_type.shape.Clear()  # re-inferred from the fixed input
    onnx.save(onnx.shape_inference.infer_shapes(model), str(out))
    return out
