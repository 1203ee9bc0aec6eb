"""``backend = "auto"``: measure the backends and precisions this machine has, at start, and keep the fastest
whose accuracy is within the documented bound of the f32 model.

Why: OpenVINO bf16 ran 3.2x onnxruntime f32 on a Xeon with AMX, 1.2x on an AMD EPYC without AVX-512 (bf16 falls
back to f32 there), where OpenVINO int8 was the fastest at 1.34x (docs/backends.md). A shared edge box needs the
fastest path its own CPU (or GPU) has, and nobody should have to know that by hand.

How, in at most ``budget_s`` (5 s):

1. The candidates (:func:`candidates`): onnxruntime f32 (the reference, always measured first) and int8 (the
   ``NAME.int8.onnx`` beside the model, where there is one), OpenVINO f32 / bf16 / int8 where OpenVINO is
   installed, onnxruntime on CUDA / TensorRT where those providers are present, in the order most likely to
   win on this CPU (bf16 first with AMX or AVX-512 BF16; int8 first with VNNI).
2. Each is loaded, run once on the model's own input (its input shape and dtype, a fixed-seed image) to get
   its outputs, then timed for a share of the budget left (:func:`measure`). The budget is checked before each
   candidate: one not reached is reported "not measured" and not chosen.
3. Accuracy (:func:`accuracy_ok`): an f32 path (another runtime or device) must give the reference's outputs
   to within ``F32_REL_TOL`` of their largest value (measured: 0.0004 on values up to ~560). bf16 / f16 / int8
   change the outputs by design, so their bound is the committed accuracy table in docs/backends.md
   (``DOCUMENTED_MAP50_DELTA``: the worst test mask mAP@50 difference to onnxruntime f32 over the committed
   models) against ``MAX_MAP50_LOSS`` (1 point); a precision with no row there is never chosen. Every output
   must be finite.
4. The fastest eligible by median ms is chosen (:func:`choose`); another path must beat the reference by
   ``MIN_GAIN`` to replace it, so that noise on a loaded machine does not swap runtimes for nothing.

Pure: the loader and the clock are arguments; :func:`select_model` wires in the real runtimes.
"""

from __future__ import annotations

import logging
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from harvest_core.cpu import CpuInfo, read_cpu

log = logging.getLogger(__name__)

BUDGET_S = 5.0
MAX_MAP50_LOSS = 0.01  # 1 point of mask mAP@50 (docs/backends.md: every precision is within it)
F32_REL_TOL = 1e-3  # an f32 path: largest |output difference| over the largest |output| of the reference
MIN_GAIN = 1.1  # another path replaces the reference only when at least this much faster
MIN_RUNS, MAX_RUNS = 2, 10  # timed runs per candidate (after the one whose outputs are compared)
# Worst Δ test mask mAP@50 to onnxruntime f32 over the committed models (yolo11n, gda-yolo11n v1 and v2), from
# docs/backends.md "Accuracy per backend and precision"; tests/perception/test_autoselect.py reads those tables
# and checks that this is their worst row.
DOCUMENTED_MAP50_DELTA: dict[tuple[str, str], float] = {
    ("openvino", "f32"): 0.0,
    ("openvino", "bf16"): -0.001,
    ("openvino", "f16"): -0.001,
    ("onnxruntime", "int8"): -0.007,
    ("openvino", "int8"): -0.006,
}


@dataclass(frozen=True)
class Candidate:
    runtime: str  # onnxruntime | openvino
    precision: str  # f32 | bf16 | f16 | int8
    device: str = "cpu"  # onnxruntime: cpu | cuda | tensorrt; openvino: CPU | GPU | NPU

    @property
    def name(self) -> str:
        return f"{self.runtime} {self.device} {self.precision}"


REFERENCE = Candidate("onnxruntime", "f32", "cpu")


class _Runs(Protocol):
    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class Measurement:
    candidate: Candidate
    ms: list[float] = field(default_factory=list)
    max_diff: float | None = None  # largest |output - reference output|
    scale: float = 0.0  # largest |detection output| (of the reference: what F32_REL_TOL is relative to)
    setup_s: float = 0.0  # load and first run
    finite: bool = True
    error: str = ""  # why it could not be loaded or run, or "not measured: ..."
    model: Any = field(default=None, repr=False)

    @property
    def median_ms(self) -> float | None:
        return statistics.median(self.ms) if self.ms else None


@dataclass
class Choice:
    winner: Measurement
    measurements: list[Measurement]
    reasons: dict[str, str]  # candidate name -> why it was not chosen ("" for the winner)
    cpu: CpuInfo
    elapsed_s: float = 0.0

    def summary(self) -> str:
        """One line per candidate for the log and health: ``openvino CPU bf16 12.0 ms (chosen); ...``."""
        parts = []
        for m in self.measurements:
            ms = f"{m.median_ms:.1f} ms" if m.median_ms is not None else "-"
            why = self.reasons.get(m.candidate.name, "")
            parts.append(f"{m.candidate.name} {ms}" + (f" ({why})" if why else " (chosen)"))
        return "; ".join(parts)

    def info(self) -> dict[str, str]:
        """Health info entries: the choice, every candidate's timing, the CPU and its features."""
        feats = self.cpu.features
        return {
            "backend": self.winner.candidate.name,
            "backend_auto": self.summary(),
            "backend_auto_s": f"{self.elapsed_s:.2f}",
            "cpu": self.cpu.model,
            "cpu_features": ", ".join(f"{k}={'yes' if v else 'no'}" for k, v in feats.items()),
        }


def candidates(
    cpu: CpuInfo, has_int8: bool, has_openvino: bool, ort_providers: list[str] | tuple[str, ...] = ()
) -> list[Candidate]:
    """The paths this machine can run, the reference first, then the likeliest winner on this CPU first."""
    out = [REFERENCE]
    if "CUDAExecutionProvider" in ort_providers:
        out.append(Candidate("onnxruntime", "f32", "cuda"))
    feats = cpu.features
    ov = {q: Candidate("openvino", q, "CPU") for q in ("bf16", "int8", "f32")} if has_openvino else {}
    if not has_int8:
        ov.pop("int8", None)
    ort_int8 = Candidate("onnxruntime", "int8", "cpu") if has_int8 else None
    if feats["amx"] or feats["avx512_bf16"]:
        order = [ov.get("bf16"), ov.get("int8"), ort_int8, ov.get("f32")]
    elif feats["vnni"]:  # bf16 runs as f32 there; int8 has its dot-product instructions
        order = [ov.get("int8"), ort_int8, ov.get("f32"), ov.get("bf16")]
    else:  # onnxruntime's int8 saturates without VNNI (docs/backends.md); bf16 runs as f32
        order = [ov.get("int8"), ov.get("f32"), ort_int8, ov.get("bf16")]
    cpu_paths = [c for c in order if c is not None]
    out += cpu_paths
    if "TensorrtExecutionProvider" in ort_providers:  # last: building an engine can take longer than the budget
        out.append(Candidate("onnxruntime", "f32", "tensorrt"))
    return out


def measure(
    cands: list[Candidate],
    load: Callable[[Candidate], _Runs],
    x: np.ndarray,
    budget_s: float = BUDGET_S,
    clock: Callable[[], float] = time.perf_counter,
    start: float | None = None,
) -> list[Measurement]:
    """Load, compare and time each candidate in order within ``budget_s`` from ``start`` (default: now), the
    reference whatever the budget. A candidate starts only when the budget left covers the longest load and
    first run seen so far (a load cannot be cut short), so the whole stays within the budget."""
    start = clock() if start is None else start
    out: list[Measurement] = []
    ref: tuple[np.ndarray, np.ndarray] | None = None
    longest_setup = longest_run = 0.0  # seconds
    for i, cand in enumerate(cands):
        m = Measurement(cand)
        out.append(m)
        left = budget_s - (clock() - start)
        if i > 0 and left <= longest_setup + MIN_RUNS * longest_run:
            m.error = f"not measured: the {budget_s:g} s budget was spent"
            continue
        t_load = clock()
        try:
            model = load(cand)
            det, proto = (np.array(a, np.float32, copy=True) for a in model.run(x))
        except Exception as exc:  # a path this machine cannot run: reported, never chosen
            m.error = f"{type(exc).__name__}: {exc}"[:200]
            continue
        m.setup_s = clock() - t_load
        longest_setup = max(longest_setup, m.setup_s)
        m.model = model
        m.scale = float(np.max(np.abs(det))) if det.size else 0.0
        m.finite = bool(np.isfinite(det).all() and np.isfinite(proto).all())
        if ref is None:
            ref = (det, proto)
            m.max_diff = 0.0
        elif det.shape == ref[0].shape and proto.shape == ref[1].shape:
            m.max_diff = float(max(np.max(np.abs(det - ref[0])), np.max(np.abs(proto - ref[1]))))
        else:
            m.error = f"output shapes {det.shape} / {proto.shape} differ from the reference's"
            continue
        # this candidate's share of what is left (after the later ones' loads); MIN_RUNS to MAX_RUNS runs
        later = len(cands) - i - 1
        share = max(budget_s - (clock() - start) - later * longest_setup, 0.0) / (later + 1)
        t_end = clock() + share
        while len(m.ms) < MAX_RUNS and (len(m.ms) < MIN_RUNS or clock() < t_end):
            t0 = clock()
            model.run(x)
            m.ms.append((clock() - t0) * 1e3)
        longest_run = max(longest_run, max(m.ms) / 1e3)
    return out


def accuracy_ok(m: Measurement, ref_scale: float) -> tuple[bool, str]:
    """Whether ``m``'s path is within the documented accuracy bound of the f32 model (and why not)."""
    cand = m.candidate
    if not m.finite:
        return False, "non-finite outputs"
    if cand == REFERENCE:
        return True, ""
    if cand.precision == "f32":
        tol = F32_REL_TOL * max(ref_scale, 1e-6)
        if m.max_diff is None or m.max_diff > tol:
            return False, f"f32 outputs differ by {m.max_diff:.3g} > {tol:.3g}"
        return True, ""
    delta = DOCUMENTED_MAP50_DELTA.get((cand.runtime, cand.precision))
    if delta is None:
        return False, "no documented accuracy for this precision (docs/backends.md)"
    if -delta > MAX_MAP50_LOSS:
        return False, f"documented mAP@50 loss {-delta:.3f} > {MAX_MAP50_LOSS}"
    return True, ""


def choose(measurements: list[Measurement], ref_scale: float, cpu: CpuInfo | None = None) -> Choice:
    """The fastest measured path within the accuracy bound; the reference unless another beats it by MIN_GAIN."""
    reasons: dict[str, str] = {}
    eligible: list[Measurement] = []
    for m in measurements:
        if m.error:
            reasons[m.candidate.name] = m.error
        elif not m.ms:
            reasons[m.candidate.name] = "not timed"
        else:
            ok, why = accuracy_ok(m, ref_scale)
            if ok:
                eligible.append(m)
            else:
                reasons[m.candidate.name] = why
    if not eligible:
        raise ValueError("no backend could run the model: " + "; ".join(f"{k}: {v}" for k, v in reasons.items()))
    ref = next((m for m in eligible if m.candidate == REFERENCE), None)
    best = min(eligible, key=lambda m: m.median_ms or float("inf"))
    if ref is not None and best is not ref and (ref.median_ms or 0) < MIN_GAIN * (best.median_ms or 0):
        best = ref  # not enough faster to be worth another runtime
    for m in eligible:
        if m is not best:
            reasons[m.candidate.name] = "slower" if (m.median_ms or 0) >= (best.median_ms or 0) else "gain too small"
    reasons[best.candidate.name] = ""
    return Choice(best, measurements, reasons, cpu or CpuInfo())


def model_input(input_hw: tuple[int, int], dtype: Any = np.float32) -> np.ndarray:
    """The model's own input: ``[1, 3, H, W]`` of its dtype, a fixed-seed image in 0..1."""
    return np.random.default_rng(0).random((1, 3, *input_hw), dtype=np.float32).astype(dtype)


def select_model(
    path: Path, threads: int = 0, budget_s: float = BUDGET_S, openvino_device: str = "CPU"
) -> tuple[Any, Choice]:
    """Measure this machine's paths for the model at ``path`` and return (the chosen loaded model, the choice)."""
    import importlib.util

    import onnxruntime as ort

    from .model import OpenVINOModel, SegmentationModel, int8_path

    t0 = time.perf_counter()
    cpu = read_cpu()
    has_int8 = int8_path(path).is_file() and int8_path(path) != path
    has_ov = importlib.util.find_spec("openvino") is not None
    cands = candidates(cpu, has_int8, has_ov, ort.get_available_providers())
    cands = [Candidate(c.runtime, c.precision, openvino_device) if c.runtime == "openvino" else c for c in cands]

    def load(c: Candidate):
        if c.runtime == "openvino":
            return OpenVINOModel(path, c.device, c.precision, threads)
        file = int8_path(path) if c.precision == "int8" else path
        providers = ["cpu"] if c.device == "cpu" else [c.device]
        model = SegmentationModel(file, providers=providers, intra_op_threads=threads)
        if c.device != "cpu" and model.active_providers[0] == "CPUExecutionProvider":
            raise RuntimeError(f"onnxruntime fell back to the CPU for {c.device}")
        return model

    first = SegmentationModel(path, intra_op_threads=threads)  # the reference, also for the input's shape
    x = model_input(first.info.input_hw, first.info.input_dtype)
    loaded = {REFERENCE: first}
    measurements = measure(cands, lambda c: loaded.pop(c, None) or load(c), x, budget_s, start=t0)
    choice = choose(measurements, measurements[0].scale, cpu)
    choice.elapsed_s = time.perf_counter() - t0
    for m in measurements:
        if m is not choice.winner:
            m.model = None  # the others' sessions are freed
    log.info("backend auto: %s chosen in %.1f s; %s", choice.winner.candidate.name, choice.elapsed_s, choice.summary())
    log.info("cpu: %s (flags %s)", cpu.describe(), cpu.feature_flags())
    return choice.winner.model, choice
