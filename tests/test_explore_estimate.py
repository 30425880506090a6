"""The explorer's walk tab estimates phase, speed and incline online (gaitlib.explore.estimate): the EKF with the
chosen controller as measurement model tracks the synthetic walk, Q and R follow params/estimation.yaml, the
estimate is drawn beside the truth, and a recorded walk is offered only when the data file has walks."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from gaitlib.evaluation.estimation import load_settings, process_noise
from gaitlib.explore.estimate import (
    TRUTH_COLUMNS,
    estimate_walk,
    measurement_r,
    model_residuals,
    recorded_walk,
    synthetic_walk,
)

# Phase RMSE bound on the synthetic walk, in % of the cycle, scored from the 2nd heel strike to the last as the study
# scores. That walk is made by the measurement model itself, so its only errors are the sensor's: 1 deg of IMU
# noise (about 0.5 % of the cycle per sample on a hip swinging ~190 deg/cycle, before the filter averages it) and
# the causal velocity's lag, 33 ms at 1 stride/s (params' 8 Hz second-order low-pass plus the backward difference's
# half sample): 3.3 % of the cycle, which the filter weighs against the lag-free angle, so a bias between 0 and
# 3.3 %. Measured: 2.5-3.1 % per stride from the hip alone, 0.9 % from all joints. A filter that loses the phase
# for a stride, runs at the wrong rate or is scored against a shifted truth is far beyond it.
SYNTHETIC_PHASE_RMSE_PCT = 4.0
# Recorded walks of the stand-in: each person's own strides, not the model's mean, stride times that vary. The
# study's goal for the best model is 4.8 %; here the median over five subjects' first walks, since a subject whose
# hip sits far from the population's (the stand-in's AB01, ~7 deg) can lose the filter (20-25 %): the explorer
# only has to show a filter that follows a walk. Measured with the basis model: 2.8-5.3 % for the others.
RECORDED_PHASE_RMSE_PCT = 10.0


def _basis_controller(tmp_path, study, targets):
    """The basis model fitted to ``targets`` on case 1, as a controller: NumPy only, fitted in a moment."""
    from gaitlib import baselines
    from gaitlib.baselines.export import export_baseline
    from gaitlib.common.config import load_case
    from gaitlib.deploy import controller

    tasks = load_case(1, study)
    model = baselines.BasisModel(fourier_order=6, speed_degree=1, incline_degree=3).fit(targets, tasks, study)
    return controller.load(export_baseline(model, tmp_path / "basis.npz", study, train_tasks=tasks))


@pytest.fixture
def structured(tmp_path, study):
    """A basis controller of targets with structure in every direction (tests/test_controller.py's), and them."""
    from gaitlib.data.preprocess import Targets

    phase = np.arange(study.n_phase) / (study.n_phase - 1)
    speed, incline = np.array(study.tasks, dtype=float).T
    mean = np.stack([30 * np.sin(2 * np.pi * (phase[None, :] + j / 5)) * (1 + 0.3 * speed[:, None])
                     + (j + 1) * incline[:, None] + 0.05 * incline[:, None] ** 2 for j in range(3)], axis=-1)
    targets = Targets(list(study.tasks), tuple(study.joints), mean, np.full_like(mean, 1.5),
                      np.full((len(study.tasks), 3), 10), synthetic=True)
    return _basis_controller(tmp_path, study, targets), targets


def test_the_estimate_tracks_the_synthetic_walk(structured, study):
    controller, targets = structured
    settings = load_settings(study.params_dir)
    walk = synthetic_walk(controller, 12, settings.sample_rate_hz)
    assert len(walk.time_s) == 1200 and np.diff(walk.time_s)[0] == pytest.approx(1 / settings.sample_rate_hz)
    estimate = estimate_walk(controller, walk, "hip", settings, model_residuals(controller, targets))
    offsets = 1 if settings.offsets is not None else 0  # the hip's offset state (params/estimation.yaml)
    assert estimate.rows == ("hip_deg", "hip_velocity_deg_s") and estimate.states.shape == (1200, 4 + offsets)
    noise = estimate.measured["hip_deg"] - walk.angles_deg["hip"]
    assert np.std(noise) == pytest.approx(settings.angle_noise_deg, rel=0.1), "the filter must see the IMU's noise"
    assert estimate.scored == slice(100, 1101), "scored from the 2nd heel strike (1 s) to the last (11 s)"
    assert 0 < estimate.rmse["phase_pct"] < SYNTHETIC_PHASE_RMSE_PCT, estimate.caption()
    assert estimate.skipped.sum() == 0 and estimate.resets == 0
    truth = estimate.truth_states()
    np.testing.assert_allclose(truth[:, 2:], walk.truth[["speed_mps", "incline_deg"]].to_numpy())
    assert f"phase {estimate.rmse['phase_pct']:.1f} % of the cycle" in estimate.caption()
    both = estimate_walk(controller, walk, "all", settings, model_residuals(controller, targets))
    assert len(both.rows) == 6 and both.rmse["phase_pct"] < SYNTHETIC_PHASE_RMSE_PCT, both.caption()
    with pytest.raises(ValueError, match="no measurement set 'knee'"):
        estimate_walk(controller, walk, "knee", settings, model_residuals(controller, targets))


def test_q_and_r_follow_params(structured, study):
    """Q: params' rule (range^2 / cross_s; phase its own); R: the IMU noise (through the velocity filter for a
    velocity) plus the model's own squared residual on its training tasks."""
    from gaitlib.deploy.estimator import CausalVelocity

    controller, targets = structured
    settings = load_settings(study.params_dir)
    ranges = controller.trained_ranges
    assert (ranges["speed_mps"], ranges["incline_deg"]) == ((0.8, 1.2), (-10.0, 10.0))
    q = process_noise(controller, settings)
    low, high = settings.phase_rate_hz
    np.testing.assert_allclose(q, [settings.phase_q, (high - low) ** 2 / settings.cross_s["phase_rate_hz"],
                                   0.16 / settings.cross_s["speed_mps"], 400 / settings.cross_s["incline_deg"]])
    angle_rms, velocity_rms = model_residuals(controller, targets)
    assert angle_rms.shape == (3,) and np.all(angle_rms > 0)
    rows = ("hip_deg", "hip_velocity_deg_s", "ankle_deg")
    r = measurement_r(rows, settings, controller.joints, (angle_rms, velocity_rms))
    gain = CausalVelocity(settings.sample_rate_hz, settings.cutoff_hz).noise_gain()
    noise = settings.angle_noise_deg ** 2
    np.testing.assert_allclose(r, [noise + angle_rms[0] ** 2, noise * gain + velocity_rms[0] ** 2,
                                   noise + angle_rms[2] ** 2])
    with pytest.raises(ValueError, match="measurement row 'hip_rad'"):
        measurement_r(("hip_rad",), settings, controller.joints, (angle_rms, velocity_rms))


def test_the_walk_figure_draws_the_estimate_beside_the_truth(structured, study):
    from gaitlib.explore.view import walk_figure

    controller, targets = structured
    settings = load_settings(study.params_dir)
    walk = synthetic_walk(controller, 4, settings.sample_rate_hz)
    estimate = estimate_walk(controller, walk, "hip", settings, model_residuals(controller, targets))
    frame = walk.truth.assign(stride=np.floor(walk.time_s).astype(int), **walk.angles_deg)
    figure = walk_figure(frame, controller.joints, "a walk", estimate=estimate)
    axes = {ax.get_ylabel(): ax for ax in figure.axes}
    phase = {line.get_label(): line.get_ydata() for line in axes["phase (cycles)"].get_lines()}
    np.testing.assert_array_equal(phase["estimate"], estimate.states[:, 0])
    np.testing.assert_array_equal(phase["truth"], walk.truth["phase"])
    error = axes["phase error\n(% of cycle)"].get_lines()[-1].get_ydata()
    np.testing.assert_allclose(error, 100 * estimate.phase_error)
    for name, k in (("speed (m/s)", 2), ("incline (deg)", 3)):
        truth, drawn = (line.get_ydata() for line in axes[name].get_lines())
        np.testing.assert_array_equal(drawn, estimate.states[:, k])
        np.testing.assert_array_equal(truth, walk.truth[TRUTH_COLUMNS[k]])
    assert estimate.caption() in figure.axes[-1].get_xlabel()
    measured = [line for line in axes["hip (deg)"].get_lines() if line.get_label().startswith("measured")]
    assert len(measured) == 1 and not [line for line in axes["knee (deg)"].get_lines()
                                       if line.get_label().startswith("measured")], "only the hip is measured"


def _without_walks(path) -> None:
    """A data file with a Gaitcycle group and no Continuous group."""
    with h5py.File(path, "w") as handle:
        handle.create_group("Gaitcycle/AB01")


def test_a_recorded_walk_is_offered_only_when_the_file_has_walks(outputs_copy, tmp_path, study):
    """The stand-in's data file has Continuous walks: they are offered, and the filter follows one; a file
    without that group offers none, and says why."""
    from gaitlib.explore.sources import StudyData

    data = StudyData(outputs_copy, study)
    walks = data.recorded_walks()
    assert walks, f"the stand-in's data file offers no walk: {data.walks_note}"
    key, walk = next(iter(walks.items()))
    assert key == f"{walk.subject}/{walk.trial}" and walk.subject in data.subjects()
    assert data.recorded_walk_labels()[key].startswith(f"{walk.subject} {walk.trial}")
    controller = _basis_controller(tmp_path, study, data.targets)
    settings = load_settings(study.params_dir)
    truth = recorded_walk(walk)
    known = np.isfinite(truth.truth["phase"].to_numpy())
    assert known.sum() > 0.8 * len(known), "a recording's truth is known between its first and last heel strike"
    residuals = model_residuals(controller, data.targets)
    estimate = estimate_walk(controller, truth, "hip", settings, residuals)
    assert np.isnan(estimate.phase_error[~known]).all() and np.isfinite(estimate.phase_error[known]).all()
    first = {}  # each subject's first walk, of the first five subjects
    for candidate in walks.values():
        if len(first) < 5:
            first.setdefault(candidate.subject, candidate)
    phase_pct = [estimate_walk(controller, recorded_walk(w), "hip", settings, residuals).rmse["phase_pct"]
                 for w in first.values()]
    assert np.median(phase_pct) < RECORDED_PHASE_RMSE_PCT, phase_pct
    with pytest.raises(ValueError, match="no recorded walk 'nobody/none'"):
        data.recorded_walk("nobody/none")
    # the same study on a data file without walks
    _without_walks(tmp_path / "no_walks.mat")
    source = outputs_copy / "data" / "source.json"
    source.write_text(json.dumps(json.loads(source.read_text()) | {"source": str(tmp_path / "no_walks.mat")}))
    bare = StudyData(outputs_copy, study)
    assert bare.recorded_walks() == {} and bare.recorded_walk_labels() == {}
    assert "no_walks.mat: no continuous walks" in bare.walks_note


def test_the_walk_tab_offers_the_recorded_walks_and_draws_the_estimate(smoke_batch, tmp_path, monkeypatch):
    """Shown, the walk tab lists the data file's walks (hidden when it has none), the measurement sets of
    params, and redraws the walk and its estimate for each choice, timing each draw."""
    from gaitlib.explore import explorer_widget
    from gaitlib.explore.app import SYNTHETIC_WALK
    from gaitlib.explore.sources import StudyData

    out, _ = smoke_batch
    widgets = explorer_widget(out, model="basis", case=1, export_dir=tmp_path / "explore")
    assert widgets.walk_image.value == b"" and widgets.explorer.data._walks is None, "read when the tab is shown"
    widgets.tabs.selected_index = 1
    synthetic = widgets.walk_image.value
    assert synthetic[:4] == b"\x89PNG" and widgets.walk_source.layout.display is None
    choices = [value for _, value in widgets.walk_source.options]
    assert choices[0] == SYNTHETIC_WALK and len(choices) > 1
    assert [value for _, value in widgets.measurement.options] == ["hip", "all"]
    assert len(widgets.explorer.walk_seconds) == 1 and "drawn in" in widgets.walk_status.value
    estimate = widgets.explorer.estimate()
    assert estimate.rmse["phase_pct"] < SYNTHETIC_PHASE_RMSE_PCT, estimate.caption()
    # R and Q are the study part's (gaitlib.evaluation.estimation) for the same controller and strides
    from gaitlib.deploy.estimator import CausalVelocity
    from gaitlib.evaluation import estimation

    settings, gait = estimation.load_settings(widgets.explorer.data.study.params_dir), widgets.explorer.data.gait()
    controller = widgets.explorer.controller
    strides = estimation.training_strides(gait, list(gait.subjects), list(controller.train_tasks), ("hip",))
    np.testing.assert_allclose(estimate.measurement_r, estimation.measurement_noise(
        controller, ("hip",), strides, settings, lambda: CausalVelocity(settings.sample_rate_hz, settings.cutoff_hz)))
    np.testing.assert_allclose(estimate.process_q, estimation.process_noise(controller, settings))
    assert "the study's rule" in estimate.r_source
    widgets.measurement.value = "all"
    assert widgets.walk_image.value not in (b"", synthetic) and len(widgets.explorer.walk_seconds) == 2
    assert len(widgets.explorer.estimate().rows) == 6
    widgets.walk_source.value = choices[1]
    assert widgets.explorer.walk_choice == choices[1] and len(widgets.explorer.walk_seconds) == 3
    assert widgets.explorer.walk_truth().label in widgets.walk_source.label
    # a data file without walks: the choice is not offered
    _without_walks(tmp_path / "no_walks.mat")
    monkeypatch.setattr(StudyData, "walks_file", lambda self: tmp_path / "no_walks.mat")
    bare = explorer_widget(out, model="basis", case=1, export_dir=tmp_path / "explore")
    bare.tabs.selected_index = 1
    assert [value for _, value in bare.walk_source.options] == [SYNTHETIC_WALK]
    assert bare.walk_source.layout.display == "none" and "no continuous walks" in bare.walk_status.value
    assert bare.walk_image.value[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="not offered"):
        bare.explorer.choose_walk(choices[1])
