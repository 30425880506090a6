"""The seed pool's answers, from its CSVs only (``gaitlib.experiments.seed_pool``; docs/reproducibility.md).

- How often a 5-seed interval (the study's, and the old percentile bootstrap) holds the mean of all the pool's
  seeds: over every 5-subset of the seeds (15,504 of 20), for each model's E and each comparison's r.
- How often two disjoint 5-seed sets reach opposite verdicts on the same comparison, or one is inconclusive.
- Each model's seed SD, and how many seeds a comparison needs to decide.
- E against epochs: whether the last half of a training still lowers E beyond seed noise.
"""

from __future__ import annotations

import json
from itertools import combinations
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from gaitlib.common.doc_blocks import write_between
from gaitlib.evaluation.statistics import CONFIDENCE, MIN_SEEDS, fieller_interval, t_interval

SEEDS_CSV, EPOCHS_CSV, RECORD_JSON = "seed_pool.csv", "seed_pool_epochs.csv", "seed_pool.json"  # what the pool writes
SUBSET = 5
MAX_SUBSETS = 20000        # every k-subset up to this many, else this many drawn
OLD_SUBSETS = 5000         # the old bootstrap's coverage over this many of them
DISJOINT_PAIRS = 5000
N_RESAMPLES = 2000         # the old bootstrap, as the study ran it
RNG_SEED = 5
# The comparisons among the pool's models, (A, B, what uses it): r = 1 - E_A / E_B
COMPARISONS = [("lstm", "dnn", "claim 1"), ("gru", "dnn", "claim 1"), ("bigru", "dnn", "claims 2-3 (as a learned "
               "model)"), ("bigru", "lstm", "claim 2 (best model)"), ("bigru", "gru", "claim 2 (best model)")]
CLAIM1_SIZE = (0.25, 0.55)
LABELS = {"dnn": "DNN", "lstm": "LSTM", "gru": "GRU", "bigru": "BiGRU"}
BEGIN, END = "<!-- pool:begin -->", "<!-- pool:end -->"


def subsets(n: int, k: int = SUBSET, seed: int = RNG_SEED) -> np.ndarray:
    """(subsets, k) indices into n seeds: all k-subsets where there are at most MAX_SUBSETS, else drawn."""
    from math import comb

    if comb(n, k) <= MAX_SUBSETS:
        return np.array(list(combinations(range(n), k)))
    rng = np.random.default_rng(seed)
    return np.sort(np.argsort(rng.random((MAX_SUBSETS, n)), axis=1)[:, :k], axis=1)


def _some(picks: np.ndarray, count: int = OLD_SUBSETS) -> np.ndarray:
    """At most ``count`` of ``picks``, drawn: the old bootstrap's 2,000 resamples per subset cost seconds."""
    if len(picks) <= count:
        return picks
    return picks[np.sort(np.random.default_rng(RNG_SEED).choice(len(picks), count, replace=False))]


def _old_mean(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    result = stats.bootstrap((values,), np.mean, axis=-1, vectorized=True, n_resamples=N_RESAMPLES,
                             confidence_level=CONFIDENCE, method="percentile", batch=50, rng=RNG_SEED)
    return result.confidence_interval.low, result.confidence_interval.high


def _old_ratio(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    def ratio(x, y, axis=-1):
        return np.mean(x, axis=axis) / np.mean(y, axis=axis)

    result = stats.bootstrap((a, b), ratio, axis=-1, vectorized=True, paired=True, n_resamples=N_RESAMPLES,
                             confidence_level=CONFIDENCE, method="percentile", batch=50, rng=RNG_SEED)
    return result.confidence_interval.low, result.confidence_interval.high


def r_intervals(a: np.ndarray, b: np.ndarray, old: bool = True) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The r = 1 - ratio intervals of paired (subsets, k) arrays: {'new': Fieller, 'old': percentile bootstrap}."""
    found = {}
    for name, method in (("new", fieller_interval), ("old", _old_ratio))[:2 if old else 1]:
        with np.errstate(all="ignore"):
            low, high = method(a, b)
        found[name] = (1 - np.asarray(high, float), 1 - np.asarray(low, float))
    return found


def verdicts(low: np.ndarray, high: np.ndarray, bounds: tuple[float, float], n: int) -> np.ndarray:
    """statistics.verdict_in_range, vectorised: 'holds', 'does not hold' or 'inconclusive' per interval."""
    lo, hi = bounds
    open_low = bounds == (0.0, np.inf)
    bounded = np.isfinite(low) & np.isfinite(high) & (n >= MIN_SEEDS)
    above = low > lo if open_low else low >= lo
    below = high <= lo if open_low else high < lo
    holds = bounded & above & (high <= hi)
    fails = bounded & (below | (low > hi))
    return np.where(holds, "holds", np.where(fails, "does not hold", "inconclusive"))


def _pool(seeds: pd.DataFrame) -> dict[str, pd.Series]:
    return {m: g.set_index("seed")["E"].sort_index() for m, g in seeds.groupby("model", sort=False)}


def trained(seeds: pd.DataFrame) -> pd.DataFrame:
    """The seeds that did not fail (docs/study.md 16), as the verdicts use them."""
    return seeds[~seeds["failed"].astype(bool)]


def model_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per model, on all its seeds and on those that trained: seeds, failed seeds, mean E, seed SD, and the
    coverage of the 5-seed intervals of the mean."""
    return pd.concat([_model_rows(seeds, "all"), _model_rows(trained(seeds), "trained")], ignore_index=True)


def _model_rows(seeds: pd.DataFrame, which: str) -> pd.DataFrame:
    rows = []
    for model, E in _pool(seeds).items():
        values = E.to_numpy()
        picks = values[subsets(len(values))]
        truth = values.mean()
        coverage = {}
        for name, method in (("new", t_interval), ("old", _old_mean)):
            low, high = method(picks if name == "new" else _some(picks))
            coverage[name] = float(np.mean((low <= truth) & (truth <= high)))
            coverage[f"{name}_width"] = float(np.median(np.asarray(high) - np.asarray(low)))
        mine = seeds[seeds["model"] == model]
        rows.append({"model": model, "of seeds": which, "seeds": len(values),
                     "failed": int(mine["failed"].astype(bool).sum()),
                     "E": truth, "sd": values.std(ddof=1), "cv": values.std(ddof=1) / truth,
                     "subsets": len(picks), "coverage_t": coverage["new"], "coverage_bootstrap": coverage["old"],
                     "width_t": coverage["new_width"], "width_bootstrap": coverage["old_width"]})
    return pd.DataFrame(rows)


def _common(pool: dict[str, pd.Series], a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
    seeds = pool[a].index.intersection(pool[b].index)
    return pool[a].loc[seeds].to_numpy(), pool[b].loc[seeds].to_numpy()


def _disjoint_pairs(n: int, k: int = SUBSET, count: int = DISJOINT_PAIRS) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(RNG_SEED)
    draws = np.array([rng.permutation(n)[: 2 * k] for _ in range(count)])
    return np.sort(draws[:, :k], axis=1), np.sort(draws[:, k:], axis=1)


def comparison_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per comparison and check, on the seeds that trained (as the study's verdicts are made): r on all of them, the
    coverage of 5-seed intervals of it, how often two disjoint 5-seed sets disagree, and the fewest seeds that
    decide it in 90 % of subsets (new method)."""
    pool = _pool(trained(seeds))
    rows = []
    for a, b, used in COMPARISONS:
        if a not in pool or b not in pool:
            continue
        x, y = _common(pool, a, b)
        truth = 1 - x.mean() / y.mean()
        checks = [("direction r > 0", (0.0, np.inf))] + ([("size r in [25 %, 55 %]", CLAIM1_SIZE)]
                                                         if used == "claim 1" else [])
        picks = subsets(len(x))
        covering = {"new": r_intervals(x[picks], y[picks], old=False)["new"],
                    "old": r_intervals(x[_some(picks)], y[_some(picks)])["old"]}
        first, second = _disjoint_pairs(len(x)) if len(x) >= 2 * SUBSET else (None, None)
        if first is not None:
            intervals_first, intervals_second = r_intervals(x[first], y[first]), r_intervals(x[second], y[second])
        for check, bounds in checks:
            full = r_intervals(x[None, :], y[None, :], old=False)["new"]
            row = {"a": a, "b": b, "used_by": used, "check": check, "seeds": len(x), "r": truth,
                   "full_verdict": str(verdicts(*full, bounds, len(x))[0])}
            for name, (low, high) in covering.items():
                row[f"coverage_{name}"] = float(np.mean((low <= truth) & (truth <= high)))
                row[f"decided_{name}"] = float(np.mean(verdicts(low, high, bounds, SUBSET) != "inconclusive"))
            if first is not None:
                for name in ("new", "old"):
                    v1 = verdicts(*intervals_first[name], bounds, SUBSET)
                    v2 = verdicts(*intervals_second[name], bounds, SUBSET)
                    opposite = ((v1 == "holds") & (v2 == "does not hold")) | ((v1 == "does not hold") & (v2 == "holds"))
                    row[f"opposite_{name}"] = float(np.mean(opposite))
                    row[f"one_inconclusive_{name}"] = float(np.mean((v1 == "inconclusive") != (v2 == "inconclusive")))
            row["seeds_to_decide"] = seeds_to_decide(x, y, bounds)
            rows.append(row)
    return pd.DataFrame(rows)


def seeds_to_decide(x: np.ndarray, y: np.ndarray, bounds: tuple[float, float], share: float = 0.9) -> int | None:
    """The fewest seeds n (from MIN_SEEDS) at which at least ``share`` of n-seed subsets decide the check."""
    for n in range(MIN_SEEDS, len(x) + 1):
        picks = subsets(len(x), n)[:4000]
        if np.mean(verdicts(*r_intervals(x[picks], y[picks], old=False)["new"], bounds, n) != "inconclusive") >= share:
            return n
    return None


def epoch_answer(seeds: pd.DataFrame, curves: pd.DataFrame) -> dict:
    """Whether the second half of each training lowered E: per seed that trained, E at the watched epoch nearest half
    its epochs against its final (kept) E; the paired mean change with its t interval, beside the seed SD."""
    seeds = trained(seeds)
    changes, sds = [], {}
    for model, mine in seeds.groupby("model", sort=False):
        sds[model] = float(mine["E"].std(ddof=1))
        for row in mine.itertuples():
            curve = curves[(curves["model"] == model) & (curves["seed"] == row.seed)]
            if curve.empty or not np.isfinite(row.epochs):
                continue
            half = curve.iloc[int(np.argmin(np.abs(curve["epoch"].to_numpy() - row.epochs / 2)))]
            changes.append({"model": model, "seed": row.seed, "half_epoch": int(half.epoch), "E_half": half.E,
                            "E_final": row.E, "change": row.E - half.E})
    frame = pd.DataFrame(changes)
    summary = {}
    for model, mine in frame.groupby("model", sort=False) if len(frame) else []:
        low, high = t_interval(mine["change"].to_numpy())
        summary[model] = {"mean_change": float(mine["change"].mean()), "ci": [float(low), float(high)],
                          "seed_sd": sds[model], "seeds": len(mine),
                          "median_epochs": float(seeds.loc[seeds["model"] == model, "epochs"].median())}
    return summary


def _figures(seeds: pd.DataFrame, curves: pd.DataFrame, folder: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    pool = _pool(seeds)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i, E in enumerate(pool.values()):
        values = E.to_numpy()
        ax.scatter(np.full(len(values), i) + np.linspace(-0.08, 0.08, len(values)), values, s=14, color="0.3",
                   zorder=3, label="a seed's E" if i == 0 else None)
        ax.hlines(values.mean(), i - 0.15, i + 0.45, color="black", lw=1, label="mean of all seeds" if i == 0 else None)
        for j, start in enumerate(range(0, min(len(values), 20) - SUBSET + 1, SUBSET)):
            pick = values[start:start + SUBSET]
            for offset, (name, method, color) in enumerate((("old", _old_mean, "tab:red"),
                                                            ("new", t_interval, "tab:blue"))):
                low, high = (float(np.asarray(v).ravel()[0]) for v in method(pick[None, :]))
                xpos = i + 0.18 + 0.07 * j + 0.03 * offset
                ax.vlines(xpos, low, high, color=color, lw=2,
                          label=(f"5 seeds {'percentile bootstrap (old)' if name == 'old' else 'Student t (new)'}"
                                 if i == 0 and j == 0 else None))
    ax.set_xticks(range(len(pool)), [LABELS.get(m, m) for m in pool])
    ax.set_ylabel("E (Case 1, test tasks)")
    ax.set_title("The seed pool: each seed's E, and the 95 % intervals of seeds 1-5, 6-10, 11-15, 16-20")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    points = folder / "seed_pool_E.png"
    fig.savefig(points, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(pool), figsize=(3.2 * len(pool), 3.4), sharey=True)
    for ax, model in zip(np.atleast_1d(axes), pool):
        mine = curves[curves["model"] == model]
        bad = set(seeds.loc[(seeds["model"] == model) & seeds["failed"].astype(bool), "seed"])
        for seed, curve in mine.groupby("seed"):
            ax.plot(curve["epoch"], curve["E"], color="tab:red" if seed in bad else "0.75", lw=0.7,
                    ls="--" if seed in bad else "-")
        kept = mine[~mine["seed"].isin(bad)].groupby("epoch")["E"]
        enough = kept.count() >= max(1, kept.count().max() // 2)  # while half the seeds still train
        if len(mine):
            ax.plot(*zip(*sorted(kept.median()[enough].items())), color="black", lw=1.5,
                    label="median over the seeds that trained,\nwhile half of them run")
        stop = seeds.loc[seeds["model"] == model, "epochs"].median()
        ax.axvline(stop, color="tab:red", ls="--", lw=1, label=f"median stop ({stop:.0f})")
        ax.set_title(LABELS.get(model, model))
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    np.atleast_1d(axes)[0].set_ylabel("E on the test tasks (analysis only)")
    fig.tight_layout()
    epochs = folder / "seed_pool_epochs.png"
    fig.savefig(epochs, dpi=110)
    plt.close(fig)
    return [points, epochs]


def markdown(seeds: pd.DataFrame, curves: pd.DataFrame, record: dict) -> str:
    models, compared, epochs = model_table(seeds), comparison_table(seeds), epoch_answer(seeds, curves)
    planned = record.get("seeds", {})
    lines = ["_Written by `python -m gaitlib.experiments.seed_pool --analyse` from `docs/seed_pool.csv` and "
             "`docs/seed_pool_epochs.csv`._", "",
             f"The pool: Case 1, profile `{record.get('profile')}`, seeds "
             + ", ".join(f"{LABELS.get(m, m)} {n}" for m, n in planned.items())
             + f"; {record.get('wall_min')} min of wall time with {record.get('jobs')} trainings side by side on "
             f"{record.get('cpus')} cores (one seed first: "
             + ", ".join(f"{LABELS.get(m, m)} {s:.0f} s" for m, s in record.get("first_seed_s", {}).items())
             + ")" + (f", beside {record['beside']}" if record.get("beside") else "") + ".", ""]
    shown = models.assign(model=[LABELS.get(m, m) for m in models["model"]])
    shown = shown[["model", "of seeds", "seeds", "failed", "E", "sd", "cv", "subsets", "coverage_t",
                   "coverage_bootstrap", "width_t", "width_bootstrap"]]
    failed = trained(seeds).shape[0] != seeds.shape[0]
    named = ", ".join(f"{LABELS.get(r.model, r.model)} seed {r.seed} (rule {r.failed_rule}, E {r.E:.2f})"
                      for r in seeds[seeds["failed"].astype(bool)].itertuples())
    lines += [f"Failed seeds (docs/study.md 16, judged among each model's pool): {named or 'none'}." if failed
              else "No seed of the pool failed.", "",
              "Per model: E over its seeds (all of them, and those that trained), the seed SD, and how often the 95 % "
              "interval of 5 of them holds the mean of all of them (every 5-subset; the old bootstrap on 5,000 of "
              "them; Student's t, the study's now, and the percentile bootstrap, the old one), with each one's "
              "median width:", "", shown.to_markdown(index=False, floatfmt=".3g"), ""]
    if len(compared):
        table = compared.assign(a=[LABELS.get(m, m) for m in compared["a"]],
                                b=[LABELS.get(m, m) for m in compared["b"]])
        keep = ["a", "b", "used_by", "check", "seeds", "r", "full_verdict", "coverage_new", "coverage_old",
                "decided_new", "decided_old"] + [c for c in ("opposite_new", "opposite_old", "one_inconclusive_new",
                                                             "one_inconclusive_old") if c in table]
        lines += ["Per comparison (r = 1 - E_A / E_B, paired by seed, on the seeds that trained): r and its verdict "
                  "on all of them; "
                  "how often a 5-seed interval holds that r (`coverage_*`: Fieller, new; paired percentile bootstrap, "
                  "old); the share of 5-seed sets that decide (`decided_*`); over 5,000 pairs of disjoint 5-seed sets, "
                  "how often the two reach opposite verdicts (`opposite_*`) and how often exactly one is inconclusive "
                  "(`one_inconclusive_*`); and the fewest seeds at which 90 % of subsets decide (`seeds_to_decide`):",
                  "", table[keep + ["seeds_to_decide"]].to_markdown(index=False, floatfmt=".3g"), ""]
    if epochs:
        lines += ["E against epochs (every 10 epochs, on the test tasks, for analysis only): per seed that trained, "
                  "E at the recorded epoch nearest half its epochs against its final E (the kept weights); the mean "
                  "change with its 95 % t interval, beside the seed SD:", "",
                  "| model | seeds | median epochs | mean change of E in the last half | 95 % CI | seed SD |",
                  "|---|---|---|---|---|---|"]
        for model, found in epochs.items():
            lines.append(f"| {LABELS.get(model, model)} | {found['seeds']} | {found['median_epochs']:.0f} | "
                         f"{found['mean_change']:+.3f} | [{found['ci'][0]:+.3f}, {found['ci'][1]:+.3f}] | "
                         f"{found['seed_sd']:.3f} |")
        lines.append("")
        lines.append(epoch_sentence(epochs))
        lines.append("")
    lines += ["![Each seed's E and 5-seed intervals](images/seed_pool_E.png)", "",
              "![E against epochs](images/seed_pool_epochs.png)", ""]
    return "\n".join(lines)


def epoch_sentence(epochs: dict) -> str:
    """The answer in words: per model, whether the last half lowered E by more than the seed SD."""
    parts = []
    for model, found in epochs.items():
        low, high = found["ci"]
        if high < 0 and -found["mean_change"] > found["seed_sd"]:
            verdict = "lowered E by more than the seed SD"
        elif high < 0:
            verdict = "lowered E, by less than the seed SD"
        elif low > 0:
            verdict = "raised E"
        else:
            verdict = "did not change E beyond its interval"
        parts.append(f"{LABELS.get(model, model)}: {verdict} ({found['mean_change']:+.3f} against SD "
                     f"{found['seed_sd']:.3f})")
    return "The last half of the epochs: " + "; ".join(parts) + "."


def write_docs(docs: Path) -> None:
    """The figures under docs/images and the block between the pool markers of docs/reproducibility.md."""
    docs = Path(docs)
    seeds = pd.read_csv(docs / SEEDS_CSV)
    curves = pd.read_csv(docs / EPOCHS_CSV)
    record = json.loads((docs / RECORD_JSON).read_text()) if (docs / RECORD_JSON).is_file() else {}
    _figures(seeds, curves, docs / "images")
    text = markdown(seeds, curves, record)
    page = docs / "reproducibility.md"
    if not page.is_file():
        page.write_text(f"{BEGIN}\n{END}\n")
    write_between(page, BEGIN, END, "\n" + text)
    print(text)
