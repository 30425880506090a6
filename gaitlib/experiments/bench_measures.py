"""The benchmark's measurements (``bench``), each of one thing: the machine's peak, plain ``model.fit`` against
``fastfit.fit_fast`` per epoch, ``fit_fast`` as the study trains, and the latency of Keras in this process and of
the NumPy controller in a child process that never imports TensorFlow."""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np

BATCH_SIZE = 10
LEARNING_RATE = 1e-2


def peak_gflops(threads: int, repeats: int = 5, n: int = 2048) -> tuple[float, str]:
    """Best of a few timed n x n float32 matmuls, TensorFlow (on its configured pool) and NumPy (BLAS limited to
    ``threads``): an estimate of the peak a training of that many threads can reach."""
    import tensorflow as tf
    from threadpoolctl import threadpool_limits

    a = np.random.default_rng(0).random((n, n), dtype=np.float32)
    ta = tf.constant(a)
    results = {}
    matmul = tf.function(tf.matmul, autograph=False)
    with threadpool_limits(limits=threads, user_api="blas"):
        for name, run in (("tensorflow", lambda: matmul(ta, ta).numpy()), ("numpy", lambda: a @ a)):
            run()
            best = min(_timed(run) for _ in range(repeats))
            results[name] = 2 * n ** 3 / best / 1e9
    name = max(results, key=results.get)
    return results[name], f"{n}x{n} float32 matmul on {threads} thread(s), best of {repeats}: " + ", ".join(
        f"{k} {v:.1f} GFLOP/s" for k, v in results.items())


def bench_throughput(name: str, x, y, batch_size: int, epochs: int, seed: int, full_samples: int) -> dict:
    """``fit_fast`` as the study trains (its batch size, a fixed number of epochs after a warm-up one): seconds
    per full Case 1 epoch and the GFLOP/s the fast path computes."""
    from gaitlib import models
    from gaitlib.models import fast_plan, fastfit, training

    training.set_seed(seed)
    model = models.build_model(name)
    history = fastfit.fit_fast(model, x, y, loss="proposed", learning_rate=LEARNING_RATE, batch_size=batch_size,
                               epochs=1 + epochs, verbose=False, seed=seed)
    seconds = float(np.mean(history.attrs["epoch_seconds"][1:])) * full_samples / len(x)
    flops = fast_plan.training_flops_per_sample(fast_plan.build_plan(model)) * full_samples
    return {"study_batch_size": batch_size, "study_s_per_epoch": seconds, "study_gflops": flops / seconds / 1e9}


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def _latencies(fn, calls: int, budget_s: float, warmup: int = 3) -> tuple[float, float]:
    """Median and 99th percentile (microseconds) of ``calls`` calls, fewer if over ``budget_s``."""
    for _ in range(warmup):
        fn()
    times = []
    deadline = time.perf_counter() + budget_s
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        end = time.perf_counter()
        times.append(end - start)
        if end > deadline and len(times) >= 10:
            break
    times = np.array(times)
    return float(np.median(times) * 1e6), float(np.percentile(times, 99) * 1e6)


# The NumPy evaluator is timed in a child process that never imports TensorFlow, as a robot
# controller would run it: in the parent, TensorFlow's spinning thread pools and the machine's
# other load make OpenBLAS' threads wait for each other (milliseconds, not microseconds).
CHILD = r"""
import json, sys, time
import numpy as np
from gaitlib.deploy import controller, estimator
assert "tensorflow" not in sys.modules
jobs = json.loads(sys.argv[1])
def lat(fn, calls, budget):
    for _ in range(3):
        fn()
    times, deadline = [], time.perf_counter() + budget
    for _ in range(calls):
        t0 = time.perf_counter(); fn(); t1 = time.perf_counter()
        times.append(t1 - t0)
        if t1 > deadline and len(times) >= 10:
            break
    return float(np.median(times) * 1e6), float(np.percentile(times, 99) * 1e6)
def ekf_step(ev, joints, e, calls, budget):
    # one filter (B = 1) tracking a walk the model itself generates, at the middle of its trained range, with the
    # IMU's noise: the time of one step (predict, Jacobian, update, the relock's window and its checks) of
    # params/estimation.yaml's filter
    model = estimator.MeasurementModel(ev, joints, velocity_lag_s=e["lag_s"])
    (s_lo, s_hi), (i_lo, i_hi) = ev.trained_ranges["speed_mps"], ev.trained_ranges["incline_deg"]
    rates, cross = e["phase_rate_hz"], e["cross_s"]
    q = [e["phase_q"], (rates[1] - rates[0]) ** 2 / cross["phase_rate_hz"], (s_hi - s_lo) ** 2 / cross["speed_mps"],
         (i_hi - i_lo) ** 2 / cross["incline_deg"]]
    gain = estimator.CausalVelocity(e["sample_rate_hz"], e["cutoff_hz"]).noise_gain()
    r = np.array([1.0, gain] * len(joints)) * e["angle_noise_deg"] ** 2
    x0 = np.clip(e["state"], [0.0, rates[0], s_lo, i_lo], [1.0, rates[1], s_hi, i_hi])
    relock = estimator.RelockSettings(**{**e["relock"], "sd": tuple(e["relock"]["sd"])}) if e["relock"] else None
    ekf = estimator.GaitEKF(model, q, r, x0, np.diag(np.square(e["sd"])), rates, e["divergence_trace"],
                            relock=relock)
    dt, n = 1.0 / e["sample_rate_hz"], 500
    truth = np.stack([np.arange(n) * dt % 1.0, np.ones(n), np.full(n, (s_lo + s_hi) / 2),
                      np.full(n, (i_lo + i_hi) / 2)], axis=1)
    z = model(truth) + np.random.default_rng(0).normal(0.0, 1.0, (n, len(r))) * np.sqrt(r)
    k = [0]
    def one():
        ekf.step(z[k[0] % n], dt)
        k[0] += 1
    return lat(one, calls, budget)
phase = np.arange(150) / 149
out = {}
for name, path in jobs["paths"].items():
    ev = controller.load(path)
    q = lat(lambda: ev(0.5, 0.0, 1.0), jobs["calls"], jobs["budget"])
    s = lat(lambda: ev(phase, 2.5, 1.1), max(20, jobs["calls"] // 10), jobs["budget"])
    out[name] = {"query": q, "stride": s, "stride_values": ev(phase, 2.5, 1.1).tolist()}
    for set_name, joints in (jobs.get("ekf") or {}).get("sets", {}).items():
        out[name]["ekf_" + set_name] = ekf_step(ev, joints, jobs["ekf"], max(50, jobs["calls"] // 10), jobs["budget"])
    if "personal_subjects" in ev._spec_arrays:  # personalization from 5 strides, then a personalized query
        strides = ev(phase, 0.0, 1.0)[None] + 2.0 + np.random.default_rng(0).normal(0, 1, (5, 150, 3))
        made = lat(lambda: ev.personalized(strides, 1.0, 0.0), max(10, jobs["calls"] // 100), jobs["budget"])
        person = ev.personalized(strides, 1.0, 0.0)
        query = lat(lambda: person(0.5, 0.0, 1.0), jobs["calls"], jobs["budget"])
        out[name].update(personalize_5=made, personal_query=query, personal_method=person.personal["method"])
print("RESULT " + json.dumps(out))
"""


def ekf_settings(params_dir: Path | None = None) -> dict:
    """What the bench's EKF step takes from params/estimation.yaml (Q by its rule, R the IMU's noise, the initial
    state, the rate range) and the measurement sets it times: the hip alone and all three joints."""
    from gaitlib.common.config import PARAMS_DIR
    from gaitlib.common.params_files import load_yaml
    from gaitlib.evaluation.estimation import load_settings

    raw = load_yaml(Path(params_dir or PARAMS_DIR) / "estimation.yaml")
    settings = load_settings(Path(params_dir or PARAMS_DIR))
    sets = raw["measurement_sets"]
    return {"sets": {"hip": list(sets["hip"]), "all": list(sets["all"])}, "phase_q": raw["process_noise"]["phase"],
            "cross_s": raw["process_noise"]["cross_s"], "phase_rate_hz": list(raw["phase_rate_hz"]),
            "state": list(raw["initial"]["state"]), "sd": list(raw["initial"]["sd"]),
            "divergence_trace": raw["divergence_trace"], "sample_rate_hz": raw["sample_rate_hz"],
            "cutoff_hz": raw["velocity_filter"]["cutoff_hz"], "angle_noise_deg": raw["imu"]["angle_noise_deg"],
            "lag_s": settings.velocity_lag_s, "relock": raw.get("relock")}


def controller_latencies(paths: dict[str, Path], calls: int, budget_s: float, threads: int | None = None,
                         ekf: dict | None = None) -> dict:
    """{model: {'query': (median, p99), 'stride': (median, p99), 'stride_values': ..., 'ekf_<set>': (median, p99)}}
    from a TF-free child; the EKF's one step per measurement set of ``ekf`` (``ekf_settings()``), if given."""
    import json
    import subprocess

    env = dict(os.environ)
    if threads:
        for key in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[key] = str(threads)
    repo = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = repo + os.pathsep + env.get("PYTHONPATH", "")
    args = json.dumps({"paths": {k: str(v) for k, v in paths.items()}, "calls": calls, "budget": budget_s,
                       "ekf": ekf})
    done = subprocess.run([sys.executable, "-c", CHILD, args], capture_output=True, text=True, env=env, timeout=600,
                          check=False)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"controller latency child failed ({done.returncode}): {done.stderr[-2000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def _plain_epochs(model, x, y, epochs: int) -> tuple[list[float], list[float]]:
    """Keras' own fit (as training.fit_plain), with each epoch's wall time recorded."""
    import keras

    from gaitlib.models.training import compile_model

    class Clock(keras.callbacks.Callback):
        def on_epoch_begin(self, epoch, logs=None):
            self.start = time.perf_counter()

        def on_epoch_end(self, epoch, logs=None):
            seconds.append(time.perf_counter() - self.start)

    seconds: list[float] = []
    compile_model(model, "proposed", LEARNING_RATE)
    history = model.fit(x, y, batch_size=BATCH_SIZE, epochs=epochs, shuffle=True, verbose=0, callbacks=[Clock()])
    return seconds, history.history["loss"]


def keras_macs(model) -> int:
    """Multiply-accumulates per sample of every matmul Keras runs: the sizes of all 2-D kernels."""
    return int(sum(np.prod(w.shape) for w in model.weights if len(w.shape) == 2))


def bench_training(name: str, x, y, epochs: int, seed: int, full_samples: int) -> dict:
    from gaitlib import models
    from gaitlib.models import fast_plan, fastfit, training

    scale = full_samples / len(x)
    training.set_seed(seed)
    plain_model = models.build_model(name)
    plain_seconds, plain_loss = _plain_epochs(plain_model, x, y, 1 + epochs)
    training.set_seed(seed)
    fast_model = models.build_model(name)
    history = fastfit.fit_fast(fast_model, x, y, loss="proposed", learning_rate=LEARNING_RATE,
                               batch_size=BATCH_SIZE, epochs=1 + epochs, verbose=False,
                               shuffle="keras")  # the order of _plain_epochs' model.fit(shuffle=True)
    fast_seconds = history.attrs["epoch_seconds"]
    plan = fast_plan.build_plan(fast_model)
    plain = float(np.mean(plain_seconds[1:])) * scale
    fast = float(np.mean(fast_seconds[1:])) * scale
    return {"model": name, "plain_s_per_epoch": plain, "fast_s_per_epoch": fast, "train_speedup": plain / fast,
            "plain_first_epoch_s": plain_seconds[0], "fast_first_epoch_s": fast_seconds[0],
            "plain_loss": float(plain_loss[-1]), "fast_loss": float(history["loss"].iloc[-1]),
            "train_flops_per_sample": fast_plan.training_flops_per_sample(plan),
            "keras_train_flops_per_sample": 6.0 * keras_macs(fast_model),
            "n_samples_measured": len(x), "epochs_measured": epochs, "fast_path": history.attrs["path"],
            "_model": fast_model}


def synthetic_personal_reference(study) -> dict:
    """The synthetic stand-in's subjects' curves, as a study run's controller.npz carries them (docs/study.md 15)."""
    from gaitlib.data import load_incline_experiment
    from gaitlib.data.preprocess import personal_reference
    from gaitlib.data.synth import write_synthetic

    with tempfile.TemporaryDirectory() as tmp:
        gait = load_incline_experiment(write_synthetic(Path(tmp) / "synthetic.mat", study))
    return personal_reference(gait, study, list(study.tasks))


def bench_keras_latency(model, study, calls: int, budget_s: float, workdir: Path,
                        personal: dict | None = None) -> dict:
    """Keras latency of one query and one stride, in this process; exports the controller file."""
    import tensorflow as tf

    from gaitlib.common.config import load_case
    from gaitlib.data.preprocess import model_inputs
    from gaitlib.models import export

    path = export.export_controller(model, workdir / f"{model.name}.npz", study, train_tasks=load_case(1, study),
                                    personal=personal)
    one = tf.constant(model_inputs(0.5, 0.0, 1.0, study).reshape(1, 3).astype("float32"))
    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    stride = tf.constant(model_inputs(phase, 2.5, 1.1, study).astype("float32"))
    keras_q, keras_q99 = _latencies(lambda: model(one, training=False), calls, budget_s)
    keras_s, keras_s99 = _latencies(lambda: model(stride, training=False), calls, budget_s)
    return {"keras_query_us": keras_q, "keras_query_p99_us": keras_q99, "keras_stride_us": keras_s,
            "keras_stride_p99_us": keras_s99, "controller_kb": path.stat().st_size / 1024,
            "_path": path, "_keras_stride": np.asarray(model(stride, training=False), dtype=np.float64)}


def add_controller_latencies(rows: dict, calls: int, budget_s: float) -> None:
    paths = {name: row.pop("_path") for name, row in rows.items()}
    default = controller_latencies(paths, calls, budget_s)
    single = controller_latencies(paths, calls, budget_s, threads=1, ekf=ekf_settings())
    for name, row in rows.items():
        s, d = single[name], default[name]
        for set_name in ("hip", "all"):  # the EKF's one step (B = 1), one BLAS thread, beside the query
            row[f"ekf_step_{set_name}_us"], row[f"ekf_step_{set_name}_p99_us"] = s[f"ekf_{set_name}"]
        row.update(numpy_query_us=s["query"][0], numpy_query_p99_us=s["query"][1],
                   numpy_stride_us=s["stride"][0], numpy_stride_p99_us=s["stride"][1],
                   numpy_query_blas_threads_us=d["query"][0], numpy_query_blas_threads_p99_us=d["query"][1],
                   numpy_stride_blas_threads_us=d["stride"][0], numpy_stride_blas_threads_p99_us=d["stride"][1])
        row["query_speedup"] = row["keras_query_us"] / row["numpy_query_us"]
        if "personal_query" in s:
            row.update(personal_query_us=s["personal_query"][0], personalize_5_strides_ms=s["personalize_5"][0] / 1e3,
                       personal_method=s["personal_method"])
            row["personal_query_ratio"] = row["personal_query_us"] / row["numpy_query_us"]
        row["stride_speedup"] = row["keras_stride_us"] / row["numpy_stride_us"]
        row["controller_max_abs_diff_deg"] = float(np.max(np.abs(np.array(d["stride_values"])
                                                                  - row.pop("_keras_stride"))))


def explorer_redraw(output_dir: Path | str, repeats: int = 20) -> list[dict]:
    """The explorer's live redraw (``gaitlib.explore``) on a study's largest trained ensemble (BiLSTM+BiGRU when
    there), at its first seed and at the seeds' mean: median milliseconds of a redraw after a slider move (a new
    speed; the curves, the data and baselines at the nearest task, the figure rendered to PNG) against a bare
    controller query of the same 150-point stride, side by side. Empty without a study in ``output_dir``."""
    from gaitlib.evaluation.run_models import find_run_models
    from gaitlib.explore import SEED_MEAN, Explorer
    from gaitlib.explore.view import PHASE

    runs = [run for run in find_run_models(output_dir) if run.kind == "model"]
    if not runs:
        return []
    order = ["bilstm_bigru", "lstm_gru", "bilstm", "bigru", "lstm", "gru", "dnn"]
    run = min(runs, key=lambda r: (order.index(r.model) if r.model in order else len(order), r.case, r.loss))
    rows = []
    explorer = Explorer(output_dir, model=f"{run.model}-{run.loss}", case=run.case, encoding=run.encoding)
    for seed in (run.seeds[0], SEED_MEAN):
        explorer.choose(run, seed)  # one explorer: the study's data and figure are read and built once
        low, high = explorer.controller.trained_ranges["speed_mps"]
        speeds = np.linspace(low, high, repeats + 1)
        explorer.draw(titled=False)  # the first draw renders the static background once
        query_ms, redraw_ms = [], []
        for speed in speeds[1:]:
            query_ms.append(_timed(lambda e=explorer, s=speed: e.controller(PHASE, e.incline_deg, s)) * 1e3)
            explorer.speed_mps = float(speed)
            redraw_ms.append(_timed(lambda e=explorer: e.draw(titled=False)) * 1e3)
        rows.append({"run": f"{run.label}, {explorer.seed_label()}", "query_ms": float(np.median(query_ms)),
                     "redraw_ms": float(np.median(redraw_ms)), "redraw_p90_ms": float(np.percentile(redraw_ms, 90)),
                     "redraw_to_query": float(np.median(redraw_ms) / np.median(query_ms))})
    return rows


OPEN_SCRIPT = """
import json, sys, time
start = time.perf_counter()
import ipywidgets
from gaitlib.explore import explorer_widget
imported = time.perf_counter()
app = explorer_widget(sys.argv[1])
built = time.perf_counter()
print(json.dumps({"import_s": imported - start, "widgets_s": built - imported, "first_view_s": built - start,
                  "cpu_s": time.process_time()}))
"""


def explorer_open(output_dir: Path | str) -> dict | None:
    """What opening the explorer costs its kernel before the first view, in a fresh interpreter as a page's kernel
    is: importing ``gaitlib.explore`` (and ipywidgets), then its widgets built and the first view drawn (seconds;
    ``cpu_s`` of both). The kernel's start and the browser's own rendering come on top (tests/test_browser.py times
    the whole page). None without a trained run in ``output_dir``."""
    import json
    import subprocess

    from gaitlib.evaluation.run_models import find_run_models

    if not any(run.kind == "model" for run in find_run_models(output_dir)):
        return None
    found = subprocess.run([sys.executable, "-c", OPEN_SCRIPT, str(output_dir)], capture_output=True, text=True,
                           check=True, timeout=300)
    return json.loads(found.stdout.strip().splitlines()[-1])
