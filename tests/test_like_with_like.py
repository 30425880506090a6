"""Only like with like: runs made with another profile are never paired for a verdict, and the report says
which profile made which runs (issue: a user's ordinary second batch with another profile)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pandas as pd
import yaml

from conftest import KERNEL, REPO


def test_a_second_batch_with_another_profile_makes_its_claims_not_comparable(smoke_batch, tmp_path):
    source, _ = smoke_batch  # dnn (three losses) and gru, both cases, profile smoke
    out = tmp_path / "outputs"
    shutil.copytree(source, out, symlinks=True)
    repo = tmp_path / "repo"
    for name in ("gaitlib", "notebooks", "params"):
        shutil.copytree(REPO / name, repo / name, ignore=shutil.ignore_patterns("__pycache__"))
    profile = yaml.safe_load((repo / "params" / "profiles" / "smoke.yaml").read_text())
    (repo / "params" / "profiles" / "other.yaml").write_text(yaml.safe_dump({**profile, "epochs": 1}))
    command = [sys.executable, "-m", "gaitlib.batch", "--profile", "other", "--models", "dnn", "--cases", "1",
               "--only", "main", "--jobs", "2", "--output-dir", str(out), "--kernel", KERNEL]
    env = {**os.environ, "PYTHONPATH": f"{repo}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    done = subprocess.run(command, cwd=repo, capture_output=True, text=True, timeout=1800, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    made = yaml.safe_load((out / "runs" / "case1" / "dnn-proposed" / "seed1" / "params.yaml").read_text())
    assert made["profile"] == "other"
    comparisons = pd.read_csv(out / "tables" / "comparisons.csv")
    mixed = comparisons[(comparisons["a"] == "gru-proposed") & (comparisons["b"] == "dnn-proposed")]
    assert mixed.set_index("case")["comparable"].to_dict() == {"1": "not comparable (profile, training)", "2": "yes"}
    alike = comparisons[(comparisons["a"] == "dnn-proposed") & (comparisons["b"] == "dnn-mae")]
    assert (alike["comparable"] == "yes").all()  # both made with the second profile
    claims = pd.read_csv(out / "tables" / "claims.csv").set_index("id")
    assert claims.loc[1, "verdict"] == "not run"  # LSTM is missing: not run comes first
    assert "not comparable (profile, training)" in claims.loc[1, "numbers"]
    assert claims.loc[4, "verdict"] != "not comparable (profile, training)"  # the DNN's losses are alike
    details = pd.read_csv(out / "tables" / "claims_detail.csv")
    gru = details[(details["a"] == "gru-proposed") & (details["b"] == "dnn-proposed")]
    verdicts = dict(zip(gru["case"].astype(str), gru["verdict"]))
    assert verdicts["1"] == "not comparable (profile, training)" and not verdicts["2"].startswith("not comparable")
    index = (out / "reports" / "index.html").read_text()
    assert "profile other" in index and "profile smoke" in index  # one line per profile, with its runs
    assert "case1 gru-proposed" in index
    assert "runs made with 2 profiles" in (out / "tables" / "results.md").read_text()
