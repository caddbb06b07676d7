"""Exact event-driven simulation of the PWA drive train, eqs. 1-8.

Within a mode the dynamics are affine with held inputs, so the state is advanced
by the matrix exponential of the augmented system ``[x; u; w]``. Gear events
(impact: backlash -> contact; release: contact -> backlash) are located by
root finding on the exact solution. Events are bracketed cheaply: for each mode
the event functions and their time derivatives at a grid of instants inside the
sample are precomputed as rows of one matrix, so a step with no event costs one
small matrix-vector product and the state update; a sign change, or a dip
between grid points that a cubic Hermite model cannot rule out, is refined on
the exact solution (brentq, |dt| < 1e-14 s).

Internally the state is ``z = [w_m, w_l, dtheta, th_l, th_b]`` so that the
event functions never subtract two large angles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq, minimize_scalar

from .model import backlash_matrix, contact_matrix, gear_torque, input_matrices
from .params import PlantParams

BACKLASH, POSITIVE, NEGATIVE = 0, 1, -1
MODE_NAMES = {BACKLASH: "backlash", POSITIVE: "positive_contact", NEGATIVE: "negative_contact"}

_GRID = 16            # bracketing sub-intervals per step
_XTOL = 1e-15         # root tolerance [s], far below the required 1e-12 s
_MAX_EVENTS = 64      # per step; more means chattering, which the model excludes


@dataclass(frozen=True)
class GearEvent:
    """One gear event: ``kind`` is "impact" or "release", ``flank`` +1 (+alpha) or -1."""

    time: float            #: plant time of the event [s]
    kind: str              #: "impact" (backlash -> contact) or "release"
    flank: int             #: +1 for the +alpha flank, -1 for -alpha
    relative_speed: float  #: |w_m - w_l| at the event [rad/s]


class _ModeGrid:
    """Precomputed exponentials and event rows of one mode for one step length."""

    def __init__(self, M: np.ndarray, H: np.ndarray, h0: np.ndarray, dt: float):
        n_ev = H.shape[0]
        ts = np.linspace(0.0, dt, _GRID + 1)
        self.ts = ts
        self.h = dt / _GRID
        phis = [expm(M * t) for t in ts]
        self.phi_end = phis[-1][:5, :]
        M5 = M[:5, :]
        rows_v = np.vstack([H @ P[:5, :] for P in phis])          # (GRID+1)*n_ev, 7
        rows_d = np.vstack([H @ M5 @ P for P in phis])
        # layout: values then derivatives, each (GRID+1, n_ev) when reshaped
        self.rows = np.vstack([rows_v, rows_d])
        self.off = np.concatenate([np.tile(h0, _GRID + 1), np.zeros((_GRID + 1) * n_ev)])
        self.n_ev = n_ev


class BacklashPlant:
    """Motor - elastic shaft - gear with backlash - load (paper, sec. 3).

    Parameters
    ----------
    params : PlantParams
        Table 1 by default.
    x0 : array_like, optional
        ``[w_m, w_l, th_m, th_l, th_b]``; default at rest mid-gap (all zero).

    ``step(T_m, T_l, dt)`` holds both torques over ``dt`` and returns the new state;
    ``mode`` is "backlash", "positive_contact" or "negative_contact";
    ``events`` lists every GearEvent since the last reset.
    """

    def __init__(self, params: PlantParams | None = None, x0=None):
        self.params = params if params is not None else PlantParams()
        p = self.params
        # z = T x with z = [w_m, w_l, dtheta, th_l, th_b]
        T = np.eye(5)
        T[2, 3] = -1.0
        Ti = np.linalg.inv(T)
        B, f = input_matrices(p)
        self._M = {}
        for mode, A in ((BACKLASH, backlash_matrix(p)), (POSITIVE, contact_matrix(p))):
            M = np.zeros((7, 7))
            M[:5, :5] = T @ A @ Ti
            M[:5, 5] = (T @ B)[:, 0]
            M[:5, 6] = (T @ f)[:, 0]
            self._M[mode] = M
        self._M[NEGATIVE] = self._M[POSITIVE]
        r = p.c / p.b
        s_row = np.array([1.0, -1.0, r, 0.0, -r])   # s, conditions (2)-(3)
        e_thb = np.zeros(5)
        e_thb[4] = 1.0
        a = p.alpha
        # event functions g = H z + h0, positive while the mode holds
        self._events = {
            BACKLASH: (np.vstack([-e_thb, e_thb]), np.array([a, a]), ("impact", "impact"), (1, -1)),
            POSITIVE: (s_row[None, :], np.zeros(1), ("release",), (1,)),
            NEGATIVE: (-s_row[None, :], np.zeros(1), ("release",), (-1,)),
        }
        self._grids: dict[float, dict[int, _ModeGrid]] = {}
        self._xi = np.zeros(7)
        self.reset(x0)

    # ------------------------------------------------------------------ state
    def reset(self, x0=None) -> None:
        """Set the state (default at rest mid-gap), the time to 0 and clear the events."""
        x = np.zeros(5) if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x.shape != (5,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0 = {x0!r}: must be 5 finite numbers [w_m, w_l, th_m, th_l, th_b]")
        a = self.params.alpha
        if abs(x[4]) > a * (1 + 1e-12):
            raise ValueError(f"x0 th_b = {x[4]!r}: must lie in [-alpha, +alpha] = [{-a:g}, {a:g}] rad")
        z = np.array([x[0], x[1], x[2] - x[3], x[3], min(max(x[4], -a), a)])
        self._z = z
        self.t = 0.0
        self.events: list[GearEvent] = []
        self._mode = self._initial_mode(z)

    def _initial_mode(self, z) -> int:
        """Conditions (1)-(3); a flank with zero contact torque is contact (condition (2) is strict)."""
        a = self.params.alpha
        if abs(z[4]) < a:
            return BACKLASH
        flank = POSITIVE if z[4] > 0 else NEGATIVE
        z[4] = flank * a
        s = float(self._events[POSITIVE][0][0] @ z)
        return flank if flank * s >= 0.0 else BACKLASH

    @property
    def state(self) -> np.ndarray:
        """``[w_m, w_l, th_m, th_l, th_b]`` (a copy)."""
        z = self._z
        return np.array([z[0], z[1], z[2] + z[3], z[3], z[4]])

    @property
    def mode(self) -> str:
        return MODE_NAMES[self._mode]

    @property
    def mode_code(self) -> int:
        """0 backlash, +1 positive contact, -1 negative contact."""
        return self._mode

    @property
    def dtheta(self) -> float:
        """th_m - th_l, computed without cancellation."""
        return float(self._z[2])

    @property
    def gear_torque(self) -> float:
        """Torque the gear transmits to the load [N m] (zero in backlash)."""
        return 0.0 if self._mode == BACKLASH else gear_torque(self.params, self.state)

    # ------------------------------------------------------------------- step
    def step(self, T_m: float, T_l: float, dt: float) -> np.ndarray:
        """Hold ``T_m`` (motor torque) and ``T_l`` (load torque) over ``dt``; return the new state."""
        T_m = float(T_m)
        T_l = float(T_l)
        dt = float(dt)
        if not math.isfinite(T_m):
            raise ValueError(f"T_m = {T_m!r}: must be a finite torque [N m]")
        if not math.isfinite(T_l):
            raise ValueError(f"T_l = {T_l!r}: must be a finite torque [N m]")
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt = {dt!r}: must be a finite time >= 0 s")
        if dt == 0.0:
            return self.state
        grids = self._grids.get(dt)
        if grids is None:
            grids = self._grids[dt] = {m: _ModeGrid(self._M[m], *self._events[m][:2], dt)
                                       for m in (BACKLASH, POSITIVE, NEGATIVE)}
        xi = self._xi
        xi[:5] = self._z
        xi[5] = T_m
        xi[6] = T_l
        t_loc = 0.0
        full = True
        for _ in range(_MAX_EVENTS):
            grid = grids[self._mode]
            if full:
                hit = self._first_event(grid, xi, dt, None)
                if hit is None:
                    self._z = grid.phi_end @ xi
                    break
            else:
                rem = dt - t_loc
                if rem <= 0.0:
                    break
                phi_rem = expm(self._M[self._mode] * rem)[:5, :]
                hit = self._first_event(grid, xi, rem, phi_rem)
                if hit is None:
                    self._z = phi_rem @ xi
                    break
            t_e, k = hit
            xi[:5] = expm(self._M[self._mode] * t_e)[:5, :] @ xi
            t_loc += t_e
            self._apply_event(k, xi, self.t + t_loc)
            full = False
        else:
            raise RuntimeError(f"more than {_MAX_EVENTS} gear events in one step of {dt} s at t = {self.t}")
        self.t += dt
        return self.state

    def _apply_event(self, k: int, xi: np.ndarray, t_abs: float) -> None:
        H, h0, kinds, flanks = self._events[self._mode]
        kind, flank = kinds[k], flanks[k]
        a = self.params.alpha
        xi[4] = flank * a
        self.events.append(GearEvent(t_abs, kind, flank, abs(float(xi[0] - xi[1]))))
        self._mode = flank if kind == "impact" else BACKLASH
        self._z = xi[:5].copy()

    def _g(self, M, H, h0, xi, t):
        """Event functions and their derivatives on the exact solution at local time ``t``."""
        P = expm(M * t)
        return H @ P[:5, :] @ xi + h0, H @ M[:5, :] @ P @ xi

    def _first_event(self, grid: _ModeGrid, xi, span, phi_end):
        """(local time, event index) of the first event in [0, span], or None."""
        mode = self._mode
        H, h0 = self._events[mode][:2]
        n = grid.n_ev
        vals = grid.rows @ xi + grid.off
        npts = _GRID + 1
        g = vals[: npts * n].reshape(npts, n)
        d = vals[npts * n:].reshape(npts, n)
        ts = grid.ts
        if phi_end is not None:
            # partial step: keep grid instants below span, append span itself
            j = int(np.searchsorted(ts, span, side="left"))
            ts = np.append(ts[:j], span)
            ge = H @ phi_end @ xi + h0
            de = H @ self._M[mode][:5, :] @ np.append(phi_end @ xi, xi[5:])
            g = np.vstack([g[:j], ge])
            d = np.vstack([d[:j], de])
        if g[1:].min() > 0.0 and not np.any((d[:-1] < 0.0) & (d[1:] > 0.0)):
            return None
        M = self._M[mode]
        best = None
        for k in range(n):
            hit = self._scan(M, H[k:k + 1], h0[k:k + 1], xi, ts, g[:, k], d[:, k])
            if hit is not None and (best is None or hit < best[0]):
                best = (hit, k)
        return best

    def _scan(self, M, H, h0, xi, ts, g, d):
        """First root of one event function over the grid ``ts`` (values ``g``, slopes ``d``)."""
        def f(t):
            return float(self._g(M, H, h0, xi, t)[0][0])

        for j in range(len(ts) - 1):
            t0, t1 = ts[j], ts[j + 1]
            g0, g1 = g[j], g[j + 1]
            if g1 < 0.0:
                if g0 <= 0.0:
                    # entered the mode on its boundary and leaving at once: switch now
                    if j == 0:
                        return 0.0
                    continue
                return brentq(f, t0, t1, xtol=_XTOL, rtol=4 * np.finfo(float).eps)
            if d[j] < 0.0 < d[j + 1] and g0 > 0.0:
                h = t1 - t0
                if _hermite_min(g0, g1, d[j] * h, d[j + 1] * h) < 1e-3 * max(abs(g0), abs(g1)):
                    res = minimize_scalar(f, bounds=(t0, t1), method="bounded",
                                          options={"xatol": 1e-13})
                    if res.fun < 0.0:
                        return brentq(f, t0, res.x, xtol=_XTOL, rtol=4 * np.finfo(float).eps)
        return None


def _hermite_min(p0, p1, m0, m1) -> float:
    """Minimum over [0, 1] of the cubic Hermite interpolant with end values p and scaled slopes m."""
    # p(s) = a s^3 + b s^2 + m0 s + p0
    a = 2 * p0 + m0 - 2 * p1 + m1
    b = -3 * p0 - 2 * m0 + 3 * p1 - m1
    lo = min(p0, p1)
    # p'(s) = 3a s^2 + 2b s + m0
    A, B, C = 3 * a, 2 * b, m0
    roots = []
    if abs(A) < 1e-300:
        if B != 0:
            roots.append(-C / B)
    else:
        disc = B * B - 4 * A * C
        if disc >= 0:
            sq = math.sqrt(disc)
            roots += [(-B - sq) / (2 * A), (-B + sq) / (2 * A)]
    for s in roots:
        if 0.0 < s < 1.0:
            lo = min(lo, ((a * s + b) * s + m0) * s + p0)
    return lo
