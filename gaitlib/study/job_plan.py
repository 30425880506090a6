"""The study as papermill jobs: which notebook each job runs with which parameters, the files it must leave behind
and the files whose content it reads (preprocessing; every model x case x loss over its seeds and the baselines;
the periodic ablation; one LOSO and one personalization job per held-out subject; the report). Nothing runs here.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

from gaitlib.common.config import load_study
from gaitlib.common.profile import Profile, StudyPart
from gaitlib.common.runs import (
    BASELINE_NAMES,
    ERRORS_SEEDS,
    GRID_FILE,
    PROPOSED,
    RUN_FILES,
    run_dir,
    seed_dir,
    study_runs,
)

BASELINE_OUTPUTS = RUN_FILES
SEED_OUTPUTS = (*RUN_FILES, "history.csv", "model.keras")  # every file of a seed the report or an ensemble reads


@dataclass
class Job:
    name: str                 # e.g. "train case1 dnn-proposed"
    notebook: str             # file under notebooks/
    parameters: dict
    executed: Path            # where the executed notebook goes on success
    outputs: list[Path]       # files that must exist for the job to count as done
    inputs: list[Path] = field(default_factory=list)  # files whose content the job depends on
    wave: int = 0
    data_file: str = ""       # the data file whose identity the job depends on (preprocessing)
    status: str = "pending"
    seconds: float = 0.0
    log: Path | None = None
    why: str = ""             # why it ran: what changed since its last success
    stamp: dict | None = None  # what it ran with, taken before it started
    attempts: int = 0         # papermill runs: more than 1 when a kernel never started (``ran_no_cell``)
    cost: float = 0.0         # expected CPU seconds (gaitlib.study.schedule): the start order and the ETA
    cpu_seconds: float | None = None  # the papermill process's CPU time, its kernel's included (local runs)
    reason: str = ""          # why it failed or stopped, in words (``runner.failure_reason``)
    estimate: float = 0.0     # the cost model's own estimate (``cost`` may be replaced by a measured one)

    def __post_init__(self):
        self.estimate = self.estimate or self.cost

    @property
    def slug(self) -> str:
        return self.name.replace(" ", "_").replace("/", "_")


PARTS = ("main", "continuity", "loso", "personal", "estimation")  # --only: the paper's study; the periodic ablation;
# leave one subject out; personalization inside its folds (docs/study.md 15); online estimation (docs/estimation.md)
# What a batch runs unless --only says otherwise: online estimation is asked for by name until its filter tracks the
# stand-in's held-out subjects (docs/estimation.md, "Status").
DEFAULT_PARTS = ("main", "continuity", "loso", "personal")


def _train_job(out: Path, common: dict, study, case: int, model: str, loss: str, profile: str, part: StudyPart,
               encoding: str, targets: Path) -> Job:
    """One model x loss x case (x phase encoding) over its seeds; ensembles wait for their members."""
    from gaitlib.common.config import load_case

    from .schedule import JOB_START_S, SMALL_JOB_S, training_seconds

    seeds, settings = part.seeds, part.training
    folder = run_dir(out, case, model, loss, encoding)
    members = study.ensembles.get(model, ())
    names = [n for n in SEED_OUTPUTS if not (members and n == "history.csv")]  # an ensemble is never trained
    outputs = [folder / ERRORS_SEEDS] + [seed_dir(out, case, model, loss, s, encoding) / name
                                         for s in seeds for name in names]
    member_inputs = [run_dir(out, case, m, loss, encoding) / ERRORS_SEEDS for m in members]
    member_inputs += [seed_dir(out, case, m, loss, s, encoding) / name for m in members
                      for s in seeds for name in ("params.yaml", "model.keras")]
    parameters = {**common, "case": case, "model": model, "loss": loss, "profile": profile, "seeds": list(seeds)}
    if encoding != "linear":
        parameters["phase_encoding"] = encoding
    rows = len(load_case(case, study)) * study.n_phase
    cost = SMALL_JOB_S["ensemble"] if members else JOB_START_S + training_seconds(
        [model], study, rows, len(seeds), settings, n_inputs=4 if encoding == "periodic" else 3)
    return Job(f"train case{case} {folder.name}", "02_train.ipynb", parameters, folder / "02_train.ipynb", outputs,
               [targets, *member_inputs], wave=2 if members else 1, cost=cost)


def loso_subjects(data_path: str, study) -> list[str]:
    """The held-out subjects, one fold job each: the data file's subjects, or the synthetic file's."""
    from gaitlib.data import DataFileError, data_subjects
    from gaitlib.data.synth import subject_names as synthetic_subjects

    if not data_path:
        return synthetic_subjects(study)
    try:
        return data_subjects(data_path)
    except (DataFileError, OSError) as err:  # the preprocessing job reports the file's fault
        print(f"warning: no leave-one-subject-out jobs: {err}", file=sys.stderr)
        return []


def plan(output_dir: Path, profile: Profile, data_path: str, cases: list[int], models: list[str],
         data_seed: int | None = None, parts: tuple[str, ...] = DEFAULT_PARTS,
         subjects: list[str] | None = None) -> list[Job]:
    """The study's jobs: preprocessing; ``main``: every model x case x loss (all seeds in one job) and
    the baselines; ``continuity``: every learned model with the periodic phase encoding (the
    profile's ``periodic`` seeds); ``loso``: one job per held-out subject, both settings (notebook 05;
    ``subjects``: only those folds, default every subject of the data); then the report."""
    from gaitlib.common.config import list_cases, load_case
    from gaitlib.common.runs import LOSO_BASELINES, fold_dir, loso_dir
    from gaitlib.common.runs import LOSO_SETTINGS as SETTINGS
    from gaitlib.evaluation.study_tables import table_files
    from gaitlib.study.generalization import CURVES, PERSONAL_SETTING, TRAINING_CASE, fold_controller_name

    from .schedule import JOB_START_S, SMALL_JOB_S, training_seconds

    study = load_study()
    out = Path(output_dir)
    targets = out / "data" / "targets.csv"
    common = {"output_dir": str(out), "data_path": data_path}
    data_seed = study.seed if data_seed is None else data_seed
    jobs = [Job("preprocess", "01_preprocess.ipynb", {**common, "data_seed": data_seed},
                out / "data" / "01_preprocess.ipynb",
                [targets, out / "data" / "source.json", out / "data" / "continuity.csv",
                 out / "data" / GRID_FILE], wave=0,
                data_file=data_path, cost=SMALL_JOB_S["preprocess"])]
    if "main" in parts:
        jobs += [_train_job(out, common, study, case, model, loss, profile.name, profile.main, "linear", targets)
                 for case, model, loss in study_runs(study, cases, models)]
        for case in cases:
            folder = out / "baselines" / f"case{case}"
            jobs.append(Job(f"baselines case{case}", "03_baselines.ipynb", {**common, "case": case},
                            folder / "03_baselines.ipynb",
                            [folder / b / name for b in BASELINE_NAMES for name in BASELINE_OUTPUTS]
                            + [folder / "basis" / "cv.csv", folder / "basis" / "orders.yaml"],
                            [targets], wave=1, cost=SMALL_JOB_S["baselines"]))
    if "continuity" in parts:
        jobs += [_train_job(out, common, study, case, model, PROPOSED, profile.name, profile.periodic, "periodic",
                            targets) for case in cases for model in models]
    if "loso" in parts:
        loso_models = [*models, *LOSO_BASELINES]
        folds = loso_subjects(data_path, study) if subjects is None else list(subjects)
        fold = profile.loso
        singles = dict.fromkeys(m for name in models for m in study.ensembles.get(name, (name,)))
        fold_cost = JOB_START_S + training_seconds(singles, study, len(load_case(TRAINING_CASE, study)) * study.n_phase,
                                                   len(fold.seeds), fold.training)
        for subject in folds:  # one job per held-out subject: one training serves both settings
            outputs = [fold_dir(out, setting, m, subject) / name for setting in SETTINGS for m in loso_models
                       for name in ("errors.csv", "params.yaml")]
            outputs += [fold_dir(out, PERSONAL_SETTING, m, subject) / CURVES for m in loso_models]
            outputs += [fold_dir(out, PERSONAL_SETTING, m, subject) / fold_controller_name(seed)
                        for m in loso_models for seed in ((None,) if m in LOSO_BASELINES else fold.seeds)]
            jobs.append(Job(f"loso {subject}", "05_generalization.ipynb",
                            {**common, "setting": "all", "model": loso_models, "profile": profile.name,
                             "seeds": list(fold.seeds), "subject": subject},
                            out / "loso" / "folds" / f"{subject}.ipynb", outputs,
                            [targets, out / "data" / "source.json"], wave=1, cost=fold_cost))
    if "personal" in parts:
        personal_models = [*models, *LOSO_BASELINES]
        folds = loso_subjects(data_path, study) if subjects is None else list(subjects)
        for subject in folds:  # after its LOSO fold, whose population curves it reads (never retrains)
            outputs = [out / "personal" / m / subject / name for m in personal_models
                       for name in ("errors.csv", "params.yaml")]
            curves = [fold_dir(out, PERSONAL_SETTING, m, subject) / CURVES for m in personal_models]
            jobs.append(Job(f"personal {subject}", "06_personalization.ipynb",
                            {**common, "model": personal_models, "subject": subject},
                            out / "personal" / "folds" / f"{subject}.ipynb", outputs,
                            [targets, out / "data" / "source.json", *curves], wave=2, cost=SMALL_JOB_S["personal"]))
    if "estimation" in parts:
        jobs += _estimation_jobs(out, common, study, profile, cases, models, data_path, subjects)
    # The report reads every result file (and each run's params.yaml, for like with like); it writes every
    # table, and rebuilds the combined LOSO files from the folds: all of them watched, edited or deleted.
    results = [o for job in jobs[1:] for o in job.outputs if o.suffix in (".csv", ".yaml")]
    tables_written = [out / "tables" / name for name in table_files(sorted(set(list_cases(study)) | set(cases)))]
    combined = [loso_dir(out, s, m) / "errors.csv" for s in SETTINGS for m in [*models, *LOSO_BASELINES]
                ] if "loso" in parts else []
    jobs.append(Job("report", "04_report.ipynb", {"output_dir": str(out)}, out / "tables" / "04_report.ipynb",
                    [*tables_written, *combined], [targets, out / "data" / "continuity.csv", *results], wave=3,
                    cost=SMALL_JOB_S["report"]))
    return jobs


def _estimation_jobs(out: Path, common: dict, study, profile: Profile, cases: list[int], models: list[str],
                     data_path: str, subjects: list[str] | None) -> list[Job]:
    """docs/estimation.md: one job per LOSO fold (the profile's first ``subjects`` of the folds), reading the
    fold's controllers, and one per case, reading the main runs' seeds and the baselines; none trains anything.
    Missing controllers fail the job, naming the file and what writes it (as a personalization fold does)."""
    from gaitlib.common.runs import LOSO_BASELINES, baseline_dir, fold_dir
    from gaitlib.evaluation.estimation import load_settings
    from gaitlib.study.estimation import RESULT_FILES, estimation_dir
    from gaitlib.study.generalization import PERSONAL_SETTING, fold_controller_name

    from .schedule import SMALL_JOB_S

    sizes = load_settings(study.params_dir).sizes(profile.name)
    names = [*models, *LOSO_BASELINES]
    base = [out / "data" / "targets.csv", out / "data" / "source.json"]
    parameters = {**common, "model": names, "profile": profile.name}
    jobs = []
    folds = loso_subjects(data_path, study) if subjects is None else list(subjects)
    for subject in folds[:sizes.subjects]:
        outputs = [estimation_dir(out, "loso", m, subject) / name for m in names for name in RESULT_FILES]
        controllers = [fold_dir(out, PERSONAL_SETTING, m, subject) / fold_controller_name(seed) for m in names
                       for seed in ((None,) if m in LOSO_BASELINES else profile.loso.seeds[:sizes.seeds])]
        jobs.append(Job(f"estimation {subject}", "08_estimation.ipynb",
                        {**parameters, "part": "loso", "subject": subject},
                        out / "estimation" / "folds" / f"{subject}.ipynb", outputs, [*base, *controllers], wave=2,
                        cost=SMALL_JOB_S["estimation"]))
    for case in cases:
        outputs = [estimation_dir(out, f"case{case}", m) / name for m in names for name in RESULT_FILES]
        controllers = [baseline_dir(out, case, m) / "controller.npz" for m in LOSO_BASELINES]
        controllers += [run_dir(out, case, m, PROPOSED) / ERRORS_SEEDS for m in models]
        controllers += [seed_dir(out, case, m, PROPOSED, s) / "controller.npz" for m in models
                        for s in profile.main.seeds[:sizes.seeds]]
        jobs.append(Job(f"estimation case{case}", "08_estimation.ipynb",
                        {**parameters, "part": "main", "case": case},
                        out / "estimation" / f"case{case}" / "08_estimation.ipynb", outputs,
                        [*base, out / "data" / GRID_FILE, *controllers], wave=2, cost=SMALL_JOB_S["estimation"]))
    return jobs
