"""The study's comparisons A vs B (docs/study.md 12), each made once, on all seeds and again without the failed ones
(docs/study.md 16): ``compare_pairs``, which the claims read, and tables/comparisons.csv."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from gaitlib.common.config import Study, load_study
from gaitlib.common.runs import PROPOSED

from .e_statistic import E_by_run
from .row_order import BASELINES
from .runs_found import made_differently
from .statistics import (
    NOT_COMPARABLE,
    Interval,
    mean_reduction,
    paired_verdict,
    probability_of_improvement,
    reduction,
    verdict_in_range,
)

WITHOUT_FAILED = "_without_failed"  # the suffix of a statistic or verdict made again without the failed seeds
COMPARISON_COLUMNS = ["case", "a", "b", "reduction", "ci_low", "ci_high", "p_improvement", "n_seeds", "comparable",
                      "n_failed", "failed_seeds", *(f"{c}{WITHOUT_FAILED}" for c in (
                          "reduction", "ci_low", "ci_high", "p_improvement", "n_seeds")),
                      "direction_all", f"direction{WITHOUT_FAILED}", "direction"]
LEARNED_MEAN = "learned models (mean)"
SHARED_CASES = "2 vs 1 (shared test tasks)"  # claim 5's "case"


def run_name(model: str, loss: str) -> str:
    """'lstm-proposed' for a learned run, 'basis' for a baseline (loss '')."""
    return f"{model}-{loss}" if loss else model


def paired(a: pd.Series, b: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    """The two runs' E on the seeds they share; a baseline (one deterministic run) pairs with every seed."""
    if a.index.isna().all() or b.index.isna().all():
        return a.to_numpy(), b.to_numpy()
    common = a.index.intersection(b.index)
    return a.loc[common].to_numpy(), b.loc[common].to_numpy()


def compare(a: pd.Series | np.ndarray, b: pd.Series) -> tuple[Interval, float]:
    """Reduction of A vs B with its paired CI, and the probability of improvement."""
    if isinstance(a, np.ndarray):  # (models, seeds) already aligned with b
        return mean_reduction(a, b.to_numpy()), probability_of_improvement(a.mean(axis=0), b.to_numpy())
    x, y = paired(a, b)
    return reduction(x, y), probability_of_improvement(x, y)


def shared_test_tasks(study: Study, cases: tuple[int, int] = (1, 2)) -> list:
    """The test tasks both cases share (claim 5): 11 for Case 1 and Case 2 on the Embry grid, 5 on 3 x 5."""
    from gaitlib.common.config import load_case

    train = [set(load_case(c, study)) for c in cases]
    return [t for t in study.tasks if all(t not in tr for tr in train)]


def learned_matrix(E: dict, case: int, models: list[str]) -> tuple[np.ndarray, list[str]] | None:
    """(models, seeds) E of the learned models (proposed loss) on their common seeds, for the mean over models."""
    series = [E[(case, m, PROPOSED)] for m in models if (case, m, PROPOSED) in E]
    if not series:
        return None
    common = series[0].index
    for s in series[1:]:
        common = common.intersection(s.index)
    if not len(common):
        return None
    return np.vstack([s.loc[common].to_numpy() for s in series]), list(common)


@dataclass(frozen=True)
class Comparison:
    """One comparison A vs B (docs/study.md 12), made on all seeds and again on the seed indices that failed in none
    of its runs (docs/study.md 16)."""

    interval: Interval                  # r = 1 - E_A / E_B on all seeds, with its paired 95 % CI
    p_improvement: float                # P(E_A < E_B) over all seed pairs
    differs: str = ""                   # the fields in which the runs were made differently: then no verdict
    failed: tuple[str, ...] = ()        # the failed seeds the all-seed comparison uses ('case1 dnn-mae seed 3')
    kept: Interval | None = None        # r without them (None: no failed seed, the same as ``interval``)
    kept_p_improvement: float = np.nan

    @property
    def n_failed(self) -> int:
        return len(self.failed)

    @property
    def without_failed(self) -> tuple[Interval, float]:
        """r and P(E_A < E_B) on the seeds that did not fail."""
        return (self.interval, self.p_improvement) if self.kept is None else (self.kept, self.kept_p_improvement)

    def verdicts(self, low: float = 0.0, high: float = np.inf, open_low: bool = True) -> tuple[str, str, str]:
        """(the verdict, on all seeds, without the failed seeds) of 'r in [low, high]' (docs/study.md 12 and 16)."""
        if self.differs:
            made = f"{NOT_COMPARABLE} ({self.differs})"
            return made, made, made
        on_all = verdict_in_range(self.interval, low, high, open_low)
        kept = self.without_failed[0]
        # No seed left without the failed ones: the run exists, its result is undecided, not missing.
        without = "inconclusive" if kept.n_seeds == 0 < self.interval.n_seeds else verdict_in_range(
            kept, low, high, open_low)
        return paired_verdict(on_all, without), on_all, without


Compared = dict[tuple, Comparison]


def _without(series: pd.Series, seeds: set[int]) -> pd.Series:
    """A run's E per seed less ``seeds``; a baseline (one deterministic run, no seed) as it is."""
    return series[~series.index.isin(list(seeds))] if len(seeds) else series


def _mean_of_runs(series: list[pd.Series]) -> pd.Series:
    """The mean E over several runs per seed, on the seeds they all have."""
    common = series[0].index
    for other in series[1:]:
        common = common.intersection(other.index)
    return pd.Series(np.vstack([s.loc[common].to_numpy() for s in series]).mean(axis=0), index=common)


def _seeds_used(a: pd.Series, b: pd.Series) -> set[int]:
    """The seed indices a paired comparison of A and B uses (``paired``'s)."""
    if a.index.isna().all():
        return {int(s) for s in b.index}
    if b.index.isna().all():
        return {int(s) for s in a.index}
    return {int(s) for s in a.index.intersection(b.index)}


def compare_pairs(errors: pd.DataFrame, study: Study | None = None, settings: dict[tuple, dict] | None = None,
                  periodic: pd.DataFrame | None = None, failed: dict[tuple, list[int]] | None = None
                  ) -> Compared:
    """The one list of comparisons the study makes, each computed once: {(case, a, b): ``Comparison``}, in the
    order of comparisons.csv. The claims read their pairs from it: every learned model against the DNN
    (claim 1) and LSTM+GRU against the others (claim 2); every learned model and their mean against each
    baseline (claim 3); the DNN's losses (claim 4); Case 2 vs Case 1 on their shared test tasks (claim 5);
    and, with ``periodic`` (``collect_errors(..., encoding='periodic')``), each learned model's periodic phase
    encoding against its linear one, paired on their common seeds (docs/study.md 14). Each names the fields in
    which its runs were made differently (``settings``: ``run_settings``): such a pair is ``not comparable``
    and gets no verdict. Each is made on all seeds and again without every seed index that failed in any of
    its runs (``failed``: ``failed_by_run``), the failed seeds it uses named (docs/study.md 16)."""
    study = study or load_study()
    settings, failed = settings or {}, failed or {}
    E = E_by_run(errors)
    compared: Compared = {}

    def put(key: tuple, runs: list[tuple], a: pd.Series | list[pd.Series], b: pd.Series) -> None:
        a = _mean_of_runs(a) if isinstance(a, list) else a
        used = _seeds_used(a, b)
        named = [(f"case{case_} {run_name(model, loss)} seed {seed}", seed) for case_, model, loss in runs
                 for seed in failed.get((case_, model, loss), []) if seed in used]
        interval, p = compare(a, b)
        bad = {seed for _, seed in named}
        kept = compare(_without(a, bad), _without(b, bad)) if bad else (None, np.nan)
        compared[key] = Comparison(interval, p, made_differently(settings, runs), tuple(n for n, _ in named), *kept)

    models = list(study.model_names)
    cases = sorted({key[0] for key in E})
    for case in cases:
        have = [m for m in models if (case, m, PROPOSED) in E]
        pairs = [(m, "dnn") for m in have if m != "dnn"]                            # against the DNN (claim 1)
        pairs += [("lstm_gru", m) for m in have if m not in ("lstm_gru", "dnn")]    # claim 2
        for a, b in pairs:
            if (case, b, PROPOSED) in E and (case, a, PROPOSED) in E:
                put((case, run_name(a, PROPOSED), run_name(b, PROPOSED)), [(case, a, PROPOSED), (case, b, PROPOSED)],
                    E[(case, a, PROPOSED)], E[(case, b, PROPOSED)])
        for baseline in BASELINES:                                                  # claim 3, and each model
            if (case, baseline, "") not in E:
                continue
            for m in have:
                put((case, run_name(m, PROPOSED), baseline), [(case, m, PROPOSED), (case, baseline, "")],
                    E[(case, m, PROPOSED)], E[(case, baseline, "")])
            if learned_matrix(E, case, have) is not None:
                put((case, LEARNED_MEAN, baseline), [*((case, m, PROPOSED) for m in have), (case, baseline, "")],
                    [E[(case, m, PROPOSED)] for m in have], E[(case, baseline, "")])
        for a, b in ((PROPOSED, "mae"), (PROPOSED, "mse"), ("mae", "mse")):         # claim 4
            if (case, "dnn", a) in E and (case, "dnn", b) in E:
                put((case, run_name("dnn", a), run_name("dnn", b)), [(case, "dnn", a), (case, "dnn", b)],
                    E[(case, "dnn", a)], E[(case, "dnn", b)])
    E_periodic = E_by_run(periodic) if periodic is not None and len(periodic) else {}
    for case in cases:                                                              # the periodic ablation
        for m in models:
            if (case, m, PROPOSED) in E and (case, m, PROPOSED) in E_periodic:
                put((case, f"{run_name(m, PROPOSED)}-periodic", run_name(m, PROPOSED)),
                    [(case, m, f"{PROPOSED}-periodic"), (case, m, PROPOSED)],
                    E_periodic[(case, m, PROPOSED)], E[(case, m, PROPOSED)])
    shared = E_by_run(errors, shared_test_tasks(study)) if {1, 2} <= set(cases) else {}
    for m in models:                                                                # claim 5
        if (2, m, PROPOSED) in shared and (1, m, PROPOSED) in shared:
            put((SHARED_CASES, f"case2 {run_name(m, PROPOSED)}", f"case1 {run_name(m, PROPOSED)}"),
                [(2, m, PROPOSED), (1, m, PROPOSED)], shared[(2, m, PROPOSED)], shared[(1, m, PROPOSED)])
    return compared


def comparisons_table(compared: Compared) -> pd.DataFrame:
    """tables/comparisons.csv: per comparison, the reduction r = 1 - E_A / E_B, its paired 95 % CI,
    P(E_A < E_B), n_seeds, ``comparable`` ('yes', or 'not comparable (<fields>)': runs made differently), the
    failed seeds it uses (``n_failed``, ``failed_seeds``) and the same statistics without them, and the verdict
    on r > 0 (A below B) on all seeds, without the failed seeds, and the one that stands (docs/study.md 16)."""
    rows = []
    for (case, a, b), c in compared.items():
        kept, kept_p = c.without_failed
        verdict, on_all, without = c.verdicts()
        rows.append((case, a, b, c.interval.value, c.interval.ci_low, c.interval.ci_high, c.p_improvement,
                     c.interval.n_seeds, f"{NOT_COMPARABLE} ({c.differs})" if c.differs else "yes", c.n_failed,
                     ", ".join(c.failed), kept.value, kept.ci_low, kept.ci_high, kept_p, kept.n_seeds, on_all, without,
                     verdict))
    return pd.DataFrame(rows, columns=COMPARISON_COLUMNS)
