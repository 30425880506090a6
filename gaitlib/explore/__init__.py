"""Exploring a study's trained models live (notebooks/07_explore, ``make explore``).

Takes in: a study's output folder (every run's ``controller.npz``, learned or baseline, through
``evaluation.run_models``; ``data/targets.csv``; the data's strides). Gives out: any run's hip, knee and ankle
angles at any (speed, incline) in its trained range beside the data and the basis and interpolation baselines,
a personalized controller from a few strides, a continuous walk with the online estimate of its phase, speed and
incline by the chosen model (``estimate``), and the curves and controllers on screen as files; ``explorer_widget``
wires it to ipywidgets.
"""

from .app import Explorer, page_query, query_choice
from .sources import SEED_MEAN, StudyData, chosen_controller, read_strides_csv, write_strides_csv


def explorer_widget(output_dir, page: bool = False, **choice):
    """The explorer's widgets on ``output_dir`` (``choice``: ``Explorer``'s model, case, encoding, seed, speed,
    incline and export folder). ``page``: for a served page, built before its request arrives (in the kernel Voilà
    starts ahead, notebooks/explore-config/voila.json), then built again only when the page address asks for
    another view (``?model=...``, ``query_choice``)."""
    from .widgets import ExplorerWidgets

    widgets = ExplorerWidgets(Explorer(output_dir, **choice))
    asked = query_choice(page_query()) if page else {}
    if asked and any(choice.get(key) != value for key, value in asked.items()):
        widgets.close()
        widgets = ExplorerWidgets(Explorer(output_dir, **{**choice, **asked}))
    return widgets


__all__ = ["Explorer", "page_query", "query_choice", "SEED_MEAN", "StudyData", "chosen_controller", "explorer_widget",
           "read_strides_csv", "write_strides_csv"]
