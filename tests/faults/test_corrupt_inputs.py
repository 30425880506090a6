"""Corrupt inputs: a truncated .mat, a .mat whose strides hold NaN, a damaged parquet, a parquet with a cycle of 149
samples, a params file with a wrong type or an unknown key, a controller.npz truncated or of a newer format version.
Each gets an error that names the file and what is wrong, before any job runs where that is possible, and none
changes a good output folder."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pandas as pd
import pytest

from .conftest import differences, record, said, tree_state
from conftest import KERNEL, REPO

ARGS = ("--profile", "smoke", "--cases", "1", "--models", "gru", "--only", "main", "--kernel", KERNEL)


def _batch(out, *extra, timeout=900):
    return subprocess.run([sys.executable, "-m", "gaitlib.batch", *ARGS, "--output-dir", str(out), *extra],
                          cwd=REPO, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def standin(tmp_path_factory, child_processes):
    """The synthetic stand-in as a .mat, and in LocoHub's parquet format."""
    from gaitlib.common.config import load_study
    from gaitlib.data import load_incline_experiment
    from gaitlib.data.locohub import write_locohub
    from gaitlib.data.synth import write_synthetic

    study = load_study()
    folder = tmp_path_factory.mktemp("standin")
    mat = write_synthetic(folder / "standin.mat", study)
    gait = load_incline_experiment(mat, joints=study.joints)
    parquet = write_locohub(gait, folder / "standin.parquet", study.joints)
    return mat, parquet


def _refused_before_any_job(done, out, before, *named):
    text = done.stdout + done.stderr
    assert done.returncode == 2, text[-3000:]
    assert "ok  " not in text and "FAILED" not in text and "batch: profile" not in text, text[-3000:]  # no job ran
    for part in named:
        assert part in done.stderr, (part, done.stderr[-3000:])
    assert tree_state(out) == before  # not a byte written


def test_a_truncated_mat(standin, copy_of, tmp_path):
    bad = tmp_path / "InclineExperiment.mat"
    bad.write_bytes(standin[0].read_bytes()[: standin[0].stat().st_size // 2])
    out = copy_of()
    before = tree_state(out)
    done = _batch(out, "--data-path", str(bad))
    _refused_before_any_job(done, out, before, str(bad), "truncated file")
    record("a truncated .mat (half of it)", "refuses before any job runs (exit 2); the output folder is untouched",
           f"`error: {said(done.stderr.strip().splitlines()[-1][len('error: '):], 160)}...`", "yes (untouched)")


def test_a_mat_whose_strides_hold_nan(standin, reference, copy_of, tmp_path):
    bad = tmp_path / "InclineExperiment.mat"
    shutil.copy(standin[0], bad)
    with h5py.File(bad, "r+") as handle:
        trial = next(iter(handle["Gaitcycle/AB01"].values()))
        while "kinematics" not in trial:  # the first trial group
            trial = next(iter(trial.values()))
        angles = trial["kinematics/jointangles/right/knee/x"]
        values = angles[()]
        if values.shape[0] == 150:  # MATLAB's layout on disk: samples x strides
            values[:, 3] = np.nan  # stride 4, which stepsout keeps
        else:
            values[3, :] = np.nan
        angles[...] = values
    out = copy_of()
    targets = (out / "data" / "targets.csv").stat().st_mtime_ns
    done = _batch(out, "--data-path", str(bad))
    text = done.stdout + done.stderr
    assert done.returncode == 1, text[-3000:]
    failed = [line for line in done.stdout.splitlines() if line.startswith("FAILED preprocess: ")]
    assert failed and str(bad) in failed[0] and "NaN" in failed[0], text[-3000:]
    assert "NOT RUN train case1 gru-proposed (the preprocessing failed)" in done.stdout
    assert (out / "data" / "targets.csv").stat().st_mtime_ns == targets and differences(reference, out) == []
    record("a .mat whose strides hold NaN (one stride of AB01's knee)",
           "its preprocessing job fails (the NaN are found reading the strides, which no check before the jobs "
           "does); nothing after it runs; the targets and every run folder stay as they were",
           f"`{said(failed[0], 200)}...`", "yes (untouched)")


def _zeroed_inside_a_page(source, bad):
    """The file with 64 bytes zeroed in the middle of the knee column's first data page, the rest intact."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(source).metadata
    names = [meta.schema.column(k).name for k in range(meta.num_columns)]
    column = meta.row_group(0).column(next(k for k, name in enumerate(names) if "knee" in name))
    middle = column.data_page_offset + column.total_compressed_size // 2
    data = bytearray(source.read_bytes())
    data[middle:middle + 64] = bytes(64)
    bad.write_bytes(bytes(data))


DAMAGE = {
    "cut short (half of it, as an interrupted copy leaves it)":
        lambda source, bad: bad.write_bytes(source.read_bytes()[: source.stat().st_size // 2]),
    # Found through the page's CRC, which write_locohub stores and the reader checks. A file whose writer stored
    # no CRC (LocoHub's downloads, pandas' default) cannot be checked so: such damage reads as other numbers.
    "64 bytes zeroed inside a data page (a file written with page checksums)": _zeroed_inside_a_page,
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_parquet(damage, standin, copy_of, tmp_path):
    bad = tmp_path / "cycles.parquet"
    DAMAGE[damage](standin[1], bad)
    out = copy_of()
    before = tree_state(out)
    done = _batch(out, "--data-path", str(bad))
    _refused_before_any_job(done, out, before, str(bad), "not a readable parquet file")
    record(f"a parquet with damaged bytes: {damage}",
           "refuses before any job runs (exit 2); the output folder is untouched",
           f"`error: {said(done.stderr.strip().splitlines()[-1][len('error: '):], 200)}`", "yes (untouched)")


def test_a_parquet_with_a_cycle_of_149_samples(standin, copy_of, tmp_path):
    frame = pd.read_parquet(standin[1])
    first = frame.iloc[0]
    cycle = (frame["subject"] == first["subject"]) & (frame["task_id"] == first["task_id"]) & (
        frame["step"] == first["step"])
    bad = tmp_path / "cycles.parquet"
    frame.drop(index=frame.index[cycle][-1]).to_parquet(bad, index=False)  # its last sample gone: 149 left
    out = copy_of()
    before = tree_state(out)
    done = _batch(out, "--data-path", str(bad))
    _refused_before_any_job(done, out, before, str(bad), "149")
    record("a parquet with a cycle of 149 samples",
           "refuses before any job runs (exit 2); the output folder is untouched",
           f"`error: {said(done.stderr.strip().splitlines()[-1][len('error: '):], 200)}`", "yes (untouched)")


PATCHED_BATCH = textwrap.dedent("""
    import sys
    from pathlib import Path

    import gaitlib.common.config as config

    config.PARAMS_DIR = Path(sys.argv[1])  # a copy of params/ with the faulty file
    from gaitlib.study.batch import main

    sys.exit(main(sys.argv[2:]))
""")


@pytest.mark.parametrize("line, named", [("epochs: two", "epochs='two'"),
                                         ("epoch: 2", "unknown training setting(s) 'epoch'")],
                         ids=["wrong type", "unknown key"])
def test_a_params_file_with_a_wrong_type_or_an_unknown_key(line, named, copy_of, tmp_path, child_processes):
    params = tmp_path / "params"
    shutil.copytree(REPO / "params", params)
    smoke = (params / "profiles" / "smoke.yaml").read_text()
    faulty = params / "profiles" / "faulty.yaml"
    faulty.write_text(smoke.replace("epochs: 2\n", line + "\n", 1))
    out = copy_of()
    before = tree_state(out)
    done = subprocess.run([sys.executable, "-c", PATCHED_BATCH, str(params), "--profile", "faulty", "--output-dir",
                           str(out), "--kernel", KERNEL], cwd=REPO, capture_output=True, text=True, timeout=300)
    _refused_before_any_job(done, out, before, named, str(faulty))
    record(f"a params file with {'a wrong type' if 'two' in line else 'an unknown key'} (`{line}` in a profile)",
           "refuses before any job runs (exit 2); the output folder is untouched",
           f"`{said(done.stderr.strip().splitlines()[-1], 220)}`", "yes (untouched)")


def _newer(source, target):
    """``source``'s controller file as format version 99 would write it."""
    with np.load(source, allow_pickle=False) as npz:
        arrays = {key: npz[key] for key in npz.files}
    spec = json.loads(str(arrays.pop("spec")))
    np.savez(target, spec=np.array(json.dumps({**spec, "version": 99})), **arrays)
    return target


@pytest.mark.parametrize("fault", ["truncated", "newer version"])
def test_a_bad_controller_file_read_by_the_controller_and_the_explorer(fault, reference, copy_of, tmp_path):
    from gaitlib.deploy import controller
    from gaitlib.explore.app import Explorer

    out = copy_of()
    path = out / "runs" / "case1" / "gru-proposed" / "seed1" / "controller.npz"
    if fault == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        expected = f"{path}: not a readable gaitlib-controller file, truncated or damaged"
    else:
        _newer(path, tmp_path / "newer.npz")
        shutil.copy(tmp_path / "newer.npz", path)
        expected = f"{path}: a gaitlib-controller file of format version 99, newer than this gaitlib reads"
    before = tree_state(out)
    with pytest.raises(ValueError) as by_controller:
        controller.load(path)
    assert str(by_controller.value).startswith(expected), by_controller.value
    with pytest.raises(ValueError) as by_explorer:  # it opens on the seeds' mean, which reads every seed
        Explorer(out, model="gru", case=1)
    assert str(by_explorer.value).startswith(expected), by_explorer.value
    assert tree_state(out) == before
    record(f"a controller.npz {'truncated (half)' if fault == 'truncated' else 'of a newer format version (99)'}, "
           "read by gaitlib.deploy.controller.load and by the explorer",
           "both refuse it with ValueError; nothing is written",
           f"`{said(str(by_controller.value), 200)}`", "yes (untouched)")
