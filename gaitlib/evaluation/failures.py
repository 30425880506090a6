"""Failed seeds (docs/study.md 16): which trained seeds failed, and by which rule, from the losses each one recorded.

A seed is ``failed`` when

(a) its loss became non-finite;
(b) the training loss of the weights it keeps (``best_loss``) is no better than (>=) the no-skill fit: the mean
    curve over phase alone of the same training targets, scored by the same loss (``no_skill_loss``);
(c) that loss is above the noise floor (the loss of a fit missing every target by exactly its SE:
    ``noise_floor``) and more than FAILED_FACTOR x the median of its siblings' (the same model, loss, case and
    encoding at the other seeds; in LOSO, the same model's other folds).

Converged seeds spread 2-5x below the noise floor: that is training randomness, not failure, hence the floor in
(c). A seed trained before the no-skill loss and the floor were recorded cannot be checked by (b); the proposed
loss's floor is 1 whatever the targets, so (c) is still checked there, but not for MAE and MSE.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

FAILED_FACTOR = 4.0   # (c): more than this many times the siblings' median
PROPOSED_FLOOR = 1.0  # the proposed loss of a fit missing every target by its SE: 1 by definition
RULES = {"a": "non-finite loss",
         "b": "no better than the no-skill fit",
         "c": f"above the noise floor and more than {FAILED_FACTOR:g} x its siblings' median"}
RULE_TEXT = ("docs/study.md 16: (a) a non-finite loss; (b) the kept weights' training loss no better than the no-skill "
             "fit (the mean curve over phase alone); (c) that loss above the noise floor (a fit missing every target "
             f"by its SE) and more than {FAILED_FACTOR:g} x its siblings' median")
NOT_RECORDED = {"b": "no-skill loss not recorded", "c": "noise floor not recorded"}

Key = TypeVar("Key", bound=Hashable)


@dataclass(frozen=True)
class SeedLoss:
    """What one seed's training recorded for the rule: the kept weights' loss and what it is judged against."""

    loss: float                  # best_loss (the final loss where none was recorded)
    no_skill: float = math.nan   # NaN: not recorded
    floor: float = math.nan      # NaN: not recorded
    nonfinite: bool = False      # the loss became non-finite at some epoch, even if the kept one is finite


@dataclass(frozen=True)
class Failure:
    """How one seed fared under the rule: the rules it broke ('' if none) and the numbers it was judged by."""

    rules: str               # 'a', 'b', 'c' or several ('b, c'); '' when the seed did not fail
    siblings_median: float   # NaN without a sibling
    not_checked: str = ""    # the rules that lacked a recorded reference ('b', 'b, c')

    @property
    def failed(self) -> bool:
        return bool(self.rules)


def as_number(value: object) -> float:
    """A loss as read from params.yaml (a float, 'nan' / 'inf' spelt out, or absent) as a float; NaN if absent."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def seed_loss(record: dict | None, loss: str, final_loss: float | None = None) -> SeedLoss:
    """A seed's ``SeedLoss`` from its ``convergence`` record (params.yaml) and, where read, the last loss of its
    history; ``loss``: the loss it trained with (the proposed loss's noise floor needs no targets)."""
    record = record or {}
    finals = [as_number(record["final_loss"])] if record.get("final_loss") is not None else []
    finals += [] if final_loss is None else [float(final_loss)]
    best = as_number(record["best_loss"]) if record.get("best_loss") is not None else (
        finals[-1] if finals else math.nan)
    floor = as_number(record.get("noise_floor"))
    if math.isnan(floor) and loss.startswith("proposed"):  # 'proposed-periodic' too
        floor = PROPOSED_FLOOR
    nonfinite = (record.get("stop_reason") == "non-finite loss" or not math.isfinite(best)
                 or not all(math.isfinite(f) for f in finals))
    return SeedLoss(best, as_number(record.get("no_skill_loss")), floor, nonfinite)


def seed_failures(seeds: dict[Key, SeedLoss]) -> dict[Key, Failure]:
    """Every seed judged by docs/study.md 16's rule against its siblings (the other entries of ``seeds``)."""
    judged = {}
    for key, mine in seeds.items():
        others = [s.loss for k, s in seeds.items() if k != key and math.isfinite(s.loss)]
        median = float(np.median(others)) if others else math.nan
        finite = math.isfinite(mine.loss)
        broken = {
            "a": mine.nonfinite or not finite,
            "b": finite and math.isfinite(mine.no_skill) and mine.loss >= mine.no_skill,
            "c": finite and math.isfinite(mine.floor) and math.isfinite(median)
            and mine.loss > mine.floor and mine.loss > FAILED_FACTOR * median,
        }
        missing = [rule for rule, value in (("b", mine.no_skill), ("c", mine.floor)) if math.isnan(value)]
        judged[key] = Failure(", ".join(r for r, hit in broken.items() if hit), median, ", ".join(missing))
    return judged


def failed_among(seeds: dict[Key, SeedLoss]) -> list[Key]:
    """The keys of the seeds that failed (docs/study.md 16), sorted."""
    return sorted(key for key, failure in seed_failures(seeds).items() if failure.failed)
