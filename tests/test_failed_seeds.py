"""Failed seeds (docs/study.md 16): the rule on constructed losses, the references it is judged against, the run folders
and LOSO folds it reads, and the comparisons and claims it makes twice, on all seeds and without the failed ones."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import yaml

from gaitlib.evaluation.failures import SeedLoss, failed_among, seed_failures, seed_loss

NAN = float("nan")


def _seeds(losses: dict[int, float], floor: float, no_skill: float = 100.0) -> dict[int, SeedLoss]:
    return {seed: SeedLoss(loss, no_skill, floor) for seed, loss in losses.items()}


# ---------------------------------------------------------------- the rule


def test_a_seed_far_from_its_siblings_but_under_the_noise_floor_has_not_failed():
    judged = seed_failures(_seeds({1: 0.2, 2: 0.2, 3: 0.2, 4: 0.2, 5: 0.9}, floor=1.0))  # 4.5 x the median
    assert judged[5].siblings_median == pytest.approx(0.2) and not judged[5].failed
    assert failed_among(_seeds({1: 0.2, 2: 0.2, 3: 0.2, 4: 0.2, 5: 0.9}, floor=1.0)) == []


def test_the_same_ratio_above_the_noise_floor_has_failed():
    judged = seed_failures(_seeds({1: 2.0, 2: 2.0, 3: 2.0, 4: 2.0, 5: 9.0}, floor=1.0))  # 4.5 x, above 1
    assert judged[5].rules == "c" and not any(judged[s].failed for s in (1, 2, 3, 4))
    assert failed_among(_seeds({1: 2.0, 2: 2.0, 3: 8.0}, floor=1.0)) == []  # 4 x exactly is not more than 4 x
    assert failed_among(_seeds({1: 9.0}, floor=1.0)) == []                    # no sibling: (c) cannot say


def test_a_seed_no_better_than_the_no_skill_fit_has_failed_whatever_its_siblings_do():
    alike = seed_failures(_seeds({1: 3.0, 2: 3.0, 3: 3.0}, floor=1.0, no_skill=3.0))  # all at the no-skill loss
    assert [alike[s].rules for s in (1, 2, 3)] == ["b", "b", "b"]
    assert seed_failures(_seeds({1: 3.5}, floor=1.0, no_skill=3.0))[1].rules == "b"  # alone
    mixed = seed_failures(_seeds({1: 0.01, 2: 0.01, 3: 0.01, 4: 0.5}, floor=1.0, no_skill=0.4))
    assert mixed[4].rules == "b"  # under the floor, where (c) never flags
    both = seed_failures(_seeds({1: 1.0, 2: 1.0, 3: 5.0}, floor=2.0, no_skill=4.0))
    assert both[3].rules == "b, c"
    assert not seed_failures(_seeds({1: 2.9, 2: 3.0}, floor=1.0, no_skill=3.0))[1].failed  # better: kept


def test_a_non_finite_seed_has_failed():
    judged = seed_failures({1: SeedLoss(0.5, 9.0, 1.0), 2: SeedLoss(NAN, 9.0, 1.0),
                            3: SeedLoss(float("inf"), 9.0, 1.0), 4: SeedLoss(0.5, 9.0, 1.0, nonfinite=True)})
    assert [judged[s].rules for s in (1, 2, 3, 4)] == ["", "a", "a", "a"]
    # From the records params.yaml keeps: a 'nan' spelt out, or a stop on a non-finite loss with a finite best.
    assert seed_loss({"best_loss": "nan", "final_loss": "nan"}, "proposed").nonfinite
    stopped = seed_loss({"best_loss": 0.3, "final_loss": "nan", "stop_reason": "non-finite loss"}, "mse")
    assert stopped.nonfinite and stopped.loss == 0.3
    assert not seed_loss({"best_loss": 0.3, "final_loss": 0.31, "stop_reason": "converged"}, "mse", 0.31).nonfinite


def test_a_seed_trained_before_the_references_were_recorded_is_checked_where_it_can_be():
    old = seed_loss({"best_loss": 0.3, "final_loss": 0.3}, "mse")
    assert math.isnan(old.no_skill) and math.isnan(old.floor)
    assert seed_failures({1: old, 2: old})[1].not_checked == "b, c"
    proposed = seed_loss({"best_loss": 0.3}, "proposed-periodic")
    assert proposed.floor == 1.0  # the proposed loss's floor needs no targets
    assert seed_failures({1: proposed})[1].not_checked == "b"
    new = seed_loss({"best_loss": 0.3, "no_skill_loss": 5.0, "noise_floor": 2.0}, "mse")
    assert (new.no_skill, new.floor) == (5.0, 2.0) and seed_failures({1: new})[1].not_checked == ""
    assert seed_loss(None, "mae", 0.7).loss == 0.7  # no record at all: the history's last loss


# ---------------------------------------------------------------- the references, recorded at training time


def test_no_skill_loss_and_noise_floor_by_hand():
    from gaitlib.models.losses import no_skill_loss, noise_floor

    # Two tasks x two phase samples x two joints, rows task by task (training_arrays' order).
    y = np.array([[0.0, 1.0], [2.0, 3.0],    # task 1, phase 0 and 1
                  [2.0, 5.0], [4.0, 7.0]])   # task 2
    se = np.array([[1.0, 2.0], [1.0, 2.0], [2.0, 2.0], [1.0, 1.0]])
    # The mean curve over tasks: phase 0 (1, 3), phase 1 (3, 5); every target misses it by 1 (hip), 2 (knee).
    assert no_skill_loss(y, se, "mse", 2) == pytest.approx((4 * 1 + 4 * 4) / 8)  # 2.5
    assert no_skill_loss(y, se, "mae", 2) == pytest.approx((4 * 1 + 4 * 2) / 8)  # 1.5
    scaled = [(1 / 1) ** 2, (2 / 2) ** 2, (1 / 1) ** 2, (2 / 2) ** 2, (1 / 2) ** 2, (2 / 2) ** 2, (1 / 1) ** 2,
              (2 / 1) ** 2]
    assert no_skill_loss(y, se, "proposed", 2) == pytest.approx(sum(scaled) / 8)  # 1.28125
    assert noise_floor(se, "proposed") == 1.0
    assert noise_floor(se, "mse") == pytest.approx((1 + 4 + 1 + 4 + 4 + 4 + 1 + 1) / 8)  # 2.5
    assert noise_floor(se, "mae") == pytest.approx((1 + 2 + 1 + 2 + 2 + 2 + 1 + 1) / 8)  # 1.5
    # Per task, not per row: the mean over both tasks, so a single task's curve has no skill to lose.
    assert no_skill_loss(y[:2], se[:2], "mse", 2) == 0.0
    with pytest.raises(ValueError, match="phase samples"):
        no_skill_loss(y[:3], se[:3], "mse", 2)


# ---------------------------------------------------------------- run folders and LOSO folds


def _run(output_dir, case: int, name: str, records: dict[int, dict], final: dict[int, float] | None = None) -> None:
    """A trained run's folder as training leaves it, as far as the convergence table reads it."""
    folder = output_dir / "runs" / f"case{case}" / name
    rows = []
    for seed, record in records.items():
        errors = pd.DataFrame({"speed": [1.0], "incline": [0.0], "split": ["test"], "joint": ["hip"],
                               "g": [1.0 + seed]})
        (folder / f"seed{seed}").mkdir(parents=True)
        errors.to_csv(folder / f"seed{seed}" / "errors.csv", index=False)
        last = (final or {}).get(seed, record.get("best_loss", 1.0))
        pd.DataFrame({"epoch": [1, 2], "loss": [10.0, last]}).to_csv(folder / f"seed{seed}" / "history.csv",
                                                                     index=False)
        (folder / f"seed{seed}" / "params.yaml").write_text(yaml.safe_dump({"convergence": record}))
        rows.append(errors.assign(seed=seed))
    pd.concat(rows).to_csv(folder / "errors_seeds.csv", index=False)


def _record(best: float, **more) -> dict:
    return {"recipe": "converge", "epochs_run": 100, "epoch_cap": 300, "stop_reason": "converged",
            "best_epoch": 90, "best_loss": best, "final_loss": best, **more}


def test_the_convergence_table_names_each_failed_seed_with_its_rule_and_numbers(tmp_path, study):
    from gaitlib.evaluation.convergence import convergence_summary, failed_by_run, failed_seed_text, run_final_losses

    recorded = {"no_skill_loss": 40.0, "noise_floor": 1.0}
    _run(tmp_path, 1, "lstm-proposed", {1: _record(0.2, **recorded), 2: _record(0.3, **recorded),
                                        3: _record(0.25, **recorded), 4: _record(2.0, **recorded)})  # 4: rule c
    _run(tmp_path, 1, "gru-proposed", {1: _record(38.0, **recorded), 2: _record(45.0, **recorded)})  # 2: rule b
    _run(tmp_path, 1, "dnn-mse", {1: _record(3.0), 2: _record(3.1), 3: _record(3.0, stop_reason="non-finite loss")},
         final={3: NAN})  # trained before the references were kept
    final = run_final_losses(tmp_path, study).set_index(["model", "loss", "seed"])
    row = final.loc[("lstm", "proposed", 4)]
    assert (row.failed, row.failed_rule, row.best_loss, row.noise_floor) == (True, "c", 2.0, 1.0)
    assert row.siblings_median == pytest.approx(0.25) and row.no_skill_loss == 40.0 and row.not_checked == ""
    assert final.loc[("gru", "proposed", 2), "failed_rule"] == "b"
    assert final.loc[("dnn", "mse", 3), "failed_rule"] == "a"
    assert "(b) no-skill loss not recorded" in final.loc[("dnn", "mse", 1), "not_checked"]
    assert not final.loc[[("lstm", "proposed", s) for s in (1, 2, 3)], "failed"].any()
    text = failed_seed_text(next(final.reset_index().query("model == 'lstm' and seed == 4").itertuples()))
    assert text == "seed 4 (rule c: best loss 2, noise floor 1, siblings' median 0.25, no-skill loss 40)"
    summary = convergence_summary(final.reset_index())
    assert "failed: 3 ((a) non-finite loss: 1; (b) no better than the no-skill fit: 1; (c) above" in summary
    assert "rule (b) not checked for 3 seed(s)" in summary and "rule (c) not checked for 3 seed(s)" in summary
    by_run = failed_by_run(final.reset_index(), study)
    assert by_run[(1, "lstm", "proposed")] == [4] and by_run[(1, "dnn", "mse")] == [3]
    assert by_run[(1, "lstm_gru", "proposed")] == [2, 4]  # an ensemble's seed fails with its member's


def test_a_loso_fold_fails_by_the_same_rule_over_the_other_folds(tmp_path):
    from gaitlib.evaluation.loso_tables import loso_failed

    def fold(subject: str, model: str, convergence: dict) -> None:
        folder = tmp_path / "loso" / "new-person" / model / subject
        folder.mkdir(parents=True)
        (folder / "params.yaml").write_text(yaml.safe_dump({"convergence": convergence}))

    losses = {"AB01": 0.1, "AB02": 0.1, "AB03": 0.12, "AB04": 0.45, "AB05": 1.5}  # AB04: 4.5 x under the floor
    for subject, best in losses.items():
        fold(subject, "dnn", {1: _record(best, no_skill_loss=30.0, noise_floor=1.0)})
        fold(subject, "lstm_gru", {1: {"lstm": _record(0.1), "gru": _record(best)}})  # recorded before the references
    subjects = sorted(losses)
    assert loso_failed(tmp_path, "new person", "dnn", subjects) == {"AB05": "c"}
    assert loso_failed(tmp_path, "new person", "lstm_gru", subjects) == {"AB05": "c"}  # a member's fold
    assert loso_failed(tmp_path, "new person", "gru", subjects) == {}  # no fold recorded: nothing to judge


# ---------------------------------------------------------------- every verdict made twice


def _errors(seeds, scales: dict[tuple[int, str], float], slow: dict[tuple, float] | None = None) -> pd.DataFrame:
    """g = scale x (1 + 0.1 seed) for the DNN with each (case, loss); ``slow``: {(case, loss, seed): factor}."""
    slow = slow or {}
    rows = [(case, "dnn", loss, "model", s, 1.0, incline, "test", joint,
             scale * (1 + 0.1 * s) * slow.get((case, loss, s), 1.0))
            for (case, loss), scale in scales.items() for s in seeds
            for incline in (2.5, 7.5) for joint in ("hip", "knee", "ankle")]
    return pd.DataFrame(rows, columns=["case", "model", "loss", "kind", "seed", "speed", "incline", "split", "joint",
                                       "g"])


DNN_LOSSES = {(case, loss): scale for case in (1, 2) for loss, scale in (("proposed", 1.0), ("mae", 2.0),
                                                                           ("mse", 3.0))}


def test_a_comparison_is_made_again_without_the_failed_seed_on_both_sides(study):
    from gaitlib.evaluation.comparisons import compare_pairs, comparisons_table

    # The failed seed is slow: with it, proposed vs MAE spreads over 0; the 4 seeds that trained decide.
    errors = _errors((1, 2, 3, 4, 5), DNN_LOSSES, slow={(2, "proposed", 3): 6.0})
    compared = compare_pairs(errors, study, failed={(2, "dnn", "proposed"): [3]})
    both = compared[(2, "dnn-proposed", "dnn-mae")]
    assert both.failed == ("case2 dnn-proposed seed 3",) and both.interval.n_seeds == 5
    assert both.without_failed[0].n_seeds == 4  # the MAE run's seed 3 left too: paired
    assert both.verdicts() == ("holds; on all seeds: inconclusive", "inconclusive", "holds")
    assert compared[(1, "dnn-proposed", "dnn-mae")].n_failed == 0  # case 1's seed 3 did not fail
    table = comparisons_table(compared).set_index(["case", "a", "b"])
    row = table.loc[(2, "dnn-proposed", "dnn-mae")]
    assert (row.n_failed, row.failed_seeds, row.n_seeds_without_failed) == (1, "case2 dnn-proposed seed 3", 4)
    assert (row.direction_all, row.direction_without_failed, row.direction) == (
        "inconclusive", "holds", "holds; on all seeds: inconclusive")
    kept = [1, 2, 4, 5]
    expected = 1 - np.mean([1 + 0.1 * s for s in kept]) / np.mean([2 * (1 + 0.1 * s) for s in kept])
    assert row.reduction_without_failed == pytest.approx(expected)
    clean = table.loc[(1, "dnn-proposed", "dnn-mae")]
    assert clean.direction == clean.direction_all == "holds" and clean.failed_seeds == ""
    errors = _errors((1, 2, 3, 4, 5), DNN_LOSSES)
    # Against a baseline (one deterministic run, no seed), and the learned models' mean: the model's seed leaves.
    basis = _errors((1,), {(2, "basis"): 3.0}).assign(model="basis", loss="", kind="baseline", seed=NAN)
    compared = compare_pairs(pd.concat([errors, basis]), study, failed={(2, "dnn", "proposed"): [3]})
    for against in ("dnn-proposed", "learned models (mean)"):
        comparison = compared[(2, against, "basis")]
        assert comparison.failed == ("case2 dnn-proposed seed 3",) and comparison.interval.n_seeds == 5
        assert comparison.without_failed[0].n_seeds == 4


def test_a_claim_is_judged_on_the_seeds_that_trained_and_carries_the_all_seed_verdict_where_it_differs(study):
    from gaitlib.evaluation.claims import check_claims, shown_claim_verdict

    # A failed seed that changes the verdict: slow enough to make the all-seed interval reach past 0.
    five = check_claims(_errors((1, 2, 3, 4, 5), DNN_LOSSES, slow={(2, "proposed", 3): 6.0}), study,
                        failed={(2, "dnn", "proposed"): [3]})
    changed = next(five[five["id"] == 4].itertuples())
    assert (changed.verdict_all, changed.verdict_without_failed) == ("inconclusive", "holds")
    assert changed.verdict == "holds; on all seeds: inconclusive"
    assert changed.n_failed == 1 and changed.failed_seeds == "case2 dnn-proposed seed 3"
    assert shown_claim_verdict(changed) == "holds; on all seeds: inconclusive"
    assert "without the failed seeds (case2 dnn-proposed seed 3); on all seeds r = " in changed.numbers
    assert changed.failures == "case2 dnn-proposed: 1 of 5 seeds failed (seed 3)"

    # A failed seed that does not change it: 4 of 5 seeds are enough to decide (MIN_SEEDS), as are all 5.
    kept = next(check_claims(_errors((1, 2, 3, 4, 5), DNN_LOSSES), study, failed={(2, "dnn", "mae"): [3]})
                .query("id == 4").itertuples())
    assert (kept.verdict_all, kept.verdict_without_failed, kept.verdict) == ("holds", "holds", "holds")
    assert kept.n_failed == 1 and shown_claim_verdict(kept) == "holds (1 failed seed left out; the same on all seeds)"
    assert kept.failures == "case2 dnn-mae: 1 of 5 seeds failed (seed 3)"
    clean = next(check_claims(_errors((1, 2, 3, 4, 5, 6), DNN_LOSSES), study).query("id == 4").itertuples())
    assert clean.verdict == "holds" and clean.n_failed == 0 and shown_claim_verdict(clean) == "holds"
    assert clean.failures == "none"
