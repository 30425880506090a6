"""A seed trained as the study trains it gives the recorded bits on the CPU that recorded them
(docs/reproducibility.md, "Across CPUs").

The digest's seed (``gaitlib.experiments.training_digest``: a quick-profile GRU seed on the stand-in's Case 1
targets, 50 epochs, in a process built by the batch's own ``job_environment``) is compared with
tests/snapshots/training_digest.json. On the CPU kind that wrote it (the same model name and instruction sets) a
differing digest fails: the code, the libraries or the pins changed the bits. On another CPU kind the pins do not
make a whole training compute the same bits (measured: docs/reproducibility.md), so the test says which kernels
differ and skips: the study runs and its numbers are as valid there, but they are not the README's bit for bit.
"""

import json

import pytest

from gaitlib.common.cpu_pins import CPU_PINS
from gaitlib.experiments import training_digest as td


@pytest.fixture(scope="module")
def found(child_processes) -> dict:
    return td.run_digest()


def test_the_digest_runs_pinned_as_a_batch_job(monkeypatch):
    """The digest's process gets what a batch job gets (``Runner._environment``), the pins among it."""
    from gaitlib.common.config import load_study
    from gaitlib.study.runner import Runner

    base = {"PATH": "/usr/bin", "HOME": "/tmp", "XLA_FLAGS": "--xla_dump_to=/dev/null", "GAITLIB_XLA_CACHE": "off"}
    monkeypatch.setattr("os.environ", dict(base))
    runner = Runner.__new__(Runner)  # its environment only: no output folder is made
    runner.study, runner.client, runner.lock_token = load_study(), None, ""
    assert td.digest_environment(base) == runner._environment()
    env = td.digest_environment(base)
    for name, value in CPU_PINS.items():
        assert set(value.split()) <= set(env[name].split()), name
    assert "--xla_dump_to=/dev/null" in env["XLA_FLAGS"].split()


def test_a_seed_trained_as_the_study_trains_gives_the_recorded_bits(found, request):
    if request.config.getoption("--update-snapshots"):
        td.SNAPSHOT.write_text(json.dumps({"cpu": td.cpu_description(), "epochs": td.DIGEST_EPOCHS, **found},
                                          indent=1) + "\n")
        pytest.skip(f"written {td.SNAPSHOT.name}: compare it in a run of its own")
    recorded = json.loads(td.SNAPSHOT.read_text())
    assert recorded["epochs"] == td.DIGEST_EPOCHS
    moved = td.differing(found, recorded)
    kernels = "; ".join(f"{key}: {td.KERNELS[key]}" for key in moved)
    if moved and td.cpu_description() != recorded["cpu"]:
        pytest.skip(f"This CPU ({td.cpu_description()}) is not the kind the digest was recorded on "
                    f"({recorded['cpu']}) and computes other bits: {kernels}. The study runs and its numbers are "
                    "as valid here, but not the README's bit for bit: each seed takes another path, and E moves "
                    "by up to about the seed-to-seed spread; a verdict can move between inconclusive and a "
                    "decided one, as between two sets of seeds (docs/reproducibility.md, 'Across CPUs'; "
                    "python -m gaitlib.experiments.training_digest prints how far)")
    assert not moved, (f"On the CPU kind the digest was recorded on ({recorded['cpu']}) the seed now computes other "
                       f"bits: {kernels}. The code, a library or the pins changed what a training computes: every "
                       "seed retrains to other numbers. If that is meant, record it: pytest tests/test_cpu_digest.py "
                       "--update-snapshots, then run the test again.")
    assert found["E"] == recorded["E"]
