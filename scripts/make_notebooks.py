"""Writes notebooks 01 and 02 from the cell sources below (outputs cleared). Run after editing."""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"


def notebook(cells):
    nb = new_notebook(cells=cells)
    nb.metadata["kernelspec"] = {"name": "gaitlib", "display_name": "Python (gaitlib)", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def parameters(source):
    cell = new_code_cell(source)
    cell.metadata["tags"] = ["parameters"]
    return cell


PREPROCESS = notebook([
    new_markdown_cell(
        "# 01 Preprocessing: strides to targets\n\n"
        "Reads `InclineExperiment.mat` (or, with `data_path` empty, writes the synthetic stand-in in the "
        "same layout and reads it back through the same loader), drops `stepsout` strides and outliers, "
        "and writes the inter-subject mean and standard error per task, phase point and joint to "
        "`<output_dir>/data/targets.csv` (STUDY.md section 2), with figure F2 and an overview of all tasks."),
    parameters('data_path = ""  # empty: the synthetic stand-in\noutput_dir = "outputs"\nseed = 42  # of the synthetic data'),
    new_code_cell("from IPython.display import Image, Markdown, display\n\n"
                  "from gaitlib.experiment import preprocess\n\n"
                  "result = preprocess(data_path, output_dir, seed)\n"
                  "gait, targets = result.gait, result.targets"),
    new_code_cell('label = "SYNTHETIC stand-in, not the real data" if gait.synthetic else "real data"\n'
                  'n_strides = sum(len(a["knee"]) for a in gait.strides.values())\n'
                  'display(Markdown(f"**Source:** `{gait.source}` ({label}); {len(gait.subjects)} subjects, "\n'
                  '                 f"{len(gait.tasks)} tasks, {n_strides} {gait.side} strides after `stepsout`."))\n'
                  "frame = targets.to_frame()\n"
                  'frame.groupby("joint")[["mean", "se", "n_subjects"]].describe().T.round(2)'),
    new_markdown_cell("## F2: mean trajectory and standard error at 1.0 m/s, 0 deg"),
    new_code_cell('display(Image(f"{output_dir}/figures/F2_mean_se.png"))'),
    new_markdown_cell("## All tasks"),
    new_code_cell('display(Image(f"{output_dir}/figures/tasks_overview.png"))'),
])

TRAIN = notebook([
    new_markdown_cell(
        "# 02 Training one gait model on one case\n\n"
        "Trains `model` with `loss` on the case's training tasks (an ensemble averages its trained members, "
        "training any that are missing), predicts all 27 tasks and scores each with g, eq. 13 "
        "(STUDY.md sections 4-7). Writes `<output_dir>/runs/case<k>/<model>-<loss>/`."),
    parameters('data_path = ""  # only recorded: the targets come from 01_preprocess\n'
               'output_dir = "outputs"\ncase = 1\nmodel = "dnn"\nloss = "proposed"\nprofile = "quick"\nseed = 42\n'
               "# Any profile value can be overridden; None keeps the profile's\n"
               "epochs = None\nlearning_rate = None\nbatch_size = None\ntune = None\nfast = None"),
    new_code_cell("from gaitlib import metrics, plots\n"
                  "from gaitlib.experiment import train_run\n\n"
                  "overrides = dict(epochs=epochs, learning_rate=learning_rate, batch_size=batch_size, tune=tune, fast=fast)\n"
                  "run = train_run(data_path, output_dir, case, model, loss, profile, seed, overrides)\n"
                  "print(f\"wrote {run.folder}\")\n"
                  "{k: v for k, v in run.params.items() if k != 'versions'}"),
    new_markdown_cell("## Learning curves"),
    new_code_cell('if run.history is not None:\n'
                  '    plots.learning_curves_figure(run.history, plots.synthetic_label(\n'
                  '        f"{model}-{loss}, case {case}: training loss", run.targets.synthetic))\n'
                  'else:\n'
                  '    print(f"{model} is an ensemble: it is not trained itself; see its members\' runs")'),
    new_markdown_cell("## Error per task: g = max |mean - prediction| / SE"),
    new_code_cell('plots.g_heatmap_figure(run.errors, plots.synthetic_label(f"{model}-{loss}, case {case}: g per task",\n'
                  '                                                       run.targets.synthetic));'),
    new_code_cell("metrics.summary(run.errors).round(2)"),
])

if __name__ == "__main__":
    nbformat.write(PREPROCESS, NOTEBOOKS / "01_preprocess.ipynb")
    nbformat.write(TRAIN, NOTEBOOKS / "02_train.ipynb")
    print("wrote", NOTEBOOKS / "01_preprocess.ipynb", NOTEBOOKS / "02_train.ipynb")
