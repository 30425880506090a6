"""A params file (``params/*.yaml``) read as a mapping, with an error naming the file when it is missing or bad."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .validation import ParamsError


def load_yaml(path: Path | str) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ParamsError(f"{path}: params file not found")
    try:
        content = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ParamsError(f"{path}: not valid YAML ({err})") from err
    if not isinstance(content, dict):
        raise ParamsError(f"{path}: expected a mapping at the top level")
    return content
