"""Exact event-driven simulation of the PWA drive train, eqs. 1-8.

Within a mode the dynamics are affine with held inputs, so the state is advanced
by the matrix exponential of the augmented system ``[z; T_m; T_l]``. Gear events
(impact: backlash -> contact; release: contact -> backlash) are the first zeros
of the event functions ``g`` of the mode, which are positive while it holds:

* backlash: ``alpha - th_b`` (impact on +alpha) and ``alpha + th_b`` (on -alpha);
* positive / negative contact: ``+s`` / ``-s`` with
  ``s = d(dtheta)/dt + (c/b)(dtheta - th_b)``, so that ``b*s`` is the gear torque
  (conditions (2)-(3)).

Events are *proved* absent rather than sampled for. Along the exact solution
``g'' = K exp(A3 t) v0``, where ``A3`` is the 3x3 dynamics of ``y = [w_m, w_l,
dtheta - th_b]`` in the mode and ``v0 = dy/dt`` at the segment start; with the
eigen-decomposition of ``A3`` this gives a rigorous bound ``|g''(t)| <=
sum_i |K V|_i |V^-1 v0|_i exp(Re(lambda_i) t)``. On an interval with the exact
values and slopes of ``g`` at both ends, the two Taylor parabolas under that bound
give a lower bound of ``g``; if it is positive there is no event in the interval
(not even a dip between the end points). A step is first checked as a whole
(one small matrix-vector product and a few scalar operations: the common case);
only if that fails is it bisected, at precomputed instants of the sample grid
first and then anywhere, until each piece is either clear or holds a crossing
that the slope bound proves unique, located by safeguarded Newton on the exact
solution (|dt| < 1e-15 s). Off the grid the solution is ``exp(M t_j) exp(M h) xi``
with ``t_j`` the nearest precomputed instant (``|h| <= dt/32``) and ``exp(M h)``
its Taylor series, the rows ``Ev exp(M t_j) M^k`` precomputed, truncated where
the remainder is below 2**-56 in the balanced 1-norm (``expm`` where that would
take more than 30 terms). Pieces shorter than 1e-13 s that can neither be
cleared nor shown to cross are treated as clear: a dip hidden in them is less
than ``max|g''| * 1.25e-27 s^2`` deep.

After an event the function of the reverse transition is exactly zero (th_b on
the flank, or zero gear torque). Its slope there is zero by the definition of the
event (rounding noise is clamped), and a third-order Taylor bound at the segment
start clears the first instants, so there is no chattering. A touch of the flank
with zero relative speed whose contact would last less than 1e-12 s is not a
contact (no event is recorded).

Internally the state is ``z = [w_m, w_l, dtheta, th_l, th_b]`` so that the
event functions never subtract two large angles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, matrix_balance

from .model import backlash_matrix, contact_matrix, input_matrices
from backlash_common.plant_params import PlantParams

BACKLASH, POSITIVE, NEGATIVE = 0, 1, -1
MODE_NAMES = {BACKLASH: "backlash", POSITIVE: "positive_contact", NEGATIVE: "negative_contact"}

_LEVELS = 4            # the sample is bisected at precomputed instants down to dt / 2**_LEVELS
_NEWTON_TOL = 1e-15    # [s] last Newton correction of an event time
_T_MIN = 1e-13         # [s] shortest piece the search splits
_T_CONTACT_MIN = 1e-12  # [s] a zero-speed touch shorter than this is not a contact
_MAX_EVENTS = 64       # per 250 us (scaled with dt); more would be chattering
_SAFETY = 1.0 + 1e-9   # on the derivative bounds (rounding of the modal coefficients)
_CACHE_SIZE = 16       # step lengths kept precomputed
_COND_MAX = 1e6        # above this condition number of the eigenvectors, use the norm bound
_TAYLOR_TOL = 2.0 ** -56  # truncation of exp(M h) xi, relative in the balanced 1-norm
_TAYLOR_MAX = 30       # more terms than this: expm instead


@dataclass(frozen=True)
class GearEvent:
    """One gear event: ``kind`` is "impact" or "release", ``flank`` +1 (+alpha) or -1."""

    time: float            #: plant time of the event [s]
    kind: str              #: "impact" (backlash -> contact) or "release"
    flank: int             #: +1 for the +alpha flank, -1 for -alpha
    relative_speed: float  #: |w_m - w_l| at the event [rad/s]


# --------------------------------------------------------------------------- bounds
def _lower_bound(ga: float, da: float, gb: float, db: float, M: float, h: float) -> float:
    """Lower bound over [0, h] of a function with end values g, slopes d and |g''| <= M.

    ``g >= max(L1, L2)`` with the Taylor parabolas ``L1`` from the left end and ``L2``
    from the right end; ``L1 - L2`` is linear, so the minimum of the maximum is at
    an end or at the crossing of the two parabolas.
    """
    half = 0.5 * M * h * h
    l2_0 = gb - db * h - half
    l1_h = ga + da * h - half
    lb = min(ga if ga > l2_0 else l2_0, gb if gb > l1_h else l1_h)
    den = db - da + M * h
    if den != 0.0:
        tau = (ga - gb + db * h + half) / den
        if 0.0 < tau < h:
            v = ga + (da - 0.5 * M * tau) * tau
            if v < lb:
                lb = v
    return lb


def _slope_upper(da: float, db: float, M: float, h: float) -> float:
    """Upper bound over [0, h] of g' given its end values and |g''| <= M."""
    Mh = M * h
    return min(da + Mh, db + Mh, 0.5 * (da + db + Mh))


def _taylor_positive(ga: float, da: float, g2: float, M3: float, h: float) -> bool:
    """True if ``ga + da t + g2 t^2/2 - M3 t^3/6 > 0`` on (0, h] (a lower bound of g
    when ``|g'''| <= M3``)."""
    if ga < 0.0 or (ga == 0.0 and (da < 0.0 or (da == 0.0 and g2 <= 0.0))):
        return False

    def p(t):
        return ga + t * (da + t * (0.5 * g2 - M3 * t / 6.0))

    if not p(h) > 0.0:
        return False
    if M3 > 0.0:
        disc = g2 * g2 + 2.0 * M3 * da
        if disc > 0.0:
            t_min = (g2 - math.sqrt(disc)) / M3     # the local minimum of p
            if 0.0 < t_min < h and not p(t_min) > 0.0:
                return False
    elif g2 > 0.0:
        t_min = -da / g2
        if 0.0 < t_min < h and not p(t_min) > 0.0:
            return False
    return True


# ----------------------------------------------------------------------- per mode
class _Mode:
    """Constants of one mode: augmented matrix, event rows and the modal bound of g''."""

    def __init__(self, code: int, M: np.ndarray, H: np.ndarray, h0: np.ndarray, kinds, flanks):
        self.code = code
        self.M = M
        self.n = n = H.shape[0]
        self.h0 = [float(v) for v in h0]
        self.kinds = kinds
        self.flanks = flanks
        Hx = np.zeros((n, 7))
        Hx[:, :5] = H
        Hd = H @ M[:5, :]                      # g'  = Hd  @ xi
        Hdd = Hd @ M                           # g'' = Hdd @ xi
        I5 = np.eye(5, 7)
        self.Ev = np.vstack([I5, Hx, Hd])      # [z; g - h0; g'] = Ev @ Phi(t) @ xi
        self.E0 = np.vstack([Hx, Hd, Hdd])     # [g - h0; g'; g''] at the segment start
        # rows of M that are exactly zero (held inputs; th_b in contact) stay exact in exp(M t)
        self._const_rows = [i for i in range(7) if not np.any(M[i])]
        # ||D^-1 M D||_1 with D the diagonal (powers of 2) that balances M: the Taylor bound
        Mb, _ = matrix_balance(M, permute=False, separate=True)
        self.norm_balanced = float(np.linalg.norm(Mb, 1))
        self._modal_bound(H, M)

    def phi(self, t: float) -> np.ndarray:
        """exp(M t), with the rows of constant states set exactly."""
        E = expm(self.M * t)
        for i in self._const_rows:
            E[i] = 0.0
            E[i, i] = 1.0
        return E

    def taylor_order(self, h: float) -> int | None:
        """Terms K of ``sum_k (M h)^k xi / k!`` that give ``exp(M h) xi`` for ``|h| <= h``.

        The remainder is ``<= x^(K+1)/(K+1)! / (1 - x/(K+2)) ||xi||`` in the balanced
        1-norm, ``x = ||D^-1 M D||_1 h``; K is the least with that below ``_TAYLOR_TOL``.
        None where it would exceed ``_TAYLOR_MAX`` (expm is cheaper then)."""
        x = self.norm_balanced * h
        term = 1.0                               # x^k / k!
        for k in range(1, _TAYLOR_MAX + 2):
            term *= x / k
            if k >= 2 and term / (1.0 - x / (k + 1)) <= _TAYLOR_TOL and x < k + 1:
                return k - 1
        return None

    def _modal_bound(self, H, M):
        """Rows P and weights so that |g''(t)| <= sum_i w2_i |P_i xi| exp(re_i t), same for g'''."""
        Az = M[:5, :5]
        S = np.array([[1.0, 0, 0, 0, 0], [0, 1.0, 0, 0, 0], [0, 0, 1.0, 0, -1.0]])  # y = S z
        Sp = np.linalg.pinv(S)
        A3 = S @ Az @ Sp
        K5 = H @ Az                          # g'' = K5 dz/dt
        K3 = K5 @ Sp
        if not (np.allclose(A3 @ S, S @ Az, rtol=1e-12, atol=1e-9 * np.abs(Az).max())
                and np.allclose(K3 @ S, K5, rtol=1e-12, atol=1e-9 * np.abs(K5).max())):
            raise AssertionError("internal: event dynamics do not reduce to [w_m, w_l, dtheta - th_b]")
        Vrows = S @ M[:5, :]                 # dy/dt = Vrows @ xi
        lam, V = np.linalg.eig(A3)
        cond = np.linalg.cond(V)
        if np.all(np.isfinite(V)) and cond < _COND_MAX:
            Vi = np.linalg.inv(V)
            self.P = Vi @ Vrows                                  # modal coefficients of dy/dt
            self.w2 = np.max(np.abs(K3 @ V), axis=0) * _SAFETY * (1 + 10 * cond * np.finfo(float).eps)
            self.w3 = self.w2 * np.abs(lam)
            self.re = lam.real.copy()
        else:
            # nearly defective (e.g. critically damped): |K e^{At} v| <= |K D| e^{mu t} |D^-1 v|_1
            # in balanced coordinates, mu the logarithmic 2-norm of D^-1 A D
            from scipy.linalg import matrix_balance
            Ab, (dsc, _) = matrix_balance(A3, permute=False, separate=True)
            mu = float(np.max(np.linalg.eigvalsh(0.5 * (Ab + Ab.T))))
            KD = K3 * dsc
            self.P = (Vrows / dsc[:, None]).astype(complex)
            self.w2 = np.full(3, np.max(np.linalg.norm(KD, axis=1)) * _SAFETY)
            self.w3 = np.full(3, np.max(np.linalg.norm(KD @ Ab, axis=1)) * _SAFETY)
            self.re = np.full(3, mu)
        self.w2l = self.w2.tolist()
        self.w3l = self.w3.tolist()
        self.rel = self.re.tolist()
        self.PRI = np.vstack([self.P.real, self.P.imag])         # (6, 7)

    def amplitudes(self, xi) -> list:
        v = (self.PRI @ xi).tolist()
        return [math.hypot(v[i], v[i + 3]) for i in range(3)]

    def bound(self, amp, w, a: float, b: float) -> float:
        """Bound of |g''| (w = w2) or |g'''| (w = w3) over the local times [a, b]."""
        tot = 0.0
        for i in range(3):
            r = self.rel[i]
            tot += w[i] * amp[i] * math.exp(r * (a if r <= 0.0 else b))
        return tot


class _StepData:
    """Everything precomputed for one step length ``dt``."""

    def __init__(self, modes: dict, dt: float):
        self.dt = dt
        self.modes = modes
        self.fast = {}
        self.grid = None
        self.max_events = max(_MAX_EVENTS, int(_MAX_EVENTS * dt / 250e-6))
        # off the grid: Taylor terms about the nearest grid instant (|h| <= dt / 2**(_LEVELS+1))
        self.order = {code: md.taylor_order(dt / 2 ** (_LEVELS + 1)) for code, md in modes.items()}
        for code, md in modes.items():
            phi = md.phi(dt)
            growth = np.exp(np.maximum(md.re, 0.0) * dt)
            # rows: z(dt) (5), g(dt)-h0 (n), g'(dt) (n), g(0)-h0 (n), g'(0) (n), Re P, Im P (3+3)
            F = np.vstack([md.Ev @ phi, md.E0[:2 * md.n], md.PRI])
            self.fast[code] = (F, (md.w2 * growth).tolist(), md.n, md.h0)
        self.build_grid()

    def build_grid(self):
        """Exponentials at the dyadic instants k dt / 2**_LEVELS, as evaluation rows."""
        n_pts = 2 ** _LEVELS
        self.ts = [self.dt * k / n_pts for k in range(n_pts + 1)]
        self.grid = {}
        phis = {}
        for code, md in self.modes.items():
            key = id(md.M)                     # the two contact modes share M
            if key not in phis:
                phis[key] = [md.phi(t) for t in self.ts]
            self.grid[code] = [md.Ev @ P for P in phis[key]]
        # the Taylor terms off the grid: rows Ev exp(M t_j) M^k, stacked over j and k
        self.taylor = {}
        for code, md in self.modes.items():
            K = self.order[code]
            if K is None:
                continue
            Q = np.empty((n_pts + 1, K + 1) + self.grid[code][0].shape)
            for j, R in enumerate(self.grid[code]):
                Q[j, 0] = R
                for k in range(1, K + 1):
                    Q[j, k] = Q[j, k - 1] @ md.M
            self.taylor[code] = Q

    def split_index(self, a: float, b: float):
        """Index of the coarsest precomputed instant strictly inside (a, b), or None."""
        ts = self.ts
        n_pts = len(ts) - 1
        step = n_pts // 2
        while step >= 1:
            j = (int(a / self.dt * n_pts) // step + 1) * step
            while j - step >= 0 and ts[j - step] > a:
                j -= step
            while j <= n_pts and ts[j] <= a:
                j += step
            if j <= n_pts and ts[j] < b:
                return j
            step //= 2
        return None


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
        if params is None:
            params = PlantParams()
        if not isinstance(params, PlantParams):
            raise TypeError(f"params = {params!r}: must be a PlantParams")
        self.params = p = params
        # z = T x with z = [w_m, w_l, dtheta, th_l, th_b]
        T = np.eye(5)
        T[2, 3] = -1.0
        Ti = np.linalg.inv(T)
        B, f = input_matrices(p)
        Ms = {}
        for mode, A in ((BACKLASH, backlash_matrix(p)), (POSITIVE, contact_matrix(p))):
            M = np.zeros((7, 7))
            M[:5, :5] = T @ A @ Ti
            M[:5, 5] = (T @ B)[:, 0]
            M[:5, 6] = (T @ f)[:, 0]
            Ms[mode] = M
        r = p.c / p.b
        self._r = r
        s_row = np.array([1.0, -1.0, r, 0.0, -r])   # s, conditions (2)-(3)
        e_thb = np.zeros(5)
        e_thb[4] = 1.0
        a = p.alpha
        self._modes = {
            BACKLASH: _Mode(BACKLASH, Ms[BACKLASH], np.vstack([-e_thb, e_thb]), np.array([a, a]),
                            ("impact", "impact"), (1, -1)),
            POSITIVE: _Mode(POSITIVE, Ms[POSITIVE], s_row[None, :], np.zeros(1), ("release",), (1,)),
            NEGATIVE: _Mode(NEGATIVE, Ms[POSITIVE], -s_row[None, :], np.zeros(1), ("release",), (-1,)),
        }
        self._steps: dict[float, _StepData] = {}
        # [z; T_m; T_l] and the fast path's products live in two buffers used in turn: the
        # product of one step is written into the other buffer, whose first five entries are then
        # the new z and the next step's input, with nothing allocated or copied
        self._b = p.b
        self._make_buffers()
        self.reset(x0)

    def _make_buffers(self) -> None:
        rows = 5 + 4 * max(md.n for md in self._modes.values()) + 6
        bufs = (np.zeros(rows), np.zeros(rows))
        self._xis = tuple(b[:7] for b in bufs)
        self._zs = tuple(b[:5] for b in bufs)
        self._outs = tuple({md.n: b[:5 + 4 * md.n + 6] for md in self._modes.values()} for b in bufs)
        self._buf = 0
        self._gt_z, self._gt = None, 0.0      # the state gear_torque was computed for, and it

    def __getstate__(self) -> dict:
        # copy and pickle would turn the buffers' views into separate arrays: carry the state
        # alone and lay the buffers out anew
        d = {k: v for k, v in self.__dict__.items() if k not in ("_xis", "_zs", "_outs", "_gt_z", "_gt")}
        d["_z"] = np.array(self._z)
        d["_buf"] = 0
        return d

    def __setstate__(self, d: dict) -> None:
        self.__dict__.update(d)
        self._make_buffers()

    # ------------------------------------------------------------------ state
    def reset(self, x0=None) -> None:
        """Set the state (default at rest mid-gap), the time to 0 and clear the events."""
        if x0 is None:
            x = np.zeros(5)
        else:
            try:
                x = np.array(x0, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise ValueError(f"x0 = {x0!r}: must be 5 finite numbers [w_m, w_l, th_m, th_l, th_b]") from None
        if x.shape != (5,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x0 = {x0!r}: must be 5 finite numbers [w_m, w_l, th_m, th_l, th_b]")
        a = self.params.alpha
        if abs(x[4]) > a * (1 + 1e-12):
            raise ValueError(f"x0 th_b = {x[4]!r}: must lie in [-alpha, +alpha] = [{-a:g}, {a:g}] rad")
        z = np.array([x[0], x[1], x[2] - x[3], x[3], min(max(x[4], -a), a)])
        self._z = z
        self.t = 0.0
        self.events: list[GearEvent] = []
        self._touch = None
        self._mode = self._initial_mode(z)

    def _s(self, z) -> float:
        return (z[0] - z[1]) + self._r * (z[2] - z[4])

    def _initial_mode(self, z) -> int:
        """Conditions (1)-(3); a flank with zero contact torque is contact (condition (2) is strict)."""
        a = self.params.alpha
        if abs(z[4]) < a:
            return BACKLASH
        flank = POSITIVE if z[4] > 0 else NEGATIVE
        z[4] = flank * a
        if flank * self._s(z) >= 0.0:
            return flank
        self._touch = 0 if flank == POSITIVE else 1   # on the flank, leaving it
        return BACKLASH

    @property
    def state(self) -> np.ndarray:
        """``[w_m, w_l, th_m, th_l, th_b]`` (a copy)."""
        z = self._z
        return np.array([z[0], z[1], z[2] + z[3], z[3], z[4]])

    @property
    def values(self) -> tuple:
        """:attr:`state` as a tuple of Python floats, the same numbers (no array: a node packs it
        per sample, and packing numpy scalars costs twice as much)."""
        z0, z1, z2, z3, z4 = self._z.tolist()
        return z0, z1, z2 + z3, z3, z4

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
        """Torque the gear transmits to the load [N m] (zero in backlash), b*s."""
        if self._mode == BACKLASH:
            return 0.0
        if self._z is self._gt_z:                # computed by the fast path for this very state
            return self._gt
        z0, z1, z2, _, z4 = self._z.tolist()     # floats: the arithmetic of _s, without numpy scalars
        return self.params.b * ((z0 - z1) + self._r * (z2 - z4))

    # ------------------------------------------------------------------- step
    def _step_data(self, dt: float) -> _StepData:
        sd = self._steps.get(dt)
        if sd is None:
            if len(self._steps) >= _CACHE_SIZE:
                self._steps.pop(next(iter(self._steps)))
            sd = self._steps[dt] = _StepData(self._modes, dt)
        return sd

    def step(self, T_m: float, T_l: float, dt: float, out: np.ndarray | None = None) -> np.ndarray:
        """Hold ``T_m`` (motor torque) and ``T_l`` (load torque) over ``dt``; return the new state.

        ``out`` (optional): a float64 array of 5 that receives the new state and is returned
        (no new array per step)."""
        # exact floats (the common case) skip the conversion; anything else is checked by it
        if type(T_m) is not float:
            T_m = _as_float("T_m", T_m, "a finite torque [N m]")
        if type(T_l) is not float:
            T_l = _as_float("T_l", T_l, "a finite torque [N m]")
        if type(dt) is not float:
            dt = _as_float("dt", dt, "a finite time >= 0 s")
        if not (math.isfinite(T_m) and math.isfinite(T_l)):
            bad = "T_m" if not math.isfinite(T_m) else "T_l"
            raise ValueError(f"{bad} = {T_m if bad == 'T_m' else T_l!r}: must be a finite torque [N m]")
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt = {dt!r}: must be a finite time >= 0 s")
        if dt == 0.0:
            return self._put(self.state, out)
        sd = self._steps.get(dt)
        if sd is None:
            sd = self._step_data(dt)
        j = self._buf
        xi = self._xis[j]
        if self._z is not self._zs[j]:       # z was set outside the fast path
            xi[:5] = self._z
        xi[5] = T_m
        xi[6] = T_l
        if self._touch is None:
            # fast path: prove the whole step free of events
            F, w2, n, h0 = sd.fast[self._mode]
            o = 1 - j
            prod = self._outs[o][n]
            np.dot(F, xi, prod)
            v = prod.tolist()
            b0 = 5 + 2 * n
            c = b0 + 2 * n                   # Re P xi, Im P xi: the modal amplitudes
            M2 = (w2[0] * math.hypot(v[c], v[c + 3]) + w2[1] * math.hypot(v[c + 1], v[c + 4])
                  + w2[2] * math.hypot(v[c + 2], v[c + 5]))
            clear = True
            for k in range(n):
                gb = v[5 + k] + h0[k]
                ga = v[b0 + k] + h0[k]
                if not ((gb > 0.0 and _lower_bound(ga, v[b0 + n + k], gb, v[5 + n + k], M2, dt) > 0.0)
                        or (M2 == 0.0 and ga >= 0.0 and gb >= 0.0)):
                    clear = False
                    break
            if clear:
                self._z = self._gt_z = self._zs[o]
                self._gt = self._b * ((v[0] - v[1]) + self._r * (v[2] - v[4]))
                self._buf = o
                self.t += dt
                if out is None:
                    return np.array([v[0], v[1], v[2] + v[3], v[3], v[4]])
                out[0] = v[0]
                out[1] = v[1]
                out[2] = v[2] + v[3]
                out[3] = v[3]
                out[4] = v[4]
                return out
        self._advance(sd, xi, dt)
        self.t += dt
        return self._put(self.state, out)

    @staticmethod
    def _put(x: np.ndarray, out):
        if out is None:
            return x
        out[:] = x
        return out

    # ------------------------------------------------------------- slow path
    def _advance(self, sd: _StepData, xi: np.ndarray, dt: float) -> None:
        """Integrate over ``dt`` with event location (``xi`` holds [z; T_m; T_l])."""
        t_loc = 0.0
        n_ev = 0
        while True:
            span = dt - t_loc
            md = self._modes[self._mode]
            seg = _Segment(md, sd, xi)
            ve = seg.at(span, len(sd.ts) - 1 if t_loc == 0.0 else None)
            hit = self._search(seg, span, ve)
            if hit is None:
                self._z = np.array(ve[:5]) if span > 0.0 else xi[:5].copy()
                tk = self._touch
                if tk is not None:
                    # still exactly on the boundary (event at the very end of the step)?
                    xi[:5] = self._z
                    if float(md.E0[tk] @ xi) + md.h0[tk] > 0.0:
                        self._touch = None
                return
            t_e, k, z_e = hit
            xi[:5] = z_e
            t_loc = min(dt, t_loc + t_e)
            self._apply_event(md, k, xi, self.t + t_loc)
            n_ev += 1
            if n_ev > sd.max_events:
                raise RuntimeError(f"more than {sd.max_events} gear events in one step of {dt} s "
                                   f"at t = {self.t}: chattering")
            if t_loc >= dt:
                self._z = xi[:5].copy()
                return

    def _apply_event(self, md: _Mode, k: int, xi: np.ndarray, t_abs: float) -> None:
        kind, flank = md.kinds[k], md.flanks[k]
        xi[4] = flank * self.params.alpha
        if kind == "impact":
            cm = self._modes[flank]
            g, d = (cm.E0[:2] @ xi).tolist()       # flank*s and its slope in contact
            if g > 0.0 and not (d < 0.0 and g < -d * _T_CONTACT_MIN):
                self.events.append(GearEvent(t_abs, kind, flank, abs(float(xi[0] - xi[1]))))
                self._mode = flank
                self._touch = None
            elif g <= 0.0 and d > 0.0:
                # zero-speed touch pressing on: contact with zero torque, growing
                self.events.append(GearEvent(t_abs, kind, flank, abs(float(xi[0] - xi[1]))))
                self._mode = flank
                self._touch = 0
            else:
                # a touch at zero relative speed that leaves at once: not a contact
                self._touch = k
        else:
            self.events.append(GearEvent(t_abs, kind, flank, abs(float(xi[0] - xi[1]))))
            self._mode = BACKLASH
            self._touch = 0 if flank == POSITIVE else 1
        self._z = xi[:5].copy()

    @staticmethod
    def _eval(seg: _Segment, t: float, j: int | None):
        """(z, g, g') at local time ``t`` on the exact solution (``j``: grid index, if any)."""
        v = seg.at(t, j)
        md = seg.md
        n = md.n
        return v[:5], [v[5 + k] + md.h0[k] for k in range(n)], v[5 + n:5 + 2 * n]

    def _search(self, seg: _Segment, span: float, ve: list):
        """(local time, event index, state) of the first event in (0, span], or None
        (``ve``: the rows ``[z; g - h0; g']`` at ``span``)."""
        md, sd, xi = seg.md, seg.sd, seg.xi
        n = md.n
        v0 = (md.E0 @ xi).tolist()
        ga = [v0[k] + md.h0[k] for k in range(n)]
        da = v0[n:2 * n]
        g2 = v0[2 * n:3 * n]
        tk = self._touch
        if tk is not None:
            # on the boundary by the event's definition: value and slope are zero, not noise
            ga[tk] = max(ga[tk], 0.0)
            da[tk] = max(da[tk], 0.0)
        z0 = xi[:5].tolist()
        # an event right at the start (a function at zero and heading out)
        for k in range(n):
            if ga[k] <= 0.0 and (da[k] < 0.0 or (da[k] == 0.0 and g2[k] < 0.0)):
                return 0.0, k, np.array(z0)
        amp = md.amplitudes(xi)
        end = (ve[:5], [ve[5 + k] + md.h0[k] for k in range(n)], ve[5 + n:5 + 2 * n])
        ctx = (seg, amp, g2)
        return self._refine(ctx, 0.0, span, (z0, ga, da), end)

    def _refine(self, ctx, a, b, va, vb):
        seg, amp, g2 = ctx
        md, sd = seg.md, seg.sd
        h = b - a
        M2 = md.bound(amp, md.w2l, a, b)
        M3 = md.bound(amp, md.w3l, a, b) if a == 0.0 else 0.0
        split = False
        roots = []
        for k in range(md.n):
            ga, da, gb, db = va[1][k], va[2][k], vb[1][k], vb[2][k]
            if gb < 0.0:
                if _slope_upper(da, db, M2, h) < 0.0:
                    roots.append(k)
                else:
                    split = True
            elif not ((gb > 0.0 and (_lower_bound(ga, da, gb, db, M2, h) > 0.0
                                     or (a == 0.0 and _taylor_positive(ga, da, g2[k], M3, h))))
                      or (M2 == 0.0 and ga >= 0.0)):     # exactly linear (e.g. at rest)
                split = True
        if split and h > _T_MIN:
            # split at the coarsest precomputed instant inside, else at the middle
            jm = sd.split_index(a, b)
            tm = sd.ts[jm] if jm is not None else 0.5 * (a + b)
            vm = self._eval(seg, tm, jm)
            hit = self._refine(ctx, a, tm, va, vm)
            if hit is not None:
                return hit
            return self._refine(ctx, tm, b, vm, vb)
        if split:
            # unresolvable sliver: a crossing counts, a possible dip in it does not
            roots = [k for k in range(md.n) if vb[1][k] < 0.0]
        best = None
        for k in roots:
            hit = self._root(ctx, k, a, b, va, vb)
            if best is None or hit[0] < best[0]:
                best = hit + (k,)
        if best is None:
            return None
        return best[0], best[2], np.array(best[1])

    def _root(self, ctx, k, a, b, va, vb):
        """Zero of event function k in [a, b] (g(a) >= 0 > g(b), decreasing): (t, z).

        Safeguarded Newton on the exact solution, started at the zero of the cubic
        Hermite interpolant; returns the last evaluated instant once the Newton
        correction there is below 1e-15 s, with the state at that instant.
        """
        seg = ctx[0]
        ga, gb = va[1][k], vb[1][k]
        if ga <= 0.0:
            return a, va[0]
        lo, hi = a, b
        t = _hermite_zero(ga, va[2][k], gb, vb[2][k], a, b)
        for _ in range(200):
            if not lo < t < hi:
                t = 0.5 * (lo + hi)
            z, g, d = self._eval(seg, t, None)
            gk, dk = g[k], d[k]
            if gk == 0.0:
                return t, z
            if gk > 0.0:
                lo = t
            else:
                hi = t
            if dk < 0.0:
                step = -gk / dk
                if abs(step) < _NEWTON_TOL:
                    return t, z
                t_new = t + step
            else:
                t_new = math.inf
            if not lo < t_new < hi:
                if hi - lo <= _NEWTON_TOL:
                    return t, z
                t_new = 0.5 * (lo + hi)
            t = t_new
        return t, z


class _Segment:
    """The exact solution from ``xi`` in one mode: the rows ``[z; g - h0; g']`` at local times."""

    __slots__ = ("md", "sd", "xi", "_w")

    def __init__(self, md: _Mode, sd: _StepData, xi: np.ndarray):
        self.md, self.sd, self.xi = md, sd, xi
        self._w = None

    def at(self, t: float, j: int | None) -> list:
        """Rows at local time ``t`` (``j``: its index on the grid, if it is a grid instant)."""
        sd, code = self.sd, self.md.code
        if j is not None:
            return (sd.grid[code][j] @ self.xi).tolist()
        K = sd.order[code]
        if K is None:
            return ((self.md.Ev @ self.md.phi(t)) @ self.xi).tolist()
        n_pts = len(sd.ts) - 1
        j = min(int(t / sd.dt * n_pts + 0.5), n_pts)         # the nearest grid instant
        h = t - sd.ts[j]
        if h == 0.0:
            return (sd.grid[code][j] @ self.xi).tolist()
        w = self._w
        if w is None:
            w = self._w = [None] * (n_pts + 1)
        W = w[j]
        if W is None:
            # rows k: Ev exp(M t_j) M^k xi, the terms of the series about t_j
            W = w[j] = sd.taylor[code][j] @ self.xi
        c = [1.0] * (K + 1)
        term = 1.0
        for k in range(1, K + 1):
            term *= h / k
            c[k] = term
        return (np.array(c) @ W).tolist()


def _hermite_zero(ga, da, gb, db, a, b):
    """Zero in (a, b) of the cubic Hermite interpolant (ga > 0 > gb), by a few Newton steps."""
    h = b - a
    ma, mb = da * h, db * h
    c3 = 2 * ga + ma - 2 * gb + mb
    c2 = -3 * ga - 2 * ma + 3 * gb - mb
    s = ga / (ga - gb)
    for _ in range(6):
        p = ((c3 * s + c2) * s + ma) * s + ga
        dp = (3 * c3 * s + 2 * c2) * s + ma
        if dp >= 0.0:
            break
        s_new = s - p / dp
        if not 0.0 < s_new < 1.0:
            break
        s = s_new
    return a + s * h


def _as_float(name: str, value, what: str) -> float:
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(f"{name} = {value!r}: must be {what}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r}: must be {what}") from None
