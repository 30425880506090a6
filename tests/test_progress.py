"""The batch's ETA and progress line: the plan replayed at this machine's pace from the first second, corrected as jobs
finish; a training job's seed and epoch reported in a file outside every run folder, and read back into the line."""

from __future__ import annotations

import io
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from gaitlib.study import progress as progress_module
from gaitlib.study.eta import Forecast, Pace, clock, machine_pace, plan_seconds, read_clock
from gaitlib.study.progress import JobProgress, fraction_done, progress_text, read_progress
from gaitlib.study.schedule import dependencies


@dataclass
class FakeJob:
    name: str
    cost: float
    inputs: list = field(default_factory=list)
    outputs: list = field(default_factory=list)
    estimate: float = 0.0
    status: str = "pending"
    seconds: float = 0.0
    log: Path | None = None

    def __post_init__(self):
        self.estimate = self.estimate or self.cost

    @property
    def slug(self) -> str:
        return self.name.replace(" ", "_")



@pytest.fixture(autouse=True)
def _probes_on(monkeypatch):
    """The suite turns the ETA's probes off for its batches (conftest); these tests are the probes'."""
    monkeypatch.delenv("GAITLIB_ETA_PROBES", raising=False)


def test_the_plan_is_replayed_on_its_slots():
    seconds = {"a": 10.0, "b": 6.0, "c": 4.0, "d": 2.0}
    needs = {"d": {"a", "b"}}
    # 2 slots: a and b start; c when b ends (6 s), d when a ends (10 s)
    assert plan_seconds(seconds, needs, 2) == pytest.approx(12.0)
    assert plan_seconds(seconds, needs, 1) == pytest.approx(22.0)
    assert plan_seconds(seconds, needs, 8) == pytest.approx(12.0)  # d waits for a whatever the slots
    # a running for 4 s more, b done: c starts at once beside it, d after a
    assert plan_seconds(seconds, needs, 2, running={"a": 4.0}, done={"b"}) == pytest.approx(6.0)
    assert plan_seconds(seconds, needs, 2, done=seconds) == 0.0


def _record(folder: Path, profile: str, wall: dict, cpu: dict, estimated: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "batch.json"
    path.write_text(json.dumps({"profile": profile, "job_seconds": wall, "job_cpu_seconds": cpu,
                                "expected_cost_s": estimated, "estimated_cost_s": estimated}))
    return path


def test_the_pace_comes_from_the_last_batch_else_one_beside_it_else_the_bench(tmp_path, monkeypatch):
    from gaitlib.study import eta

    probed = []

    def probe(slots, seconds=eta.PROBE_S):  # a known load for the probe to find: 3 on 2 slots, none on 1
        probed.append(slots)
        return {1: 1.0, 2: 3.0}[slots]

    monkeypatch.setattr(eta, "load_factor", probe)
    monkeypatch.setattr(eta, "speed_probe", lambda copies: eta.REFERENCE_PROBE_S)  # the reference's speed
    out = tmp_path / "outputs"
    # nothing measured here: the constants as the last whole quick study measured them (docs/performance.md: 119.1
    # CPU-min where the model estimates 160; 125.7 wall-min, two jobs side by side on an idle machine) ...
    idle = machine_pace(out, "quick", slots=1)
    assert idle.source == "calibration" and idle.cpu_per_estimate == pytest.approx(119.1 / 160.0)
    assert idle.wall_per_cpu == pytest.approx(125.7 / 119.1)  # an idle machine: the study's own wall over CPU
    # ... at the load the probe finds for the batch's slots, where it is more than that
    loaded = machine_pace(out, "quick", slots=2)
    assert probed == [1, 2] and loaded.source == "calibration" and loaded.wall_per_cpu == pytest.approx(3.0)
    assert loaded.cpu_per_estimate == pytest.approx(119.1 / 160.0) and "x 3.00" in loaded.where
    assert machine_pace(out, "quick", slots=2, probe=False).wall_per_cpu == pytest.approx(125.7 / 119.1)
    assert probed == [1, 2]  # no probe: none run
    (out / "bench").mkdir(parents=True)
    (out / "bench" / "bench.csv").write_text("model,study_gflops\ndnn,5\ngru,10\nlstm,20\n")
    bench = machine_pace(out, "quick", probe=False)
    assert bench.source == "bench" and bench.cpu_per_estimate == pytest.approx(20.0 / 10)
    assert bench.wall_per_cpu == 1.0 and machine_pace(out, "quick", slots=2).wall_per_cpu == pytest.approx(3.0)
    _record(tmp_path / "smoke-out", "smoke", {"a": 999.0}, {"a": 1.0}, {"a": 1.0})  # another profile: not read
    _record(tmp_path / "other", "quick", {"a": 30.0}, {"a": 30.0}, {"a": 10.0})
    beside = machine_pace(out, "quick")
    assert beside.source == "batch.json" and beside.cpu_per_estimate == pytest.approx(3.0)
    assert beside.where.endswith("other/batch.json")
    _record(out, "quick", {"a": 200.0, "b": 100.0}, {"a": 160.0, "b": 80.0}, {"a": 80.0, "b": 40.0})
    own = machine_pace(out, "quick")
    assert own.where == str(out / "batch.json")
    assert own.wall_per_cpu == pytest.approx(300 / 240) and own.cpu_per_estimate == pytest.approx(240 / 120)
    estimated, measured = FakeJob("x", 50.0), FakeJob("y", 100.0, estimate=40.0)
    assert own.seconds(estimated) == pytest.approx(50 * 2 * 1.25)  # the estimate, corrected, at the load
    assert own.seconds(measured) == pytest.approx(100 * 1.25)      # measured CPU seconds: only the load


def _quick_plan(tmp_path, study, **overrides):
    from gaitlib.common.config import load_profile
    from gaitlib.study.job_plan import plan

    return plan(tmp_path / "outputs", load_profile("quick", study, overrides), "", [1, 2], list(study.model_names))


def test_the_speed_probe_scales_the_first_eta_of_a_machine_with_nothing_measured(tmp_path, study, monkeypatch):
    """No batch.json and no bench: the calibrated constants at this machine's training speed against the reference;
    a machine that takes twice the reference's seconds expects twice the time, one that takes half expects half."""
    from gaitlib.study import eta

    asked = []

    def probe(copies):
        asked.append(copies)
        return speed * eta.REFERENCE_PROBE_S

    monkeypatch.setattr(eta, "load_factor", lambda slots, seconds=eta.PROBE_S: 1.0)
    monkeypatch.setattr(eta, "speed_probe", probe)
    monkeypatch.setattr(eta, "usable_cores", lambda: 2)
    jobs = _quick_plan(tmp_path, study)
    needs, out = dependencies(jobs), tmp_path / "outputs"
    first = {}
    here = eta.PROBE_HERE_S / eta.REFERENCE_PROBE_S
    for speed in (1.0, 2.0, 0.5, here):
        pace = machine_pace(out, "quick", slots=2)
        assert pace.source == "calibration" and pace.cpu_per_estimate == pytest.approx(eta.ESTIMATE_SCALE * speed)
        assert pace.wall_per_cpu == pytest.approx(eta.IDLE_WALL_PER_CPU)  # the load: as before
        assert f"x {speed:.2f} for this machine's training speed" in pace.where
        first[speed] = Forecast(jobs, needs, 2, pace).first
    assert first[2.0] == pytest.approx(2 * first[1.0]) and first[0.5] == pytest.approx(first[1.0] / 2)
    # the quick plan on an idle machine: at the reference's speed what the constants expect unscaled (the recorded
    # study's plan: 3804 s); at the probe's seconds on this machine kind, that kind's whole quick study (2350.7 s, 39.2
    # min), to the plan's changes since
    assert first[1.0] == pytest.approx(eta.STUDY_EXPECTED_UNSCALED_S, rel=0.05)
    assert first[here] == pytest.approx(eta.STUDY_MEASURED_S, rel=0.05)
    assert asked == [2, 2, 2, 2]  # as many copies side by side as the batch's slots ...
    machine_pace(out, "quick", slots=1)
    machine_pace(out, "quick", slots=8)
    assert asked[-2:] == [1, 2]  # ... at most the cores


def test_the_speed_probe_runs_only_where_nothing_of_this_machine_paces_it(tmp_path, monkeypatch):
    from gaitlib.study import eta

    asked = []
    monkeypatch.setattr(eta, "load_factor", lambda slots, seconds=eta.PROBE_S: 1.0)
    monkeypatch.setattr(eta, "speed_probe", lambda copies: asked.append(copies) or eta.REFERENCE_PROBE_S)
    out = tmp_path / "outputs"
    assert machine_pace(out, "quick", slots=2, probe=False).cpu_per_estimate == pytest.approx(eta.ESTIMATE_SCALE)
    assert asked == []  # no probe (a cluster): neither the load's nor the speed's
    monkeypatch.setenv("GAITLIB_ETA_PROBES", "off")  # as the test suites run their batches
    off = machine_pace(out, "quick", slots=2)
    assert asked == [] and off.cpu_per_estimate == pytest.approx(eta.ESTIMATE_SCALE) and "probe" not in off.where
    monkeypatch.delenv("GAITLIB_ETA_PROBES")
    machine_pace(out, "quick", slots=2)
    assert len(asked) == 1
    (out / "bench").mkdir(parents=True)
    (out / "bench" / "bench.csv").write_text("model,study_gflops\ndnn,10\n")
    assert machine_pace(out, "quick", slots=2).source == "bench"  # the bench measured this machine's speed
    _record(tmp_path / "other", "quick", {"a": 30.0}, {"a": 30.0}, {"a": 10.0})
    assert machine_pace(out, "quick", slots=2).source == "batch.json"
    _record(out, "quick", {"a": 20.0}, {"a": 20.0}, {"a": 10.0})
    own = machine_pace(out, "quick", slots=2)
    assert own.source == "batch.json" and own.cpu_per_estimate == pytest.approx(2.0)  # its pace, measured
    assert len(asked) == 1 and own.where == str(out / "batch.json")


def test_a_failed_speed_probe_leaves_the_constants_unscaled_and_says_why(tmp_path, monkeypatch):
    from gaitlib.study import eta

    def probe(copies):
        raise RuntimeError("the speed probe ran past 60 s")

    monkeypatch.setattr(eta, "load_factor", lambda slots, seconds=eta.PROBE_S: 1.0)
    monkeypatch.setattr(eta, "speed_probe", probe)
    pace = machine_pace(tmp_path / "outputs", "quick", slots=2)
    assert pace.source == "calibration" and pace.cpu_per_estimate == pytest.approx(eta.ESTIMATE_SCALE)
    assert "unscaled for this machine's speed (the speed probe ran past 60 s)" in pace.where


def test_the_reference_probe_is_this_machine_kinds_calibrated_to_its_whole_study():
    from gaitlib.study import eta

    low, high = eta.PROBE_HERE_RANGE_S
    assert eta.PROBE_HERE_RUNS >= 10 and 0 < low <= eta.PROBE_HERE_S <= high  # measured, never a placeholder
    assert high / low < 1.25  # the fastest epoch is the CPU's own speed: steady from one probe to the next
    assert eta.REFERENCE_PROBE_S == pytest.approx(eta.PROBE_HERE_S * eta.STUDY_EXPECTED_UNSCALED_S
                                                  / eta.STUDY_MEASURED_S)


def test_the_budget_recipes_epochs_enter_the_cost(tmp_path, study):
    """Under `recipe: budget` a training job's estimate is its model family's budget of epochs (study.yaml's
    recipe.budget.epochs), whatever the profile's epochs; under converge it is where converge stops (the cap
    above it)."""
    import dataclasses

    from gaitlib.common.budget import model_family
    from gaitlib.common.config import ParamsError
    from gaitlib.study import schedule

    def flop_seconds(jobs):  # the training part of each single model's job, without start-up, compile and writes
        return {job.name: job.estimate - schedule.JOB_START_S - schedule.COMPILE_S
                - len(job.parameters["seeds"]) * schedule.WRITE_S
                for job in jobs if job.name.startswith("train") and job.parameters["model"] not in study.ensembles}

    budgets = dict(study.recipe["budget"]["epochs"])
    converge = flop_seconds(_quick_plan(tmp_path, study))
    budget = flop_seconds(_quick_plan(tmp_path, study, recipe="budget"))
    assert converge.keys() == budget.keys() and len(budget) >= 20
    for name, seconds in budget.items():
        family = model_family(name.split()[2].split("-")[0])
        assert seconds == pytest.approx(converge[name] * budgets[family] / schedule.CONVERGED_EPOCHS), name
    assert flop_seconds(_quick_plan(tmp_path, study, recipe="budget", epochs=7)) == pytest.approx(budget)
    # each family at its own budget; an ensemble at its members'
    own = dataclasses.replace(study, recipe={**study.recipe, "budget": {
        **study.recipe["budget"], "epochs": {"dense": 10, "recurrent": 200, "bidirectional": 40}}})
    settings = {"recipe": "budget", "epochs": 300}
    one = {m: schedule.training_seconds([m], own, 1000, 1, settings) - schedule.COMPILE_S - schedule.WRITE_S
           for m in ("dnn", "lstm", "gru", "bilstm", "bigru", "lstm_gru")}
    per_epoch = {m: 6.0 * schedule.forward_macs(m, own.hidden, own.ensembles) * 1000 / (schedule.TRAINING_GFLOPS * 1e9)
                 for m in one}
    for model, epochs in {"dnn": 10, "lstm": 200, "gru": 200, "bilstm": 40, "bigru": 40}.items():
        assert one[model] == pytest.approx(per_epoch[model] * epochs), model
    assert one["lstm_gru"] == pytest.approx(one["lstm"] + one["gru"])
    assert schedule.expected_epochs({"recipe": "converge", "epochs": 300}) == schedule.CONVERGED_EPOCHS
    assert schedule.expected_epochs({"recipe": "paper", "epochs": 300}) == 300
    assert schedule.expected_epochs(settings, own, "bigru") == 40
    missing = dataclasses.replace(study, recipe={k: v for k, v in study.recipe.items() if k != "budget"})
    with pytest.raises(ParamsError, match=r"study\.yaml: recipe\.budget=None"):
        schedule.training_seconds(["gru"], missing, 1000, 1, settings)
    no_dense = dataclasses.replace(study, recipe={**study.recipe, "budget": {
        **study.recipe["budget"], "epochs": {"recurrent": 200, "bidirectional": 40}}})
    with pytest.raises(ParamsError, match=r"recipe\.budget\.epochs=.*exactly the model families"):
        schedule.training_seconds(["gru"], no_dense, 1000, 1, settings)


@pytest.mark.slow  # a TensorFlow child process: about 6 s
def test_the_speed_probe_times_this_machines_training(child_processes):
    from gaitlib.study.eta import speed_probe

    seconds = speed_probe(1)
    assert 0 < seconds < 60 and np.isfinite(seconds)


def test_the_first_eta_of_a_rerun_of_the_quick_plan_is_the_last_batch_replayed(tmp_path, study):
    """The quick study's real plan, with a fake batch.json in which every job took 1.3 x its estimate: the first
    ETA is the plan's wall time at that pace, on 2 slots; a batch whose stamps all match expects almost nothing."""
    from gaitlib.common.config import load_profile
    from gaitlib.study.job_plan import plan

    out = tmp_path / "outputs"
    jobs = plan(out, load_profile("quick", study), "", [1, 2], list(study.model_names))
    assert len(jobs) > 40
    rng = np.random.default_rng(0)
    wall = {job.name: job.estimate * 1.3 * rng.uniform(0.9, 1.1) for job in jobs}
    _record(out, "quick", wall, wall, {job.name: job.estimate for job in jobs})
    needs = dependencies(jobs)
    forecast = Forecast(jobs, needs, 2, machine_pace(out, "quick"))
    replayed = plan_seconds(wall, needs, 2)
    assert forecast.first == pytest.approx(replayed, rel=0.1)
    assert 0.45 * sum(wall.values()) < forecast.first < 0.6 * sum(wall.values())  # two slots kept busy
    assert Forecast(jobs, needs, 1, machine_pace(out, "quick")).first == pytest.approx(sum(wall.values()),
                                                                                       rel=0.1)
    assert Forecast(jobs, needs, 2, machine_pace(out, "quick"), runs=["report"]).first < 200


def test_the_eta_corrects_itself_by_the_jobs_that_finish():
    jobs = [FakeJob("a", 100.0), FakeJob("b", 100.0), FakeJob("c", 100.0), FakeJob("d", 100.0)]
    forecast = Forecast(jobs, {}, 1, Pace())
    assert forecast.first == pytest.approx(400.0)
    forecast.finished("a", 200.0, ran=True)  # twice as slow as expected
    slower = forecast.remaining()
    assert 300.0 < slower < 600.0 and forecast.correction > 1.5
    assert forecast.correction == pytest.approx((forecast.prior + 200) / (forecast.prior + 100))
    forecast.finished("b", 0.0, ran=False)  # skipped: says nothing of the pace
    assert forecast.correction == pytest.approx((forecast.prior + 200) / (forecast.prior + 100))
    # a running job that reports half its trainings done has half its (corrected) time left
    half = forecast.remaining({"c": (10.0, 0.5)})
    assert half == pytest.approx(forecast.correction * 150.0)


def test_a_job_reports_its_seed_and_epoch_atomically(tmp_path, monkeypatch):
    path = tmp_path / ".batch" / "progress" / "train_case2_bigru-proposed.json"
    monkeypatch.setattr(progress_module, "EVERY_S", 3600.0)  # only a new training writes at once
    reporter = JobProgress(path)
    reporter.training(2, 5, "seed 3")
    reporter.epoch(140)  # within EVERY_S of the last write: kept in memory
    found = read_progress(path)
    assert found["what"] == "seed 3" and found["epoch"] == 0 and found["updated"] <= time.time()
    monkeypatch.setattr(progress_module, "EVERY_S", 0.0)
    reporter.epoch(140)
    found = read_progress(path)
    assert progress_text(found) == "seed 3/5, epoch 140" and fraction_done(found) == pytest.approx(0.4)
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]  # no scratch file left
    reporter.training(3, 7, "gru seed 1")
    assert progress_text(read_progress(path)) == "gru seed 1 (4/7)"
    JobProgress(None).training(0, 1, "seed 1")  # run by hand: reports nothing, fails nothing
    monkeypatch.delenv(progress_module.PROGRESS_VARIABLE, raising=False)
    assert progress_module.job_progress().path is None
    monkeypatch.setenv(progress_module.PROGRESS_VARIABLE, str(path))
    assert progress_module.job_progress().path == path
    assert read_progress(tmp_path / "none.json") is None and fraction_done(None) == 0.0


def test_the_line_shows_running_jobs_counts_their_seeds_and_marks_a_silent_one(tmp_path, monkeypatch):
    from gaitlib.study.progress_line import ProgressLine

    monkeypatch.setattr(progress_module, "EVERY_S", 0.0)

    jobs = [FakeJob("train case2 bigru-proposed", 500.0), FakeJob("baselines case1", 100.0),
            FakeJob("report", 50.0)]
    needs = {"report": {"train case2 bigru-proposed", "baselines case1"}}
    screen = io.StringIO()
    line = ProgressLine(jobs, needs, 2, Pace(), tmp_path / "progress", file=screen)
    assert line.forecast.first == pytest.approx(550.0) and "ETA 9 min" in screen.getvalue()
    for job in jobs[:2]:
        line.start(job)
    reporter = JobProgress(line.progress_file(jobs[0]))  # what the job's kernel writes
    reporter.training(2, 5, "seed 3")
    reporter.epoch(140)
    line.started["baselines case1"] -= 3600  # an hour without a report, 100 s expected
    line.tick()
    shown = screen.getvalue().split("\r")[-1]
    assert "ETA " in shown and "train case2 bigru-proposed: seed 3/5, epoch 140 | " in shown
    assert "baselines case1 (no progress for 60 min)" in shown
    assert "warning  baselines case1: no progress for 60 min" in screen.getvalue()
    assert line.bar.n == pytest.approx(500.0 * 2 / 5)  # two finished seeds of five count
    jobs[0].status, jobs[0].seconds = "ok", 400.0
    line.finish(jobs[0], "     ok  train case2 bigru-proposed in 400 s")
    assert line.bar.n == pytest.approx(500.0) and not line.progress_file(jobs[0]).exists()
    line.close()


def test_progress_files_stay_outside_every_run_folder(tmp_path):
    from gaitlib.study.runner import Runner

    runner = Runner(tmp_path / "outputs", "gaitlib", 1, force=False)
    job = FakeJob("train case1 dnn-proposed", 1.0)
    path = Path(runner._environment(job)[progress_module.PROGRESS_VARIABLE])
    assert path.parent == tmp_path / "outputs" / ".batch" / "progress"
    assert progress_module.PROGRESS_VARIABLE not in runner._environment()
    assert "runs" not in path.parts and "seed" not in "".join(path.parent.parts)


def test_both_training_paths_tell_the_epochs_and_train_the_same(study, keras_training):
    from gaitlib import models
    from gaitlib.models import training

    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(64, 3)).astype("float32"), rng.normal(size=(64, 6)).astype("float32")
    options = {"loss": "mse", "learning_rate": 1e-2, "batch_size": 16, "epochs": 3, "verbose": False, "seed": 1}
    for fast in (True, False):
        told, losses = [], []
        for progress in (told.append, None):
            training.set_seed(study.seed)
            history = training.fit(models.build_model("dnn", (8,)), x, y, fast=fast, progress=progress,
                                   **options)
            losses.append(history["loss"].to_numpy())
        assert told == [1, 2, 3], (fast, told)
        np.testing.assert_array_equal(losses[0], losses[1])  # watching changes no number


def test_clock_reads_like_a_person_would_say_it():
    assert [clock(s) for s in (40, 600, 3840, -5)] == ["40 s", "10 min", "1 h 04 min", "0 s"]
    # seconds under a minute, whole; then minutes, to the nearest; from an hour, hours and two-digit minutes
    assert [clock(s) for s in (0.4, 12.6, 59, 60)] == ["0 s", "13 s", "59 s", "1 min"]
    assert [clock(s) for s in (89, 91, 3569, 3600, 3660, 36000)] == ["1 min", "2 min", "59 min", "1 h 00 min",
                                                                     "1 h 01 min", "10 h 00 min"]


@pytest.mark.parametrize("seconds", [0, 35, 59, 600, 2460, 3780, 3840, 36000])
def test_read_clock_is_clocks_inverse_to_its_precision(seconds):
    """The ETA tools read what the progress line printed: to the second under a minute, else to the minute."""
    assert read_clock(clock(seconds)) == (seconds if seconds < 60 else round(seconds / 60) * 60)


@pytest.mark.parametrize("text", ["?", "", "soon", "1 h 03"])
def test_read_clock_refuses_other_text(text):
    assert read_clock(text) is None


def test_the_load_is_the_cpu_time_the_probes_threads_wanted_over_what_they_got():
    from gaitlib.study.eta import load_of

    assert load_of(wall=1.0, cpu=4.0, slots=4) == pytest.approx(1.0)  # a core each
    assert load_of(wall=1.0, cpu=2.0, slots=4) == pytest.approx(2.0)  # 4 threads on 2 cores
    assert load_of(wall=2.0, cpu=0.5, slots=1) == pytest.approx(4.0)  # one thread, a quarter of a core
    assert load_of(wall=1.5, cpu=2.0, slots=3) == pytest.approx(2.25)
    assert load_of(wall=1.0, cpu=0.5, slots=0) == pytest.approx(2.0)  # no slots: one thread
    assert load_of(wall=1.0, cpu=1.1, slots=1) == 1.0 and load_of(wall=1.0, cpu=0.0, slots=2) == 1.0


def test_the_load_probe_gives_its_threads_and_measured_seconds_to_the_load(monkeypatch):
    from gaitlib.study import eta

    seen = []
    monkeypatch.setattr(eta, "load_of", lambda wall, cpu, slots: seen.append((wall, cpu, slots)) or 2.5)
    assert eta.load_factor(3, seconds=0.05) == 2.5
    [(wall, cpu, slots)] = seen
    assert slots == 3 and wall > 0 and cpu > 0


@pytest.mark.slow  # timing-dependent: how the machine's cores are shared while it runs
def test_the_load_probe_sees_more_slots_than_cores():
    from gaitlib.study.eta import load_factor

    cores = len(os.sched_getaffinity(0))
    alone = load_factor(1, seconds=0.3)
    crowded = load_factor(4 * cores, seconds=0.3)
    assert crowded > 2.0 and crowded > alone, (alone, crowded)  # 4 threads a core: about 4
