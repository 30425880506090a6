"""A digest of one seed trained as the study trains it, and of NumPy's kernels, for comparing CPUs
(docs/reproducibility.md, "Across CPUs").

One quick-profile GRU seed (seed 1, Case 1, the proposed loss) on the synthetic stand-in's targets, through the
study's own ``train_run``: the profile's recipe, layer sizes and batch, capped at ``DIGEST_EPOCHS`` epochs, past the
warm-up and the hold, into the plateau cuts. It runs in a fresh process whose environment is built by
``training_env.job_environment``, the function that builds every batch job's, so it is pinned exactly as a job is.
Every ``WATCH_EVERY`` epochs it records E on the test tasks (the seed pool's analysis hook: it changes no number),
so that the seed can be held against the pool's curve of the same seed, recorded on the README's machine.

    python -m gaitlib.experiments.training_digest                # this CPU's digests, against the snapshot
    python -m gaitlib.experiments.training_digest --write SNAPSHOT   # record them (compare in another run)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from gaitlib.common.machine import cpu_description

REPO = Path(__file__).resolve().parents[2]
SNAPSHOT = REPO / "tests" / "snapshots" / "training_digest.json"
DOCS = REPO / "docs"
MODEL, SEED, CASE, PROFILE = "gru", 1, 1, "quick"
DIGEST_EPOCHS = 50
# Each digest, and the kernels that decide it.
KERNELS = {
    "history": "the training's losses per epoch: XLA's compiled epochs (the fast path) and oneDNN's kernels",
    "weights": "the trained weights: XLA's compiled epochs (the fast path) and oneDNN's kernels",
    "errors": "the seed's E per task: the controller's forward pass (TensorFlow's predict, OpenBLAS)",
    "numpy_float64_ufuncs": "NumPy's float64 loops (exp, log, power, sin, tanh: preprocessing, the stand-in)",
    "numpy_float32_ufuncs": "NumPy's float32 loops (sum, exp, sqrt)",
    "numpy_blas64": "OpenBLAS's float64 kernels (the basis model's fit, the controller in float64)",
    "numpy_blas32": "OpenBLAS's float32 kernels (the controller's matrix products)",
}


def _sha(*chunks: bytes) -> str:
    digest = hashlib.sha256()
    for chunk in chunks:
        digest.update(chunk)
    return digest.hexdigest()[:16]


def numpy_digests() -> dict[str, str]:
    """NumPy's SIMD loops in float64 and float32, and OpenBLAS in both precisions, on fixed inputs."""
    import numpy as np

    rng = np.random.default_rng(7)
    x = rng.uniform(0.1, 4.0, 100_003)
    found = {"numpy_float64_ufuncs": _sha(*(np.ascontiguousarray(v).tobytes() for v in (
        np.exp(x), np.log(x), np.power(x, 1.7), np.sin(x), np.tanh(x))))}
    x32 = x.astype("float32")
    found["numpy_float32_ufuncs"] = _sha(*(np.ascontiguousarray(v).tobytes() for v in (
        np.sum(x32), np.exp(x32), np.sqrt(x32).mean(dtype="float32"))))
    a, b = rng.random((257, 131)), rng.random((131, 97))
    found["numpy_blas64"] = _sha((a @ b).tobytes(), np.linalg.lstsq(a, rng.random(257), rcond=None)[0].tobytes())
    found["numpy_blas32"] = _sha((a.astype("float32") @ b.astype("float32")).tobytes())
    return found


def training_digests(workdir: Path, epochs: int = DIGEST_EPOCHS) -> dict:
    """In this process (start it with the batch's job environment): the seed's digests, its E and its curve."""
    from gaitlib.common.config import load_study
    from gaitlib.models.training import configure_threads

    configure_threads(load_study().training_threads)
    import numpy as np

    from gaitlib.evaluation.e_statistic import seed_errors
    from gaitlib.experiments.seed_pool import TestE
    from gaitlib.models.training import watching
    from gaitlib.study.preprocessing import preprocess
    from gaitlib.study.training import train_run

    preprocess(output_dir=workdir)
    watch = TestE(workdir)
    with watching(watch):
        run = train_run(output_dir=workdir, case=CASE, model=MODEL, loss="proposed", profile=PROFILE,
                        seeds=[SEED], overrides={"epochs": epochs}, resume=False)
    trained = run.seeds[0]
    weights = np.load(trained.folder / "controller.npz")
    found = {"history": _sha((trained.folder / "history.csv").read_bytes()),
             "weights": _sha(*(np.ascontiguousarray(weights[k]).tobytes() for k in sorted(weights.files))),
             "errors": _sha((trained.folder / "errors.csv").read_bytes()), **numpy_digests()}
    errors = trained.errors.assign(case=CASE, model=MODEL, loss="proposed", kind="model", seed=SEED)
    return {"digests": found, "E": float(seed_errors(errors)["E"].iloc[0]),
            "curve": [[int(epoch), round(float(E), 6)] for epoch, E in watch.curve]}


def digest_environment(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment the digest's process gets: the batch's job environment, from the same function."""
    from gaitlib.common.config import load_study
    from gaitlib.common.training_env import job_environment

    return job_environment(dict(os.environ if env is None else env), load_study().training_threads)


def run_digest(env: dict[str, str] | None = None, epochs: int = DIGEST_EPOCHS, timeout_s: int = 900) -> dict:
    """``training_digests`` in a fresh process with ``digest_environment(env)``, in a temporary folder."""
    with tempfile.TemporaryDirectory(prefix="gaitlib-digest-") as workdir:
        code = ("import json, sys; from pathlib import Path; "
                "from gaitlib.experiments.training_digest import training_digests as d; "
                f"print('DIGEST ' + json.dumps(d(Path(sys.argv[1]), {int(epochs)})))")
        done = subprocess.run([sys.executable, "-c", code, workdir], env=digest_environment(env), cwd=REPO,
                              capture_output=True, text=True, timeout=timeout_s)
    lines = [line for line in done.stdout.splitlines() if line.startswith("DIGEST ")]
    if done.returncode or not lines:
        raise RuntimeError(f"the digest's training failed (exit {done.returncode}): "
                           f"{(done.stderr.strip().splitlines() or ['no output'])[-1]}")
    return json.loads(lines[-1].removeprefix("DIGEST "))


def differing(found: dict, recorded: dict) -> list[str]:
    """The digests of ``found`` that differ from ``recorded``'s."""
    return [key for key in KERNELS if found["digests"].get(key) != recorded["digests"].get(key)]


def pool_reading(found: dict, docs: Path = DOCS) -> list[str]:
    """The seed's E against epochs beside the seed pool's same seed (recorded with the pool), and how far it moved
    against the pool's seed SD at that epoch; empty when the pool lacks the seed or used another profile."""
    import pandas as pd

    record_file, curves_file = docs / "seed_pool.json", docs / "seed_pool_epochs.csv"
    if not (record_file.is_file() and curves_file.is_file()):
        return []
    record = json.loads(record_file.read_text())
    if record.get("profile") != PROFILE or record.get("case") != CASE:
        return [f"(the seed pool in {docs} was made with profile {record.get('profile')}, not {PROFILE})"]
    curves = pd.read_csv(curves_file)
    seeds = pd.read_csv(docs / "seed_pool.csv")
    failed = set(seeds.loc[(seeds["model"] == MODEL) & seeds["failed"].astype(bool), "seed"])
    mine = curves[(curves["model"] == MODEL) & ~curves["seed"].isin(failed)]  # the SD of the seeds that trained
    lines = []
    for epoch, E in found["curve"]:
        pool = mine.loc[mine["epoch"] == epoch]
        theirs = pool.loc[pool["seed"] == SEED, "E"]
        if theirs.empty or len(pool) < 3:
            continue
        sd = float(pool["E"].std(ddof=1))
        lines.append(f"epoch {epoch}: E {E:.3f} here, {float(theirs.iloc[0]):.3f} in the pool "
                     f"(moved {E - float(theirs.iloc[0]):+.3f}, {abs(E - float(theirs.iloc[0])) / sd:.2f} x the "
                     f"pool's seed SD {sd:.3f} at that epoch, over its {len(pool)} seeds that trained)")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default=str(SNAPSHOT), help="the snapshot to compare with")
    parser.add_argument("--write", metavar="SNAPSHOT", help="record this CPU's digests there instead of comparing")
    args = parser.parse_args(argv)
    found = run_digest()
    print(f"this CPU: {cpu_description()}; {MODEL} seed {SEED}, {DIGEST_EPOCHS} epochs: E {found['E']:.4f}")
    if args.write:
        Path(args.write).write_text(json.dumps({"cpu": cpu_description(), "epochs": DIGEST_EPOCHS, **found},
                                               indent=1) + "\n")
        print(f"written: {args.write} (compare it in another run)")
        return 0
    recorded = json.loads(Path(args.against).read_text())
    moved = differing(found, recorded)
    print(f"recorded on: {recorded['cpu']}; E there {recorded['E']:.4f}")
    for key in KERNELS:
        print(f"  {key:22s} {'differs' if key in moved else 'same':8s} {KERNELS[key]}")
    for line in pool_reading(found):
        print("  " + line)
    return 1 if moved else 0


if __name__ == "__main__":
    sys.exit(main())
