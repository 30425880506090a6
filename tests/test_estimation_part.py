"""The estimation part (docs/estimation.md): R and Q rules, metrics and kidnap recovery on constructed cases,
T11's intervals, the job plan and stamps."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from gaitlib.evaluation import estimation as scores
from gaitlib.evaluation import estimation_tables as tables

PARAMS = Path(__file__).resolve().parents[1] / "params"


@pytest.fixture(scope="module")
def settings():
    return scores.load_settings(PARAMS)


@dataclass
class FakeWalk:
    """A walk at a constant stride time: phase linear between heel strikes."""

    heel_strikes: np.ndarray
    n: int
    subject: str = "AB01"
    trial: str = "t"
    side: str = "right"
    ramped: bool = False
    speed: float = 1.0
    incline: float = 0.0
    angles_deg: dict = field(default_factory=dict)

    @property
    def time_s(self):
        return np.arange(self.n) / 100.0

    @property
    def speed_mps(self):
        return np.full(self.n, self.speed)

    @property
    def incline_deg(self):
        return np.full(self.n, self.incline)

    def truth(self) -> pd.DataFrame:
        strikes = self.heel_strikes
        phase = np.full(self.n, np.nan)
        rate = np.full(self.n, np.nan)
        for a, b in zip(strikes[:-1], strikes[1:]):
            phase[a:b] = (np.arange(a, b) - a) / (b - a)
            rate[a:b] = 100.0 / (b - a)
        return pd.DataFrame({"time_s": self.time_s, "phase": phase, "phase_rate_hz": rate,
                             "speed_mps": self.speed_mps, "incline_deg": self.incline_deg})


class FakeController:
    trained_ranges = {"speed_mps": (0.8, 1.2), "incline_deg": (-10.0, 10.0)}


def test_q_follows_the_rule(settings):
    q = scores.process_noise(FakeController(), settings)
    cross = settings.cross_s
    expected = [settings.phase_q, (settings.phase_rate_hz[1] - settings.phase_rate_hz[0]) ** 2 / cross["phase_rate_hz"],
                0.4 ** 2 / cross["speed_mps"], 20.0 ** 2 / cross["incline_deg"]]
    assert np.allclose(q, expected)


def test_offset_states_add_their_q_and_initial_state_only_when_set(settings, tmp_path):
    import dataclasses
    import shutil

    import yaml

    from gaitlib.common.validation import ParamsError

    assert settings.offsets is None  # params/estimation.yaml: none (measured, not adopted)
    plain_q, (plain_x0, plain_p0) = scores.process_noise(FakeController(), settings, ("hip", "knee")), \
        scores.initial_state(FakeController.trained_ranges, settings, ("hip", "knee"))
    assert plain_q.shape == (4,) and plain_x0.shape == (4,) and plain_p0.shape == (4, 4)
    chosen = dataclasses.replace(settings, offsets=scores.Offsets(sd_deg=5.0, limit_deg=15.0, cross_s=60.0))
    q = scores.process_noise(FakeController(), chosen, ("hip", "knee"))
    np.testing.assert_allclose(q, [*plain_q, 10.0 ** 2 / 60.0, 10.0 ** 2 / 60.0])  # range +- sd: (2 sd)^2 / cross_s
    x0, p0 = scores.initial_state(FakeController.trained_ranges, chosen, ("hip", "knee"))
    np.testing.assert_array_equal(x0, [*plain_x0, 0.0, 0.0])
    np.testing.assert_array_equal(np.diag(p0), [*np.diag(plain_p0), 25.0, 25.0])
    folder = tmp_path / "params"
    shutil.copytree(PARAMS, folder)
    raw = yaml.safe_load((folder / "estimation.yaml").read_text())
    raw["offsets"] = {"sd_deg": 5.0, "limit_deg": 15.0, "cross_s": 60.0}
    (folder / "estimation.yaml").write_text(yaml.safe_dump(raw))
    assert scores.load_settings(folder).offsets == chosen.offsets
    raw["offsets"]["limit_deg"] = -1
    (folder / "estimation.yaml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ParamsError, match=r"estimation.yaml: offsets.limit_deg=-1: expected a positive number"):
        scores.load_settings(folder)


def test_r_is_the_residual_mean_square_plus_the_imu_noise(settings):
    """A model that is exactly the strides minus 2 deg: R's angle row is 4 + the IMU's variance."""
    phase = np.linspace(0, 1, scores.N_PHASE)
    curve = 20 * np.sin(2 * np.pi * phase)

    class Model:
        joints = ("hip", "knee", "ankle")

        def __call__(self, ph, incline, speed, extrapolate=True):
            ph = np.asarray(ph)
            return np.stack([20 * np.sin(2 * np.pi * ph) - 2.0] * 3, axis=-1)

        def velocity(self, ph, incline, speed, rate, extrapolate=True):
            ph = np.asarray(ph)
            return np.stack([rate * 40 * np.pi * np.cos(2 * np.pi * ph)] * 3, axis=-1)

    from gaitlib.deploy.estimator import CausalVelocity

    def velocity():
        return CausalVelocity(settings.sample_rate_hz, settings.cutoff_hz)

    strides = {(1.0, 0.0): {"hip": np.tile(curve, (5, 1))}}
    r = scores.measurement_noise(Model(), ("hip",), strides, settings, velocity)
    assert r[0] == pytest.approx(4.0 + settings.angle_noise_deg ** 2)
    gain = velocity().noise_gain()
    imu = settings.angle_noise_deg ** 2 * gain
    assert r[1] > imu  # the differentiator's smoothing is in it, not only the noise
    # the lag: read where the measurement model reads the velocity (phase - rate x lag), little is left of it;
    # read at the phase, it dominates the residual
    import dataclasses

    assert settings.velocity_lag_modelled and settings.velocity_lag_s == pytest.approx(velocity().lag_s)
    unmodelled = dataclasses.replace(settings, velocity_lag_modelled=False)
    r_unmodelled = scores.measurement_noise(Model(), ("hip",), strides, unmodelled, velocity)
    assert r[1] - imu < 0.05 * (r_unmodelled[1] - imu), (r, r_unmodelled)


def test_relock_settings_are_read_and_named_when_wrong(settings, tmp_path):
    import shutil

    import yaml

    from gaitlib.common.validation import ParamsError
    from gaitlib.deploy.relock import RelockSettings

    assert isinstance(settings.relock, RelockSettings) and settings.relock.sd == (0.02, 0.1, 0.2, 2.5)
    folder = tmp_path / "params"
    shutil.copytree(PARAMS, folder)
    path = folder / "estimation.yaml"
    raw = yaml.safe_load(path.read_text())
    for block, match in (({**raw["relock"], "ratio": 0}, r"relock: relock.ratio=0: expected a positive number"),
                         ({**raw["relock"], "windows": 2}, r"relock: \['windows'\]: expected a mapping of"),
                         (None, None)):
        path.write_text(yaml.safe_dump({**raw, "relock": block}))
        if match is None:
            assert scores.load_settings(folder).relock is None  # null: no relocking
        else:
            with pytest.raises(ParamsError, match=match):
                scores.load_settings(folder)
    path.write_text(yaml.safe_dump({**raw, "velocity_filter": {"cutoff_hz": 8.0, "lag_modelled": "yes"}}))
    with pytest.raises(ParamsError, match=r"velocity_filter.lag_modelled='yes': expected true or false"):
        scores.load_settings(folder)


def test_metrics_on_a_constructed_walk():
    walk = FakeWalk(np.array([10, 110, 210, 310]), 330)
    truth = walk.truth()
    estimate = np.stack([truth["phase"].fillna(0) + 0.02, truth["phase_rate_hz"].fillna(1.0),
                         np.full(walk.n, 1.1), np.full(walk.n, 3.0)], axis=-1)
    found = scores.walk_scores(walk, estimate)
    window = scores.scored_samples(walk)
    assert window == slice(110, 311)
    assert found["phase_rmse_pct"] == pytest.approx(2.0, abs=0.05)  # wrapped: no 98 % errors at the boundary
    assert found["speed_rmse_mps"] == pytest.approx(0.1)
    assert found["incline_rmse_deg"] == pytest.approx(3.0)


def test_kidnap_recovery_on_constructed_traces(settings):
    strikes = np.arange(0, 1001, 100)  # ten strides of 1 s
    walk = FakeWalk(strikes, 1001)
    plain = np.zeros((walk.n, 4))
    plain[:, 0] = walk.truth()["phase"].fillna(0)
    trial = scores.KidnapTrial(0, 0, 250, 0.5, np.zeros(4))
    kidnapped = plain.copy()
    kidnapped[250:400, 0] += 0.3  # back within the tolerance 1.5 strides after the reset
    found = scores.recovery(walk, plain, kidnapped, trial, settings)
    assert found["recovered_1"] == 0.0 and found["recovered_3"] == 1.0 and found["recovered_5"] == 1.0
    assert found["recovery_strides"] == pytest.approx(1.5)
    kidnapped[900] += 0.1  # a late slip: not recovered, whatever k
    found = scores.recovery(walk, plain, kidnapped, trial, settings)
    assert found["recovered_5"] == 0.0


def test_wilson_interval():
    share, low, high = tables.wilson_interval(99, 100)
    assert share == 0.99 and low == pytest.approx(0.9455, abs=1e-3) and high == pytest.approx(0.9982, abs=1e-3)
    assert np.isnan(tables.wilson_interval(0, 0)[0])


def _rows(settings, values: dict[str, list[float]]) -> pd.DataFrame:
    rows = []
    for model, per_subject in values.items():
        for number, value in enumerate(per_subject):
            rows.append({"part": "loso", "model": model, "seed": 1.0 if model != "basis" else np.nan, "set": "hip",
                         "subject": f"AB0{number}", "phase_rmse_pct": value, "speed_rmse_mps": 0.1,
                         "incline_rmse_deg": 1.0, "skipped": 0, "resets": 0, "kidnap_resets": 0,
                         "relocks": 0, "kidnap_relocks": 0,
                         **{c: 1 for k in settings.kidnap.recover_strides
                            for c in (f"kidnap_trials_{k}", f"recovered_{k}")}})
    return pd.DataFrame(rows)


def test_t11_intervals_and_the_anchor(study, settings):
    basis = [4.0, 5.0, 6.0, 5.0]
    rows = _rows(settings, {"basis": basis, "dnn": [2.0, 2.7, 3.0, 2.4]})
    table = tables.t11_table(".", study, rows)
    assert list(table["model"]) == ["basis", "dnn"]  # the anchor row first
    anchor, dnn = table.iloc[0], table.iloc[1]
    half = 3.1824463 * np.std(basis, ddof=1) / 2  # t(0.975, 3) x SD / sqrt(4)
    assert anchor["phase_rmse_pct"] == 5.0 and anchor["phase_rmse_pct_ci_high"] == pytest.approx(5.0 + half)
    assert anchor["phase_ratio"] == 1.0
    assert dnn["phase_ratio"] == pytest.approx(0.505)
    assert dnn["phase_ratio_ci_low"] < 0.505 < dnn["phase_ratio_ci_high"] < 1.0  # paired: clearly below the anchor
    assert dnn["kidnap_3"] == 1.0 and dnn["kidnap_3_ci_low"] < 1.0


def test_rank_agreement_finds_a_shared_ranking():
    subjects = [f"s{n}" for n in range(8)]
    rng = np.random.default_rng(0)
    curve = pd.DataFrame({s: [1.0, 2.0, 3.0, 4.0] + rng.normal(0, 0.1, 4) for s in subjects}, index=list("abcd"))
    rho, low, high, models, n = tables.rank_agreement(curve * 2, curve)
    assert rho == pytest.approx(1.0) and low > 0 and models == 4 and n == 8
    rho, *_ = tables.rank_agreement(-curve, curve)
    assert rho == pytest.approx(-1.0)


def test_a_profile_cuts_walks_and_seeds(settings):
    from gaitlib.data.continuous import Walk
    from gaitlib.study.estimation import first_seeds

    strikes = np.array([10, 110, 210, 310])
    walk = Walk("AB01", "t", "right", np.arange(330) / 100.0, {"hip": np.zeros(330)}, strikes,
                np.ones(330), np.zeros(330), False)
    cut = scores.cut_walk(walk, 200)
    assert len(cut.time_s) == 200 and list(cut.heel_strikes) == [10, 110]
    assert list(first_seeds({1: "a", 2: "b"}, 1)) == [1] and list(first_seeds({None: "c"}, 1)) == [None]


def test_the_plan_has_one_estimation_job_per_fold_and_case(tmp_path, study):
    from gaitlib.common.config import load_profile
    from gaitlib.study.job_plan import plan

    profile = load_profile("smoke", study)
    jobs = plan(tmp_path, profile, "", [1], ["dnn"], parts=("estimation",), subjects=["AB01", "AB02"])
    names = {job.name: job for job in jobs}
    sizes = scores.load_settings(study.params_dir).sizes("smoke")
    assert [n for n in names if n.startswith("estimation")] == (
        [f"estimation AB0{k}" for k in (1, 2)][:sizes.subjects] + ["estimation case1"])
    fold = names["estimation AB01"]
    assert tmp_path / "loso" / "new-person" / "dnn" / "AB01" / "controller_seed1.npz" in fold.inputs
    assert tmp_path / "loso" / "new-person" / "basis" / "AB01" / "controller.npz" in fold.inputs
    assert fold.wave < names["report"].wave
    assert set(fold.outputs) <= set(names["report"].inputs)


def test_only_the_estimation_and_preprocessing_stamps_read_estimation_yaml(tmp_path, study):
    from gaitlib.common.config import load_profile
    from gaitlib.study.job_plan import plan
    from gaitlib.study.stamps import Stamps

    jobs = plan(tmp_path, load_profile("smoke", study), "", [1], ["dnn"], subjects=["AB01"])
    stamps = Stamps(tmp_path, study)
    with_it = {job.name for job in jobs if "estimation params" in stamps.stamp(job)}
    assert with_it == {"preprocess"} | {job.name for job in jobs if job.name.startswith("estimation")}
