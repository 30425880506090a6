"""The explorer: any trained run's joint angles at any (speed, incline) in its trained range, redrawn live, beside
the data at the nearest grid task, the baselines and a personalized controller; and a continuous walk, with the
phase, speed and incline an EKF estimates from it online through the chosen controller, against the truth.

``Explorer`` holds the state and computes what is drawn (tested without a browser); ``Explorer.widget()`` wires it
to ipywidgets for a notebook or Voilà (``make explore``)."""

from __future__ import annotations

import base64
import json
import time
from pathlib import Path

import numpy as np

from gaitlib.common.config import task_key
from gaitlib.common.runs import GRID_FILE, data_dir
from gaitlib.deploy.walking import continuous_walk
from gaitlib.evaluation.estimation import Settings, load_settings
from gaitlib.evaluation.run_models import RunModel, find_run_models

from .estimate import (
    Estimate,
    WalkTruth,
    estimate_walk,
    model_residuals,
    recorded_walk,
    study_residuals,
    synthetic_walk,
)
from .sources import SEED_MEAN, SeedMean, StudyData, chosen_controller, read_strides_csv
from .view import PHASE, Curves, PhaseFigure, png, walk_figure, y_limits

PERSONAL_SOURCES = ("none", "held-out subject", "CSV file")
OVERLAID_BASELINES = ("basis", "interp")  # drawn beside every run, from their controllers
WALK_STRIDES = 12
SYNTHETIC_WALK = "synthetic"  # the walk choice of the ramp walk through the chosen controller itself


def _signed(value: float, unit: str, digits: int) -> str:
    return f"{value:+.{digits}f} {unit}"


class Explorer:
    """The explorer's state on one study's output folder: the chosen run and seed, the query, the personalization."""

    def __init__(self, output_dir: Path | str, model: str = "", case: int | None = None, encoding: str = "linear",
                 seed: int | str = SEED_MEAN, speed_mps: float | None = None, incline_deg: float | None = None,
                 export_dir: Path | str | None = None):
        self.output_dir = Path(output_dir)
        self.data = StudyData(self.output_dir)
        self.runs = find_run_models(self.output_dir)
        if not any(run.kind == "model" for run in self.runs):
            raise FileNotFoundError(f"{self.output_dir / 'runs'}: no trained run with a controller.npz; run the "
                                    "study first (make study)")
        self.export_dir = Path(export_dir) if export_dir else self.output_dir / "explore"  # exports, saved figures
        self.personal_note = ""
        self.personal_controller = None
        self.redraw_seconds: list[float] = []
        self.walk_seconds: list[float] = []  # per walk drawn: the estimate, the figure and its PNG
        self.walk_choice, self.measurement_set = SYNTHETIC_WALK, ""  # "": the first of params' measurement_sets
        self._settings: Settings | None = None
        self._residuals: dict[tuple, tuple[str, tuple[np.ndarray, np.ndarray]]] = {}  # per run and seed
        self._figures: dict[int, PhaseFigure] = {}
        self._overlays: dict[int, dict] = {}  # per case: the overlaid baselines' controllers
        self._limits = y_limits(self.data.targets.mean, self.data.targets.se, self.data.joints)
        self.choose(self._find(model, case, encoding), seed)
        calibration = self.data.calibration_task()
        low_s, high_s = self.controller.trained_ranges["speed_mps"]
        low_i, high_i = self.controller.trained_ranges["incline_deg"]
        self.speed_mps = float(np.clip(calibration[0] if speed_mps is None else speed_mps, low_s, high_s))
        self.incline_deg = float(np.clip(calibration[1] if incline_deg is None else incline_deg, low_i, high_i))

    # ---- choosing -------------------------------------------------------------------------------------------
    def _find(self, model: str, case: int | None, encoding: str) -> RunModel:
        """The run named by model ('lstm_gru', 'lstm_gru-proposed' or a baseline's name), case and encoding; the
        first that fits (a learned run first)."""
        for run in self.runs:
            names = {run.model, f"{run.model}-{run.loss}"}
            if (not model or model in names) and (case is None or run.case == case) and run.encoding == encoding:
                return run
        known = sorted({f"{r.name} (case {r.case}, {r.encoding})" for r in self.runs})
        raise ValueError(f"{self.output_dir}: no trained run model={model!r} case={case!r} encoding={encoding!r} "
                         f"(trained: {', '.join(known)})")

    def choose(self, run: RunModel, seed: int | str | None = SEED_MEAN) -> None:
        """Draw ``run`` at ``seed`` (or the seeds' mean) from now on; the personalization is dropped. A run of one
        seed (a baseline) is that seed, whichever is asked."""
        self.run, self.seed = run, (run.seeds[0] if len(run.seeds) == 1 else seed)
        self.controller = chosen_controller(run, self.seed)
        self._merged = None  # the seeds' mean as one Controller, made when the walk's estimate first needs it
        if run.case not in self._overlays:  # read once per case: switching runs only looks them up
            self._overlays[run.case] = {r.model: r.controller(clamp=True) for r in self.runs if r.kind == "baseline"
                                        and r.case == run.case and r.model in OVERLAID_BASELINES}
        self.baselines = self._overlays[run.case]
        self.personal_controller, self.personal_note = None, ""
        if run.case not in self._figures:
            trained = [task_key(*t) for t in self.controller.train_tasks]
            others = [t for t in self.data.targets.tasks if t not in trained]
            self._figures[run.case] = PhaseFigure(self.data.joints, trained, self._case_test(run.case, others),
                                                  self._limits)
        self.figure = self._figures[run.case]

    def _case_test(self, case: int, fallback: list) -> list:
        """The case's test tasks (data/grid.json), else every grid task it did not train on."""
        path = data_dir(self.output_dir) / GRID_FILE
        try:
            return [task_key(*t) for t in json.loads(path.read_text())["cases"][f"case{case}"]["test"]]
        except (OSError, KeyError, ValueError, TypeError):
            return fallback

    def personalize(self, source: str, subject: str = "", n_strides: int = 5, csv_path: str = "",
                    method: str = "recommended", calibration: tuple[float, float] | None = None) -> None:
        """Personalize the chosen controller from a held-out subject's first ``n_strides`` calibration strides, or
        from a CSV of strides (``sources.read_strides_csv``) recorded at ``calibration`` (speed m/s, incline deg)."""
        if source not in PERSONAL_SOURCES:
            raise ValueError(f"source={source!r}: expected one of {PERSONAL_SOURCES}")
        if source == "none":
            self.personal_controller, self.personal_note = None, ""
            return
        speed, incline = calibration or self.data.calibration_task()
        if source == "held-out subject":
            strides = self.data.subject_strides(subject, n_strides, task_key(speed, incline))
            where = f"{len(strides)} stride(s) of {subject}"
        else:
            strides = read_strides_csv(csv_path, self.data.joints)
            where = f"{len(strides)} stride(s) from {Path(csv_path).name}"
        self.personal_controller = self.controller.personalized(strides, speed, incline, method)
        chosen = self.personal_controller.personal
        methods = ", ".join(chosen.get("methods", [chosen["method"]]))
        self.personal_note = f"personalized ({method} -> {methods}) from {where} at {speed:g} m/s, {incline:+g} deg"

    # ---- what is drawn --------------------------------------------------------------------------------------
    def curves(self, speed_mps: float | None = None, incline_deg: float | None = None) -> Curves:
        """Everything one view draws at the query (the current one unless given): the controller's own error
        (ValueError naming the input and the trained range) when the query is outside the trained range."""
        speed = self.speed_mps if speed_mps is None else float(speed_mps)
        incline = self.incline_deg if incline_deg is None else float(incline_deg)
        model = self.controller(PHASE, incline, speed)
        personal = None if self.personal_controller is None else self.personal_controller(PHASE, incline, speed)
        baselines = {name: curve(PHASE, incline, speed) for name, curve in self.baselines.items()}
        return Curves(speed, incline, model, self.data.nearest(speed, incline), baselines, personal)

    def seed_label(self) -> str:
        if self.run.kind == "baseline":
            return "one fit"
        return f"mean of {len(self.run.seeds)} seeds" if self.seed == SEED_MEAN else f"seed {self.seed}"

    def title(self, curves: Curves) -> str:
        data = curves.data
        offset = (f"{_signed(data.speed_offset_mps, 'm/s', 2)}, {_signed(data.incline_offset_deg, 'deg', 1)}")
        return (f"{self.run.label}, {self.seed_label()}: {curves.speed_mps:.2f} m/s, {curves.incline_deg:+.1f} deg"
                f" | data: {data.task[0]:g} m/s, {data.task[1]:+g} deg ({offset} from the query)")

    def set_query(self, speed_mps: float, incline_deg: float) -> None:
        self.curves(speed_mps, incline_deg)  # raises, leaving the query as it was, when it is out of range
        self.speed_mps, self.incline_deg = float(speed_mps), float(incline_deg)

    def draw(self, titled: bool = True) -> tuple[bytes, str]:
        """The live view's PNG at the current query (with its title drawn in, unless ``titled`` is False), and the
        title."""
        start = time.perf_counter()
        curves = self.curves()
        title = self.title(curves)
        image = self.figure.update(curves, title if titled else "")
        self.redraw_seconds.append(time.perf_counter() - start)
        return image, title

    # ---- the walk and its online estimate --------------------------------------------------------------------
    @property
    def settings(self) -> Settings:
        """params/estimation.yaml of the study's params folder, read when the walk is first drawn."""
        if self._settings is None:
            self._settings = load_settings(self.data.study.params_dir)
        return self._settings

    def measurement_sets(self) -> list[str]:
        return list(self.settings.measurement_sets)

    def walk_choices(self) -> list[tuple[str, str]]:
        """(label, choice) of every walk the tab offers: the synthetic ramp walk, then each recorded walk of the
        study's data file when it has any (``StudyData.recorded_walks``)."""
        choices = [("synthetic ramp walk (through the model: exact truth)", SYNTHETIC_WALK)]
        return choices + [(f"recorded: {label}", key) for key, label in self.data.recorded_walk_labels().items()]

    def choose_walk(self, choice: str | None = None, measurement_set: str | None = None) -> None:
        """The walk drawn from now on (a ``walk_choices`` choice) and what its filter measures (a key of
        params/estimation.yaml ``measurement_sets``); ValueError naming the choice when it is not offered."""
        if choice is not None and choice != self.walk_choice:
            known = [key for _, key in self.walk_choices()]
            if choice not in known:
                raise ValueError(f"walk {choice!r}: not offered (walks: {', '.join(known)})")
            self.walk_choice = choice
        if measurement_set is not None:
            if measurement_set not in self.settings.measurement_sets:
                raise ValueError(f"{self.settings.path}: no measurement set {measurement_set!r} "
                                 f"(measurement_sets: {', '.join(self.settings.measurement_sets)})")
            self.measurement_set = measurement_set

    def walk_truth(self) -> WalkTruth:
        if self.walk_choice == SYNTHETIC_WALK:
            return synthetic_walk(self.controller, WALK_STRIDES, self.settings.sample_rate_hz)
        return recorded_walk(self.data.recorded_walk(self.walk_choice))

    def residuals(self) -> tuple[str, tuple[np.ndarray, np.ndarray]]:
        """The chosen controller's residuals for R, and where they came from: the study's rule on the data's
        strides at its training tasks (``estimate.study_residuals``), else, when the strides cannot be read (the
        data file moved), on the targets' mean there (``estimate.model_residuals``)."""
        key = (self.run.name, self.run.case, self.run.encoding, self.seed)
        if key not in self._residuals:
            note = ""
            try:
                found = study_residuals(self._measuring(), self.data.gait(), self.data.study.params_dir)
            except (OSError, ValueError, KeyError) as err:  # the strides are gone: the targets are still here
                found, note = None, f" (strides unreadable: {err})"
            source = "the training strides (the study's rule)"
            if found is None:
                found, source = model_residuals(self._measuring(), self.data.targets), f"the targets' means{note}"
            self._residuals[key] = (source, found)
        return self._residuals[key]

    def estimate(self, walk: WalkTruth | None = None) -> Estimate:
        """The EKF along the chosen walk with the chosen controller as measurement model; R: the IMU noise plus
        the controller's residuals on its training tasks (``residuals``), Q by params' rule."""
        source, residuals = self.residuals()
        measurement_set = self.measurement_set or self.measurement_sets()[0]
        return estimate_walk(self._measuring(), walk or self.walk_truth(), measurement_set, self.settings,
                             residuals, source)

    def _measuring(self):
        """The chosen controller as one ``Controller`` (the seeds' mean merged into one), what the EKF measures by."""
        if isinstance(self.controller, SeedMean):
            if self._merged is None:
                self._merged = self.controller.as_controller()
            return self._merged
        return self.controller

    def walk(self):
        """The chosen walk with the online estimate beside its truth: its figure. The synthetic walk runs F7's
        ramps over the trained range through the chosen controller (and the personalized one, when chosen)."""
        truth = self.walk_truth()
        estimate = self.estimate(truth)
        label = f"{self.run.label}, {self.seed_label()}"
        measuring = f"the EKF measuring {', '.join(self.settings.measurement_sets[estimate.measurement_set])}"
        if truth.synthetic:
            ranges = self.controller.trained_ranges
            speeds, inclines = ranges["speed_mps"], ranges["incline_deg"]
            inputs = truth.truth.rename(columns={"phase_rate_hz": "stride_rate_hz"}).assign(
                stride=np.cumsum(np.isin(np.arange(len(truth.time_s)), truth.heel_strikes)))
            walk = inputs.assign(**truth.angles_deg)
            personal = (None if self.personal_controller is None
                        else continuous_walk(self.personal_controller, inputs))
            title = (f"{label}: a continuous walk, speed {speeds[0]:g}-{speeds[1]:g} m/s and incline "
                     f"{inclines[0]:+g} to {inclines[1]:+g} deg and back, 1 stride/s; {measuring}")
            return walk_figure(walk, self.data.joints, title, personal, estimate)
        strides = np.cumsum(np.isin(np.arange(len(truth.time_s)), truth.heel_strikes))
        walk = truth.truth.assign(stride=strides, **truth.angles_deg)
        title = f"{label}: a recorded walk, {truth.label}; {measuring}"
        return walk_figure(walk, self.data.joints, title, None, estimate, walk_label="recorded")

    def walk_png(self) -> bytes:
        """The walk tab's image; its time (the filter's run, the figure and the PNG) is kept in ``walk_seconds``."""
        start = time.perf_counter()
        image = png(self.walk())
        self.walk_seconds.append(time.perf_counter() - start)
        return image

    # ---- export ---------------------------------------------------------------------------------------------
    def _stem(self) -> str:
        seed = "-mean" if self.seed == SEED_MEAN else ("" if self.seed is None else f"-seed{self.seed}")
        return f"case{self.run.case}-{self.run.name}{seed}"

    def export_csv(self, path: Path | str | None = None) -> Path:
        """The curves on screen as CSV (phase, then per joint the model, personalized, data mean and SE, baselines)."""
        path = Path(path) if path else (self.export_dir / f"curve-{self._stem()}-{self.speed_mps:.2f}mps-"
                                                          f"{self.incline_deg:+.1f}deg.csv")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.curves().frame(self.data.joints, "model").to_csv(path, index=False)
        return path

    def export_controller(self, path: Path | str | None = None) -> Path:
        """The personalized controller as a controller.npz (one seed: the seeds' mean has no single file)."""
        if self.personal_controller is None:
            raise ValueError("no personalized controller: personalize first")
        if self.seed == SEED_MEAN:
            raise ValueError("the seeds' mean is several controllers: choose one seed to export its personalized "
                             "controller.npz")
        path = Path(path) if path else self.export_dir / f"controller-{self._stem()}-personalized.npz"
        return self.personal_controller.save(path)

    def save_figures(self, folder: Path | str | None = None) -> list[Path]:
        """The live view and the walk as PNG files (what a headless run of the notebook leaves)."""
        folder = Path(folder) if folder else self.export_dir
        folder.mkdir(parents=True, exist_ok=True)
        image, _ = self.draw()
        phase_file, walk_file = folder / "explore.png", folder / "explore-walk.png"
        phase_file.write_bytes(image)
        walk_file.write_bytes(self.walk_png())
        return [phase_file, walk_file]


QUERY_KEYS = {"model": str, "case": int, "encoding": str, "seed": str, "speed_mps": float, "incline_deg": float}


def query_choice(query: str) -> dict[str, object]:
    """The choice a page address asks for (Voilà gives the kernel its ``QUERY_STRING``), e.g.
    ``?model=bilstm_bigru&case=2&speed_mps=1.05&incline_deg=6.5``: each key of ``QUERY_KEYS`` once, converted;
    ``seed`` is ``mean`` or a seed number. ValueError naming the key at fault; '' asks for nothing."""
    from urllib.parse import parse_qs

    try:
        asked = parse_qs(query or "", keep_blank_values=True, strict_parsing=bool(query))
    except ValueError as err:
        raise ValueError(f"page address ?{query}: not a query string ({err})") from None
    choice: dict[str, object] = {}
    for key, values in asked.items():
        if key not in QUERY_KEYS:
            raise ValueError(f"page address ?{query}: unknown key {key!r} (known: {', '.join(QUERY_KEYS)})")
        if len(values) != 1:
            raise ValueError(f"page address ?{query}: {key} given {len(values)} times")
        kind, value = QUERY_KEYS[key], values[0]
        if key == "seed" and value != SEED_MEAN:
            kind = int
        try:
            choice[key] = kind(value)
        except ValueError:
            raise ValueError(f"page address ?{query}: {key}={value!r} is not a number") from None
    return choice


def page_query() -> str:
    """The page address's query string when Voilà serves the notebook, else ''. A kernel Voilà started ahead of any
    request (``preheat_kernel``, notebooks/explore-config/voila.json: it has imported and read what every page needs)
    waits here for its page's request."""
    import os

    if os.environ.get("VOILA_PREHEAT") == "True":
        from voila.utils import wait_for_request

        wait_for_request()
    return os.environ.get("QUERY_STRING", "")


def download_link(path: Path, text: str) -> str:
    """An HTML link that downloads ``path``'s bytes from the page itself (Voilà serves no files of ours)."""
    kind = "text/csv" if path.suffix == ".csv" else "application/octet-stream"
    payload = base64.b64encode(path.read_bytes()).decode()
    return f'<a download="{path.name}" href="data:{kind};base64,{payload}">{text}</a> (also saved as {path})'
