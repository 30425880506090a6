"""Benchmark: plain ``model.fit`` vs ``fastfit.fit_fast``, Keras vs the NumPy controller.

    python -m gaitlib.bench [--quick] [--models dnn lstm ...] [--output-dir outputs]

In one process, side by side on the same data (synthetic Case 1 training data) and seed, for
each model it measures:

* training: seconds per epoch at batch size 10 of Keras' plain ``model.fit`` and of
  ``fit_fast`` (each after one warm-up epoch that includes tracing / XLA compiling), their
  ratio, and the estimated wall time of the ``paper`` profile both ways (500 epochs per
  training; dnn, lstm, gru, bilstm, bigru with the proposed loss on Cases 1 and 2, plus dnn
  with MAE and MSE on both cases: 14 trainings; Case 2 epochs scaled by its sample count);
* the achieved FLOP/s of the fast path: forward multiply-accumulates per sample counted
  analytically from the layers it computes, training FLOPs = 3 x 2 x MACs, times samples
  per second; ``fast_gflops_keras_equiv`` counts instead every matmul Keras itself runs
  (recurrent kernels and forget gates included). The machine's peak is estimated in the
  same run, at the study's training thread count (``training_threads``, fixed for TensorFlow before it
  starts and for NumPy's BLAS by threadpoolctl), by timing a 2048 x 2048 float32 matmul with TensorFlow
  and NumPy (the larger);
* throughput as the study trains: seconds per epoch of ``fit_fast`` at the study's batch size
  (``params/profiles/quick.yaml``) on the whole Case 1 epoch, its GFLOP/s and its percentage of that peak;
* latency of one query and of one 150-point stride: Keras ``model(x, training=False)`` on a
  tf tensor (in this process) vs the NumPy evaluator of ``gaitlib.deploy.controller`` (median and
  99th percentile), timed in a child process that never imports TensorFlow, as a controller
  runs it, with one BLAS thread (``OPENBLAS_NUM_THREADS=1``, the setting to use in a controller:
  on a loaded machine several BLAS threads wait for each other for milliseconds), and again
  with the default BLAS threads (``numpy_*_blas_threads_*`` columns).

Ensembles (lstm_gru, bilstm_bigru) are never trained: their training columns are the sums of
their members' (seconds, FLOPs) and their paper-profile hours are 0 (counted in the members'
rows). ``--quick`` measures one epoch after the warm-up on a 700-sample subset (per-epoch
figures are scaled to the full 2100-sample Case 1 epoch; the per-step cost does not depend on
the data) and fewer calls; without a preprocessed ``<output-dir>/data`` it builds the training
arrays from the synthetic population-mean curves (``synth.mean_curve``, SE 1.5 deg) instead of
writing a synthetic file (that takes ~10 s), which changes the numbers trained on, not the work.
Writes ``<output-dir>/bench/bench.csv`` and ``bench.md``. Timings on a shared machine are
noisy: the ratios, measured side by side, are the figures to read.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np
import pandas as pd

from .bench_measures import (
    BATCH_SIZE,
    add_controller_latencies,
    bench_keras_latency,
    bench_throughput,
    bench_training,
    explorer_open,
    explorer_redraw,
    peak_gflops,
    synthetic_personal_reference,
)

PAPER_EPOCHS = 500
QUICK_SAMPLES = 300
# the paper profile's trainings per model: (case, loss) pairs
PAPER_TRAININGS = {"dnn": [(c, loss) for c in (1, 2) for loss in ("proposed", "mae", "mse")],
                   **{m: [(1, "proposed"), (2, "proposed")] for m in ("lstm", "gru", "bilstm", "bigru")}}
COLUMNS = ["model", "plain_s_per_epoch", "fast_s_per_epoch", "train_speedup", "paper_profile_hours_plain",
           "paper_profile_hours_fast", "keras_query_us", "keras_query_p99_us", "numpy_query_us",
           "numpy_query_p99_us", "query_speedup", "keras_stride_us", "keras_stride_p99_us", "numpy_stride_us",
           "numpy_stride_p99_us", "stride_speedup", "fast_gflops", "fast_gflops_keras_equiv", "peak_gflops",
           "fast_peak_fraction", "train_flops_per_sample", "keras_train_flops_per_sample", "plain_first_epoch_s",
           "fast_first_epoch_s", "plain_loss", "fast_loss", "n_samples_measured", "epochs_measured",
           "controller_max_abs_diff_deg", "controller_kb", "numpy_query_blas_threads_us",
           "numpy_query_blas_threads_p99_us", "numpy_stride_blas_threads_us", "numpy_stride_blas_threads_p99_us",
           "ekf_step_hip_us", "ekf_step_hip_p99_us", "ekf_step_all_us", "ekf_step_all_p99_us"]


def _data(output_dir: Path, quick: bool, study):
    """Case 1 training inputs (N, 3) and packed targets (N, 6), and where they came from."""
    from gaitlib.common.config import load_case
    from gaitlib.data.preprocess import Targets, compute_targets, training_arrays
    from gaitlib.models.losses import pack_targets

    tasks = load_case(1, study)
    try:
        from gaitlib.data.preprocess import load_targets

        targets, source = load_targets(output_dir, study), f"{output_dir}/data/targets.csv (synthetic)"
        from gaitlib.common.runs import study_for

        if not targets.synthetic or study_for(output_dir, study).tasks != study.tasks:
            raise FileNotFoundError("not the stand-in")  # the benchmark runs on the stand-in's (Embry) grid
    except FileNotFoundError:
        if quick:
            from gaitlib.data.synth import mean_curve

            phase = np.arange(study.n_phase) / (study.n_phase - 1)
            mean = np.array([[mean_curve(j, s, i, phase) for j in study.joints] for s, i in study.tasks])
            mean = mean.transpose(0, 2, 1)
            targets = Targets(list(study.tasks), tuple(study.joints), mean, np.full_like(mean, 1.5),
                              np.full((len(study.tasks), len(study.joints)), 10), synthetic=True)
            source = "synthetic population-mean curves (quick)"
        else:
            from gaitlib.data import load_incline_experiment
            from gaitlib.data.synth import write_synthetic

            with tempfile.TemporaryDirectory() as tmp:
                path = write_synthetic(Path(tmp) / "synthetic.mat", study)
                targets = compute_targets(load_incline_experiment(path), study)
            source = "synthetic stand-in (written for this run)"
    x, y, se = training_arrays(targets, tasks, study)
    return x.astype("float32"), pack_targets(y, se), source


def paper_hours(name: str, s_per_epoch: float) -> float:
    """Hours of this model's trainings in the paper profile (Case 2 scaled by its sample count)."""
    trainings = PAPER_TRAININGS.get(name, [])
    from gaitlib.common.config import load_case, load_study

    study = load_study()  # the Embry grid the stand-in and the paper share
    samples = {case: len(load_case(case, study)) for case in (1, 2)}
    return sum(s_per_epoch * samples[case] / samples[1] * PAPER_EPOCHS for case, _ in trainings) / 3600


def run(models_wanted: list[str], output_dir: Path, quick: bool, seed: int, epochs: int | None = None,
        log=print) -> pd.DataFrame:
    from gaitlib import models
    from gaitlib.common.config import load_profile, load_study
    from gaitlib.models.training import configure_threads

    study = load_study()
    configure_threads(study.training_threads)  # as every training of the study: the peak is measured the same way
    study_batch = int(load_profile("quick", study).main.training["batch_size"])
    started = time.perf_counter()
    epochs = epochs or (1 if quick else 3)
    keras_calls, keras_budget = (100, 0.5) if quick else (1000, 3.0)
    numpy_calls, numpy_budget = (3000, 0.3) if quick else (20000, 2.0)
    x, y, source = _data(output_dir, quick, study)
    full = len(x)
    if quick:
        keep = np.random.default_rng(seed).permutation(len(x))[:QUICK_SAMPLES]
        x, y = x[keep], y[keep]
    peak, peak_note = peak_gflops(study.training_threads, 3 if quick else 5)
    log(f"peak estimate: {peak_note}")
    log(f"data: {source}; {len(x)} of {full} Case 1 samples, batch size {BATCH_SIZE}, "
        f"{epochs} epoch(s) timed after 1 warm-up epoch, both ways")
    singles = [m for m in models.SINGLE_MODELS
               if m in models_wanted or any(m in models.ENSEMBLES[e] for e in models_wanted if e in models.ENSEMBLES)]
    rows, trained = {}, {}
    personal = synthetic_personal_reference(study)
    with tempfile.TemporaryDirectory() as tmp:
        for name in singles:
            log(f"[{time.perf_counter() - started:5.0f} s] {name}: training both ways ...")
            row = bench_training(name, x, y, epochs, seed, full)
            row.update(bench_throughput(name, x, y, study_batch, 2 if quick else 5, seed, full))
            trained[name] = row.pop("_model")
            row.update(bench_keras_latency(trained[name], study, keras_calls, keras_budget, Path(tmp), personal))
            rows[name] = row
            log(f"    plain {row['plain_s_per_epoch']:.2f} s/epoch, fast {row['fast_s_per_epoch']:.3f} s/epoch "
                f"({row['train_speedup']:.1f}x); keras query {row['keras_query_us']:.0f} us")
        for name, members in models.ENSEMBLES.items():
            if name not in models_wanted:
                continue
            log(f"[{time.perf_counter() - started:5.0f} s] {name}: latency ...")
            ensemble = models.ensemble_model(name, [trained[m] for m in members])
            parts = [rows[m] for m in members]
            row = {"model": name, "fast_path": "members"}
            for key in ("plain_s_per_epoch", "fast_s_per_epoch", "plain_first_epoch_s", "fast_first_epoch_s",
                        "train_flops_per_sample", "keras_train_flops_per_sample", "plain_loss", "fast_loss",
                        "study_s_per_epoch"):
                row[key] = float(sum(p[key] for p in parts))
            row.update(study_batch_size=study_batch, study_gflops=sum(
                p["study_gflops"] * p["study_s_per_epoch"] for p in parts) / row["study_s_per_epoch"])
            row.update(train_speedup=row["plain_s_per_epoch"] / row["fast_s_per_epoch"],
                       n_samples_measured=len(x), epochs_measured=epochs)
            row.update(bench_keras_latency(ensemble, study, keras_calls, keras_budget, Path(tmp), personal))
            rows[name] = row
        log(f"[{time.perf_counter() - started:5.0f} s] NumPy controller latencies (TF-free child process) ...")
        add_controller_latencies(rows, numpy_calls, numpy_budget)
    frame = pd.DataFrame([rows[m] for m in models.MODEL_NAMES if m in rows and m in models_wanted])
    per_second = full / frame["fast_s_per_epoch"]
    frame["fast_gflops"] = frame["train_flops_per_sample"] * per_second / 1e9
    frame["fast_gflops_keras_equiv"] = frame["keras_train_flops_per_sample"] * per_second / 1e9
    frame["peak_gflops"] = peak
    frame["fast_peak_fraction"] = frame["fast_gflops"] / peak
    frame["study_peak_percent"] = 100 * frame["study_gflops"] / peak
    frame["paper_profile_hours_plain"] = [paper_hours(m, s) for m, s in zip(frame["model"], frame["plain_s_per_epoch"])]
    frame["paper_profile_hours_fast"] = [paper_hours(m, s) for m, s in zip(frame["model"], frame["fast_s_per_epoch"])]
    frame = frame[COLUMNS + [c for c in frame.columns if c not in COLUMNS]]
    log(f"[{time.perf_counter() - started:5.0f} s] the explorer's redraw on the study in {output_dir} ...")
    explorer = pd.DataFrame(explorer_redraw(output_dir, 5 if quick else 20))
    opened = explorer_open(output_dir)
    if opened is not None:
        explorer.attrs["open"] = opened
    log(f"[{time.perf_counter() - started:5.0f} s] the LocoHub reader on a big file ...")
    from .bench_locohub import measure as locohub_read

    locohub = locohub_read(rows=1_000_000 if quick else 5_000_000, log=log)  # quick: a fifth, for the same rate
    from .bench_soak import MOVES
    from .bench_soak import measure as explorer_soak

    moves = MOVES // 5 if quick else MOVES
    log(f"[{time.perf_counter() - started:5.0f} s] the explorer's soak: {moves} slider moves ...")
    soak = explorer_soak(output_dir, moves)
    from .bench_pins import measure as pins_cost

    log(f"[{time.perf_counter() - started:5.0f} s] the CPU pins' cost ...")
    pins = pins_cost(1 if quick else 2)
    write(frame, output_dir, quick=quick, peak_note=peak_note, source=source,
          seconds=time.perf_counter() - started, explorer=explorer, locohub=locohub, soak=soak, pins=pins)
    return frame


def _personal_section(frame: pd.DataFrame) -> list[str]:
    """Personalization in the controller (docs/study.md 15): one query of the personalized controller against the
    population controller's, side by side in the same child process, and personalizing from 5 strides."""
    if "personal_query_us" not in frame:
        return []
    return ["## Personalization in the NumPy controller", "",
            _markdown_table(frame, ["model", "numpy_query_us", "personal_query_us", "personal_query_ratio",
                                    "personalize_5_strides_ms", "personal_method"],
                            {"numpy_query_us": "{:.0f}", "personal_query_us": "{:.0f}",
                             "personal_query_ratio": "{:.2f}x", "personalize_5_strides_ms": "{:.2f}"}),
            "", ("One query (median, us) of the population controller and of the one `Controller.personalized` "
                 "returns (the same model plus the person's correction, bilinear over the task grid); and the "
                 "time to personalize from 5 strides at 1.0 m/s, 0 deg with `method='recommended'` (its choice, "
                 "leave-one-training-subject-out, included). Budget: at most 2x, and under 10 ms."), ""]


def _markdown_table(frame: pd.DataFrame, columns: list[str], formats: dict[str, str]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for _, row in frame.iterrows():
        lines.append("| " + " | ".join(formats.get(c, "{}").format(row[c]) for c in columns) + " |")
    return "\n".join(lines)


def _explorer_section(explorer: pd.DataFrame, output_dir: Path) -> list[str]:
    """The explorer's redraw after a slider move against a bare controller query (at most 150 ms, to feel live)."""
    if explorer.empty:
        return ["## The explorer's redraw", "", f"No trained run in {output_dir}/runs: run the study first "
                "(`make study`), then `make bench` measures the explorer on it.", ""]
    return ["## The explorer's redraw", "",
            _markdown_table(explorer, ["run", "query_ms", "redraw_ms", "redraw_p90_ms", "redraw_to_query"],
                            {"query_ms": "{:.1f}", "redraw_ms": "{:.1f}", "redraw_p90_ms": "{:.1f}",
                             "redraw_to_query": "{:.1f}x"}),
            "", (f"On the study in {output_dir}: a redraw of notebooks/07_explore's live view after a speed slider "
                 "move (the run's curve, the data at the nearest grid task, the baselines, the figure blitted and "
                 "encoded as PNG; the browser's own display not included) against a bare controller query of the "
                 "same 150-point stride, medians over the sweep, side by side. Budget: 150 ms, to feel live."), "",
            *_open_lines(explorer.attrs.get("open"))]


def _open_lines(opened: dict | None) -> list[str]:
    """The explorer's open in a fresh kernel: its imports, then its widgets and first view."""
    if not opened:
        return []
    return [f"Opening the explorer, in a fresh interpreter as a page's kernel: imports {opened['import_s']:.1f} s, "
            f"widgets and first view {opened['widgets_s']:.1f} s, {opened['first_view_s']:.1f} s in all "
            f"({opened['cpu_s']:.1f} s CPU); the kernel's start and the browser's rendering come on top "
            "(tests/test_browser.py times the whole page, against 10 s). Served by `make explore`, the imports "
            "and the default view are done before the page is asked for (Voilà's preheated kernel).", ""]


def write(frame: pd.DataFrame, output_dir: Path, quick: bool, peak_note: str, source: str, seconds: float,
          explorer: pd.DataFrame | None = None, locohub: pd.DataFrame | None = None,
          soak: pd.DataFrame | None = None, pins: pd.DataFrame | None = None) -> Path:
    from gaitlib.common.runs import write_atomic, write_csv

    from .bench_locohub import section as locohub_section
    from .bench_pins import section as pins_section
    from .bench_soak import section as soak_section

    folder = Path(output_dir) / "bench"
    write_csv(frame, folder / "bench.csv")
    if locohub is not None:
        write_csv(locohub, folder / "locohub.csv")
    explorer = pd.DataFrame() if explorer is None else explorer
    if not explorer.empty:
        write_csv(explorer, folder / "explorer.csv")
    if soak is not None and not soak.empty:
        write_csv(soak, folder / "explorer_soak.csv")
    if pins is not None:
        write_csv(pins, folder / "pins.csv")
    singles = frame[frame["model"].isin(PAPER_TRAININGS)]
    complete = set(PAPER_TRAININGS) <= set(frame["model"])
    total = (f"{singles['paper_profile_hours_plain'].sum():.1f} h plain vs "
             f"{singles['paper_profile_hours_fast'].sum():.2f} h fast"
             + ("" if complete else " (only the models benchmarked here)"))
    text = "\n".join([
        f"# Benchmark{' (quick)' if quick else ''}",
        "",
        (f"Python {sys.version.split()[0]}, {os.cpu_count()} CPU cores (shared; timings are noisy, ratios are "
         f"measured side by side in one process). Data: {source}. Batch size {BATCH_SIZE}; "
         f"{int(frame['epochs_measured'].iloc[0])} epoch(s) timed after a warm-up epoch on "
         f"{int(frame['n_samples_measured'].iloc[0])} samples, per-epoch times for the 2100-sample Case 1 epoch. "
         f"Run took {seconds:.0f} s."),
        "",
        "## Training: plain `model.fit` vs `fastfit.fit_fast`",
        "",
        _markdown_table(frame, ["model", "plain_s_per_epoch", "fast_s_per_epoch", "train_speedup",
                                "fast_gflops", "fast_gflops_keras_equiv", "paper_profile_hours_plain",
                                "paper_profile_hours_fast"],
                        {"plain_s_per_epoch": "{:.2f}", "fast_s_per_epoch": "{:.3f}", "train_speedup": "{:.1f}x",
                         "fast_gflops": "{:.2f}", "fast_gflops_keras_equiv": "{:.2f}",
                         "paper_profile_hours_plain": "{:.2f}", "paper_profile_hours_fast": "{:.3f}"}),
        "",
        (f"Paper profile (14 trainings x {PAPER_EPOCHS} epochs): {total}. Ensembles are not trained: their "
         "training columns are the sums of their members' and their profile hours 0."),
        "",
        (f"Peak estimate: {peak_note} (peak_gflops = {frame['peak_gflops'].iloc[0]:.1f}). fast_gflops counts the "
         "FLOPs the fast path computes (3 x 2 x forward MACs per sample; it skips the recurrent kernels and the "
         "LSTM forget gate, which only ever multiply the zero initial state); fast_gflops_keras_equiv counts "
         "every matmul Keras runs. At batch size 10 the steps are small: memory traffic (Adam reads and "
         "writes every weight every step) rather than arithmetic bounds them."),
        "",
        f"## Training throughput as the study trains (batch size {int(frame['study_batch_size'].iloc[0])})",
        "",
        _markdown_table(frame, ["model", "study_s_per_epoch", "study_gflops", "study_peak_percent"],
                        {"study_s_per_epoch": "{:.3f}", "study_gflops": "{:.1f}", "study_peak_percent": "{:.0f} %"}),
        "",
        ("`fit_fast` at the quick profile's batch size on the whole Case 1 epoch (2100 samples), at the study's "
         "training thread count; GFLOP/s as above (what the fast path computes), and its percentage of the "
         f"peak measured in this run at the same thread count ({frame['peak_gflops'].iloc[0]:.1f} GFLOP/s). "
         "Ensembles: their members' epochs together."),
        "",
        "## One query and one 150-point stride: Keras `model(x, training=False)` vs NumPy controller",
        "",
        _markdown_table(frame, ["model", "keras_query_us", "numpy_query_us", "numpy_query_p99_us", "query_speedup",
                                "keras_stride_us", "numpy_stride_us", "stride_speedup",
                                "controller_max_abs_diff_deg"],
                        {"keras_query_us": "{:.0f}", "numpy_query_us": "{:.0f}", "numpy_query_p99_us": "{:.0f}",
                         "query_speedup": "{:.0f}x", "keras_stride_us": "{:.0f}", "numpy_stride_us": "{:.0f}",
                         "stride_speedup": "{:.0f}x", "controller_max_abs_diff_deg": "{:.1e}"}),
        "",
        ("Latencies in microseconds, medians (99th percentiles in bench.csv). Keras is timed in this process; "
         "the NumPy evaluator (`gaitlib.deploy.controller.load(path)`, float32 by default) in a child process that "
         "never imports TensorFlow, as a controller would run it, with one BLAS thread (OPENBLAS_NUM_THREADS=1; "
         "the `numpy_*_blas_threads_*` columns of bench.csv use the default BLAS threads, which on a loaded "
         "machine wait for each other for milliseconds)."),
        "",
        "## One step of the online estimator beside one query",
        "",
        _markdown_table(frame, ["model", "numpy_query_us", "ekf_step_hip_us", "ekf_step_hip_p99_us", "ekf_step_all_us",
                                "ekf_step_all_p99_us"],
                        {"numpy_query_us": "{:.0f}", "ekf_step_hip_us": "{:.0f}", "ekf_step_hip_p99_us": "{:.0f}",
                         "ekf_step_all_us": "{:.0f}", "ekf_step_all_p99_us": "{:.0f}"}),
        "",
        ("One predict and update of `gaitlib.deploy.estimator.GaitEKF` (one filter, B = 1) with the model as its "
         "measurement model, in microseconds (median and 99th percentile over the steps of a walk the model itself "
         "makes), in the same TensorFlow-free child and with one BLAS thread as the query: the hip's angle and "
         "velocity (`hip`), or all three joints' (`all`). A step evaluates the model and its analytic Jacobian at "
         "three phases, 12 rows through each layer."),
        "",
        *_personal_section(frame),
        *_explorer_section(explorer, Path(output_dir)),
        *(soak_section(soak) if soak is not None else []),
        *locohub_section(locohub),
        *pins_section(pins),
    ])
    write_atomic(folder / "bench.md", lambda tmp: Path(tmp).write_text(text))
    return folder


def main(argv: list[str] | None = None) -> int:
    from gaitlib.models import MODEL_NAMES

    parser = argparse.ArgumentParser(prog="python -m gaitlib.bench", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer epochs and calls, a data subset (< 2 min)")
    parser.add_argument("--models", nargs="+", default=list(MODEL_NAMES), choices=list(MODEL_NAMES), metavar="MODEL",
                        help=f"models to benchmark (default: all of {', '.join(MODEL_NAMES)})")
    parser.add_argument("--output-dir", default="outputs", type=Path, help="writes <output-dir>/bench/")
    parser.add_argument("--epochs", type=int, default=None, help="epochs timed after the warm-up (default 3, quick 1)")
    parser.add_argument("--seed", type=int, default=None, help="default: the study's seed")
    args = parser.parse_args(argv)
    from gaitlib.common.config import load_study

    seed = load_study().seed if args.seed is None else args.seed
    frame = run(args.models, args.output_dir, args.quick, seed, args.epochs)
    with pd.option_context("display.width", 200, "display.max_columns", 12):
        print(frame[["model", "plain_s_per_epoch", "fast_s_per_epoch", "train_speedup", "keras_query_us",
                     "numpy_query_us", "query_speedup", "fast_gflops", "peak_gflops"]].round(3).to_string(index=False))
    print(f"wrote {args.output_dir / 'bench' / 'bench.csv'} and bench.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
