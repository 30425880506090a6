# ---
# jupyter:
#   jupytext:
#     notebook_metadata_filter: kernelspec,language_info.name
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python (gaitlib)
#     language: python
#     name: gaitlib
#   language_info:
#     name: python
# ---

# %% [markdown]
# # 04 Report: the paper's tables, figures and claims check, over seeds
#
# Reads what the other notebooks left under `output_dir` (targets, runs with their seeds, baselines) and writes `tables/` (E per model with 95 % CIs over seeds, the comparisons, T3-T8 and the claims check, CSV + Markdown, T3/T4 also HTML) and `figures/` (the headline E figure, F2-F6 and heat maps of test-task g). Whatever runs are missing are listed, and the tables and claims use what exists. Relative paths start at the repository root.
#
# The HTML reports (`reports/index.html` and every executed notebook without its code) are built by `gaitlib.report.html.build_reports(output_dir)`, which the batch runner calls *after* this notebook: it renders this notebook too, and from inside it would render an unfinished copy.

# %% tags=["parameters"]
output_dir = "outputs"

# %%
from IPython.display import Image, Markdown, display

from gaitlib.report.html import write_report_files
from gaitlib.common.runs import read_source, resolve_path, study_for

output_dir = resolve_path(output_dir)
study = study_for(output_dir)  # on the data's task grid (data/grid.json)
built = write_report_files(output_dir, study)  # every table built once; tables, summary and figures read it
built.save(output_dir)  # the batch's HTML step of this job reuses it
missing = built.missing
source = 'SYNTHETIC DATA (the stand-in)' if built.synthetic else read_source(output_dir).get('dataset', 'the recordings')
display(Markdown(f"Data: **{source}**. Wrote tables/, figures/ and `tables/results.md`.\n\n"
                 + (f"Missing runs ({len(missing)}): " + ', '.join(f'`{m}`' for m in missing)
                    if missing else 'No expected run is missing.')))

# %% [markdown]
# ## E per model, with 95 % CIs over seeds
#
# E = the mean over test tasks of g, averaged over hip, knee and ankle. The CI covers training randomness (seeds) on fixed data, not the sampling of subjects.

# %%
headline = output_dir / 'figures' / 'E_per_model.png'
display(Image(filename=str(headline)) if headline.is_file()
        else Markdown('_No learned run of the main study yet (e.g. a batch with `--only loso`): no E figure._'))
display(Markdown((output_dir / 'tables' / 'E_summary.md').read_text()))

# %% [markdown]
# ## Claims check (docs/study.md sections 10 and 12)
#
# The statistic, the rule and the ranges are in `gaitlib/evaluation/claims.py`'s docstring; each verdict is computed from the comparisons below.

# %%
display(Markdown((output_dir / 'tables' / 'claims.md').read_text()))

# %%
display(Markdown((output_dir / 'tables' / 'comparisons.md').read_text()))

# %% [markdown]
# ## Summary statistics (T5, T6), level walking (T7), loss ablation (T8)

# %%
for name in ['T5_summary_case1', 'T6_summary_case2', 'T7_level_walking', 'T8_loss_ablation']:
    display(Markdown((output_dir / 'tables' / f'{name}.md').read_text()))

# %% [markdown]
# ## Figures
#
# F2: the data at 1.0 m/s, 0 deg; F3/F4: every model and baseline there; F5/F6: the predicted surfaces over phase x incline at 1.0 m/s.

# %%
for prefix in ['F2', 'F3', 'F4', 'F5', 'F6']:
    for path in sorted((output_dir / 'figures').glob(f'{prefix}_*.png')):
        display(Markdown(f'`{path.name}`'), Image(filename=str(path)))

# %% [markdown]
# ## Beyond the paper: the stride boundary (T9, F7) and new people (leave one subject out)
#
# T9: E and the jumps at heel strike (phase 1 -> 0) per model, phase encoding and case, against the data's own mean curves (docs/study.md 14). F7: a 20-stride walk through the NumPy controller. Leave one subject out: RMSE against the held-out subject and its ratio to the floor, CIs over subjects (docs/study.md 13). Each appears once its runs exist.

# %%
for name in ['T9_continuity', 'loso']:
    display(Markdown((output_dir / 'tables' / f'{name}.md').read_text()))
for name in ['F7_continuous_walk.png', 'loso.png']:
    if (output_dir / 'figures' / name).is_file():
        display(Markdown(f'`{name}`'), Image(filename=str(output_dir / 'figures' / name)))
