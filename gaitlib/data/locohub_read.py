"""Reading one LocoHub parquet file's walking cycles with pyarrow (docs/study.md 17), as compact NumPy arrays.

Only the columns the study needs are read, and only the rows of the walking tasks (and, in 2.0 files, of the
individual cycles): a ``pyarrow.dataset`` filter, which skips row groups by their statistics. The file is streamed
in record batches, so memory follows the walking rows kept, not the file's size.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .loader import N_PHASE, DataFileError
from .locohub_tasks import check_direction, conditions, parse_json_info, parse_task_info
from .locohub_variants import INDIVIDUAL_CYCLE, Variant, check_unit, detect_variant, periodic_resampler, phase_grids

BATCH_ROWS = 1 << 18
READAHEAD = 2  # record batches read ahead: pyarrow's default (16) holds a few hundred MB for nothing here
STRING_KEYS = ("subject", "task", "task_id", "task_info", "observation_id", "reference_side")
PHASE_TOLERANCE = 1e-3  # of one whole cycle's 100 % (or 1): float32 storage of a grid point is far finer


def _parquet_format(dictionary_columns: list[str] | None = None):
    """Parquet read with each page's CRC checked where the writer stored one (``write_locohub`` does): damage
    inside a page is then an error. A page without a CRC cannot be checked: damage there reads as other numbers."""
    import pyarrow.dataset as ds

    return ds.ParquetFileFormat(
        read_options=ds.ParquetReadOptions(dictionary_columns=dictionary_columns or []),
        default_fragment_scan_options=ds.ParquetFragmentScanOptions(page_checksum_verification=True))


def _dataset(file: Path):
    import pyarrow.dataset as ds

    try:
        return ds.dataset(str(file), format=_parquet_format())
    except Exception as err:  # pyarrow's own errors for a file that is not parquet
        raise DataFileError(f"{file}: not a readable parquet file ({type(err).__name__}: {err})") from err


@dataclass
class FileScan:
    """A file's variant and how many rows each task (and, in 2.0, each observation type) holds."""

    file: Path
    variant: Variant
    rows: Counter = field(default_factory=Counter)  # (task, observation_type or "") -> rows


def scan(file: Path, joints: tuple[str, ...]) -> FileScan:
    """The file's variant, from its schema, and its rows per task: two dictionary columns read, nothing else."""
    dataset = _dataset(file)
    variant = detect_variant(dataset.schema.names, str(file), joints)
    columns = ["task", "observation_type"] if variant.release == "2.0" else ["task"]
    try:
        counts = dataset.to_table(columns=columns).group_by(columns).aggregate([([], "count_all")]).to_pylist()
    except Exception as err:  # a truncated or corrupt file fails here, on its first read
        raise DataFileError(f"{file}: not a readable parquet file ({type(err).__name__}: {err})") from err
    rows = Counter({(str(c["task"]), str(c.get("observation_type", "") or "")): c["count_all"] for c in counts})
    return FileScan(file, variant, rows)


@dataclass
class Cycles:
    """Gait cycles on the study's phase grid: one entry per cycle, angles in degrees per leg and joint."""

    subject: np.ndarray
    task: np.ndarray
    speed: np.ndarray
    incline: np.ndarray
    label: np.ndarray  # "observation_id ...", "task_id ..., step ..." or (no task_id) "step ...", for messages
    side: np.ndarray  # 2.0's reference_side per cycle, "ipsi" without one, "" in left/right files
    file: np.ndarray
    angles: dict[str, dict[str, np.ndarray]]  # leg -> joint -> (cycles, 150)
    grid: Counter = field(default_factory=Counter)  # "inclusive" / "exclusive (resampled)" -> cycles
    left_out: Counter = field(default_factory=Counter)


class _Codes:
    """Strings of many record batches as one code space (batches' dictionaries differ)."""

    def __init__(self):
        self.index: dict[str, int] = {}

    def encode(self, array) -> np.ndarray:
        import pyarrow as pa
        import pyarrow.compute as pc

        if not pa.types.is_dictionary(array.type):
            array = pc.dictionary_encode(array.cast(pa.string()) if not pa.types.is_string(array.type) else array)
        names = [str(v) for v in array.dictionary.to_pylist()]
        lookup = np.array([self.index.setdefault(n, len(self.index)) for n in names] + [-1], dtype=np.int32)
        indices = array.indices.fill_null(len(names)).to_numpy(zero_copy_only=False)
        return lookup[indices]

    def names(self) -> np.ndarray:
        return np.array(list(self.index), dtype=object)

    def ranks(self) -> np.ndarray:
        """Each code's rank in sorted order (a code of -1, a null, ranks last)."""
        order = np.argsort(self.names().astype(str), kind="stable")
        rank = np.empty(len(order) + 1, dtype=np.int64)
        rank[order] = np.arange(len(order))
        rank[-1] = len(order)
        return rank


def _read_columns(file: Path, variant: Variant, tasks: list[str]) -> dict[str, np.ndarray]:
    """The needed columns of the rows of ``tasks`` (and of individual cycles), streamed batch by batch."""
    import pyarrow.compute as pc
    import pyarrow.dataset as ds

    wanted = pc.field("task").isin(tasks)
    if variant.release == "2.0":
        wanted = wanted & (pc.field("observation_type") == INDIVIDUAL_CYCLE)
    columns = [c for c in variant.columns() if c != "observation_type"]
    dataset = ds.dataset(str(file), format=_parquet_format([c for c in columns if c in STRING_KEYS]))
    codes = {c: _Codes() for c in columns if not _numeric(dataset.schema.field(c).type)}  # strings: one code space
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    try:
        for batch in dataset.to_batches(columns=columns, filter=wanted, batch_size=BATCH_ROWS,
                                        batch_readahead=READAHEAD, fragment_readahead=1):
            for name in columns:
                array = batch.column(name)
                if name in codes:
                    parts[name].append(codes[name].encode(array))
                else:
                    parts[name].append(array.to_numpy(zero_copy_only=False).astype(float, copy=False))
    except Exception as err:
        raise DataFileError(f"{file}: not a readable parquet file ({type(err).__name__}: {err})") from err
    out = {name: np.concatenate(chunks) if chunks else np.empty(0) for name, chunks in parts.items()}
    for name, code in codes.items():
        out[name + ".names"], out[name + ".ranks"] = code.names(), code.ranks()
    return out


def _numeric(kind) -> bool:
    import pyarrow as pa

    return pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_boolean(kind)


def _row_conditions(columns: dict[str, np.ndarray], scan_: FileScan) -> tuple[np.ndarray, np.ndarray, Counter]:
    """Speed and incline of every row (NaN where a walking task lacks them), and the rows left out for that."""
    variant, where = scan_.variant, f"{scan_.file} (looks like {scan_.variant.name})"
    if variant.task_info == "columns":
        speed_incline = np.stack([columns["walking_speed"], columns["incline"]], axis=1)
    else:
        speed_incline = _info_conditions(columns, variant, where)
    unusable = np.isnan(speed_incline).any(axis=1)
    task_names = columns["task.names"]
    left = Counter({str(task_names[c]): int(k) for c, k in zip(*np.unique(columns["task"][unusable],
                                                                          return_counts=True))})
    return speed_incline[:, 0], speed_incline[:, 1], left


def _info_conditions(columns: dict[str, np.ndarray], variant: Variant, where: str) -> np.ndarray:
    """(rows, 2) speed and incline from each distinct task_info, parsed once (NaN where it lacks them)."""
    names = columns["task_info.names"]
    by_code = np.full((len(names) + 1, 2), np.nan)
    pairs_seen = False
    for code, text in enumerate(names):
        if variant.task_info == "json":
            try:
                info = parse_json_info(text)
            except ValueError as err:
                raise DataFileError(f"{where}: task_info {text!r} is not a JSON object ({err}), as 2.0 stores it"
                                    ) from err
        else:
            info = parse_task_info(text)
            pairs_seen = pairs_seen or bool(info)
        try:
            found = conditions(info)
        except ValueError as err:
            raise DataFileError(f"{where}: task_info {text!r}: speed_m_s or incline_deg is not a number ({err})"
                                ) from err
        if found is not None:
            by_code[code] = found
    if variant.task_info == "key:value" and len(names) and not pairs_seen:
        raise DataFileError(f"{where}: task_info is free text (e.g. {names[0]!r}) and the file has no walking_speed "
                            "and incline columns to give each task's conditions")
    return by_code[columns["task_info"]]


def read_cycles(scan_: FileScan, tasks: list[str]) -> Cycles:
    """The file's cycles of ``tasks``, each checked (150 samples on a published grid, units) and resampled to the
    study's phi_i = i/149 where its grid is the exclusive one."""
    variant, file = scan_.variant, scan_.file
    where = f"{file} (looks like {variant.name})"
    columns = _read_columns(file, variant, tasks)
    speed, incline, left_out = _row_conditions(columns, scan_)
    keep = np.isfinite(speed) & np.isfinite(incline)
    if not keep.all():  # rows of walking tasks without conditions (counted in left_out): no copy when there are none
        for name in list(columns):
            if not name.endswith((".names", ".ranks")):
                columns[name] = columns[name][keep]
        speed, incline = speed[keep], incline[keep]
    walking_left_out = Counter({f"walking rows without speed and incline ({t})": k for t, k in left_out.items()})
    if not len(speed):
        none = np.empty(0, dtype=object)
        return Cycles(none, none, np.empty(0), np.empty(0), none, none, none, {}, left_out=walking_left_out)
    phase = columns[variant.phase_column]
    keys = [_key(columns, "subject"), _key(columns, "task"), speed, incline]
    keys += [_key(columns, c) for c in variant.identity]
    order = np.lexsort((phase, *reversed(keys)))
    sorted_keys = np.stack([k[order] for k in keys])
    starts = np.flatnonzero(np.r_[True, np.any(sorted_keys[:, 1:] != sorted_keys[:, :-1], axis=0)])
    lengths = np.diff(np.r_[starts, len(order)])
    first = order[starts]
    subject = columns["subject.names"][columns["subject"][first]]
    task = columns["task.names"][columns["task"][first]]
    label = _labels(columns, variant, first)
    bad = np.flatnonzero(lengths != N_PHASE)
    if bad.size:
        i = bad[0]
        raise DataFileError(f"{where}: subject {subject[i]}, task {task[i]} ({speed[first[i]]:g} m/s, "
                            f"{incline[first[i]]:+g} deg), {label[i]}: {lengths[i]} samples, the standard has "
                            f"exactly {N_PHASE} per cycle ({bad.size} such cycle(s))")
    for i in range(len(first)):
        problem = check_direction(str(task[i]), float(incline[first[i]]))
        if problem:
            raise DataFileError(f"{where}: subject {subject[i]}, {problem}")
    cycle_phase = phase[order].reshape(-1, N_PHASE)
    grid = _grids(cycle_phase, variant, where, subject, task, label)
    resample = periodic_resampler()
    angles: dict[str, dict[str, np.ndarray]] = {}
    for leg in variant.sides():
        for joint, by_side in variant.angles.items():
            column = by_side[leg]
            values = columns[column.name][order].reshape(-1, N_PHASE)
            check_unit(column, values, where, variant)
            values = np.degrees(values) if column.unit == "rad" else values.astype(float, copy=True)
            exclusive = grid == "exclusive"
            if exclusive.any():
                values[exclusive] = values[exclusive] @ resample.T
            angles.setdefault(leg, {})[joint] = values
    if variant.reference_side:
        side = columns["reference_side.names"].astype(str)[columns["reference_side"][first]]
        side = np.where(columns["reference_side"][first] < 0, "none", side)
    else:
        side = np.full(len(first), "ipsi" if variant.side_scheme == "ipsi/contra" else "", dtype=object)
    return Cycles(subject.astype(str), task.astype(str), speed[first], incline[first], label, side.astype(str),
                  np.full(len(first), str(file), dtype=object), angles,
                  Counter({("inclusive" if g == "inclusive" else "exclusive, resampled"): int(k)
                           for g, k in zip(*np.unique(grid, return_counts=True))}),
                  walking_left_out)


def _key(columns: dict[str, np.ndarray], name: str) -> np.ndarray:
    """A column as a sortable key: strings by their sorted rank, numbers as they are."""
    if name + ".ranks" in columns:
        return columns[name + ".ranks"][columns[name]]
    return columns[name]


def _labels(columns: dict[str, np.ndarray], variant: Variant, first: np.ndarray) -> np.ndarray:
    def value(name: str) -> np.ndarray:
        if name + ".names" in columns:
            return columns[name + ".names"][columns[name][first]].astype(str)
        raw = columns[name][first]
        return np.array([f"{v:g}" for v in raw], dtype=object)

    if variant.identity == ("observation_id",):
        return np.array([f"observation_id {v}" for v in value("observation_id")], dtype=object)
    if "task_id" not in variant.identity:  # the earliest files: messages name the task and its conditions beside
        return np.array([f"step {s}" for s in value("step")], dtype=object)
    return np.array([f"task_id {t}, step {s}" for t, s in zip(value("task_id"), value("step"))], dtype=object)


def _grids(phase: np.ndarray, variant: Variant, where: str, subject, task, label) -> np.ndarray:
    """Each cycle's grid, "inclusive" or "exclusive"; DataFileError naming a cycle on neither."""
    grids = phase_grids(variant.phase_scale)
    tolerance = PHASE_TOLERANCE * variant.phase_scale
    on = {name: np.all(np.abs(phase - grid) <= tolerance, axis=1) for name, grid in grids.items()}
    found = np.where(on["inclusive"], "inclusive", np.where(on["exclusive"], "exclusive", ""))
    bad = np.flatnonzero(found == "")
    if bad.size:
        i = bad[0]
        raise DataFileError(f"{where}: subject {subject[i]}, task {task[i]}, {label[i]}: {variant.phase_column} "
                            f"runs {phase[i, 0]:g} to {phase[i, -1]:g}, on neither published grid (inclusive "
                            f"0 to {variant.phase_scale:g} in {N_PHASE} samples, or exclusive k/{N_PHASE})")
    return found
