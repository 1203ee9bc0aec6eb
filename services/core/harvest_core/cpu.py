"""The CPU a process runs on: model name and the features that decide the fastest inference path.

OpenVINO bf16 ran 3.2x onnxruntime f32 on a Xeon with AMX; on an AMD EPYC without AVX-512 it ran 1.2x (bf16
falls back to f32 there) and int8 was the fastest (docs/backends.md). So every speed ratio is printed with the
CPU that gave it (``bench_header``, ``python -m harvest_core.cpu``), and perception's ``backend = "auto"`` logs
and reports what it saw (harvest_perception/autoselect.py).

Pure: reads ``/proc/cpuinfo`` text (or any text given), no other probing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

CPUINFO = Path("/proc/cpuinfo")
# feature -> the /proc/cpuinfo flags that give it (any of them)
FEATURES: dict[str, tuple[str, ...]] = {
    "amx": ("amx_bf16", "amx_int8", "amx_tile"),
    "avx512_bf16": ("avx512_bf16",),
    "vnni": ("avx512_vnni", "avx_vnni"),
    "avx512": ("avx512f",),
}
LABELS = {"amx": "AMX", "avx512_bf16": "AVX-512 BF16", "vnni": "VNNI", "avx512": "AVX-512"}


@dataclass(frozen=True)
class CpuInfo:
    model: str = "unknown CPU"
    cores: int = 0
    flags: frozenset[str] = field(default_factory=frozenset)

    @property
    def features(self) -> dict[str, bool]:
        """AMX, AVX-512 BF16, VNNI, AVX-512: whether this CPU has each."""
        return {name: any(f in self.flags for f in names) for name, names in FEATURES.items()}

    def feature_flags(self) -> str:
        """The /proc/cpuinfo flags behind the features, as found (e.g. ``avx512_bf16 avx512_vnni``)."""
        wanted = [f for names in FEATURES.values() for f in names]
        return " ".join(f for f in wanted if f in self.flags) or "-"

    def describe(self) -> str:
        """``AMD EPYC, 2 cores: AMX no, AVX-512 BF16 yes, VNNI yes, AVX-512 yes``."""
        feats = ", ".join(f"{LABELS[k]} {'yes' if v else 'no'}" for k, v in self.features.items())
        return f"{self.model}, {self.cores} cores: {feats}"

    def tag(self) -> str:
        """A short label to print beside a ratio: ``AMD EPYC [bf16 vnni]`` (``[-]``: none of them)."""
        short = {"amx": "amx", "avx512_bf16": "bf16", "vnni": "vnni", "avx512": "avx512"}
        have = [short[k] for k, v in self.features.items() if v]
        return f"{self.model} [{' '.join(have) or '-'}]"


def parse_cpuinfo(text: str, cores: int | None = None) -> CpuInfo:
    """The first processor's model name and flags in ``/proc/cpuinfo`` text (ARM's ``Features`` too)."""
    model, flags = "", frozenset[str]()
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key = key.strip().lower()
        if key in ("model name", "hardware", "cpu model") and not model:
            model = value.strip()
        elif key in ("flags", "features") and not flags:
            flags = frozenset(value.split())
    return CpuInfo(model or "unknown CPU", cores if cores is not None else (os.cpu_count() or 0), flags)


def read_cpu(path: Path = CPUINFO) -> CpuInfo:
    """This machine's CPU (``unknown CPU``, no flags, where /proc/cpuinfo cannot be read)."""
    try:
        return parse_cpuinfo(path.read_text())
    except OSError:
        return CpuInfo(cores=os.cpu_count() or 0)


def bench_header(cpu: CpuInfo | None = None) -> str:
    """The line every benchmark prints before its ratios: the CPU, its features and the load at the time."""
    cpu = cpu or read_cpu()
    load = "/".join(f"{v:.1f}" for v in os.getloadavg())
    return f"cpu: {cpu.describe()} (flags {cpu.feature_flags()}); load average {load}"


if __name__ == "__main__":
    print(bench_header())
