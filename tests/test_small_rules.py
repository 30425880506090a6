"""Smaller rules of the study's trust: fixed basis orders refused in LOSO as in the main study, the search's
validation tasks bounded when a run is resolved, and a walk that carries its own stride rate."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from gaitlib.common import config
from gaitlib.common.config import ParamsError
from gaitlib.deploy.walking import walk_inputs
from gaitlib.study.training import resolve_run


def test_loso_refuses_fixed_basis_orders_before_writing(tmp_path, monkeypatch):
    from gaitlib.study import generalization

    fixed = {"basis": {"fourier_order": 3, "speed_degree": 1, "incline_degree": 3}}
    monkeypatch.setattr(config, "load_baseline_params", lambda study: fixed)
    with pytest.raises(ParamsError, match="fixed 'basis' orders"):
        generalization.run_loso("", tmp_path / "out", model="basis", profile="smoke")
    assert not (tmp_path / "out" / "loso").exists()


@pytest.mark.parametrize("held", [14, 20])
def test_validation_tasks_are_bounded_when_the_run_is_resolved(held):
    with pytest.raises(ParamsError, match=f"validation_tasks = {held} .* between 1 and 13"):
        resolve_run(1, "dnn", "proposed", "smoke", overrides={"tune": True, "validation_tasks": held})
    assert resolve_run(1, "dnn", "proposed", "smoke", overrides={"tune": True, "validation_tasks": 13})
    # Without the search the setting is not used, so it is not held against the run.
    assert resolve_run(1, "dnn", "proposed", "smoke", overrides={"tune": False, "validation_tasks": 14})


def test_a_walk_carries_its_stride_rate():
    slow, fast = walk_inputs(strides=4, stride_rate_hz=1.0), walk_inputs(strides=4, stride_rate_hz=2.0)
    assert (slow["stride_rate_hz"] == 1.0).all() and (fast["stride_rate_hz"] == 2.0).all()
    np.testing.assert_allclose(fast["time_s"].to_numpy() * 2, slow["time_s"].to_numpy())


def _errors(scale: float, seeds=(1, 2, 3, 4, 5), case: int = 1, loss: str = "proposed") -> pd.DataFrame:
    rows = [(case, "dnn", loss, "model", s, 1.0, incline, "test", joint, scale * (1 + 0.1 * s))
            for s in seeds for incline in (2.5, 7.5) for joint in ("hip", "knee", "ankle")]
    return pd.DataFrame(rows, columns=["case", "model", "loss", "kind", "seed", "speed", "incline", "split", "joint",
                                       "g"])


def test_periodic_against_linear_is_a_paired_comparison(study):
    from gaitlib.evaluation.comparisons import compare_pairs, comparisons_table

    compared = compare_pairs(_errors(2.0), study, periodic=_errors(1.0))
    comparison = compared[(1, "dnn-proposed-periodic", "dnn-proposed")]
    interval, p = comparison.interval, comparison.p_improvement
    assert interval.value == pytest.approx(0.5) and interval.n_seeds == 5
    assert comparison.differs == "" and comparison.n_failed == 0
    assert interval.ci_low == pytest.approx(0.5) and p == 1.0  # every periodic seed below every linear one
    row = comparisons_table(compared).set_index(["a", "b"]).loc[("dnn-proposed-periodic", "dnn-proposed")]
    assert row["comparable"] == "yes"
    fewer = compare_pairs(_errors(2.0), study, periodic=_errors(1.0, seeds=(1, 2)))
    assert fewer[(1, "dnn-proposed-periodic", "dnn-proposed")].interval.n_seeds == 2  # paired on the common seeds


def test_t9_shows_no_ci_from_fewer_than_min_seeds():
    from gaitlib.evaluation.continuity_tables import _ci_from_enough_seeds
    from gaitlib.evaluation.statistics import MIN_SEEDS, Interval

    assert np.isnan(_ci_from_enough_seeds(Interval(1.0, 0.9, 1.1, MIN_SEEDS - 1)).ci_low)
    assert _ci_from_enough_seeds(Interval(1.0, 0.9, 1.1, MIN_SEEDS)).ci_low == 0.9


def test_the_report_jobs_outputs_are_exactly_what_it_writes(tmp_path, study):
    """The batch watches tables/ by the names ``table_files`` gives: each must be written (else the report would
    rerun every time), and every file written must be watched (else a hand edit would reach the report)."""
    from gaitlib.common.config import list_cases
    from gaitlib.evaluation.study_tables import table_files, write_tables
    from gaitlib.report.results import write_results_summary

    written = write_tables(tmp_path, study) + [write_results_summary(tmp_path, study)]
    assert sorted(p.name for p in written) == sorted(table_files(list_cases(study)))


def test_a_smaller_loso_budget_is_said_wherever_loso_is_shown(tmp_path):
    import yaml

    from gaitlib.evaluation.loso_tables import loso_budget_note, loso_made

    for subject, epochs in (("AB01", 30), ("AB02", 30)):
        folder = tmp_path / "loso" / "new-person" / "dnn" / subject
        folder.mkdir(parents=True)
        (folder / "params.yaml").write_text(yaml.safe_dump({"profile": "quick", "training": {"epochs": epochs},
                                                            "gaitlib_source": "x"}))
    made = loso_made(tmp_path, "new person", "dnn", ["AB01", "AB02"])
    assert made == "quick, 30 epochs (main runs 300)"
    note = loso_budget_note(pd.DataFrame({"made_with": [made, "-"]}))
    assert "smaller budget than the main runs (quick, 30 epochs (main runs 300))" in note
    assert loso_budget_note(pd.DataFrame({"made_with": ["smoke", "-"]})) == ""
