"""The `estimation` part through the batch (docs/estimation.md): notebook 08 run by papermill on a smoke study of the
stand-in, its results read by the report (T11); and on a data file without continuous walks (LocoHub), an explicit
empty result instead of a failed batch."""

from __future__ import annotations

import pandas as pd
import pytest
import yaml

from conftest import LOCOHUB_SUBJECT, copy_outputs, failed_logs, run_batch

pytestmark = pytest.mark.slow

SUBJECT = "AB01"


@pytest.fixture(scope="module")
def estimated(smoke_batch, tmp_path_factory):
    """The GRU's main runs on Case 1, one LOSO fold (AB01 held out) and the estimation part on both, on a copy of
    conftest's ``smoke_batch``: its preprocessing, the GRU's Case 1 runs and the baselines are done there (the batch
    skips them), so the LOSO fold, the estimation jobs and the report run."""
    out = copy_outputs(smoke_batch[0], tmp_path_factory.mktemp("estimation") / "outputs")
    done = run_batch(out, "--models", "gru", "--only", "main", "loso", "estimation", "--loso-subjects", SUBJECT,
                     "--jobs", "2", timeout=1500)
    return out, done


def test_notebook_08_runs_in_the_batch_and_its_results_reach_the_report(estimated):
    out, done = estimated
    assert done.returncode == 0, failed_logs(out, done)
    assert "estimation AB01" in done.stdout and "estimation case1" in done.stdout
    fold = out / "estimation" / "loso"
    for model in ("gru", "basis", "interp"):  # every model of the fold estimates the held-out subject's walks
        walks = pd.read_csv(fold / model / SUBJECT / "walks.csv")
        assert len(walks) and set(walks["model"]) == {model}
        assert walks["phase_rmse_pct"].between(0, 50).all(), walks  # scored in % of the cycle, wrapped
        assert (walks["subject"] == SUBJECT).all()  # only the subject the fold never saw
    params = yaml.safe_load((fold / "gru" / SUBJECT / "params.yaml").read_text())
    noise = params["noise"]["seed 1 hip"]  # R and Q recorded with the results, per seed and measurement set
    assert noise["rows"] == ["hip_deg", "hip_velocity_deg_s"] and min(noise["R"]) > 0 and min(noise["Q_per_s"]) > 0
    main = pd.read_csv(out / "estimation" / "case1" / "gru" / "walks.csv")
    assert len(main) and main["seed"].notna().all()
    table = pd.read_csv(out / "tables" / "T11_estimation.csv")
    assert {"basis", "gru"} <= set(table["model"])
    assert table.iloc[0]["model"] == "basis"  # the anchor row first
    executed = list((out / "estimation").rglob("08_estimation.ipynb"))
    assert executed, "the executed notebook is kept beside its results"
    assert "T11" in (out / "reports" / "index.html").read_text()


def test_a_file_without_continuous_walks_gives_an_empty_result(locohub_study):
    """conftest's ``locohub_study`` runs the estimation part too (``LocoHubStudy.ARGS``): on its LocoHub file, which
    has no continuous walks, the fold's job and the cases' succeed with an empty result that says why."""
    out, done = locohub_study.out, locohub_study.first
    assert done.returncode == 0, failed_logs(out, done)
    for job in (f"estimation {LOCOHUB_SUBJECT}", "estimation case1", "estimation case2"):
        assert f"ok  {job}" in done.stdout, done.stdout[-3000:]
    folder = out / "estimation" / "loso" / "gru" / LOCOHUB_SUBJECT
    params = yaml.safe_load((folder / "params.yaml").read_text())
    assert params["result"].startswith("no continuous walks in ")
    assert pd.read_csv(folder / "walks.csv").empty
