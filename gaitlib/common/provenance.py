"""What a result depends on, as digests: the package source, a data file's content, the git state.

The batch's stamps and every run's ``params.yaml`` use these, so that a fix in ``gaitlib``,
a replaced data file or a folder rewritten by hand is seen, never silently reused.
"""

from __future__ import annotations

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


@lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 over every ``gaitlib/**/*.py`` (relative path and content), computed once per process."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE.rglob("*.py")):
        digest.update(path.relative_to(PACKAGE).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def data_identity(path: Path | str, cache_file: Path | str | None = None) -> dict:
    """A data file's path, size, mtime and content hash; the hash is cached under (path, size, mtime),
    so a 1.4 GB file is hashed once, and again only when it changes."""
    path = Path(path).resolve()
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


def files_digest(paths: list[Path]) -> str:
    """sha256 over the paths and contents of files (a missing file counts as '<missing>')."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in paths):
        digest.update(str(path).encode())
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
