"""What a result depends on, as digests: the source a stage runs, a data file's content, the git state.

The batch's stamps and every run's ``params.yaml`` use these, so that a fix in ``gaitlib``,
a replaced data file or a folder rewritten by hand is seen, never silently reused.
"""

from __future__ import annotations

import ast
import hashlib
import json
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1]
REPO = PACKAGE.parent
CHUNK = 1 << 20


def file_sha256(path: Path | str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(CHUNK), b""):
            digest.update(block)
    return digest.hexdigest()


def _module_name(path: Path, package: Path) -> str:
    parts = list(path.relative_to(package.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_nodes(tree: ast.AST):
    """Every node of ``tree`` but those under ``if TYPE_CHECKING:`` (imports for type hints never run)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            test = child.test if isinstance(child, ast.If) else None
            if test is not None and (getattr(test, "id", None) == "TYPE_CHECKING"
                                     or getattr(test, "attr", None) == "TYPE_CHECKING"):
                todo += child.orelse
                continue
            todo.append(child)


def import_graph(package: Path = PACKAGE) -> dict[str, dict[str, int]]:
    """{module: {module of the same package it imports: line}}, read from the source with ``ast`` (every import,
    module-level or inside a function). ``from pkg import name`` counts as importing pkg.name when that is a
    module, else pkg; importing a module runs its package's ``__init__`` too. Read again only when a file of
    the package changed (a batch asks for it once per job)."""
    files = sorted(Path(package).rglob("*.py"))
    return _import_graph(Path(package), tuple((str(p), p.stat().st_mtime_ns, p.stat().st_size) for p in files))


@lru_cache(maxsize=8)
def _import_graph(package: Path, signature: tuple) -> dict[str, dict[str, int]]:
    top = package.name
    files = {_module_name(path, package): path for path in package.rglob("*.py")}
    graph: dict[str, dict[str, int]] = {}
    for name, path in files.items():
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = graph.setdefault(name, {})
        for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base_parts = here.split(".")[:len(here.split(".")) - node.level + 1]
                    base = ".".join(base_parts + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in files else base for alias in node.names]
            else:
                continue
            for target in targets:
                while target and target not in files:  # gaitlib.models.fastfit.fit_fast -> its module
                    target = target.rpartition(".")[0]
                if target and target.split(".")[0] == top and target != name:
                    edges.setdefault(target, node.lineno)
                    parent = target.rpartition(".")[0]
                    while parent and parent != top and parent in files and not name.startswith(parent + "."):
                        edges.setdefault(parent, node.lineno)  # from outside, a package's __init__ runs first
                        parent = parent.rpartition(".")[0]
    return graph


# Modules that only report (relative to the package): a job's seed and epoch in its progress file, the batch's
# progress line and ETA. They decide no number, so no digest of what a result depends on holds them (nor what is
# imported only through them): an edit to them retrains no seed and reruns no job (tests/test_fingerprint.py).
REPORTING_ONLY = ("study.progress", "study.progress_line")


def reporting_modules(package: Path = PACKAGE) -> set[str]:
    """The module names of ``REPORTING_ONLY`` in ``package``."""
    return {f"{Path(package).name}.{name}" for name in REPORTING_ONLY}


def module_closure(roots: tuple[str, ...], package: Path = PACKAGE) -> list[Path]:
    """The source files of ``roots`` and of every module they import, directly or not (and the package's
    ``__init__``): the code a job that imports ``roots`` can run to make its results, less the modules that only
    report (``REPORTING_ONLY``) and what it reaches only through them."""
    graph = import_graph(package)
    reporting = reporting_modules(package)
    seen: set[str] = set()
    todo = [root for root in roots if root in graph]
    unknown = [root for root in roots if root not in graph]
    if unknown:
        raise ValueError(f"source_digest: no module {unknown} in {package}")
    while todo:
        module = todo.pop()
        if module not in seen and module not in reporting:
            seen.add(module)
            todo += graph[module]
    seen.add(package.name)
    paths = []
    for module in seen:
        relative = Path(*module.split(".")[1:])
        folder = package / relative
        paths.append(folder / "__init__.py" if folder.is_dir() else package / relative.with_suffix(".py"))
    return sorted(paths)


@lru_cache(maxsize=None)
def source_digest(roots: tuple[str, ...] | None = None, package: Path = PACKAGE) -> str:
    """sha256 over the ``gaitlib`` source a stage runs (relative path and content of each file): the modules
    ``roots`` import, found from the import graph, less those that only report (``module_closure``); every
    ``gaitlib/**/*.py`` when ``roots`` is None (the same code on every worker of a cluster). Computed once per
    process and roots."""
    paths = sorted(package.rglob("*.py")) if roots is None else module_closure(tuple(roots), package)
    digest = hashlib.sha256()
    for path in paths:
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def notebook_modules(notebook: Path | str, package: Path = PACKAGE) -> tuple[str, ...]:
    """The ``gaitlib`` modules a notebook's code cells import (its stage's roots for ``source_digest``)."""
    import nbformat

    top = package.name
    known = import_graph(package)
    found = set()
    for cell in nbformat.read(str(notebook), as_version=4).cells:
        if cell.cell_type != "code":
            continue
        source = "\n".join(line for line in cell.source.splitlines() if not line.lstrip().startswith(("%", "!")))
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Import):
                found |= {alias.name for alias in node.names if alias.name.split(".")[0] == top}
            elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == top:
                found |= {f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in known else node.module
                          for alias in node.names}
    return tuple(sorted(found))


def data_identity(path: Path | str, cache_file: Path | str | None = None) -> dict:
    """A data file's path, size, mtime and content hash; the hash is cached under (path, size, mtime),
    so a 1.4 GB file is hashed once, and again only when it changes."""
    path = Path(path).resolve()
    if path.is_dir():  # a folder of parquet files (LocoHub, docs/study.md 17): its files' paths and contents
        files = sorted(path.glob("*.parquet"))
        stats = [f.stat() for f in files]
        return {"path": str(path), "size": sum(st.st_size for st in stats),
                "mtime_ns": max((st.st_mtime_ns for st in stats), default=0), "sha256": files_digest(files, path)}
    stat = path.stat()
    key = f"{path}|{stat.st_size}|{stat.st_mtime_ns}"
    cache: dict = {}
    if cache_file is not None and Path(cache_file).is_file():
        try:
            cache = json.loads(Path(cache_file).read_text())
        except (OSError, ValueError):
            cache = {}
    sha = cache.get(key)
    if sha is None:
        sha = file_sha256(path)
        if cache_file is not None:
            cache = {k: v for k, v in cache.items() if not k.startswith(f"{path}|")}
            cache[key] = sha
            Path(cache_file).parent.mkdir(parents=True, exist_ok=True)
            Path(cache_file).write_text(json.dumps(cache, indent=1))
    return {"path": str(path), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns, "sha256": sha}


def files_digest(paths: list[Path], root: Path | str | None = None) -> str:
    """sha256 over the paths and contents of files (a missing file counts as '<missing>'); paths under ``root``
    are hashed relative to it, so moving the folder changes nothing."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in paths):
        name = path
        if root is not None and path.is_relative_to(root):
            name = path.relative_to(root)
        digest.update(name.as_posix().encode())
        digest.update(file_sha256(path).encode() if path.is_file() else b"<missing>")
    return digest.hexdigest()


@lru_cache(maxsize=1)
def git_state() -> dict:
    """The repository's commit and whether its tree has uncommitted changes (None when not a git checkout)."""
    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"commit": None, "dirty": None}
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


def environment_digest() -> str:
    """Python and the versions of the installed packages results depend on (read without importing them)."""
    from importlib import metadata

    names = ("tensorflow", "tensorflow-cpu", "keras", "keras-tuner", "numpy", "scipy", "pandas", "h5py",
             "papermill", "nbconvert")
    versions = {"python": sys.version}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return json.dumps(versions, sort_keys=True)
