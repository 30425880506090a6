"""The kernels every process of the study is held to: oneDNN's, XLA's, OpenBLAS' and NumPy's CPU dispatch."""

from __future__ import annotations

# oneDNN (TensorFlow's kernels) and XLA (the compiled epochs) would use AVX-512 where the CPU has it, OpenBLAS
# (NumPy's matrix products: the baselines, the controller) its SkylakeX kernels, and NumPy its own AVX-512 loops
# (its dispatch groups of NumPy 2.4). Each library reads its pin when it loads or first runs: a process must start
# with them. What they hold on a CPU other than the one that wrote the snapshots, and what they do not, is measured
# by ``gaitlib.experiments.cpu_dependence`` (docs/reproducibility.md, "Across CPUs").
CPU_PINS = {"ONEDNN_MAX_CPU_ISA": "AVX2", "XLA_FLAGS": "--xla_cpu_max_isa=AVX2", "OPENBLAS_CORETYPE": "Haswell",
            "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
PINS_VARIABLE = "GAITLIB_CPU_PINS"  # 'off': the libraries choose their kernels by CPU (experiments.cpu_dependence)


def pins_off(env: dict[str, str]) -> bool:
    """Whether ``env`` turns the pins off (``GAITLIB_CPU_PINS=off``)."""
    return env.get(PINS_VARIABLE, "").strip().lower() == "off"


def with_cpu_pins(env: dict[str, str], pins: dict[str, str] | None = None) -> dict[str, str]:
    """``env`` with ``pins`` (the study's CPU_PINS by default, unless ``env`` turns them off); each XLA flag of the
    pins replaces the same flag already in ``env``'s XLA_FLAGS, and the other flags there are kept."""
    if pins is None and pins_off(env):
        return dict(env)
    pins = CPU_PINS if pins is None else pins
    merged = {**env, **{k: v for k, v in pins.items() if k != "XLA_FLAGS"}}
    if "XLA_FLAGS" in pins:
        pinned = pins["XLA_FLAGS"].split()
        names = {flag.split("=", 1)[0] for flag in pinned}
        kept = [flag for flag in env.get("XLA_FLAGS", "").split() if flag.split("=", 1)[0] not in names]
        merged["XLA_FLAGS"] = " ".join([*kept, *pinned])
    return merged
