"""What notebooks/03_baselines runs: every baseline fitted on a case's training tasks, written to
baselines/case<k>/<name>/ with the same files as a learned run's seed (its controller.npz included)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterable

import pandas as pd

from gaitlib.baselines import (
    BASELINE_NAMES,
    BasisModel,
    BasisSelection,
    check_baseline_name,
    check_study_baseline_params,
    fit_baseline,
)
from gaitlib.baselines.export import baseline_controller_content
from gaitlib.common.config import (
    Study,
    load_baseline_params,
    load_case,
    load_yaml,
)
from gaitlib.common.locks import writes_output_folder
from gaitlib.common.provenance import file_sha256
from gaitlib.common.runs import (
    Staging,
    baseline_dir,
    data_dir,
    write_csv,
    write_yaml,
)
from gaitlib.data.preprocess import (
    Targets,
    load_targets,
    personal_reference_of,
)
from gaitlib.deploy.controller_files import controller_of, write_controller
from gaitlib.evaluation.run_outputs import RunOutputs


class BaselineResults(dict):
    """What ``run_baselines`` returns: ``{name: errors frame}`` (as before), plus the basis model's CV.

    ``selection``: the BasisSelection (None when the basis model was not run); ``cv``: its
    table (as written to cv.csv); ``orders``: the chosen orders (as in orders.yaml).
    """

    def __init__(self, errors: dict[str, pd.DataFrame], selection: BasisSelection | None = None):
        super().__init__(errors)
        self.selection = selection

    @property
    def cv(self) -> pd.DataFrame | None:
        return None if self.selection is None else self.selection.table

    @property
    def orders(self) -> dict[str, Any] | None:
        return None if self.selection is None else self.selection.summary()


@writes_output_folder
def run_baselines(output_dir: Path | str, case: int | str, study: Study,
                  names: Iterable[str] = BASELINE_NAMES, params: dict[str, Any] | None = None,
                  targets: Targets | None = None) -> BaselineResults:
    """Fit each baseline on the case's training tasks; write baselines/case<k>/<name>/; return errors frames.

    The basis model's orders are cross-validated on this case's training tasks within
    params' ``cv`` grid in every run (``select_basis_orders``); its folder also gets
    ``cv.csv`` (the CV table, ``chosen`` marking the pick) and ``orders.yaml``. Each folder
    is written through a scratch folder that replaces the old one only when complete.
    """
    names = list(names)
    for name in names:
        check_baseline_name(name)  # fail before writing anything
    params = load_baseline_params(study) if params is None else params
    if "basis" in names:
        check_study_baseline_params(params)  # fail on fixed orders, a bad grid or tolerance before writing anything
    targets = load_targets(output_dir, study) if targets is None else targets
    train_tasks = load_case(case, study)
    targets_file = data_dir(output_dir) / "targets.csv"
    targets_sha256 = file_sha256(targets_file) if targets_file.is_file() else None  # what the tables pair on
    errors, selection = {}, None
    personal = personal_reference_of(output_dir, study, targets.tasks)  # what makes the controllers personalizable
    for name in names:
        model = fit_baseline(name, targets, train_tasks, study, params)
        spec, arrays = baseline_controller_content(model, study, train_tasks=train_tasks, personal=personal)
        outputs = RunOutputs.of_controller(controller_of(spec, arrays), targets, train_tasks, study)
        errors[name] = outputs.errors
        final = baseline_dir(output_dir, case, name)
        final.parent.mkdir(parents=True, exist_ok=True)
        with Staging(final, checksums=True) as tmp:  # its files' digests: a later change is seen
            write_controller(tmp / "controller.npz", spec, arrays)
            outputs.write(tmp)
            run_params = model.get_params()
            if isinstance(model, BasisModel):
                selection = model.selection
                write_csv(selection.table, tmp / "cv.csv")
                write_yaml(selection.summary(), tmp / "orders.yaml")
                run_params = {**run_params, "orders": "chosen by cross-validation: cv.csv, orders.yaml"}
            write_yaml({"baseline": name, "case": str(case), "synthetic": bool(targets.synthetic),
                        "targets_sha256": targets_sha256, "train_tasks": [list(t) for t in train_tasks],
                        "params": run_params}, tmp / "params.yaml")
    return BaselineResults(errors, selection)


def load_basis_selection(output_dir: Path | str, case: int | str) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A finished run's basis-model CV: (cv.csv as a frame, orders.yaml as a dict)."""
    folder = baseline_dir(output_dir, case, "basis")
    for name in ("cv.csv", "orders.yaml"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder / name}: not found; run notebooks/03_baselines.ipynb "
                                    f"with output_dir={str(output_dir)!r}, case={case!r} first")
    return pd.read_csv(folder / "cv.csv"), load_yaml(folder / "orders.yaml")
