"""The budget recipe's model families and its ``recipe.budget`` block, without Keras (the batch plans with it).

A single model's family is read from its name: ``dense`` for the DNN, ``bidirectional`` for BiLSTM and BiGRU,
else ``recurrent``. ``models.recipe`` builds its ``Recipe`` from ``budget_block``, and the batch's cost model
reads the same block's epochs, so the two never disagree on a family or on what the block must hold.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

FAMILIES = ("dense", "recurrent", "bidirectional")  # the budget recipe's epochs, per model family
SCHEDULES = ("linear", "cosine")                    # the decay after the warm-up
BUDGET_KEYS = ("clipnorm", "schedule", "warmup_epochs", "floor", "epsilon", "epochs")


def model_family(model: str) -> str:
    """The budget recipe's family of a single model (``FAMILIES``), by its name."""
    return "dense" if model == "dnn" else "bidirectional" if model.startswith("bi") else "recurrent"


def exact_keys(block: Mapping[str, Any], keys, name: str, where: str, also: str = "") -> None:
    """ValueError naming ``where``, ``name`` and the unknown and missing keys unless ``block`` has exactly ``keys``."""
    unknown = sorted(set(block) - set(keys))
    missing = [k for k in keys if k not in block]
    if unknown or missing:
        raise ValueError(f"{where}: '{name}' needs exactly the keys {', '.join(keys)}{also}"
                         f"{'; unknown: ' + ', '.join(unknown) if unknown else ''}"
                         f"{'; missing: ' + ', '.join(missing) if missing else ''}")


def budget_block(block: Mapping[str, Any] | None, where: str = "params/study.yaml") -> dict[str, Any]:
    """The checked fields of ``recipe.budget`` (``budgets``: epochs per family of ``FAMILIES``); ValueError naming
    the key at fault."""
    if not isinstance(block, Mapping):
        raise ValueError(f"{where}: recipe.budget={block!r}: `recipe: budget` needs a mapping with the keys "
                         f"{', '.join(BUDGET_KEYS)}")
    exact_keys(block, BUDGET_KEYS, "recipe.budget", where)

    def number(key: str, value: Any, low: float, low_ok: bool, high: float | None = None,
               integer: bool = False) -> float:
        fine = (not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
                and (value >= low if low_ok else value > low) and (high is None or value < high)
                and (not integer or int(value) == value))
        if not fine:
            wanted = f"{'an integer' if integer else 'a finite number'} {'>=' if low_ok else '>'} {low:g}"
            raise ValueError(f"{where}: recipe.budget.{key}={value!r}: expected {wanted}"
                             f"{f' and below {high:g}' if high is not None else ''}")
        return int(value) if integer else float(value)

    if block["schedule"] not in SCHEDULES:
        raise ValueError(f"{where}: recipe.budget.schedule={block['schedule']!r}: expected one of "
                         f"{', '.join(SCHEDULES)}")
    epochs = block["epochs"]
    if not isinstance(epochs, Mapping) or set(epochs) != set(FAMILIES):
        raise ValueError(f"{where}: recipe.budget.epochs={epochs!r}: expected a mapping with exactly the model "
                         f"families {', '.join(FAMILIES)}")
    budgets = {family: number(f"epochs.{family}", epochs[family], 1, True, integer=True) for family in FAMILIES}
    warmup = number("warmup_epochs", block["warmup_epochs"], 0, True, integer=True)
    shortest = min(budgets, key=budgets.get)
    if warmup >= budgets[shortest]:
        raise ValueError(f"{where}: recipe.budget.warmup_epochs={warmup}: must be below every family's budget "
                         f"(recipe.budget.epochs.{shortest}={budgets[shortest]})")
    return {"clipnorm": number("clipnorm", block["clipnorm"], 0, False), "warmup_epochs": warmup,
            "schedule": block["schedule"], "floor": number("floor", block["floor"], 0, True, high=1),
            "epsilon": number("epsilon", block["epsilon"], 0, False), "budgets": budgets}


def budget_epochs(block: Mapping[str, Any] | None, model: str, where: str = "params/study.yaml") -> int:
    """The budget recipe's epochs of a single model: its family's in the checked ``recipe.budget`` block."""
    return budget_block(block, where)["budgets"][model_family(model)]
