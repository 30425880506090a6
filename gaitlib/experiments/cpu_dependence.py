"""Which parts of a training depend on the CPU, found by running the same short computations under environments
that make the libraries choose other kernels (docs/reproducibility.md, "Across CPUs").

Each variant runs in a fresh process (the libraries read these settings when they load or first run):

- a short GRU training on the fast path (XLA-compiled epochs) and on Keras' plain ``fit`` (TensorFlow's
  kernels, oneDNN's where ``TF_ENABLE_ONEDNN_OPTS`` is on), the sha256 of the trained weights;
- NumPy: a float64 matrix product through OpenBLAS (the basis model's least squares, the controller's
  forward pass) and a float32 one, and a ufunc reduction (NumPy's own SIMD loops: preprocessing's means), the
  sha256 of their results.

    python -m gaitlib.experiments.cpu_dependence        # one row per variant: which digests moved
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

from gaitlib.common.cpu_pins import CPU_PINS, PINS_VARIABLE, with_cpu_pins
from gaitlib.common.doc_blocks import write_between
from gaitlib.common.machine import cpu_description

# name: the environment it adds (XLA_FLAGS merged with any already there)
VARIANTS: dict[str, dict[str, str]] = {
    "default": {},
    "pinned (the study's CPU_PINS)": dict(CPU_PINS),
    "TF_ENABLE_ONEDNN_OPTS=0": {"TF_ENABLE_ONEDNN_OPTS": "0"},
    "ONEDNN_MAX_CPU_ISA=AVX2": {"ONEDNN_MAX_CPU_ISA": "AVX2"},
    "ONEDNN_MAX_CPU_ISA=SSE41": {"ONEDNN_MAX_CPU_ISA": "SSE41"},
    "XLA --xla_cpu_max_isa=AVX2": {"XLA_FLAGS": "--xla_cpu_max_isa=AVX2"},
    "XLA --xla_cpu_max_isa=AVX (no FMA)": {"XLA_FLAGS": "--xla_cpu_max_isa=AVX"},
    "XLA --xla_cpu_max_isa=SSE4_2": {"XLA_FLAGS": "--xla_cpu_max_isa=SSE4_2"},
    "OPENBLAS_CORETYPE=Haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "OPENBLAS_CORETYPE=Sandybridge": {"OPENBLAS_CORETYPE": "Sandybridge"},
    "NPY_DISABLE_CPU_FEATURES=X86_V4 AVX512_ICL AVX512_SPR": {
        "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"},
    "NPY_DISABLE_CPU_FEATURES=X86_V3 (no AVX2 loops)": {"NPY_DISABLE_CPU_FEATURES": "X86_V3"},
}
DIGESTS = ("fast_weights", "plain_weights", "numpy_blas64", "numpy_blas32", "numpy_ufunc")


def _sha(arrays) -> str:
    import numpy as np

    digest = hashlib.sha256()
    for array in arrays:
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()[:16]


def short_training_digests(epochs: int = 8) -> dict[str, str]:
    """The digests of this process (call it in a fresh one): a GRU trained on both paths, and NumPy's kernels."""
    from gaitlib.models.training import configure_threads

    configure_threads(1)
    import numpy as np

    from gaitlib.models import build_model
    from gaitlib.models.losses import pack_targets
    from gaitlib.models.training import fit, set_seed

    rng = np.random.default_rng(7)
    x = rng.random((600, 3)).astype("float32")
    y = np.stack([np.sin(6 * x[:, 0] + x[:, 1]), np.cos(4 * x[:, 0]) * x[:, 2], x[:, 0] * x[:, 1]], axis=1) * 20
    y, se = y.astype("float32"), np.ones((600, 3), "float32")
    found = {}
    for path in ("fast", "plain"):
        set_seed(3)
        model = build_model("gru", [16, 16], n_inputs=3)
        fit(model, x, pack_targets(y, se), fast=path == "fast", loss="proposed", learning_rate=0.01, batch_size=64,
            epochs=epochs, verbose=False, seed=3)
        found[f"{path}_weights"] = _sha(model.get_weights())
    a, b = rng.random((257, 131)), rng.random((131, 97))
    found["numpy_blas64"] = _sha([a @ b, np.linalg.lstsq(a, rng.random(257), rcond=None)[0]])
    found["numpy_blas32"] = _sha([a.astype("float32") @ b.astype("float32")])
    values = rng.random(100_003).astype("float32")
    found["numpy_ufunc"] = _sha([np.sum(values), np.exp(values), np.sqrt(values).mean(dtype="float32")])
    return found


def run_variant(extra: dict[str, str]) -> dict[str, str]:
    """``short_training_digests`` in a fresh process with ``extra`` added to this environment."""
    env = {k: v for k, v in os.environ.items() if k not in (*CPU_PINS, "TF_ENABLE_ONEDNN_OPTS",
                                                            "NPY_DISABLE_CPU_FEATURES")}
    env = with_cpu_pins({**env, PINS_VARIABLE: "off"}, extra)  # only this variant's settings
    env.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    code = "import json; from gaitlib.experiments.cpu_dependence import short_training_digests as d; " \
           "print('DIGESTS ' + json.dumps(d()))"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900)
    lines = [line for line in done.stdout.splitlines() if line.startswith("DIGESTS ")]
    if done.returncode or not lines:
        return {key: f"error ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}" for key in DIGESTS}
    return json.loads(lines[-1].removeprefix("DIGESTS "))


def dependence_table() -> list[dict[str, str]]:
    """One row per variant: each digest, 'same' where it equals the default's."""
    rows, default = [], None
    for name, extra in VARIANTS.items():
        found = run_variant(extra)
        default = default or found
        rows.append({"variant": name, **{k: ("same" if found[k] == default[k] else found[k]) if name != "default"
                                         else found[k] for k in DIGESTS}})
        print(json.dumps(rows[-1]), flush=True)
    return rows


BEGIN, END = "<!-- cpu:begin -->", "<!-- cpu:end -->"


def write_docs(markdown: str, page: Path) -> None:
    """The table between the cpu markers of docs/reproducibility.md."""
    note = (f"\n_Written by `python -m gaitlib.experiments.cpu_dependence --write-docs` on {cpu_description()}; "
            "each cell: the digest's first 16 hex digits, or `same` where it equals the default's._\n\n")
    write_between(page, BEGIN, END, note + markdown + "\n")


def main(argv: list[str] | None = None) -> None:
    import argparse

    import pandas as pd

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write-docs", action="store_true", help="also the table in docs/reproducibility.md")
    args = parser.parse_args(argv)
    markdown = pd.DataFrame(dependence_table()).to_markdown(index=False)
    print(markdown)
    if args.write_docs:
        write_docs(markdown, Path(__file__).resolve().parents[2] / "docs" / "reproducibility.md")


if __name__ == "__main__":
    main()
