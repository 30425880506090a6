"""The synthetic stand-in's curves: each joint's population mean over phase at any task, and how subjects and
strides differ from it (docs/study.md section 1). ``synth`` writes them as the file's Gaitcycle strides,
``synth_walks`` as its continuous walks.

Each joint's inter-subject mean is a smooth periodic curve through key points (phase %, angle) read off the
published basis-model fit of the real data at -10, 0 and +10 deg; the -5 and +5 deg anchors add the strongly
non-linear knee heel-strike flexion. Key points are interpolated across incline with monotone cubics, so peak
timing moves smoothly with the task; speed scales each joint's excursion. Subjects differ by offsets, gains, timing
shifts and a smooth personal shape; strides differ by smaller noise; a few strides are gross outliers.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

# Key points (phase %, degrees) of the level, uphill and downhill means at 1.0 m/s.
# Each joint has the same number of points at every anchor so they can be morphed.
KEYPOINTS: dict[str, dict[float, list[tuple[float, float]]]] = {
    "hip": {
        -10: [(0, 21), (10, 20), (25, 12), (40, 4), (54, -1), (62, 2), (72, 12), (80, 21), (88, 25), (95, 23.5)],
        0: [(0, 27), (10, 25), (25, 13), (40, 0), (54, -9), (62, -4), (72, 12), (80, 24), (88, 29), (95, 28)],
        10: [(0, 47), (10, 44), (25, 30), (40, 10), (54, -7), (62, -1), (72, 20), (80, 37), (88, 45), (95, 47)],
    },
    "knee": {
        -10: [(0, 6), (15, 28), (28, 30), (40, 22), (50, 25), (58, 45), (64, 64), (70, 72.5), (80, 56), (90, 20),
              (96, 6)],
        0: [(0, 7), (15, 17), (28, 11), (40, 5), (50, 10), (60, 35), (67, 55), (74, 61.5), (82, 49), (90, 20), (96, 5)],
        10: [(0, 36), (12, 38), (28, 26), (40, 13), (50, 12), (60, 30), (68, 49), (78, 61.5), (86, 57), (92, 45),
             (96, 37)],
    },
    "ankle": {
        -10: [(0, 5), (7, -3), (20, 8), (35, 14), (52, 20), (60, 10), (68, 0), (76, 5), (85, 7), (93, 6)],
        0: [(0, 2), (7, -4), (20, 5), (35, 10), (52, 15), (60, 6), (68, -7.5), (76, 0), (85, 4), (93, 3)],
        10: [(0, 14), (7, 11), (20, 17), (35, 20), (46, 22), (58, 10), (68, -8), (76, 4), (85, 12), (93, 14)],
    },
}
# Knee flexion at heel strike (and just before it) is strongly non-linear in incline.
KNEE_HEEL_STRIKE = {-10: 6, -5: 3, 0: 7, 5: 18, 10: 36}
# Fractional change of each joint's excursion per m/s, about a joint-specific pivot (deg).
SPEED_GAIN = {"hip": (0.40, None), "knee": (0.30, 5.0), "ankle": (0.60, 3.0)}
# Inter-subject spread: offset SD (deg), gain SD, timing-shift SD (fraction of cycle),
# personal-shape SD (deg).
SUBJECT_SPREAD = {"hip": (3.5, 0.07, 0.012, 1.2), "knee": (2.5, 0.06, 0.012, 1.5),
                  "ankle": (2.2, 0.10, 0.010, 1.0)}


def keypoints(joint: str, incline: float | np.ndarray) -> np.ndarray:
    """The joint's key points at an incline, morphed between the anchors ((points, 2); (inclines, points, 2) for
    an array of inclines)."""
    anchors = KEYPOINTS[joint]
    if joint == "knee":
        anchors = dict(anchors)
        for angle in (-5, 5):
            lower, upper = anchors[angle - 5 if angle < 0 else 0], anchors[0 if angle < 0 else 10]
            mid = [((a[0] + b[0]) / 2, (a[1] + b[1]) / 2) for a, b in zip(lower, upper)]
            anchors[angle] = mid
        for angle, value in KNEE_HEEL_STRIKE.items():
            points = [list(p) for p in anchors[angle]]
            points[0][1] = value
            points[-1][1] = value - 1.5
            anchors[angle] = [tuple(p) for p in points]
    angles = sorted(anchors)
    table = np.array([anchors[a] for a in angles], dtype=float)  # (anchors, points, 2)
    return PchipInterpolator(angles, table, axis=0)(incline)


def mean_curve(joint: str, speed: float, incline: float, phase: np.ndarray) -> np.ndarray:
    """A joint's population-mean angle (deg) at any phase, periodic with period 1 (f(0) = f(1))."""
    return curve_through(joint, speed, keypoints(joint, incline), phase)


def curve_through(joint: str, speed: float, points: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """mean_curve from the incline's key points (``keypoints``), for callers that morph many inclines at once."""
    x = points[:, 0] / 100.0
    y = points[:, 1]
    # Wrap one period each side so the monotone cubic is periodic and C1 at heel strike.
    xs = np.concatenate([x - 1, x, x + 1, [2.0]])
    ys = np.concatenate([y, y, y, [y[0]]])
    curve = PchipInterpolator(xs, ys)(np.mod(phase, 1.0))
    slope, pivot = SPEED_GAIN[joint]
    pivot = curve.mean() if pivot is None else pivot
    return pivot + (1 + slope * (speed - 1.0)) * (curve - pivot)


def smooth_noise(rng: np.random.Generator, phase: np.ndarray, sd: float, harmonics: int = 3) -> np.ndarray:
    """A random periodic curve of low harmonics with the given SD."""
    return periodic_waves(rng.normal(size=(harmonics, 2)), phase, sd)


def periodic_waves(draws: np.ndarray, phase: np.ndarray, sd: float) -> np.ndarray:
    """``smooth_noise``'s curves from its standard-normal draws ((..., harmonics, 2): cosine and sine per harmonic),
    one curve per leading index."""
    harmonics = draws.shape[-2]
    coeffs = draws / np.arange(1, harmonics + 1)[:, None]
    k = np.arange(1, harmonics + 1)[:, None]
    wave = (coeffs[..., :1] * np.cos(2 * np.pi * k * phase) + coeffs[..., 1:] * np.sin(2 * np.pi * k * phase)).sum(-2)
    return sd * wave / np.sqrt((coeffs ** 2).sum(axis=(-2, -1)) / 2)[..., None]


def draw_subject_traits(rng: np.random.Generator, joints: tuple[str, ...], phase: np.ndarray) -> dict:
    traits = {}
    for joint in joints:
        offset_sd, gain_sd, shift_sd, shape_sd = SUBJECT_SPREAD[joint]
        traits[joint] = dict(offset=rng.normal(0, offset_sd), gain=1 + rng.normal(0, gain_sd),
                             shift=rng.normal(0, shift_sd), shape=smooth_noise(rng, phase, shape_sd))
    return traits


FINE_PHASE = np.arange(1500) / 1500


STRIDE_HARMONICS = 6  # a stride's own smooth noise


def draw_strides(rng, population_curve, trait, task_offset: float, phase, n_strides: int) -> np.ndarray:
    """(n_strides, len(phase)) strides of a subject at a task; timing shifts vary most where the curve is steep.

    Periodic in phase (every term is), so a stride's value at phase 1 is its value at phase 0. Each stride's draws
    are taken in one block, in the order a stride-by-stride loop took them (its shift, its offset, its noise's
    harmonics), so the file's bytes do not depend on drawing them at once."""
    draws = rng.standard_normal((n_strides, 2 + 2 * STRIDE_HARMONICS))
    centre = population_curve.mean()
    shift = trait["shift"] + 0.006 * draws[:, :1]
    base = np.interp(phase + shift, FINE_PHASE, population_curve, period=1.0)
    strides = centre + trait["gain"] * (base - centre) + trait["offset"] + task_offset + trait["shape"]
    noise = draws[:, 2:].reshape(n_strides, STRIDE_HARMONICS, 2)
    strides += 0.8 * draws[:, 1:2] + periodic_waves(noise, phase, 0.6)
    return strides


def one_stride(rng, population_curve, trait, task_offset: float, phase) -> np.ndarray:
    """One stride of ``draw_strides`` (the continuous walks draw theirs one by one, each at its own task)."""
    return draw_strides(rng, population_curve, trait, task_offset, phase, 1)[0]


def draw_subject_strides(rng, population_curve, trait, n_strides, phase,
                         task_offsets: list | None = None) -> np.ndarray:
    """(n_strides, 150) strides of one subject at a task; the subject's offset at this task is appended to
    ``task_offsets`` when given (the continuous walks reuse it, gaitlib.data.synth_walks)."""
    task_offset = rng.normal(0, 1.0)  # a subject does not adapt identically to every task
    if task_offsets is not None:
        task_offsets.append(task_offset)
    return draw_strides(rng, population_curve, trait, task_offset, phase, n_strides)


def with_outlier(rng: np.random.Generator, stride: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """A gross outlier: a marker swap or tracking glitch adds a 25-40 deg bump."""
    centre, width = rng.uniform(0, 1), rng.uniform(0.05, 0.15)
    distance = np.minimum(np.abs(phase - centre), 1 - np.abs(phase - centre))
    return stride + rng.choice([-1, 1]) * rng.uniform(25, 40) * np.exp(-0.5 * (distance / width) ** 2)


def subject_name(number: int) -> str:
    """The synthetic file's subject ids, as in the real file: AB01, AB02, ..."""
    return f"AB{number:02d}"
