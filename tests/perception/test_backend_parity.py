"""Every inference backend and precision gives onnxruntime f32's detections on real input (issue 19).

Input: dataset test images with fruit when the dataset is rendered, else eye-in-hand views of the simulated tree;
the reference must find fruit there, so the comparison is never vacuous. Per committed model, against
onnxruntime f32 on the same file (the int8 rows: the ``NAME.int8.onnx`` beside it), for every reference instance
scoring >= ``CONFIDENT``: a matching instance (same class, box IoU >= 0.5) must exist, and over the matched ones
the largest box-corner difference (over the box size), the largest score difference and the smallest mask IoU must
stay within the precision's tolerance below. Instances near the score threshold may appear or vanish with
rounding, hence the confident subset and the ``matched`` fraction of each tolerance.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from harvest_perception.config import MODELS_DIR
from harvest_perception.errors import ModelLoadError
from harvest_perception.model import OpenVINOModel, SegmentationModel, int8_path
from harvest_perception.segment import Instance, Segmenter, SegmentOptions
from tests.perception.seg_models import REPO, sim_images

pytestmark = pytest.mark.slow
log = logging.getLogger(__name__)

DATASET_TEST_IMAGES = REPO / "data/citrus-amodal-v2/images/test"
MODELS = [MODELS_DIR / f"{m}.onnx" for m in ("yolo11n", "gda-yolo11n")]
OPTIONAL = {"openvino bf16", "openvino f16"}  # CPUs without these units refuse them at compile time
CONFIDENT = 0.5  # reference instances compared (the service publishes conf >= 0.25)
OPTS = SegmentOptions(conf=0.25)


@dataclass(frozen=True)
class Tolerance:
    box: float  # largest |corner difference| of matched boxes over the reference box's longer side
    score: float  # largest |score difference|
    mask_iou: float  # smallest IoU of matched masks (full frame)
    matched: float  # smallest fraction of confident reference instances matched


# f32 on OpenVINO computes the same graph (only the summation order differs); f16 keeps 10 mantissa bits, bf16 8;
# int8 rounds every convolution's input and weights. Largest differences measured on both committed models, on
# 6 dataset test images and on 3 simulator views (docs/backends.md), f32 / f16 / bf16 / int8: box corners 2e-6 /
# 0.5 % / 2.7 % / 13.8 % of the box (int8's worst: the amodal extent of a heavily hidden fruit; the next is 6 %),
# scores 1e-6 / 0.001 / 0.014 / 0.06, smallest mask IoU 1.0 / 0.98 / 0.95 / 0.91, every confident instance
# matched. The bounds leave about 2x. The 480-input models after 4 epochs at 480: INT8 scores differ by up to 0.128 (GDA,
# one instance on the 3 simulator views; 0.056 on the 6 dataset images; 256 calibration images instead of 64
# gave 0.137 / 0.134), so the INT8 score bound is 0.2 (1.5x). Their test-set mAP@50 stays within 0.003 of f32.
# The installed GDA (480): f16 box corners 3.1 % on the 6 dataset images (one instance; bf16 1.0 %, the
# simulator views 0.1 %), so the f16 box bound is bf16's 6 %; INT8 scores 0.12 / 0.06 (dataset / simulator).
def _has_vnni() -> bool:
    """x86 VNNI (AVX512-VNNI or AVX-VNNI): onnxruntime's u8s8 integer convolutions sum in int32 with it; without it
    they go through 16-bit pairwise sums (vpmaddubsw), which saturate. Linux only; elsewhere: assume it."""
    if os.uname().machine not in ("x86_64", "i686"):
        return True  # not x86: not this kernel path
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return True
    return "avx512_vnni" in flags or "avx_vnni" in flags


# A CI machine (Xeon with AVX-512 but no VNNI): onnxruntime INT8 mask IoU 0.842 for the committed B
# model on the 3 simulator views (0.85 elsewhere). OpenVINO's INT8 on the same CPU stayed within 0.85.
ORT_INT8_MASK_IOU = 0.85 if _has_vnni() else 0.8
TOLERANCE = {
    "openvino f32": Tolerance(box=1e-4, score=1e-4, mask_iou=0.99, matched=1.0),
    "openvino f16": Tolerance(box=0.06, score=0.005, mask_iou=0.95, matched=0.95),
    "openvino bf16": Tolerance(box=0.06, score=0.03, mask_iou=0.9, matched=0.9),
    "onnxruntime int8": Tolerance(box=0.25, score=0.2, mask_iou=ORT_INT8_MASK_IOU, matched=0.9),
    "openvino int8": Tolerance(box=0.25, score=0.2, mask_iou=0.85, matched=0.9),
}


def _box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of box ``a`` (4,) against boxes ``b`` (n, 4), xyxy."""
    lt, rb = np.maximum(a[:2], b[:, :2]), np.minimum(a[2:], b[:, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=1)
    area = lambda x: np.prod(x[..., 2:] - x[..., :2], axis=-1)  # noqa: E731
    return inter / (area(a) + area(b) - inter + 1e-9)


@dataclass
class Agreement:
    confident: int = 0
    matched: int = 0
    box: float = 0.0
    score: float = 0.0
    mask_iou: float = 1.0

    def add(self, ref: list[Instance], other: list[Instance], hw: tuple[int, int]) -> None:
        boxes = np.array([o.box for o in other], np.float64).reshape(-1, 4)
        for r in (i for i in ref if i.score >= CONFIDENT):
            self.confident += 1
            if not len(boxes):
                continue
            iou = _box_iou(np.asarray(r.box, np.float64), boxes)
            iou[[o.class_id != r.class_id for o in other]] = 0
            j = int(np.argmax(iou))
            if iou[j] < 0.5:
                continue
            o = other[j]
            self.matched += 1
            side = max(r.box[2] - r.box[0], r.box[3] - r.box[1], 1.0)
            self.box = max(self.box, float(np.max(np.abs(np.subtract(r.box, o.box)))) / side)
            self.score = max(self.score, abs(r.score - o.score))
            a, b = r.full_mask(*hw), o.full_mask(*hw)
            self.mask_iou = min(self.mask_iou, float((a & b).sum() / max((a | b).sum(), 1)))

    def within(self, tol: Tolerance) -> list[str]:
        fails = []
        if self.matched < tol.matched * self.confident:
            fails.append(f"matched {self.matched}/{self.confident} < {tol.matched:.0%}")
        if self.box > tol.box:
            fails.append(f"box corners differ by {self.box:.1%} of the box > {tol.box:.1%}")
        if self.score > tol.score:
            fails.append(f"scores differ by {self.score:.4f} > {tol.score}")
        if self.mask_iou < tol.mask_iou:
            fails.append(f"mask IoU {self.mask_iou:.3f} < {tol.mask_iou}")
        return fails


def load_frames(n: int = 6) -> list[tuple[str, np.ndarray]]:
    """``n`` test images of the dataset the committed models were trained on when it is rendered here, else
    ``n // 2`` simulator views (what CI has)."""
    import cv2

    files = sorted(DATASET_TEST_IMAGES.glob("*.jpg"))[:: 100 // n][:n] if DATASET_TEST_IMAGES.is_dir() else []
    if not files:
        return sim_images(max(n // 2, 1))
    return [(f.name, cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB)) for f in files]


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, np.ndarray]]:
    return load_frames()


def backends(model: Path) -> dict[str, Callable[[], SegmentationModel]]:
    out: dict[str, Callable[[], SegmentationModel]] = {}
    for prec in ("f32", "bf16", "f16"):
        out[f"openvino {prec}"] = lambda prec=prec: OpenVINOModel(model, "CPU", prec, threads=1)
    if int8_path(model).is_file():
        out["onnxruntime int8"] = lambda: SegmentationModel(int8_path(model), intra_op_threads=1)
        out["openvino int8"] = lambda: OpenVINOModel(model, "CPU", "int8", threads=1)
    return out


@pytest.mark.parametrize("model", MODELS, ids=lambda p: p.stem)
def test_every_backend_and_precision_agrees_with_onnxruntime_f32(model: Path, frames) -> None:
    pytest.importorskip("openvino")
    if not model.is_file():
        pytest.fail(f"committed model missing: {model}")
    ref_seg = Segmenter(model, OPTS, intra_op_threads=1)
    ref = [(name, rgb, ref_seg.segment(rgb)) for name, rgb in frames]
    assert sum(i.score >= CONFIDENT for _, _, r in ref for i in r) >= 3, "the reference finds no fruit here"
    failures = []
    for name, make in backends(model).items():
        try:
            backend = make()
        except ModelLoadError as exc:
            if name not in OPTIONAL:
                raise
            log.warning("%s: not on this CPU (%s)", name, exc)
            continue
        seg = Segmenter(backend, OPTS)
        agreement = Agreement()
        for _, rgb, ref_instances in ref:
            agreement.add(ref_instances, seg.segment(rgb), rgb.shape[:2])
        fails = agreement.within(TOLERANCE[name])
        if fails:
            failures.append(f"{model.stem} {name}: " + "; ".join(fails))
    assert not failures, "\n".join(failures)


def _inst(x: int, score: float, size: int = 20) -> Instance:
    return Instance((x, 10, x + size, 10 + size), score, 0, "citrus", x, 10, np.ones((size, size), bool))


def test_the_agreement_check_catches_a_shift_a_score_and_a_missing_fruit() -> None:
    tol = TOLERANCE["openvino int8"]
    same = Agreement()
    same.add([_inst(10, 0.9), _inst(60, 0.8)], [_inst(60, 0.8), _inst(10, 0.9)], (64, 100))  # any order
    assert same.within(tol) == [] and same.matched == 2 and same.mask_iou == 1.0
    shifted = Agreement()
    shifted.add([_inst(10, 0.9)], [_inst(19, 0.9)], (64, 100))  # IoU 0.38: no match
    assert shifted.matched == 0 and any("matched 0/1" in f for f in shifted.within(tol))
    off = Agreement()
    off.add([_inst(10, 0.9), _inst(60, 0.3)], [_inst(13, 0.65)], (64, 100))  # 0.3: below CONFIDENT, not counted
    fails = off.within(tol)
    assert off.confident == 1 and any("scores differ by 0.25" in f for f in fails) and len(fails) == 2  # + mask IoU
