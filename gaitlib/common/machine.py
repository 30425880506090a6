"""What CPU this is, as results and digests name it: its model and the instruction sets that decide its kernels."""

from __future__ import annotations

import platform
from pathlib import Path

INSTRUCTION_SETS = ("avx2", "fma", "avx512f", "avx512_bf16", "avx_vnni")


def cpu_lines() -> list[str]:
    """The model-name and flags lines of /proc/cpuinfo (the processor's name elsewhere)."""
    try:
        return [line for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith(("model name", "flags"))][:2]
    except OSError:
        return [platform.processor()]


def cpu_description() -> str:
    """This CPU's model name and which of ``INSTRUCTION_SETS`` it has, e.g. 'AMD EPYC (avx2, fma)'."""
    lines = cpu_lines()
    name = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "this machine")
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
    sets = [s for s in INSTRUCTION_SETS if s in flags]
    return f"{name} ({', '.join(sets) or 'no AVX2'})"
