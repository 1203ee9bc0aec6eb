"""``backend = "auto"`` (issue 36): the candidates per CPU, the measurement within its budget, the choice within
the documented accuracy bound; fake models and a fake clock, so the timings are exact.

Before: the backend was fixed by hand (``backend = "onnxruntime"``); nothing measured the machine.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from harvest_core.cpu import CpuInfo, bench_header, parse_cpuinfo
from harvest_perception.autoselect import (
    DOCUMENTED_MAP50_DELTA,
    MAX_MAP50_LOSS,
    REFERENCE,
    Candidate,
    Measurement,
    accuracy_ok,
    candidates,
    choose,
    measure,
)

REPO = Path(__file__).resolve().parents[2]
XEON = CpuInfo("Intel Xeon", 2, frozenset({"avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16", "amx_tile"}))
EPYC_NO_AVX512 = CpuInfo("AMD EPYC 7B12", 2, frozenset({"avx2", "fma"}))
VNNI_ONLY = CpuInfo("AMD EPYC 9B14", 2, frozenset({"avx512f", "avx512_vnni"}))
OV_BF16, OV_INT8, OV_F32 = (Candidate("openvino", q, "CPU") for q in ("bf16", "int8", "f32"))
ORT_INT8 = Candidate("onnxruntime", "int8", "cpu")


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class FakeModel:
    """Runs in ``ms`` of fake time; outputs the reference's plus ``offset``."""

    def __init__(self, clock: FakeClock, ms: float, offset: float = 0.0, nan: bool = False) -> None:
        self.clock, self.ms, self.offset, self.nan = clock, ms, offset, nan

    def run(self, x):
        self.clock.t += self.ms / 1e3
        det = np.full((5, 8), 100.0 + self.offset, np.float32)
        if self.nan:
            det[0, 0] = np.nan
        return det, np.zeros((2, 4, 4), np.float32)


def fake_loader(clock: FakeClock, ms: dict[Candidate, float], load_s: float = 0.2, **kw):
    def load(c: Candidate):
        if c not in ms:
            raise RuntimeError(f"{c.name} is not installed")
        clock.t += load_s
        return FakeModel(clock, ms[c], **kw.get(c.name, {}))

    return load


def run_auto(ms: dict[Candidate, float], budget_s: float = 5.0, load_s: float = 0.2, **kw):
    clock = FakeClock()
    cands = list(ms)
    measurements = measure(cands, fake_loader(clock, ms, load_s, **kw), np.zeros((1, 3, 8, 8)), budget_s, clock)
    return choose(measurements, measurements[0].scale, XEON), clock.t


# ---- the CPU ----------------------------------------------------------------------------------------
def test_cpuinfo_features_are_read_from_the_flags():
    text = (
        "processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Platinum 8481C\nflags\t\t: fpu avx512f avx512_vnni "
        "avx512_bf16 amx_bf16 amx_tile amx_int8\n\nprocessor\t: 1\nmodel name\t: other\nflags\t: fpu\n"
    )
    cpu = parse_cpuinfo(text, cores=2)
    assert cpu.model == "Intel(R) Xeon(R) Platinum 8481C"
    assert cpu.features == {"amx": True, "avx512_bf16": True, "vnni": True, "avx512": True}
    assert "AMX yes" in cpu.describe() and "VNNI yes" in cpu.describe()
    assert parse_cpuinfo("model name: AMD EPYC\nflags: avx2 fma\n", 2).features == {
        "amx": False,
        "avx512_bf16": False,
        "vnni": False,
        "avx512": False,
    }
    assert parse_cpuinfo("", 1).model == "unknown CPU"
    assert bench_header(XEON).startswith("cpu: Intel Xeon, 2 cores: AMX yes")


# ---- the candidates ---------------------------------------------------------------------------------
def test_reference_first_then_bf16_on_a_cpu_with_bf16_units():
    c = candidates(XEON, has_int8=True, has_openvino=True)
    assert c[0] == REFERENCE and c[1] == OV_BF16 and set(c) == {REFERENCE, OV_BF16, OV_INT8, OV_F32, ORT_INT8}


def test_int8_first_where_bf16_would_run_as_f32():
    c = candidates(EPYC_NO_AVX512, has_int8=True, has_openvino=True)
    assert c[1] == OV_INT8 and c.index(OV_BF16) == len(c) - 1
    c = candidates(VNNI_ONLY, has_int8=True, has_openvino=True)
    assert c[1:3] == [OV_INT8, ORT_INT8]


def test_without_openvino_or_an_int8_file_only_onnxruntime_paths():
    assert candidates(XEON, has_int8=False, has_openvino=False) == [REFERENCE]
    assert candidates(XEON, has_int8=True, has_openvino=False) == [REFERENCE, ORT_INT8]


def test_cuda_and_tensorrt_where_present():
    c = candidates(XEON, False, False, ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"])
    assert c == [REFERENCE, Candidate("onnxruntime", "f32", "cuda"), Candidate("onnxruntime", "f32", "tensorrt")]


# ---- measure and choose ----------------------------------------------------------------------------
def test_the_fastest_within_the_bound_is_chosen():
    choice, _ = run_auto({REFERENCE: 40.0, OV_BF16: 12.0, OV_INT8: 20.0, ORT_INT8: 24.0})
    assert choice.winner.candidate == OV_BF16
    assert choice.reasons[OV_INT8.name] == "slower" and choice.winner.median_ms == pytest.approx(12.0)
    info = choice.info()
    assert info["backend"] == "openvino CPU bf16" and "(chosen)" in info["backend_auto"]
    assert info["cpu"] == "Intel Xeon" and "amx=yes" in info["cpu_features"]


def test_amd_epyc_case_int8_wins_when_bf16_is_no_faster():
    # the EPYC: bf16 1.2x, int8 1.34x
    choice, _ = run_auto({REFERENCE: 40.0, OV_INT8: 40.0 / 1.34, ORT_INT8: 38.0, OV_BF16: 40.0 / 1.2})
    assert choice.winner.candidate == OV_INT8


def test_a_small_gain_keeps_the_reference():
    choice, _ = run_auto({REFERENCE: 40.0, OV_F32: 39.0})
    assert choice.winner.candidate == REFERENCE and choice.reasons[OV_F32.name] == "gain too small"


def test_an_f32_path_whose_outputs_differ_is_refused_however_fast():
    choice, _ = run_auto({REFERENCE: 40.0, OV_F32: 10.0}, **{"openvino CPU f32": {"offset": 5.0}})
    assert choice.winner.candidate == REFERENCE and "differ" in choice.reasons[OV_F32.name]
    ok, _ = accuracy_ok(Measurement(OV_F32, [1.0], max_diff=0.0004), ref_scale=560.0)
    assert ok


def test_non_finite_outputs_are_refused():
    choice, _ = run_auto({REFERENCE: 40.0, OV_BF16: 5.0}, **{"openvino CPU bf16": {"nan": True}})
    assert choice.winner.candidate == REFERENCE and choice.reasons[OV_BF16.name] == "non-finite outputs"


def test_a_precision_without_a_documented_accuracy_is_never_chosen():
    fp8 = Candidate("openvino", "fp8", "CPU")
    assert accuracy_ok(Measurement(fp8, [1.0], max_diff=50.0), 560.0) == (
        False,
        "no documented accuracy for this precision (docs/backends.md)",
    )


def test_a_path_that_fails_to_load_is_reported_not_chosen():
    clock = FakeClock()
    ms = {REFERENCE: 40.0}
    m = measure([REFERENCE, OV_BF16], fake_loader(clock, ms), np.zeros(1), 5.0, clock)
    choice = choose(m, m[0].scale)
    assert choice.winner.candidate == REFERENCE and "not installed" in choice.reasons[OV_BF16.name]


def test_the_measurement_stays_within_its_budget_and_reports_what_it_left_out():
    ms = {REFERENCE: 300.0, OV_BF16: 120.0, OV_INT8: 150.0, ORT_INT8: 200.0, OV_F32: 250.0}
    choice, elapsed = run_auto(ms, budget_s=5.0, load_s=1.0)
    assert elapsed <= 5.0
    left_out = [n for n, why in choice.reasons.items() if why.startswith("not measured")]
    assert left_out and choice.winner.candidate == OV_BF16  # the likeliest winner is measured early
    # a generous budget measures everything, each with at least two timed runs
    choice, elapsed = run_auto(ms, budget_s=60.0, load_s=0.1)
    assert all(len(m.ms) >= 2 for m in choice.measurements) and elapsed <= 60.0


def test_the_reference_is_measured_even_past_the_budget():
    choice, _ = run_auto({REFERENCE: 400.0, OV_BF16: 100.0}, budget_s=0.1, load_s=1.0)
    assert choice.winner.candidate == REFERENCE and len(choice.winner.ms) >= 2


# ---- the documented bound ---------------------------------------------------------------------------
def test_the_documented_deltas_are_the_worst_rows_of_the_accuracy_tables_in_docs_backends():
    text = (REPO / "docs/backends.md").read_text()
    section = text.split("## Accuracy per backend and precision", 1)[1].split("\n## ", 1)[0]
    worst: dict[tuple[str, str], float] = {}
    for m in re.finditer(r"^\| [^|]+ \| (onnxruntime|openvino) (f32|bf16|f16|int8)[^|]*\|(.*)$", section, re.M):
        cells = [c.strip() for c in m.group(3).split("|") if c.strip()]
        if len(cells) != 5:  # the subset table has no delta column
            continue
        delta = float(cells[-1])
        key = (m.group(1), m.group(2))
        if key != ("onnxruntime", "f32"):
            worst[key] = min(worst.get(key, 0.0), delta)
    assert worst == DOCUMENTED_MAP50_DELTA
    assert all(-d <= MAX_MAP50_LOSS for d in worst.values())


# ---- the hook in the service ------------------------------------------------------------------------
def test_the_service_measures_and_reports_its_choice_within_the_budget(model_320):
    import time

    from harvest_perception.config import PerceptionConfig
    from harvest_perception.service import build_segmenter

    cfg = PerceptionConfig(model=str(model_320), intra_op_threads=1)
    assert cfg.backend == "auto"  # the default
    t0 = time.perf_counter()
    seg = build_segmenter(cfg)
    took = time.perf_counter() - t0
    info = seg.model.selection_info
    assert set(info) == {"backend", "backend_auto", "backend_auto_s", "cpu", "cpu_features"}
    assert "(chosen)" in info["backend_auto"] and "amx=" in info["cpu_features"]
    assert float(info["backend_auto_s"]) <= 5.0 + 1.0  # the budget, and the runs already started when it ran out
    assert took < 30  # a loaded machine; the measurement itself is bounded above
    rgb = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    seg.segment(rgb)  # the chosen model runs
