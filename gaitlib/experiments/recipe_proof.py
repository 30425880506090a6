"""A candidate recipe against today's, on the seed pool: paired by seed, on one machine (docs/convergence.md).

Each pool is ``python -m gaitlib.experiments.seed_pool --recipe R [--kernel-initializer I] --case K --train-only
--docs FOLDER``, in ``docs/recipe_proof/<name>_c<K>``; this reads the pools' CSVs only. Per case and model:
E_new / E_old on the seeds that trained under both, with Fieller's 95 % interval on the paired seeds (and on all
seeds), the failed seeds of each by rule, the median epochs and the CPU seconds per seed, and whether the candidate
wins by the rule below. ``COMPARISONS``: ``budget`` (the budget recipe, pools ``budget_c*``) and ``he`` (the converge
recipe with ``he_uniform`` kernels, pools ``converge-he_c*``) and ``budget-he`` (both: the budget of
``recipe.budget.epochs`` in params/study.yaml with ``he_uniform`` kernels, pools ``budget-he_c*``), each against
``converge_c*``.

    python -m gaitlib.experiments.recipe_proof --comparison budget               # the table
    python -m gaitlib.experiments.recipe_proof --comparison he --write-docs

The candidate wins when no model's E is worse (the upper end of the paired interval of E_new / E_old at most
``WORSE_BOUND``), fewer of the Case 1 pool's seeds fail than under the old one and none of LSTM's in Case 2, and
its CPU time per seed is at most the comparison's ``cpu_bound`` x the old one's (the budget's point is its time:
0.6; an initialiser's is its failures: no slower than 1.1).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from gaitlib.common.doc_blocks import write_between
from gaitlib.evaluation.statistics import fieller_interval

from .seed_pool_analysis import EPOCHS_CSV, LABELS, RECORD_JSON, SEEDS_CSV

OLD, NEW = "converge", "budget"
WORSE_BOUND = 1.03
CPU_BOUND = 0.6
DOCS = Path(__file__).resolve().parents[2] / "docs"


@dataclass(frozen=True)
class Comparison:
    new: str            # the candidate's pools: <new>_c<case>
    cpu_bound: float
    what: str           # the candidate, in words
    marker: str         # its block in docs/convergence.md
    csv: str            # under docs/
    figure: str         # under docs/images/
    old: str = OLD


COMPARISONS = {
    "budget": Comparison(NEW, CPU_BOUND, "the budgeted recipe", "recipe-proof", "recipe_proof.csv",
                         "recipe_proof_epochs.png"),
    "he": Comparison("converge-he", 1.1, "he_uniform kernels", "recipe-proof-he", "recipe_proof_he.csv",
                     "recipe_proof_he_epochs.png"),
    "budget-he": Comparison("budget-he", CPU_BOUND, "the budgeted recipe with he_uniform kernels",
                            "recipe-proof-budget-he", "recipe_proof_budget_he.csv",
                            "recipe_proof_budget_he_epochs.png"),
}


def read_pool(folder: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """One pool's seeds, its E against epochs and its record."""
    folder = Path(folder)
    return (pd.read_csv(folder / SEEDS_CSV), pd.read_csv(folder / EPOCHS_CSV),
            json.loads((folder / RECORD_JSON).read_text()))


def pools(root: Path) -> dict[tuple[str, int], tuple[pd.DataFrame, pd.DataFrame, dict]]:
    """(recipe, case) -> pool, from the folders ``<recipe>_c<case>`` under ``root``."""
    found = {}
    for folder in sorted(Path(root).glob("*_c*")):
        if (folder / SEEDS_CSV).is_file():
            recipe, case = folder.name.rsplit("_c", 1)
            found[recipe, int(case)] = read_pool(folder)
    return found


def _ratio(new: np.ndarray, old: np.ndarray) -> tuple[float, float, float]:
    with np.errstate(all="ignore"):
        low, high = fieller_interval(new, old)
    return float(new.mean() / old.mean()), float(low), float(high)


def comparison(found: dict, old_name: str = OLD, new_name: str = NEW) -> pd.DataFrame:
    """One row per (case, model) that both recipes trained."""
    rows = []
    for (recipe, case), (seeds_new, _, _) in sorted(found.items(), key=lambda item: item[0]):
        if recipe != new_name or (old_name, case) not in found:
            continue
        seeds_old = found[old_name, case][0]
        for model in seeds_new["model"].unique():
            new = seeds_new[seeds_new["model"] == model].set_index("seed")
            old = seeds_old[seeds_old["model"] == model].set_index("seed")
            paired = new.index.intersection(old.index)
            new, old = new.loc[paired], old.loc[paired]
            both = ~new["failed"].astype(bool) & ~old["failed"].astype(bool)
            ratio, low, high = _ratio(new.loc[both, "E"].to_numpy(), old.loc[both, "E"].to_numpy())
            ratio_all, low_all, high_all = _ratio(new["E"].to_numpy(), old["E"].to_numpy())

            def failed(frame: pd.DataFrame) -> str:
                bad = frame[frame["failed"].astype(bool)]
                return ", ".join(f"{seed} ({rule})" for seed, rule in zip(bad.index, bad["failed_rule"])) or "none"

            rows.append({
                "case": case, "model": model, "seeds": len(paired), "seeds_trained_both": int(both.sum()),
                "E_old": float(old.loc[both, "E"].mean()), "E_new": float(new.loc[both, "E"].mean()),
                "ratio": ratio, "ratio_low": low, "ratio_high": high,
                "ratio_all_seeds": ratio_all, "ratio_all_low": low_all, "ratio_all_high": high_all,
                "failed_old": int(old["failed"].astype(bool).sum()),
                "failed_new": int(new["failed"].astype(bool).sum()),
                "failed_seeds_old": failed(old), "failed_seeds_new": failed(new),
                "epochs_old": float(old["epochs"].median()), "epochs_new": float(new["epochs"].median()),
                "cpu_s_old": float(old["cpu_s"].mean()), "cpu_s_new": float(new["cpu_s"].mean()),
                "cpu_ratio": float(new["cpu_s"].sum() / old["cpu_s"].sum())})
    return pd.DataFrame(rows)


def verdict(table: pd.DataFrame, cpu_bound: float = CPU_BOUND) -> dict[str, object]:
    """Each criterion of the rule, and whether the new recipe wins."""
    case1, case2 = table[table["case"] == 1], table[(table["case"] == 2) & (table["model"] == "lstm")]
    not_worse = bool(len(table)) and bool((table["ratio_high"] <= WORSE_BOUND).all())
    fewer = bool(len(case1)) and case1["failed_new"].sum() < case1["failed_old"].sum()
    lstm_case2 = int(case2["failed_new"].sum()) == 0 if len(case2) else None  # None: no Case 2 pool yet
    cpu = float(table["cpu_s_new"].mul(table["seeds"]).sum() / table["cpu_s_old"].mul(table["seeds"]).sum()) \
        if len(table) else np.nan
    return {"no model worse": not_worse, "fewer Case 1 failures": fewer, "no LSTM Case 2 failure": lstm_case2,
            "cpu_ratio": cpu, "cpu within bound": bool(cpu <= cpu_bound),
            "wins": not_worse and fewer and bool(lstm_case2) and bool(cpu <= cpu_bound)}


def figure(found: dict, path: Path, old: str = OLD, new: str = NEW) -> Path:
    """E against epochs, old and new, one panel per case and model: each seed, and the median of those trained."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(case, model) for (recipe, case), (seeds, _, _) in found.items() if recipe in (old, new)
                     for model in seeds["model"]})
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.4), sharey=True, squeeze=False)
    for ax, (case, model) in zip(axes[0], panels):
        for recipe, color in ((old, "tab:red"), (new, "tab:blue")):
            if (recipe, case) not in found:
                continue
            seeds, curves, _ = found[recipe, case]
            mine = curves[curves["model"] == model]
            bad = set(seeds.loc[(seeds["model"] == model) & seeds["failed"].astype(bool), "seed"])
            for _, curve in mine.groupby("seed"):
                ax.plot(curve["epoch"], curve["E"], color=color, lw=0.4, alpha=0.35)
            kept = mine[~mine["seed"].isin(bad)].groupby("epoch")["E"]
            enough = kept.count() >= max(1, kept.count().max() // 2)
            if len(mine):
                ax.plot(*zip(*sorted(kept.median()[enough].items())), color=color, lw=1.8,
                        label=f"{recipe} (median of the seeds that trained)")
        ax.set_title(f"{LABELS.get(model, model)}, Case {case}")
        ax.set_xlabel("epoch")
        ax.set_yscale("log")
    axes[0][0].set_ylabel("E on the test tasks (analysis only)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def markdown(table: pd.DataFrame, found: dict, chosen: Comparison = COMPARISONS["budget"],
             name: str = "budget") -> str:
    decided = verdict(table, chosen.cpu_bound)
    lstm_case2 = decided["no LSTM Case 2 failure"]
    record = found.get((chosen.new, 1), next(iter(found.values())))[2] if found else {}
    shown = table.assign(model=[LABELS.get(m, m) for m in table["model"]])
    shown["E_new / E_old (trained in both)"] = [f"{r.ratio:.3f} [{r.ratio_low:.3f}, {r.ratio_high:.3f}]"
                                                for r in table.itertuples()]
    shown["on all seeds"] = [f"{r.ratio_all_seeds:.3f} [{r.ratio_all_low:.3f}, {r.ratio_all_high:.3f}]"
                             for r in table.itertuples()]
    columns = ["case", "model", "seeds", "seeds_trained_both", "E_old", "E_new", "E_new / E_old (trained in both)",
               "on all seeds", "failed_seeds_old", "failed_seeds_new", "epochs_old", "epochs_new", "cpu_s_old",
               "cpu_s_new", "cpu_ratio"]
    command = "--write-docs" if name == "budget" else f"--comparison {name} --write-docs"
    lines = [f"_Written by `python -m gaitlib.experiments.recipe_proof {command}` from the pools "
             f"`docs/recipe_proof/{chosen.old}_c*` (old) and `{chosen.new}_c*` (new) (profile "
             f"`{record.get('profile')}`, {record.get('jobs')} trainings side by side on {record.get('cpus')} cores "
             f"of {record.get('cpu', 'an unrecorded CPU')}; E on the test tasks, for analysis only; Fieller's 95 % "
             "interval on the paired seeds)._", "",
             shown[columns].to_markdown(index=False, floatfmt=".3g"), "",
             f"The rule: no model worse (every upper bound <= {WORSE_BOUND}): {decided['no model worse']}; fewer "
             f"Case 1 failures: {decided['fewer Case 1 failures']}; no LSTM Case 2 failure: "
             f"{'not measured (no Case 2 pool)' if lstm_case2 is None else lstm_case2}; "
             f"CPU per seed {decided['cpu_ratio']:.2f} x the old recipe's (bound {chosen.cpu_bound}): "
             f"{decided['cpu within bound']}. "
             + (f"**{chosen.what[0].upper()}{chosen.what[1:]}: the candidate wins.**" if decided["wins"] else
                f"**{chosen.what[0].upper()}{chosen.what[1:]}: the candidate does not win; the quick profile keeps "
                f"`{chosen.old}` as it is.**"), "",
             f"![E against epochs, old and new](images/{chosen.figure})", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pools", default=str(DOCS / "recipe_proof"), help="folders <name>_c<case> of pools")
    parser.add_argument("--comparison", default="budget", choices=sorted(COMPARISONS),
                        help="which candidate against converge (default: budget)")
    parser.add_argument("--write-docs", action="store_true", help="the table, figure and block in docs/")
    args = parser.parse_args(argv)
    chosen = COMPARISONS[args.comparison]
    found = pools(Path(args.pools))
    table = comparison(found, chosen.old, chosen.new)
    text = markdown(table, found, chosen, args.comparison)
    print(text)
    if args.write_docs:
        table.to_csv(DOCS / chosen.csv, index=False, float_format="%.5g")
        figure(found, DOCS / "images" / chosen.figure, chosen.old, chosen.new)
        write_between(DOCS / "convergence.md", f"<!-- {chosen.marker}:begin -->", f"<!-- {chosen.marker}:end -->",
                      "\n" + text)


if __name__ == "__main__":
    main()
