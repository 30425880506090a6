"""The seed pool's block of docs/reproducibility.md, and the figures beside it, from the pool's CSVs."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from gaitlib.common.doc_blocks import write_between

from .seed_pool_analysis import (
    DECIDE_SUBSETS,
    EPOCHS_CSV,
    LABELS,
    RECORD_JSON,
    REFERENCE_POOLS,
    SEEDS_CSV,
    comparison_table,
    epoch_answer,
    model_table,
    trained,
)
from .seed_pool_figures import figures

BEGIN, END = "<!-- pool:begin -->", "<!-- pool:end -->"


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
                   "coverage_exact_interval", "coverage_bootstrap", "width_t", "width_bootstrap"]]
    failed = trained(seeds).shape[0] != seeds.shape[0]
    named = ", ".join(f"{LABELS.get(r.model, r.model)} seed {r.seed} (rule {r.failed_rule}, E {r.E:.2f})"
                      for r in seeds[seeds["failed"].astype(bool)].itertuples())
    lines += [f"Failed seeds (docs/study.md 16, judged among each model's pool): {named or 'none'}." if failed
              else "No seed of the pool failed.", "",
              "Per model: E over its seeds (all of them, and those that trained), the seed SD, and how often the 95 % "
              "interval of 5 of them holds the mean of all of them (every 5-subset; the old bootstrap on 5,000 of "
              "them; Student's t, the study's, and the percentile bootstrap, the old one), with each one's "
              "median width. A finite pool scored against its own mean is covered more often than 95 % even by an "
              "exact interval: `coverage_exact_interval` is what Student's t covers, by simulation, from normal "
              f"pools of the same size (`finite_pool_coverage`, {REFERENCE_POOLS} pools), the reference to read "
              "`coverage_t` against:", "", shown.to_markdown(index=False, floatfmt=".3g"), ""]
    lines += [*reading(models, compared), ""]
    if len(compared):
        table = compared.assign(a=[LABELS.get(m, m) for m in compared["a"]],
                                b=[LABELS.get(m, m) for m in compared["b"]])
        keep = ["a", "b", "used_by", "check", "seeds", "r", "correlation", "full_verdict", "coverage_new",
                "coverage_exact_interval", "coverage_old", "decided_new", "decided_old"]
        keep += [c for c in ("opposite_new", "opposite_old", "one_inconclusive_new", "one_inconclusive_old")
                 if c in table]
        lines += ["Per comparison (r = 1 - E_A / E_B, paired by seed, on the seeds that trained): r and its verdict "
                  "on all of them; "
                  "the correlation of the two models' paired seeds; "
                  "how often a 5-seed interval holds that r (`coverage_*`: Fieller, new; paired percentile bootstrap, "
                  "old), beside what Fieller's interval covers from bivariate normal pools of the same size, "
                  "coefficients of variation and correlation (`coverage_exact_interval`); the share of 5-seed sets "
                  "that decide (`decided_*`); over 5,000 pairs of disjoint 5-seed sets, "
                  "how often the two reach opposite verdicts (`opposite_*`) and how often exactly one is inconclusive "
                  "(`one_inconclusive_*`); and the fewest seeds at which 90 % of subsets decide (`seeds_to_decide`, "
                  f"over {DECIDE_SUBSETS:,} subsets drawn at random at each n):",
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


def _span(values, percent: bool = True, digits: int = 1) -> str:
    """The range of ``values`` as text: '95.6-98.2 %', or one value when they agree to the digits shown."""
    scale, unit = (100, " %") if percent else (1, "")
    low, high = (f"{scale * float(v):.{digits}f}" for v in (min(values), max(values)))
    return f"{low}{unit}" if low == high else f"{low} to {high}{unit}" if low.startswith("-") else f"{low}-{high}{unit}"


def reading(models: pd.DataFrame, compared: pd.DataFrame) -> list[str]:
    """The tables' answers in words, every number from them."""
    kept, every = models[models["of seeds"] == "trained"], models[models["of seeds"] == "all"]
    lines = ["What it says:", "",
             f"- On the seeds that trained, Student's t 5-seed interval held the mean of all of a model's seeds in "
             f"{_span(kept['coverage_t'])} of the 5-subsets, where an exact interval would hold it in "
             f"{_span(kept['coverage_exact_interval'])} (pools of {_span(kept['seeds'], False, 0)} "
             f"seeds); the old percentile bootstrap in {_span(kept['coverage_bootstrap'])}. Student's intervals are "
             f"{_span(kept['width_t'] / kept['width_bootstrap'], False)} x as wide as the old ones."]
    failing = every[every["failed"] > 0]
    if len(failing):
        lines.append("- On all seeds, failed ones included, of the models with a failed seed: the 5-seed interval "
                     f"held the all-seed mean in {_span(failing['coverage_t'])} of subsets (old bootstrap: "
                     f"{_span(failing['coverage_bootstrap'])}): the simulation's rare slow seed, met in real "
                     "trainings, and why failed seeds are judged apart.")
    if len(compared):
        lines.append(f"- Fieller's 5-seed interval of r held the all-seed r in {_span(compared['coverage_new'])} "
                     f"(exact interval from such pools: {_span(compared['coverage_exact_interval'])}); the old "
                     f"bootstrap in {_span(compared['coverage_old'])}. The paired seeds' correlation was "
                     f"{_span(compared['correlation'], False, 2)}.")
        if "opposite_new" in compared:
            lines.append(f"- Two disjoint 5-seed sets reached opposite verdicts in at most "
                         f"{100 * compared['opposite_new'].max():.2f} % of pairs with Fieller's interval, "
                         f"{100 * compared['opposite_old'].max():.2f} % with the old bootstrap.")
        decided = [f"{LABELS.get(r.a, r.a)} vs {LABELS.get(r.b, r.b)} ({r.check}): "
                   + (f"{int(r.seeds_to_decide)} seeds" if pd.notna(r.seeds_to_decide) else "no n of the pool")
                   for r in compared.itertuples()]
        lines.append("- Seeds for 90 % of subsets to decide: " + "; ".join(decided) + ".")
    return lines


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
    figures(seeds, curves, docs / "images")
    text = markdown(seeds, curves, record)
    page = docs / "reproducibility.md"
    if not page.is_file():
        page.write_text(f"{BEGIN}\n{END}\n")
    write_between(page, BEGIN, END, "\n" + text)
    print(text)
