"""Relocking: a filter that has lost its gait finds it again from its own recent measurements (NumPy only).

An EKF linearises about its state, so a state far from the truth (after a start at the wrong phase, or a
"kidnap") can settle on a wrong branch: a phase half a cycle off, the incline at its clip, the phase rate at its
floor, each explaining the others' error. ``Relock`` keeps each filter's last ``window_s`` of measurements (every
``decimate``-th sample) and, every ``every_s``, scores how well a state explains that window: the state run back
at its own phase rate (phase - rate x age, constant rate, speed and incline), its predicted measurements against the
window's, each squared residual divided by the row's R, averaged (about 1 for a filter that tracks). Where a
filter's own cost is above ``min_cost``, a grid of states is scored the same way (every phase of the model's table,
``rates`` phase rates over the filter's range, the table's inclines and speeds); if the best costs under ``ratio``
x the filter's own, the filter is reset there with covariance ``p_relock``. The table is the model's angles and
d angle / d phase on ``phases`` x ``inclines`` x ``speeds`` points of its trained range, computed once, linear in
phase between its points; a velocity row reads it at phase - rate x (age + the model's velocity lag).

A reset from outside (``GaitEKF.reset``) forgets the window as it forgets the state: what follows is judged on
what the filter measures after it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RelockSettings:
    """How ``Relock`` looks (params/estimation.yaml ``relock``; module docstring)."""

    window_s: float = 1.0        # the measurements a state is scored on: this many seconds back
    every_s: float = 0.25        # how often each filter is scored
    decimate: int = 4            # every this many samples of the window are kept
    min_cost: float = 3.0        # a filter is searched for only when its own cost is above this
    ratio: float = 0.5           # ... and reset only to a state that costs under this x its own
    phases: int = 128            # the table's phase points (and the grid's phases)
    rates: int = 13              # the grid's phase rates, over the filter's phase-rate range
    inclines: int = 5            # the table's and the grid's inclines, over the trained range
    speeds: int = 3              # the table's and the grid's speeds, over the trained range
    sd: tuple[float, ...] = (0.02, 0.1, 0.2, 2.5)   # p_relock's SDs: phase, rate (1/s), speed (m/s), incline (deg)

    def __post_init__(self):
        for name in ("window_s", "every_s", "min_cost", "ratio"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"relock.{name}={value!r}: expected a positive number")
        for name in ("decimate", "phases", "rates", "inclines", "speeds"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= (8 if name == "phases" else 1)):
                raise ValueError(f"relock.{name}={value!r}: expected a positive integer (phases: at least 8)")
        if len(self.sd) != 4 or not all(np.isfinite(v) and v > 0 for v in self.sd):
            raise ValueError(f"relock.sd={self.sd!r}: expected 4 positive SDs (phase, rate, speed, incline)")


class Relock:
    """The window, the table and the search for ``GaitEKF``'s ``n`` filters (module docstring)."""

    def __init__(self, model, settings: RelockSettings, r, rate_range_hz, n: int):
        self.model, self.settings, self.n = model, settings, n
        self.r = np.asarray(r, dtype=float)
        s = settings
        self._phase = np.arange(s.phases) / s.phases
        self._rates = np.linspace(*rate_range_hz, s.rates)
        self._inclines = np.linspace(*model.incline_range, s.inclines)
        self._speeds = np.linspace(*model.speed_range, s.speeds)
        p, i, v = np.meshgrid(self._phase, self._inclines, self._speeds, indexing="ij")
        angles, slopes = model.curves(p.ravel(), i.ravel(), v.ravel())
        shape = (s.phases, s.inclines, s.speeds, -1)
        # (inclines, speeds, phases, joints): one phase curve per grid node
        self._angles = angles.reshape(shape).transpose(1, 2, 0, 3)
        self._slopes = slopes.reshape(shape).transpose(1, 2, 0, 3)
        self.relocks = np.zeros(n, dtype=np.int64)
        self._dt = None  # the stream's sample interval: the window is sized at the first sample
        self._since = 0.0
        self._samples = 0

    def _size(self, dt_s: float) -> int:
        return max(2, int(round(self.settings.window_s / (dt_s * self.settings.decimate))))

    def _clear(self, mask) -> None:
        """Forget the window of the filters of ``mask``."""
        if self._dt is None:
            return
        if not hasattr(self, "_z"):
            size = self._size(self._dt)
            self._z = np.full((size, self.n, len(self.r)), np.nan)
            self._filled = np.zeros(self.n, dtype=np.int64)
        self._z[:, mask] = np.nan
        self._filled[mask] = 0

    def forget(self, mask) -> None:
        self._clear(np.asarray(mask, dtype=bool))

    def observe(self, z, dt_s: float) -> None:
        """One sample's measurements (n, m), NaN where skipped; every ``decimate``-th is kept."""
        if self._dt is None:
            self._dt = float(dt_s)
            self._clear(np.ones(self.n, dtype=bool))
        self._samples += 1
        self._since += float(dt_s)
        if (self._samples - 1) % self.settings.decimate == 0:
            self._z = np.roll(self._z, 1, axis=0)  # row 0: the newest
            self._z[0] = z
            self._filled += 1

    def due(self) -> bool:
        return self._since >= self.settings.every_s - 1e-12

    def _ages(self) -> np.ndarray:
        return np.arange(len(self._z)) * self.settings.decimate * self._dt

    def _lookup(self, table, incline_index, speed_index, phase):
        """``table`` (I, S, P, J) read linearly in phase at ``phase`` (...) of nodes (...) -> (..., J)."""
        u = np.mod(phase, 1.0) * self.settings.phases
        low = np.floor(u).astype(np.int64)
        w = (u - low)[..., None]
        low %= self.settings.phases
        high = (low + 1) % self.settings.phases
        return table[incline_index, speed_index, low] * (1 - w) + table[incline_index, speed_index, high] * w

    def _node(self, values, nodes) -> np.ndarray:
        return np.abs(np.asarray(values)[:, None] - nodes[None]).argmin(axis=1)

    def own_cost(self, x) -> np.ndarray:
        """(n,) each filter's cost of its own state over its window (NaN while the window is under half full)."""
        ages, lag = self._ages(), self.model.velocity_lag_s
        inc, spd = self._node(x[:, 3], self._inclines), self._node(x[:, 2], self._speeds)
        phase, rate = x[:, 0], x[:, 1]
        # (K, n): the phase each kept sample had, as the state runs back at its own rate
        at = phase[None] - rate[None] * ages[:, None]
        angles = self._lookup(self._angles, inc[None], spd[None], at)                   # (K, n, J)
        velocity = rate[None, :, None] * self._lookup(self._slopes, inc[None], spd[None], at - rate[None] * lag)
        predicted = np.empty(self._z.shape)
        predicted[..., 0::2] = angles + (x[None, :, 4:] if self.model.offsets else 0.0)
        predicted[..., 1::2] = velocity
        return self._mean_cost(self._z - predicted, axis=(0, 2))

    def _mean_cost(self, residual, axis) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            cost = residual ** 2 / self.r
            count = np.sum(np.isfinite(cost), axis=axis)
            total = np.nansum(cost, axis=axis)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)

    def search(self, k: int, x) -> tuple[np.ndarray, float]:
        """Filter ``k``'s best grid state (state layout of ``x`` (n_state,)) and its cost."""
        s = self.settings
        ages, lag = self._ages(), self.model.velocity_lag_s
        z = self._z[:, k]                                                    # (K, m)
        kept = np.isfinite(z).any(axis=1)
        z, ages = z[kept], ages[kept]
        # phases at the samples: (R, K, P) for every grid phase now, rate and age
        at = self._phase[None, None] - self._rates[:, None, None] * ages[None, :, None]
        at_velocity = at - self._rates[:, None, None] * lag
        best, best_cost = None, np.inf
        offsets = x[4:] if self.model.offsets else 0.0
        for i in range(s.inclines):
            for v in range(s.speeds):
                angles = self._lookup(self._angles, i, v, at) + offsets              # (R, K, P, J)
                velocity = self._rates[:, None, None, None] * self._lookup(self._slopes, i, v, at_velocity)
                residual = np.empty(angles.shape[:3] + (2 * angles.shape[3],))
                residual[..., 0::2] = z[None, :, None, 0::2] - angles
                residual[..., 1::2] = z[None, :, None, 1::2] - velocity
                cost = self._mean_cost(residual, axis=(1, 3))                        # (R, P)
                if np.isfinite(cost).any():
                    r, p = np.unravel_index(np.nanargmin(cost), cost.shape)
                    if cost[r, p] < best_cost:
                        best_cost = float(cost[r, p])
                        best = (self._phase[p], self._rates[r], self._speeds[v], self._inclines[i])
        state = np.array(x, dtype=float, copy=True)
        if best is not None:
            state[:4] = best
        return state, best_cost

    def check(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The filters to reset (n,) and their new states (n, n_state), after scoring the ones that are due."""
        self._since = 0.0
        s = self.settings
        mask = np.zeros(self.n, dtype=bool)
        new = np.array(x, dtype=float, copy=True)
        ready = self._filled >= (len(self._z) + 1) // 2
        if not ready.any():
            return mask, new
        own = self.own_cost(x)
        for k in np.flatnonzero(ready & (own > s.min_cost)):
            state, cost = self.search(int(k), x[k])
            if cost < s.ratio * own[k]:
                mask[k], new[k] = True, state
        self.relocks += mask
        return mask, new
