"""KerasTuner's Bayesian search over epochs, learning rate and batch size (docs/study.md section 6).

With ``search_workers: W`` (W > 0) the search uses KerasTuner's own distributed mode: a chief process
(``KERASTUNER_TUNER_ID=chief``) serves the seeded oracle over gRPC at ``KERASTUNER_ORACLE_IP:PORT`` and W
tuner processes (``tuner0``...) ask it for trials and train them. Without a Dask scheduler all run as local
processes; with one, ``tuner0`` runs locally (in the job's own worker slot, so a search never waits for a
slot it cannot get) and the others as Dask tasks. Each tuner writes ``trial_<id>/ran_by.json``; a tuner
process that dies leaves its trial marked failed, and the others go on. Trials run in whatever order the
tuners ask, so a distributed search is not bit-for-bit the in-process one.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import keras_tuner
import numpy as np

from gaitlib.common.config import Task, task_key
from gaitlib.common.cpu_pins import CPU_PINS, PINS_VARIABLE
from gaitlib.common.dask_client import connect, worker_address
from gaitlib.common.processes import with_parent
from gaitlib.common.threads import with_training_threads

from .architectures import build_model
from .recipe import PAPER, Recipe
from .training import compile_model, fit


def validation_split(train_tasks: list[Task], n_validation: int, seed: int) -> tuple[list[Task], list[Task]]:
    """Hold back n training tasks (seeded choice) to score the search; test tasks are never used."""
    if not 0 < n_validation < len(train_tasks):
        raise ValueError(f"validation_tasks={n_validation}: must be between 1 and {len(train_tasks) - 1}")
    order = np.random.default_rng(seed).permutation(len(train_tasks))
    held = {task_key(*train_tasks[k]) for k in order[:n_validation]}
    fitted = [t for t in train_tasks if task_key(*t) not in held]
    return fitted, [t for t in train_tasks if task_key(*t) in held]


class GaitHyperModel(keras_tuner.HyperModel):
    """Builds one gait model; epochs and batch size are searched in ``fit``, not fixed."""

    def __init__(self, model_name: str, hidden: tuple[int, ...], loss: str, search: dict[str, Any], fast: bool,
                 seed: int = 1, shuffle: str = "epoch", n_inputs: int = 3, recipe: Recipe = PAPER,
                 kernel_initializer: str = "glorot_uniform"):
        super().__init__(name=model_name)
        self.kernel_initializer = kernel_initializer
        self.recipe = recipe  # every trial trains as the final fit will (docs/study.md 16); epochs is its cap
        self.model_name, self.hidden, self.loss, self.search, self.fast = model_name, hidden, loss, search, fast
        self.seed, self.shuffle = int(seed), shuffle
        self.n_inputs = int(n_inputs)  # the width of the training inputs (3, or 4 with a periodic phase)

    def _learning_rate(self, hp) -> float:
        low, high = self.search["learning_rate"]
        return hp.Float("learning_rate", float(low), float(high), sampling="log")

    def build(self, hp):
        model = build_model(self.model_name, self.hidden, n_inputs=self.n_inputs,
                            kernel_initializer=self.kernel_initializer)
        # Registered here so the oracle knows every value before the first trial's fit.
        self._learning_rate(hp)
        hp.Int("epochs", *map(int, self.search["epochs"]))
        hp.Choice("batch_size", [int(b) for b in self.search["batch_size"]])
        return compile_model(model, self.loss, hp.get("learning_rate"), clipnorm=self.recipe.clipnorm)

    def fit(self, hp, model, x, y, validation_data=None, **kwargs):
        history = fit(model, x, y, fast=self.fast, loss=self.loss, learning_rate=hp.get("learning_rate"),
                      batch_size=hp.get("batch_size"), epochs=hp.get("epochs"),
                      validation_data=validation_data, verbose=False, shuffle=self.shuffle, seed=self.seed,
                      recipe=self.recipe)
        if not self.recipe.converges:  # the paper: the last epoch's loss on the held-back training tasks
            return {"val_loss": float(history["val_loss"].iloc[-1])}
        # The weights kept (the lowest training loss), scored on the held-back training tasks.
        return {"val_loss": float(model.evaluate(*validation_data[:2], batch_size=4096, verbose=0))}


def search_project(directory: Path | str, case: int, model: str, loss: str, search: dict, seed: int,
                   *arrays: np.ndarray, recipe: Recipe = PAPER, kernel_initializer: str = "glorot_uniform") -> Path:
    """One tuner folder per model, loss and case, and per search set-up, recipe, initialiser and data, so runs
    never resume each other."""
    setup = [search, seed] if not recipe.converges else [search, seed, recipe.record()]
    if kernel_initializer != "glorot_uniform":  # the folders of searches made before it was a setting stay theirs
        setup.append(kernel_initializer)
    digest = hashlib.sha1(json.dumps(setup, sort_keys=True).encode())
    for array in arrays:
        digest.update(np.ascontiguousarray(array).tobytes())
    digest = digest.hexdigest()[:10]
    return Path(directory) / f"case{case}" / f"{model}-{loss}-{digest}"


def bayesian_search(model_name: str, loss: str, hidden: tuple[int, ...], search: dict[str, Any],
                    fit_data: tuple[np.ndarray, np.ndarray], validation_data: tuple[np.ndarray, np.ndarray],
                    project: Path, seed: int, fast: bool = True, shuffle: str = "epoch", search_workers: int = 0,
                    scheduler: str | None = None, recipe: Recipe = PAPER,
                    kernel_initializer: str = "glorot_uniform") -> dict[str, Any]:
    """Run the search and return the best epochs, learning rate and batch size.

    ``search_workers`` > 0: KerasTuner's distributed mode with that many tuner processes (see the module
    docstring); ``scheduler``: a Dask scheduler's address for all but the first of them. The result then
    also says which tuner ran each trial (``trials_by_tuner``).
    """
    if seed == 0:
        raise ValueError("seed=0: KerasTuner replaces seed 0 with a random seed; use a non-zero seed")
    if int(search_workers) > 0:
        return distributed_search(model_name, loss, hidden, search, fit_data, validation_data, Path(project), seed,
                                  int(search_workers), fast, shuffle, scheduler, recipe=recipe,
                                  kernel_initializer=kernel_initializer)
    tuner = keras_tuner.BayesianOptimization(
        GaitHyperModel(model_name, hidden, loss, search, fast, seed, shuffle, n_inputs=fit_data[0].shape[1],
                       recipe=recipe, kernel_initializer=kernel_initializer),
        objective=keras_tuner.Objective("val_loss", "min"),
        max_trials=int(search["max_trials"]), seed=int(seed), directory=str(project.parent),
        project_name=project.name, overwrite=False)
    tuner.search(*fit_data, validation_data=validation_data, verbose=0)
    best = tuner.get_best_hyperparameters(1)[0]
    trial = tuner.oracle.get_best_trials(1)[0]
    return {"epochs": int(best.get("epochs")), "learning_rate": float(best.get("learning_rate")),
            "batch_size": int(best.get("batch_size")), "val_loss": float(trial.score),
            "trials": len(tuner.oracle.trials)}


# ---------------------------------------------------------------- KerasTuner's distributed mode

RAN_BY = "ran_by.json"
SEARCH_SPEC = "search_spec.json"
SEARCH_DATA = "search_data.npz"
# What a tuner process on a Dask worker gets of its caller's environment, beside the threads: its CPU pins (the
# chief's kernels, so that every trial computes as the chief would) and TensorFlow's log level.
FORWARDED_VARIABLES = (*CPU_PINS, PINS_VARIABLE, "TF_CPP_MIN_LOG_LEVEL")
RPC_TIMEOUT = 300  # s; KerasTuner waits an hour for a silent chief, a tuner here gives up after this


class RecordingBayesianOptimization(keras_tuner.BayesianOptimization):
    """The same tuner; it also writes ``trial_<id>/ran_by.json``: which tuner ran the trial, and how it ended."""

    def _record(self, trial, status: str) -> None:
        path = Path(self.get_trial_dir(trial.trial_id)) / RAN_BY
        path.write_text(json.dumps({"tuner_id": self.tuner_id, "status": status, "host": socket.gethostname(),
                                    "pid": os.getpid()}))

    def on_trial_begin(self, trial):
        self._record(trial, "RUNNING")
        super().on_trial_begin(trial)

    def on_trial_end(self, trial):
        super().on_trial_end(trial)
        self._record(trial, str(trial.status))


def _tuner(spec: dict[str, Any]) -> keras_tuner.BayesianOptimization:
    project = Path(spec["project"])
    hypermodel = GaitHyperModel(spec["model"], tuple(spec["hidden"]), spec["loss"], spec["search"], spec["fast"],
                                spec["seed"], spec["shuffle"], n_inputs=spec["n_inputs"],
                                recipe=Recipe(**spec.get("recipe", PAPER.record())),
                                kernel_initializer=spec.get("kernel_initializer", "glorot_uniform"))
    return RecordingBayesianOptimization(
        hypermodel, objective=keras_tuner.Objective("val_loss", "min"), max_trials=int(spec["search"]["max_trials"]),
        seed=int(spec["seed"]), directory=str(project.parent), project_name=project.name, overwrite=False)


def search_process_main(spec_path: str) -> int:
    """A chief or tuner process of a distributed search; its role comes from KERASTUNER_TUNER_ID."""
    from keras_tuner.src.distribute import oracle_client

    from .training import configure_threads, set_seed

    spec = json.loads(Path(spec_path).read_text())
    oracle_client.TIMEOUT = RPC_TIMEOUT
    configure_threads(int(spec["threads"]))
    set_seed(int(spec["seed"]))
    data = np.load(Path(spec["project"]) / SEARCH_DATA)
    tuner = _tuner(spec)
    tuner.search(data["x_fit"], data["y_fit"], validation_data=(data["x_val"], data["y_val"]), verbose=0)
    return 0


def _process_argv(spec_path: Path) -> list[str]:
    # It dies with the process that started it (``with_parent`` names it), armed before the search's imports.
    code = ("import sys; from gaitlib.common.processes import die_with_parent; die_with_parent(); "
            "from gaitlib.models.tuning import search_process_main; sys.exit(search_process_main(sys.argv[1]))")
    return ["-c", code, str(spec_path)]


def _free_port(host: str) -> int:
    with socket.socket() as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


def _host_towards(scheduler: str | None) -> str:
    """This machine's address as the scheduler's network sees it (127.0.0.1 without a scheduler)."""
    if not scheduler:
        return "127.0.0.1"
    host = scheduler.split("://")[-1].rsplit(":", 1)[0].strip("[]")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.connect((host, 9))  # no packet is sent: this only picks the interface
        return probe.getsockname()[0]


class _Oracle:
    """A gRPC client of the chief, for what the tuners do not do: ending a dead tuner's trial, the best trial."""

    def __init__(self, address: str):
        import grpc
        from keras_tuner.src import protos

        self.protos = protos
        self.stub = protos.get_service_grpc().OracleStub(grpc.insecure_channel(address))

    def fail(self, trial_id: str, message: str) -> None:
        from keras_tuner.src.engine import trial as trial_module

        response = self.stub.GetTrial(self.protos.get_service().GetTrialRequest(trial_id=trial_id), timeout=60)
        trial = trial_module.Trial.from_proto(response.trial)
        trial.status, trial.message = trial_module.TrialStatus.FAILED, message
        self.stub.EndTrial(self.protos.get_service().EndTrialRequest(trial=trial.to_proto()), timeout=60)


def _best_trial(project: Path) -> dict[str, Any] | None:
    """The completed trial with the lowest val_loss, from the chief's trial files (it saves after every trial)."""
    trials = []
    for path in sorted(project.glob("trial_*/trial.json")):
        trial = json.loads(path.read_text())
        if trial.get("status") == "COMPLETED" and trial.get("score") is not None:
            trials.append(trial)
    return min(trials, key=lambda t: t["score"]) if trials else None


def _ran_by(project: Path) -> dict[str, dict[str, Any]]:
    """trial id -> its ran_by.json."""
    records = {}
    for path in sorted(project.glob(f"trial_*/{RAN_BY}")):
        try:
            records[path.parent.name.removeprefix("trial_")] = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
    return records


def distributed_search(model_name: str, loss: str, hidden: tuple[int, ...], search: dict[str, Any],
                       fit_data: tuple[np.ndarray, np.ndarray], validation_data: tuple[np.ndarray, np.ndarray],
                       project: Path, seed: int, workers: int, fast: bool = True, shuffle: str = "epoch",
                       scheduler: str | None = None, threads: int | None = None,
                       recipe: Recipe = PAPER, kernel_initializer: str = "glorot_uniform") -> dict[str, Any]:
    """The search in KerasTuner's distributed mode: a chief and ``workers`` tuner processes (module docstring)."""
    if threads is None:
        from gaitlib.common.config import load_study

        threads = load_study().training_threads
    project.mkdir(parents=True, exist_ok=True)
    (project / "search_finished").unlink(missing_ok=True)
    np.savez(project / SEARCH_DATA, x_fit=fit_data[0], y_fit=fit_data[1], x_val=validation_data[0],
             y_val=validation_data[1])
    spec_path = project / SEARCH_SPEC
    spec_path.write_text(json.dumps({"project": str(project), "model": model_name, "loss": loss,
                                     "hidden": list(hidden), "search": search, "seed": int(seed), "fast": bool(fast),
                                     "shuffle": shuffle, "n_inputs": int(fit_data[0].shape[1]),
                                     "threads": int(threads), "recipe": recipe.record(),
                                     "kernel_initializer": kernel_initializer}, indent=1))
    host = _host_towards(scheduler)
    port = _free_port(host)
    address = f"{host}:{port}"
    oracle_env = {"KERASTUNER_ORACLE_IP": host, "KERASTUNER_ORACLE_PORT": str(port)}
    jobs_env = with_training_threads({k: os.environ[k] for k in FORWARDED_VARIABLES if k in os.environ}, threads)
    argv = _process_argv(spec_path)
    chief_log = project / "chief.log"
    with open(chief_log, "a") as log:
        chief = subprocess.Popen([sys.executable, *argv], stdout=log, stderr=subprocess.STDOUT,
                                 env=with_parent({**os.environ, **oracle_env, "KERASTUNER_TUNER_ID": "chief"}))
    client = None
    ids = [f"tuner{k}" for k in range(workers)]
    try:
        if scheduler and workers > 1:
            client = connect(scheduler)
        local_ids = ids[:1] if client is not None else ids
        pool = ThreadPoolExecutor(len(local_ids))

        def start(tuner_id: str, remote: bool):
            args = (argv, {**jobs_env, **oracle_env, "KERASTUNER_TUNER_ID": tuner_id},
                    str(project / f"{tuner_id}.log"), str(project), tuner_id)
            if remote:
                return client.submit(run_tuner, *args, key=f"search-{project.name}-{tuner_id}-{uuid.uuid4().hex[:6]}",
                                     pure=False)
            return pool.submit(run_tuner, *args)

        running = {tuner_id: start(tuner_id, tuner_id not in local_ids) for tuner_id in ids}
        results = _wait_for_tuners(running, local_ids, project, chief, chief_log, _Oracle(address))
        pool.shutdown(wait=True)
    finally:
        (project / "search_finished").write_text(time.strftime("%Y-%m-%d %H:%M:%S %z"))
        chief.terminate()  # its state is saved after every trial; it would wait for tuners that died
        try:
            chief.wait(timeout=30)
        except subprocess.TimeoutExpired:
            chief.kill()
            chief.wait()
        if client is not None:
            client.close()
    records = _ran_by(project)
    best = _best_trial(project)
    if best is None:
        raise RuntimeError(f"{project}: no trial of the distributed search completed; see {chief_log} and "
                           + ", ".join(str(project / f"{t}.log") for t in ids))
    by_tuner: dict[str, list[str]] = {}
    for trial_id, record in sorted(records.items()):
        by_tuner.setdefault(record["tuner_id"], []).append(trial_id)
    values = best["hyperparameters"]["values"]
    return {"epochs": int(values["epochs"]), "learning_rate": float(values["learning_rate"]),
            "batch_size": int(values["batch_size"]), "val_loss": float(best["score"]),
            "trials": len(list(project.glob("trial_*/trial.json"))), "search_workers": workers,
            "trials_by_tuner": by_tuner,
            "failed_trials": sorted(t for t, r in records.items() if r.get("status") != "COMPLETED"),
            "tuner_workers": {t: r["worker"] for t, r in results.items() if r.get("ran")}}


def _wait_for_tuners(running: dict, local_ids: list[str], project: Path, chief: subprocess.Popen, chief_log: Path,
                     oracle: _Oracle) -> dict[str, dict[str, Any]]:
    """Wait for every tuner; a tuner that fails gets its running trial marked failed, and the others go on.

    Once a local tuner has finished normally every trial has been handed out, so a remote tuner still waiting
    for a Dask slot is cancelled (and, if it starts anyway, returns at once: the ``search_finished`` marker).
    """
    results: dict[str, dict[str, Any]] = {}
    while len(results) < len(running):
        if chief.poll() not in (None, 0):  # 0: it ended by itself, every trial done
            raise RuntimeError(f"the search's chief (oracle) process exited with code {chief.returncode}; "
                               f"see {chief_log}")
        for tuner_id, future in running.items():
            if tuner_id in results or not future.done():
                continue
            try:
                results[tuner_id] = future.result()
            except Exception as err:  # noqa: BLE001 - a Dask task that could not run (KilledWorker, cancelled)
                results[tuner_id] = {"tuner_id": tuner_id, "returncode": -1, "error": f"{type(err).__name__}: {err}"}
            if results[tuner_id]["returncode"] != 0:
                for trial_id, record in _ran_by(project).items():
                    if record["tuner_id"] == tuner_id and record["status"] == "RUNNING":
                        message = (f"tuner {tuner_id} exited with code {results[tuner_id]['returncode']} during "
                                   f"this trial; see {project / (tuner_id + '.log')}")
                        oracle.fail(trial_id, message)
                        record.update(status="FAILED", message=message)
                        (project / f"trial_{trial_id}" / RAN_BY).write_text(json.dumps(record))
        done_locally = any(results.get(t, {}).get("returncode") == 0 for t in local_ids)
        if done_locally:
            (project / "search_finished").write_text(time.strftime("%Y-%m-%d %H:%M:%S %z"))
            for tuner_id, future in running.items():
                if tuner_id not in results and not (project / f"{tuner_id}.started").exists():
                    future.cancel()
                    results[tuner_id] = {"tuner_id": tuner_id, "returncode": 0, "ran": False}
        time.sleep(0.5)
    return results


def run_tuner(argv: list[str], env: dict[str, str], log: str, project: str, tuner_id: str) -> dict[str, Any]:
    """One KerasTuner tuner process (``python <argv...>`` with ``env``), locally or as a Dask task.

    A task that starts after the search ended (its ``search_finished`` marker) returns at once, so a tuner
    that waited for a slot never holds one for nothing; ``tuner_started`` tells the search it is running.
    """
    worker = worker_address()
    marker = Path(project) / f"{tuner_id}.started"
    marker.write_text(worker)
    if (Path(project) / "search_finished").exists():
        marker.unlink(missing_ok=True)
        return {"tuner_id": tuner_id, "returncode": 0, "seconds": 0.0, "worker": worker, "ran": False}
    start = time.perf_counter()
    with open(log, "a") as handle:
        handle.write(f"# {tuner_id} on {worker} (host {socket.gethostname()}, PID {os.getpid()})\n")
        handle.flush()
        result = subprocess.run([sys.executable, *argv], stdout=handle, stderr=subprocess.STDOUT,
                                env=with_parent({**os.environ, **env}))
    return {"tuner_id": tuner_id, "returncode": result.returncode, "seconds": time.perf_counter() - start,
            "worker": worker, "ran": True}
