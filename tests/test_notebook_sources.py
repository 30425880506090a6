"""Each notebook's source is its jupytext py:percent file; the committed .ipynb is generated from it.

Edit notebooks/<name>.py (or the paired notebook in JupyterLab), then `make notebooks`. That the
committed .ipynb files carry no outputs is checked by tests/test_report.py::test_committed_notebook_is_clean.
"""

from pathlib import Path

import jupytext
import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
IPYNB = sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb"))
SOURCES = sorted(p.stem for p in NOTEBOOKS.glob("*.py"))
METADATA = {"kernelspec": {"name": "gaitlib", "display_name": "Python (gaitlib)", "language": "python"},
            "language_info": {"name": "python"}}


def cells(nb):
    return [(c.cell_type, c.source, "parameters" in c.metadata.get("tags", [])) for c in nb.cells]


def test_every_notebook_has_its_source_and_back():
    assert IPYNB, "no notebooks found"
    assert IPYNB == SOURCES, "each notebooks/<name>.ipynb needs notebooks/<name>.py (py:percent) and vice versa"


def test_pairing_is_declared():
    config = (NOTEBOOKS / "jupytext.toml").read_text()
    assert 'formats = "ipynb,py:percent"' in config


@pytest.mark.parametrize("name", SOURCES)
def test_source_is_percent_format(name):
    source = jupytext.read(NOTEBOOKS / f"{name}.py")
    assert source.metadata["jupytext"]["text_representation"]["format_name"] == "percent"


@pytest.mark.parametrize("name", sorted(set(IPYNB) & set(SOURCES)))
def test_committed_notebook_matches_its_source(name):
    source = jupytext.read(NOTEBOOKS / f"{name}.py")
    committed = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    hint = f"notebooks/{name}.ipynb differs from notebooks/{name}.py: run `make notebooks`"
    assert cells(source) == cells(committed), hint
    assert sum(tagged for _, _, tagged in cells(source)) == 1, f"{name}.py: one cell tagged parameters (papermill)"
    assert source.metadata["kernelspec"] == committed.metadata["kernelspec"] == METADATA["kernelspec"], hint
    assert dict(committed.metadata) == METADATA, hint  # nothing else: no jupytext key, no kernel version
