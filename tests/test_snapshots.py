"""Regression snapshots of what is deterministic (NumPy/SciPy only, no TensorFlow).

Committed files under tests/snapshots/:

- ``synthetic_targets.json``: a summary of the seed-42 synthetic stand-in after preprocessing
  (per task and joint: mean, min/max and their phase index, a few samples, mean and max SE,
  n_subjects; strides kept after stepsout and dropped as outliers), so that a silent change
  in the generator, the loader or the preprocessing fails;
- ``baselines_E.json``: each baseline's E per case (mean over the case's test tasks of g,
  averaged over hip, knee and ankle; and per joint), with the basis model's chosen orders;
- ``basis_cv_case<k>.csv``: the basis model's cross-validation table per case.

Numbers are compared with a relative tolerance of 1e-9 (and 1e-9 absolute for values near 0).
After an intended change, regenerate them and commit the diff:

    .venv/bin/python -m pytest tests/test_snapshots.py --update-snapshots
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gaitlib import baselines
from gaitlib.common.config import load_case
from gaitlib.data.preprocess import outlier_mask
from gaitlib.evaluation.metrics import g_per_task

SNAPSHOTS = Path(__file__).resolve().parent / "snapshots"
RTOL = ATOL = 1e-9
UPDATE = "pytest tests/test_snapshots.py --update-snapshots"
CASES = (1, 2)
SAMPLES = (0, 37, 74, 111, 149)  # phase indices whose values are stored as they are


@pytest.fixture(scope="module")
def update(request) -> bool:
    try:
        return bool(request.config.getoption("--update-snapshots"))
    except ValueError:  # the option is registered in tests/conftest.py
        return False


def _flatten(value, prefix: str = "") -> dict[str, object]:
    """{'a/b/0': leaf}: nested dicts and lists to paths, so that a mismatch can be named."""
    if isinstance(value, dict):
        return {k: v for key, item in value.items() for k, v in _flatten(item, f"{prefix}{key}/").items()}
    if isinstance(value, list):
        return {k: v for i, item in enumerate(value) for k, v in _flatten(item, f"{prefix}{i}/").items()}
    return {prefix.rstrip("/"): value}


def _same(expected, actual) -> bool:
    if isinstance(expected, bool) or isinstance(actual, bool) or isinstance(expected, str):
        return expected == actual
    if isinstance(expected, (int, float)) and isinstance(actual, (int, float)):
        if math.isnan(expected) or math.isnan(actual):
            return math.isnan(expected) and math.isnan(actual)
        return math.isclose(expected, actual, rel_tol=RTOL, abs_tol=ATOL)
    return expected == actual


def _fail(path: Path, problems: list[str]) -> None:
    shown = "\n  ".join(problems[:15]) + (f"\n  ... and {len(problems) - 15} more" if len(problems) > 15 else "")
    pytest.fail(f"{path.name} differs from the snapshot (rtol {RTOL:g}, atol {ATOL:g}):\n  {shown}\n"
                f"If the change is intended, regenerate the snapshots with `{UPDATE}` "
                f"(or `.venv/bin/python -m {UPDATE}`) and commit tests/snapshots/.", pytrace=False)


def check_json(name: str, content: dict, update: bool, folder: Path = SNAPSHOTS) -> None:
    path = folder / name
    content = json.loads(json.dumps(content))  # plain types, as they will be read back
    if update:
        folder.mkdir(exist_ok=True)
        path.write_text(json.dumps(content, indent=1, sort_keys=False) + "\n")
        return
    if not path.is_file():
        pytest.fail(f"{path}: no snapshot yet; write it with `{UPDATE}`", pytrace=False)
    expected, actual = _flatten(json.loads(path.read_text())), _flatten(content)
    problems = [f"{key}: missing now" for key in expected if key not in actual]
    problems += [f"{key}: new (not in the snapshot)" for key in actual if key not in expected]
    problems += [f"{key}: snapshot {expected[key]!r}, now {actual[key]!r}"
                 for key in expected if key in actual and not _same(expected[key], actual[key])]
    if problems:
        _fail(path, problems)


def check_csv(name: str, frame: pd.DataFrame, update: bool, folder: Path = SNAPSHOTS) -> None:
    path = folder / name
    if update:
        folder.mkdir(exist_ok=True)
        frame.to_csv(path, index=False)
        return
    if not path.is_file():
        pytest.fail(f"{path}: no snapshot yet; write it with `{UPDATE}`", pytrace=False)
    expected = pd.read_csv(path)
    actual = frame.reset_index(drop=True)
    problems = []
    if list(expected.columns) != list(actual.columns):
        problems.append(f"columns: snapshot {list(expected.columns)}, now {list(actual.columns)}")
    elif len(expected) != len(actual):
        problems.append(f"rows: snapshot {len(expected)}, now {len(actual)}")
    else:
        for column in expected.columns:
            for row, (want, got) in enumerate(zip(expected[column].tolist(), actual[column].tolist())):
                if not _same(want, got):
                    problems.append(f"row {row}, {column}: snapshot {want!r}, now {got!r}")
    if problems:
        _fail(path, problems)


def test_a_shift_fails_and_says_how_to_update(tmp_path):
    content = {"knee": {"max": 60.17, "argmax": 109}, "flags": [True, False]}
    check_json("x.json", content, update=True, folder=tmp_path)
    check_json("x.json", {"knee": {"max": 60.17 * (1 + 1e-12), "argmax": 109}, "flags": [True, False]},
               update=False, folder=tmp_path)  # within the tolerance
    with pytest.raises(pytest.fail.Exception, match=r"(?s)knee/max: snapshot 60\.17, now 60\.18.*"
                                                    r"pytest tests/test_snapshots\.py --update-snapshots"):
        check_json("x.json", {"knee": {"max": 60.18, "argmax": 109}, "flags": [True, False]}, update=False,
                   folder=tmp_path)
    frame = pd.DataFrame({"fourier_order": [4, 6], "g_mean": [2.5, 2.4], "chosen": [False, True]})
    check_csv("x.csv", frame, update=True, folder=tmp_path)
    check_csv("x.csv", frame.copy(), update=False, folder=tmp_path)
    with pytest.raises(pytest.fail.Exception, match=r"row 1, chosen: snapshot True, now False.*"):
        check_csv("x.csv", frame.assign(chosen=[True, False]), update=False, folder=tmp_path)
    with pytest.raises(pytest.fail.Exception, match="no snapshot yet"):
        check_csv("y.csv", frame, update=False, folder=tmp_path)


# ------------------------------------------------------------------ (a) the synthetic targets

def targets_summary(result, study) -> dict:
    targets, gait = result.targets, result.gait
    summary = {"seed": study.seed, "joints": list(targets.joints), "n_phase": int(targets.mean.shape[1]),
               "subjects": gait.subjects, "strides_after_stepsout": {}, "outliers_dropped": {}, "tasks": {}}
    for joint in targets.joints:
        pooled = [np.concatenate([gait.strides[(s,) + task][joint] for s in gait.subjects
                                  if (s,) + task in gait.strides]) for task in gait.tasks]
        summary["strides_after_stepsout"][joint] = int(sum(len(p) for p in pooled))
        summary["outliers_dropped"][joint] = int(sum((~outlier_mask(p, study.outlier_sd)).sum() for p in pooled))
    for t, (speed, incline) in enumerate(targets.tasks):
        entry = {}
        for j, joint in enumerate(targets.joints):
            curve, se = targets.mean[t, :, j], targets.se[t, :, j]
            entry[joint] = {"mean": float(curve.mean()), "min": float(curve.min()), "argmin": int(curve.argmin()),
                            "max": float(curve.max()), "argmax": int(curve.argmax()),
                            "at": {str(i): float(curve[i]) for i in SAMPLES},
                            "se_mean": float(se.mean()), "se_max": float(se.max()),
                            "n_subjects": int(targets.n_subjects[t, j])}
        summary["tasks"][f"{speed:g} m/s, {incline:g} deg"] = entry
    return summary


def test_synthetic_targets_snapshot(synthetic_outputs, study, update):
    _, result = synthetic_outputs
    assert result.gait.synthetic and result.targets.synthetic
    check_json("synthetic_targets.json", targets_summary(result, study), update)


# ------------------------------------------------------------------ (b) baseline E, (c) basis CV

@pytest.fixture(scope="module")
def fitted(synthetic_outputs, study):
    """Per case: each baseline fitted on the case's training tasks, as run_baselines fits them."""
    _, result = synthetic_outputs
    return {case: {name: baselines.fit_baseline(name, result.targets, load_case(case, study), study)
                   for name in baselines.BASELINE_NAMES} for case in CASES}


def test_baseline_errors_snapshot(synthetic_outputs, study, fitted, update):
    _, result = synthetic_outputs
    targets = result.targets
    content = {}
    for case in CASES:
        train = load_case(case, study)
        test = targets.select([t for t in targets.tasks if t not in train])
        content[f"case{case}"] = {"n_test_tasks": len(test.tasks)}
        for name, model in fitted[case].items():
            g = g_per_task(test, baselines.predict_targets(model, test))  # (test tasks, joints)
            entry = {"E": float(g.mean(axis=0).mean()),
                     **{joint: float(g[:, j].mean()) for j, joint in enumerate(targets.joints)}}
            if name == "basis":
                entry["orders"] = model.selection.orders
            content[f"case{case}"][name] = entry
    check_json("baselines_E.json", content, update)


@pytest.mark.parametrize("case", CASES)
def test_basis_cv_snapshot(fitted, case, update):
    selection = fitted[case]["basis"].selection
    assert selection is not None and selection.table["chosen"].sum() == 1
    check_csv(f"basis_cv_case{case}.csv", selection.table, update)
