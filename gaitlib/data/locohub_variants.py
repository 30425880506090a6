"""The published variants of the LocoHub phase-indexed standard (docs/study.md 17), told apart by their columns.

Three things vary between releases, each read from the column names alone, never guessed from the values:

* the release: 2.0 has the identity columns (``observation_type``, ``observation_id``, ``reference_side``,
  ``source_recording_id``) and a JSON ``task_info``; earlier files have none of them;
* the phase: ``phase_ipsi`` in percent, or the earliest converters' ``phase`` as a fraction;
* the sides and units of the angles: ``<joint>_<motion>_angle_ipsi_<unit>`` (with ``_contra_``),
  ``<joint>_<motion>_angle_left_<unit>``/``_right_``, or the oldest ``<joint>_angle_s_l``/``_r`` (plane letter
  ``s``, sagittal; degrees when no unit suffix). A ``_left_``/``_right_`` or ``_l``/``_r`` file may hold one leg
  only; each leg it holds needs every joint read.

A cycle is ``subject`` + ``observation_id`` in 2.0, else ``subject`` + ``task_id`` + ``step``; the earliest
converters wrote no ``task_id``, and there a task is its name with its condition columns (``walking_speed``,
``incline``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from .loader import N_PHASE, DataFileError

MOTIONS = {"hip": "flexion", "knee": "flexion", "ankle": "dorsiflexion"}
IDENTITY_COLUMNS = ("observation_type", "observation_id", "reference_side", "source_recording_id")
CONDITION_COLUMNS = ("walking_speed", "incline")  # the oldest files' conditions, beside a free-text task_info
INDIVIDUAL_CYCLE = "individual_cycle"
TIME_COLUMNS = ("time", "time_s")
# A sagittal joint angle in walking spans tens of degrees (the knee 50-70) and about 0.3-1.3 rad: a column
# labelled radians that spans more than pi is in degrees, one labelled degrees that spans less than pi is in radians.
UNIT_SPAN_LIMIT = np.pi

SIDE_SCHEMES = {
    "ipsi/contra": re.compile(r"^(?P<joint>[a-z]+)_(?P<motion>[a-z]+)_angle_(?P<side>ipsi|contra)_(?P<unit>rad|deg)$"),
    "left/right": re.compile(r"^(?P<joint>[a-z]+)_(?P<motion>[a-z]+)_angle_(?P<side>left|right)_(?P<unit>rad|deg)$"),
    "l/r with plane letter": re.compile(r"^(?P<joint>[a-z]+)_angle_s_(?P<side>[lr])(?:_(?P<unit>rad|deg))?$"),
}
SIDE_NAMES = {"l": "left", "r": "right", "left": "left", "right": "right", "ipsi": "ipsi", "contra": "contra"}


@dataclass(frozen=True)
class AngleColumn:
    """One joint angle column of a file: its name, which leg it holds and its unit."""

    name: str
    joint: str
    side: str  # "ipsi", "left" or "right"
    unit: str  # "rad" or "deg"


@dataclass
class Variant:
    """Which release a file is, read from its columns, and the columns the study reads from it."""

    release: str
    task_info: str  # "json", "key:value" or "columns" (free text, conditions in CONDITION_COLUMNS)
    phase_column: str
    side_scheme: str
    angles: dict[str, dict[str, AngleColumn]] = field(default_factory=dict)  # joint -> side -> column
    identity: tuple[str, ...] = ()
    reference_side: bool = False  # 2.0's reference_side column: which leg the ipsilateral one is

    @property
    def name(self) -> str:
        info = {"json": "JSON task_info", "key:value": "key:value task_info",
                "columns": "free-text task_info with condition columns"}[self.task_info]
        phase = "phase_ipsi in %" if self.phase_column == "phase_ipsi" else "phase as a fraction"
        return f"LocoHub {self.release} ({info}, {phase}, {self.side_scheme} sides)"

    @property
    def cycle_identity(self) -> str:
        """The columns that make one cycle, for source.json (docs/study.md 17)."""
        if self.identity == ("observation_id",):
            return "subject + observation_id"
        if "task_id" in self.identity:
            return "subject + task_id + step"
        return f"subject + task + {' + '.join(CONDITION_COLUMNS)} + step"

    @property
    def phase_scale(self) -> float:
        """The phase column's value at one whole cycle: 100 for percent, 1 for a fraction."""
        return 100.0 if self.phase_column == "phase_ipsi" else 1.0

    def sides(self) -> list[str]:
        """The legs every read joint has a column for, in the file's scheme."""
        found = [set(by_side) for by_side in self.angles.values()]
        return sorted(set.intersection(*found)) if found else []

    def columns(self, sides: list[str] | None = None) -> list[str]:
        """Every column the study reads: identity, conditions, phase and the angles of ``sides`` (default: all)."""
        sides = self.sides() if sides is None else sides
        angles = [self.angles[joint][side].name for joint in self.angles for side in sides]
        extra = {"json": ["task_info"], "key:value": ["task_info"], "columns": list(CONDITION_COLUMNS)}[self.task_info]
        kept = ["reference_side"] if self.reference_side else []
        obs = ["observation_type"] if self.release == "2.0" else []
        return list(dict.fromkeys(["subject", "task", *self.identity, *extra, *obs, *kept, self.phase_column,
                                   *angles]))


def _angle_columns(names: list[str]) -> tuple[str, dict[str, dict[str, AngleColumn]]]:
    """The first side scheme any column follows, and its sagittal angle columns per joint and side."""
    for scheme, pattern in SIDE_SCHEMES.items():
        found: dict[str, dict[str, AngleColumn]] = {}
        for name in names:
            match = pattern.match(name)
            if not match or match["joint"] not in MOTIONS:
                continue
            if "motion" in pattern.groupindex and match["motion"] != MOTIONS[match["joint"]]:
                continue
            side = SIDE_NAMES[match["side"]]
            if side == "contra":  # the other leg of the same cycle: the study reads the ipsilateral one
                continue
            unit = match["unit"] or "deg"  # the oldest files' unitless names hold degrees
            current = found.setdefault(match["joint"], {}).get(side)
            if current is None or unit == "rad":  # both spellings present: the standard's own unit, radians
                found[match["joint"]][side] = AngleColumn(name, match["joint"], side, unit)
        if found:
            return scheme, found
    return "", {}


def detect_variant(names: list[str], where: str, joints: tuple[str, ...]) -> Variant:
    """The variant of a file with columns ``names``; DataFileError naming what is missing and what it looked like."""
    present = set(names)
    listed = ", ".join(names[:30]) + (" ..." if len(names) > 30 else "")
    scheme, angles = _angle_columns(names)
    identity_found = [c for c in IDENTITY_COLUMNS if c in present]
    phase = "phase_ipsi" if "phase_ipsi" in present else ("phase" if "phase" in present else "")
    if not phase:
        if identity_found or any(c in present for c in TIME_COLUMNS):
            kind = "a time-indexed continuous recording" if any(c in present for c in TIME_COLUMNS) else "a table"
            raise DataFileError(f"{where}: {kind} without a phase column (phase_ipsi or phase): the study reads "
                                f"phase-indexed gait cycles, not continuous recordings (columns: {listed})")
        raise DataFileError(f"{where}: not a LocoHub phase-indexed table of any release: no phase_ipsi or phase "
                            f"column (columns: {listed})")
    if identity_found:
        release, task_info = "2.0", "json"
    else:
        release = ("key:value release" if phase == "phase_ipsi" else
                   "earliest release" if scheme == "l/r with plane letter" else "phase-fraction release")
        task_info = "columns" if all(c in present for c in CONDITION_COLUMNS) else "key:value"
    variant = Variant(release, task_info, phase, scheme or "unknown", angles)
    variant.reference_side = "reference_side" in present
    if release == "2.0" and "observation_id" in present:
        variant.identity = ("observation_id",)
    elif "task_id" not in present and task_info == "columns":
        # The earliest converters wrote no task_id: a task is its name with its condition columns, which
        # read_cycles keys every cycle by already (docs/study.md 17).
        variant.identity = ("step",)
    else:
        variant.identity = ("task_id", "step")
    if not angles:
        usual, others = (("ipsi/contra", "_right_ or _left_") if phase == "phase_ipsi" else
                         ("left/right", "_left_ or _ipsi_"))
        raise DataFileError(f"{where} (looks like {variant.name}): no joint angle column of any release: missing, "
                            f"for one side at least, {', '.join(_example(usual, j) for j in joints)} (or the same "
                            f"with {others}, or {_example('l/r with plane letter', joints[0])} and so on; "
                            f"columns: {listed})")
    sides = sorted({side for joint in joints for side in angles.get(joint, {})})
    missing = [j for j in joints if j not in angles]
    if missing:
        side = "right" if "right" in sides or not sides else sides[0]
        raise DataFileError(f"{where} (looks like {variant.name}): missing angle column(s) for "
                            f"{', '.join(missing)}: expected e.g. {_example(scheme, missing[0], side)}")
    variant.angles = {joint: angles[joint] for joint in joints}
    half = {side: _missing_columns(variant.angles, side, joints, scheme) for side in sides}
    half = {side: columns for side, columns in half.items() if columns}
    if half:  # a leg with some joints only is a converter's fault, not a one-sided file: refused, never half read
        faults = "; ".join(f"the {side} side is half present: missing column(s) {', '.join(columns)}"
                           for side, columns in sorted(half.items()))
        raise DataFileError(f"{where} (looks like {variant.name}): {faults} (a file may hold one side only, but "
                            f"each side it holds needs {', '.join(joints)})")
    required = [c for c in variant.columns() if c not in present]
    if required:
        hint = (f" (a file without task_id needs the condition columns {' and '.join(CONDITION_COLUMNS)})"
                if "task_id" in required else "")
        raise DataFileError(f"{where} (looks like {variant.name}): missing column(s) {', '.join(required)}{hint}")
    return variant


def _missing_columns(angles: dict[str, dict[str, AngleColumn]], side: str, joints: tuple[str, ...],
                     scheme: str) -> list[str]:
    """The angle columns ``side`` lacks among ``joints``, spelled (unit suffix included) as its other columns are."""
    sibling = next(by_side[side] for by_side in angles.values() if side in by_side)
    rest = sibling.name[len(_prefix(sibling.joint, scheme)):]
    return [_prefix(joint, scheme) + rest for joint in joints if side not in angles[joint]]


def _prefix(joint: str, scheme: str) -> str:
    """An angle column's name up to '_angle': 'knee_flexion_', or 'knee_' in the earliest release's spelling."""
    return f"{joint}_" if scheme == "l/r with plane letter" else f"{joint}_{MOTIONS[joint]}_"


def _example(scheme: str, joint: str, side: str = "right") -> str:
    motion = MOTIONS[joint]
    side = "ipsi" if scheme == "ipsi/contra" else side
    return {"ipsi/contra": f"{joint}_{motion}_angle_ipsi_rad", "left/right": f"{joint}_{motion}_angle_{side}_rad",
            "l/r with plane letter": f"{joint}_angle_s_{side[0]}"}.get(scheme, f"{joint}_{motion}_angle_ipsi_rad")


def check_unit(column: AngleColumn, values: np.ndarray, where: str, variant: Variant) -> None:
    """Refuse a column whose values' span does not fit its unit (UNIT_SPAN_LIMIT), naming it."""
    finite = values[np.isfinite(values)]
    if not finite.size:
        return
    span = float(finite.max() - finite.min())
    if column.unit == "rad" and span > UNIT_SPAN_LIMIT:
        raise DataFileError(f"{where} (looks like {variant.name}): column {column.name} is labelled radians but its "
                            f"values span {span:.1f}, more than pi: they look like degrees")
    if column.unit == "deg" and span < UNIT_SPAN_LIMIT:
        raise DataFileError(f"{where} (looks like {variant.name}): column {column.name} holds degrees (its name) "
                            f"but its values span only {span:.2f}, less than pi degrees: they look like radians")


def phase_grids(scale: float) -> dict[str, np.ndarray]:
    """The two published phase grids of one cycle, in the column's unit: inclusive i/149 and exclusive k/150."""
    return {"inclusive": np.linspace(0.0, scale, N_PHASE), "exclusive": np.arange(N_PHASE) / N_PHASE * scale}


def periodic_resampler() -> np.ndarray:
    """The (150, 150) matrix taking a cycle on the exclusive grid k/150 to the study's phi_i = i/149 by numpy's
    periodic linear interpolation (the cycle wraps: the last target, phi = 1, is the first sample)."""
    source = np.arange(N_PHASE) / N_PHASE
    target = np.arange(N_PHASE) / (N_PHASE - 1)
    return np.array([np.interp(target, source, unit, period=1.0) for unit in np.eye(N_PHASE)]).T
