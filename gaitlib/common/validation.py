"""Every training setting checked before any work (issue 11.7).

The rules live in one table, ``RULES`` (and ``SEARCH_RULES`` for the ``search`` block): each
maps a setting to a plain function that returns the normalised value (``2.0`` from YAML becomes
``2``) or raises ``Invalid`` with the valid range in words. ``validate_training`` applies the table
to a whole profile, with or without overrides, and turns any failure into a
``ParamsError`` whose message names the parameter, the value, the valid range and
where the value came from (the profile file, or ``OVERRIDE_ORIGIN`` for a notebook or batch
parameter). No TensorFlow here: this runs before anything is imported, computed or written.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from typing import Any

OVERRIDE_ORIGIN = "notebook/batch parameter"


class ParamsError(ValueError):
    """A params file or value is missing or wrong; the message names it."""

# keras.utils.set_random_seed passes the seed to numpy.random.seed, which takes 0 .. 2**32 - 1;
# KerasTuner turns seed 0 into a random seed, so 0 is out as well.
SEED_MAX = 2**32 - 1
SHUFFLE_CHOICES = ("epoch", "keras")


class Invalid(ValueError):
    """A value broke a rule; the message is the valid range, e.g. 'an integer >= 1'.

    A rule over a block (``search``) names the entry at fault in ``key`` and its ``value``.
    """

    def __init__(self, expected: str, key: str | None = None, value: Any = None):
        super().__init__(expected)
        self.key, self.value = key, value


# ---------------------------------------------------------------- the rules, one value each

def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _text_number_hint(value: Any) -> str:
    """YAML 1.1 (PyYAML) reads 1e-3 as text: say so when a number arrives as a string."""
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ""
        return " (this is text, not a number: YAML reads 1e-3 as text, write 1.0e-3 or 0.001)"
    return ""


def integer(value: Any, low: int = 1, high: int | None = None) -> int:
    """An integer in [low, high]; an integral float (2.0) counts as 2, 2.5, booleans and text do not."""
    expected = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
    if not _is_number(value):
        raise Invalid(expected + _text_number_hint(value))
    if not isinstance(value, numbers.Integral) and not (math.isfinite(float(value)) and float(value).is_integer()):
        raise Invalid(expected)
    number = int(value)
    if number < low or (high is not None and number > high):
        raise Invalid(expected)
    return number


def positive_int(value: Any) -> int:
    return integer(value, low=1)


def positive_real(value: Any) -> float:
    """A finite number > 0, as a float."""
    expected = "a finite number > 0"
    if not _is_number(value):
        raise Invalid(expected + _text_number_hint(value))
    number = float(value)
    if not (math.isfinite(number) and number > 0):
        raise Invalid(expected)
    return number


def boolean(value: Any) -> bool:
    """True or False itself: not 1, 0, 'yes' or 'false'."""
    if not isinstance(value, bool):
        raise Invalid("true or false (a boolean, not a number or text)")
    return value


def one_of(*choices: str) -> Callable[[Any], str]:
    def rule(value: Any) -> str:
        if not (isinstance(value, str) and value in choices):
            raise Invalid("one of " + ", ".join(repr(c) for c in choices))
        return value
    rule.__name__ = f"one_of{choices}"
    return rule


def seed_list(value: Any) -> list[int]:
    """A non-empty list of unique seeds, each an integer in [1, 2**32 - 1]; a single seed is a list of one."""
    expected = f"a non-empty list of unique integers in [1, {SEED_MAX}] (0 is not allowed: KerasTuner " \
               f"turns seed 0 into a random seed)"
    items = [value] if _is_number(value) else value
    if not isinstance(items, (list, tuple)) or not items:
        raise Invalid(expected)
    seeds = []
    for item in items:
        try:
            seeds.append(integer(item, low=1, high=SEED_MAX))
        except Invalid:
            raise Invalid(f"{expected}; {item!r} is not one") from None
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise Invalid(f"{expected}; {repeated} repeated")
    return seeds


def ordered_range(element: Callable[[Any], Any], kind: str) -> Callable[[Any], list]:
    """[low, high], both passing ``element``, with low <= high."""
    expected = f"[low, high] with low <= high, each {kind}"

    def rule(value: Any) -> list:
        if not (isinstance(value, (list, tuple)) and len(value) == 2):
            raise Invalid(expected)
        try:
            low, high = (element(v) for v in value)
        except Invalid:
            raise Invalid(expected) from None
        if low > high:
            raise Invalid(expected + f"; {low} > {high}")
        return [low, high]
    rule.__name__ = f"ordered_range({kind})"
    return rule


def choices(element: Callable[[Any], Any], kind: str) -> Callable[[Any], list]:
    """A non-empty list of unique values, each passing ``element``."""
    expected = f"a non-empty list of unique values, each {kind}"

    def rule(value: Any) -> list:
        if not isinstance(value, (list, tuple)) or not value:
            raise Invalid(expected)
        try:
            items = [element(v) for v in value]
        except Invalid:
            raise Invalid(expected) from None
        if len(set(items)) != len(items):
            raise Invalid(expected + "; a value is repeated")
        return items
    rule.__name__ = f"choices({kind})"
    return rule


# ---------------------------------------------------------------- the table

SEARCH_RULES: dict[str, Callable[[Any], Any]] = {
    "max_trials": positive_int,
    "epochs": ordered_range(positive_int, "an integer >= 1"),
    "learning_rate": ordered_range(positive_real, "a finite number > 0"),
    "batch_size": choices(positive_int, "an integer >= 1"),
}


def search_block(value: Any) -> dict[str, Any]:
    """The ``search`` mapping: exactly the keys of SEARCH_RULES, each checked by its rule."""
    keys = ", ".join(SEARCH_RULES)
    if not isinstance(value, Mapping):
        raise Invalid(f"a mapping with keys {keys}")
    unknown = [k for k in value if k not in SEARCH_RULES]
    missing = [k for k in SEARCH_RULES if k not in value]
    faults = ([f"unknown key(s) {', '.join(map(repr, unknown))}"] if unknown else []) + \
             ([f"missing key(s) {', '.join(map(repr, missing))}"] if missing else [])
    if faults:
        raise Invalid(f"a mapping with exactly the keys {keys} ({'; '.join(faults)})")
    result = {}
    for name, rule in SEARCH_RULES.items():
        try:
            result[name] = rule(value[name])
        except Invalid as err:
            raise Invalid(str(err), key=f"search.{name}", value=value[name]) from None
    return result


def part_block(name: str, optional: tuple[str, ...]) -> Callable[[Any], dict[str, Any]]:
    """A study part's own settings (``periodic``, ``loso``): its ``seeds``, and optionally its own
    values of the training settings named in ``optional`` (the rest come from the profile)."""
    def rule(value: Any) -> dict[str, Any] | None:
        if value is None:  # not given: the part takes the profile's own values
            return None
        allowed = ("seeds", *optional)
        if not isinstance(value, Mapping) or "seeds" not in value:
            raise Invalid(f"a mapping with the key 'seeds' and optionally {', '.join(map(repr, optional))}")
        unknown = [k for k in value if k not in allowed]
        if unknown:
            raise Invalid(f"a mapping with the keys {', '.join(allowed)} (unknown: {', '.join(map(repr, unknown))})")
        result = {}
        for key in allowed:
            if key in value:
                try:
                    result[key] = (seed_list if key == "seeds" else RULES[key])(value[key])
                except Invalid as err:
                    raise Invalid(str(err), key=f"{name}.{key}", value=value[key]) from None
        return result
    return rule


KERNEL_INITIALIZERS = ("glorot_uniform", "he_uniform")  # Keras' default first

RULES: dict[str, Callable[[Any], Any]] = {
    "epochs": positive_int,
    "learning_rate": positive_real,
    "batch_size": positive_int,
    "seeds": seed_list,
    "shuffle": one_of(*SHUFFLE_CHOICES),
    "fast": boolean,
    "tune": boolean,
    "validation_tasks": positive_int,
    "search": search_block,
    # beyond the paper (docs/study.md 14 and 13): the seeds (and for LOSO the budget) of those parts
    "periodic": part_block("periodic", ()),
    "loso": part_block("loso", ("epochs", "learning_rate", "batch_size")),
    "search_workers": lambda value: integer(value, low=0),  # 0: the search in-process; W: W tuner processes
    # docs/study.md 16: converge (clipping, schedule, stop rule, best weights; thresholds in study.yaml), budget
    # (clipping, warm-up and decay over each model family's fixed epochs, the last weights: study.yaml's
    # recipe.budget; the profile's epochs not read) or paper
    "recipe": one_of("converge", "paper", "budget"),
    # every layer's input kernel: Keras' default (the paper's) or he_uniform (docs/convergence.md)
    "kernel_initializer": one_of(*KERNEL_INITIALIZERS),
    # the batch's per-job time limit, as a multiple of each job's expected cost (gaitlib.study.schedule)
    "job_time_limit": positive_real,
}
# Settings a profile may leave out, with the value they then take.
# How a run is spread over processes and watched, never what it computes: no fingerprint or stamp includes these.
PARALLELISM_SETTINGS = ("search_workers", "job_time_limit")
BATCH_SETTINGS = ("job_time_limit",)  # read by the batch only, so not among a run's training settings
JOB_TIME_LIMIT = 10.0  # a job running 10 x its expected cost (plus the kernel's start timeout) is taken as hung

OPTIONAL: dict[str, Any] = {"search_workers": 0, "periodic": None, "loso": None, "recipe": "converge",
                            "job_time_limit": JOB_TIME_LIMIT, "kernel_initializer": KERNEL_INITIALIZERS[0]}


# ---------------------------------------------------------------- whole profiles

def _fail(name: str, value: Any, err: Invalid, origin: str) -> ParamsError:
    if err.key is not None:
        name, value = err.key, err.value
    return ParamsError(f"{name}={value!r} (from {origin}): expected {err}")


def check_value(name: str, value: Any, origin: str) -> Any:
    """One setting checked by its rule and returned normalised; ParamsError names it, its value, range, origin."""
    if name not in RULES:
        raise ParamsError(f"{name!r} (from {origin}): not a training setting (known: {', '.join(RULES)})")
    try:
        return RULES[name](value)
    except Invalid as err:
        raise _fail(name, value, err, origin) from None


def check_seeds(value: Any, origin: str, name: str = "seeds") -> list[int]:
    """Seeds as a list: one seed (42) or several ([1, 2, 3]), each an integer in [1, 2**32 - 1], no repeats.

    ``name`` is the parameter the message names (e.g. "seed" for a notebook's single seed).
    """
    try:
        return seed_list(value)
    except Invalid as err:
        raise _fail(name, value, err, origin) from None


def validate_training(settings: Mapping[str, Any], origin: Mapping[str, str]) -> dict[str, Any]:
    """A whole set of training settings checked against RULES, and returned normalised (a new dict).

    ``origin`` says where each key came from: the profile file's path, or ``OVERRIDE_ORIGIN``.
    Unknown and missing keys are errors, as is any value off its rule; the first fault raises.
    """
    if not isinstance(settings, Mapping):
        raise ParamsError(f"training settings: expected a mapping, got {settings!r}")

    def where(key: str) -> str:
        return origin.get(key, "the profile")

    unknown = [k for k in settings if k not in RULES]
    if unknown:
        by_origin: dict[str, list[str]] = {}
        for key in unknown:
            by_origin.setdefault(where(key), []).append(repr(key))
        found = "; ".join(f"{', '.join(keys)} (from {source})" for source, keys in by_origin.items())
        raise ParamsError(f"unknown training setting(s) {found}; known settings: {', '.join(RULES)}")
    missing = [k for k in RULES if k not in settings and k not in OPTIONAL]
    if missing:
        sources = sorted({where(k) for k in settings} - {OVERRIDE_ORIGIN}) or ["the profile"]
        raise ParamsError(f"missing training setting(s) {', '.join(map(repr, missing))} "
                          f"(in {', '.join(sources)}); every profile sets {', '.join(RULES)}")
    result: dict[str, Any] = {}
    for name, rule in RULES.items():
        try:
            result[name] = rule(settings.get(name, OPTIONAL.get(name)))
        except Invalid as err:
            raise _fail(name, settings.get(name), err, where(name)) from None
    return result
