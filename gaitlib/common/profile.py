"""A training profile (``params/profiles/<name>.yaml``) parsed once: its settings checked, and one part per
part of the study (main, periodic, LOSO), each with the seeds it trains and the settings it trains with."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from .params_files import load_yaml
from .validation import (
    BATCH_SETTINGS,
    OVERRIDE_ORIGIN,
    PARALLELISM_SETTINGS,
    ParamsError,
    check_seeds,
    validate_training,
)

PARTS = ("main", "periodic", "loso")  # the paper's runs; the periodic ablation (docs/study.md 14); LOSO (13)
PART_BLOCKS = ("periodic", "loso")  # the profile keys that hold a part's own settings, not training settings


@dataclass(frozen=True)
class StudyPart:
    """One part of the study: the seeds it trains and the training settings it trains them with."""

    name: str
    seeds: tuple[int, ...]
    training: Mapping[str, Any]  # every training setting (epochs, ..., recipe), read-only; no seeds, no part block


@dataclass(frozen=True)
class Profile:
    """A profile as checked: ``settings`` as written (the record a stamp digests), and its three parts.

    ``periodic`` takes the main runs' settings (the ablation is paired with them); ``loso`` takes them with
    its own block's values on top and no search (a fold trains with fixed values)."""

    name: str
    settings: Mapping[str, Any]
    main: StudyPart
    periodic: StudyPart
    loso: StudyPart

    def part(self, name: str) -> StudyPart:
        if name not in PARTS:
            raise ValueError(f"part {name!r}: not a part of the study ({', '.join(PARTS)})")
        return getattr(self, name)

    def with_seeds(self, **seeds_by_part: Any) -> Profile:
        """The same profile with the named parts' seeds replaced (``main=[1, 2]``; None keeps a part's own),
        each checked by the one seed grammar (``parse_seeds``), the message naming the part's option."""
        changed = {}
        for name, value in seeds_by_part.items():
            part = self.part(name)
            if value is not None:
                option = "--seeds" if name == "main" else f"--{name}-seeds"
                changed[name] = dataclasses.replace(part, seeds=tuple(parse_seeds(value, option)))
        return dataclasses.replace(self, **changed)

    @property
    def record(self) -> dict[str, Any]:
        """The settings a job's stamp reads: all but how a run is spread over processes."""
        return {k: v for k, v in self.settings.items() if k not in PARALLELISM_SETTINGS}


def parse_seeds(value: Any, name: str = "seeds", origin: str = "the command line") -> list[int]:
    """The one seed grammar: one seed (``7``, ``"7"``) or several (``[1, 2, 3]``, ``"1,2,3"``,
    ``["1", "2"]``), each an integer in [1, 2**32 - 1], none repeated. ``name`` is what an error names."""
    if isinstance(value, str) or (isinstance(value, (list, tuple)) and any(isinstance(v, str) for v in value)):
        parts = [p for v in ([value] if isinstance(value, str) else value) for p in str(v).split(",") if p.strip()]
        try:
            value = [int(p) for p in parts]
        except ValueError:
            raise ParamsError(f"{name}={' '.join(map(str, parts))!r} (from {origin}): expected one integer seed "
                              "or a list of them, e.g. 7 or 1 2 3") from None
    return check_seeds(value, origin, name=name)


def _frozen(mapping: Mapping[str, Any]) -> Mapping[str, Any]:
    return MappingProxyType(dict(mapping))


def list_profiles(params_dir: Path) -> list[str]:
    return sorted(p.stem for p in (params_dir / "profiles").glob("*.yaml"))


def read_profile(name: str, params_dir: Path, overrides: Mapping[str, Any] | None = None) -> Profile:
    """``params_dir/profiles/<name>.yaml``, with any non-None override taking precedence, every value checked
    once (gaitlib.common.validation: a bad or unknown key, in the file or in an override, raises ParamsError
    naming the parameter, its value, the valid range and where it came from)."""
    path = params_dir / "profiles" / f"{name}.yaml"
    if not path.is_file():
        raise ParamsError(f"profile {name!r}: no file {path} (known profiles: {', '.join(list_profiles(params_dir))})")
    settings = load_yaml(path)
    origin = dict.fromkeys(settings, str(path))
    for key, value in (overrides or {}).items():
        if value is not None:
            settings[key], origin[key] = value, OVERRIDE_ORIGIN
    checked = validate_training(settings, origin)
    training = {k: v for k, v in checked.items() if k not in ("seeds", *PART_BLOCKS, *BATCH_SETTINGS)}
    periodic = checked["periodic"] or {"seeds": checked["seeds"]}  # none given: the main runs' seeds
    loso = checked["loso"] or {"seeds": checked["seeds"][:1]}  # none given: the first seed, the main values
    loso_training = {**training, **{k: v for k, v in loso.items() if k != "seeds"}, "tune": False}
    return Profile(
        name=name, settings=_frozen({**checked, "name": name}),
        main=StudyPart("main", tuple(checked["seeds"]), _frozen(training)),
        periodic=StudyPart("periodic", tuple(periodic["seeds"]), _frozen(training)),
        loso=StudyPart("loso", tuple(loso["seeds"]), _frozen(loso_training)))
