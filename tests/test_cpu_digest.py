"""The same short training gives the recorded bits on this CPU (docs/reproducibility.md, "Across CPUs").

With the study's CPU pins (``common.cpu_pins.CPU_PINS``) every x86-64 CPU with AVX2 and FMA should compute the
digests recorded in tests/snapshots/cpu_digests.json. Where one differs, this CPU makes other floating-point sums:
the study still runs and its numbers are as valid, but they will not equal the README's bit for bit; each seed
moves by about the seed-to-seed spread.
"""

import json
from pathlib import Path

from gaitlib.experiments.cpu_dependence import DIGESTS, cpu_description, run_variant

SNAPSHOT = Path(__file__).parent / "snapshots" / "cpu_digests.json"
MEANING = {
    "fast_weights": "XLA's compiled epochs (the fast training path)",
    "plain_weights": "TensorFlow's and oneDNN's kernels (Keras' plain fit)",
    "numpy_blas64": "OpenBLAS's float64 kernels (the basis model's fit, the controller in float64)",
    "numpy_blas32": "OpenBLAS's float32 kernels (the controller's matrix products)",
    "numpy_ufunc": "NumPy's own SIMD loops (sums and exp: preprocessing's means and SEs)",
}


def test_a_short_training_gives_the_recorded_bits_on_this_cpu(child_processes, request):
    found = run_variant({})  # this environment: the tests run with the study's CPU pins (tests/conftest.py)
    assert not any(value.startswith("error") for value in found.values()), found
    if request.config.getoption("--update-snapshots"):
        SNAPSHOT.write_text(json.dumps({"cpu": cpu_description(), "digests": found}, indent=1) + "\n")
    recorded = json.loads(SNAPSHOT.read_text())
    moved = [key for key in DIGESTS if found[key] != recorded["digests"][key]]
    assert not moved, (
        f"This CPU ({cpu_description()}) computes other bits than the one the digests were recorded on "
        f"({recorded['cpu']}), with the study's CPU pins in place: {'; '.join(MEANING[key] for key in moved)}. "
        "The study runs and its numbers are as valid here, but they will not equal the README's bit for bit: "
        "each seed's training takes another path, and E moves by about the seed-to-seed spread "
        "(docs/reproducibility.md, 'Across CPUs'). "
        "If this machine is to be the reference, record it: pytest tests/test_cpu_digest.py --update-snapshots")
