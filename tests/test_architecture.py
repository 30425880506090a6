"""The package's structure: stage subpackages whose imports flow one way, and no import cycles.

Read from the source with ``ast`` (``gaitlib.common.provenance.import_graph``, which the batch's code digests use
too: every import, module-level or inside a function, but none under ``if TYPE_CHECKING:``), so nothing is imported.
Stages, bottom to top (docs/layout.md): common and deploy, data, models, baselines, evaluation, report, study,
experiments (the benchmark and the recipe experiment, which may run the study's stages), then the entry points
``gaitlib.batch`` and ``gaitlib.bench``. ``common`` imports nothing of ours but itself and
``deploy`` nothing at all but itself, so a controller can be vendored alone.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gaitlib.common.provenance import import_graph

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "gaitlib"
RANKS = {"root": -1, "common": 0, "deploy": 0, "data": 1, "models": 2, "baselines": 2, "personalization": 2,
         "evaluation": 3,
         "report": 4, "explore": 4, "study": 5, "experiments": 6,
         "": 7}  # root: gaitlib/__init__.py (no imports); "": the entry points
SELF_CONTAINED = ("common", "deploy")  # import no other stage


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in graph.get(node, {}):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def stage_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1:
        return "root"
    return parts[1] if len(parts) > 2 or parts[1] in RANKS else ""


def path_of(module: str, root: Path) -> str:
    relative = Path(*module.split(".")[1:])
    path = root / relative / "__init__.py" if (root / relative).is_dir() else root / relative.with_suffix(".py")
    return path.relative_to(root.parent).as_posix()


def violations(root: Path) -> list[str]:
    """Every import cycle and every import that runs upward between stages, naming the files."""
    graph = import_graph(root)
    problems = []
    for component in cycles(graph):
        pairs = [f"{path_of(a, root)} -> {path_of(b, root)} (line {graph[a][b]})"
                 for a in component for b in component if b in graph[a]]
        problems.append("import cycle: " + "; ".join(pairs))
    for module, edges in sorted(graph.items()):
        source = stage_of(module)
        if source not in RANKS:
            stages = ", ".join(s for s in RANKS if s and s != "root")
            problems.append(f"{path_of(module, root)}: in no stage (stages: {stages})")
            continue
        for target, line in sorted(edges.items()):
            goal = stage_of(target)
            if goal == source or goal not in RANKS:
                continue
            if goal == "root":
                continue
            upward = RANKS[goal] > RANKS[source]
            if upward or RANKS[goal] == RANKS[source] or source in SELF_CONTAINED:
                why = ("upward" if upward else "sideways" if RANKS[goal] == RANKS[source]
                       else f"{source} imports no other stage")
                problems.append(f"{why}: {path_of(module, root)} (stage {source or 'entry point'}) imports "
                                f"{path_of(target, root)} (stage {goal}) at line {line}")
    return problems


def test_no_cycles_and_no_upward_imports():
    assert violations(PACKAGE) == []


def test_every_stage_has_its_docstring():
    for stage in (s for s in RANKS if s and s != "root"):
        init = PACKAGE / stage / "__init__.py"
        assert init.is_file(), f"{init} missing"
        docstring = ast.get_docstring(ast.parse(init.read_text()))
        assert docstring and "Takes in" in docstring and "Gives out" in docstring, f"{init}: no stage docstring"


def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "gaitlib"
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


def test_checker_finds_a_cycle_and_an_upward_import(tmp_path):
    """The check above can fail: a cycle put back and an upward import are both named, with their files."""
    root = _package(tmp_path, {
        "__init__.py": "",
        "common/__init__.py": "", "common/config.py": "from .validation import ParamsError\n",
        "common/validation.py": "def check():\n    from gaitlib.common.config import load\n",
        "data/__init__.py": "", "data/loader.py": "from gaitlib.common import config\n",
        "evaluation/__init__.py": "", "evaluation/tables.py": "from gaitlib.data import loader\n",
        "models/__init__.py": "", "models/tuning.py": "def search():\n    from gaitlib.study.cluster import run\n",
        "study/__init__.py": "", "study/cluster.py": "from gaitlib.models import tuning\n",
    })
    problems = violations(root)
    assert any(p.startswith("import cycle:") and "gaitlib/common/config.py -> gaitlib/common/validation.py" in p
               and "gaitlib/common/validation.py -> gaitlib/common/config.py" in p for p in problems), problems
    assert any(p.startswith("import cycle:") and "gaitlib/models/tuning.py -> gaitlib/study/cluster.py" in p
               for p in problems), problems
    assert ("upward: gaitlib/models/tuning.py (stage models) imports gaitlib/study/cluster.py (stage study) at line 2"
            in problems), problems
    assert not any("loader.py" in p or "tables.py" in p for p in problems), problems  # downward is fine


def test_controller_imports_without_tensorflow_or_the_rest_of_gaitlib():
    """gaitlib.deploy.controller with TensorFlow, Keras and every other stage blocked from importing."""
    code = textwrap.dedent("""
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                blocked = name.split(".")[0] in ("tensorflow", "keras", "pandas", "scipy")
                ours = name.startswith("gaitlib.") and not name.startswith("gaitlib.deploy")
                if blocked or ours:
                    raise ImportError(f"blocked: {name}")
        sys.meta_path.insert(0, Block())
        import numpy as np
        from gaitlib.deploy import controller
        assert callable(controller.load)
        print("ok", sorted(m for m in sys.modules if m.startswith("gaitlib")))
    """)
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    # the controller and the personalization maths it uses (docs/study.md 15), both NumPy only
    assert "ok ['gaitlib', 'gaitlib.deploy', 'gaitlib.deploy.controller', 'gaitlib.deploy.personal']" in done.stdout


@pytest.mark.parametrize("module", ["gaitlib.batch", "gaitlib.bench", "gaitlib.report"])
def test_entry_points_answer_help(module, child_processes):
    done = subprocess.run([sys.executable, "-m", module, "--help"], cwd=REPO, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"python -m {module}" in done.stdout or "usage" in done.stdout
