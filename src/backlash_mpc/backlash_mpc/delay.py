"""Computational-delay compensation: the state N samples ahead, predicted with the design model.

With a computational delay of N samples the command computed from sample k acts over
[t_{k+N}, t_{k+N+1}) (docs/INTERFACES.md); the torques u_{k-N}, ..., u_{k-1} are already
committed over [t_k, t_{k+N}). The standard compensation (a Smith-predictor-like state
prediction) propagates the measured ``z_k = [w_m, w_l, dtheta]`` through the reduced model of
sec. 4.2 (ZOH at tau), ``z+ = Ad z + Bd u + fd T_l + gd``, with the mode of each step chosen by
dtheta as in Fig. 2 (contact at or beyond +-alpha), under the committed torques and T_l(t_k)
held, and the controller acts on ``z_{k+N}``.

A sample in which dtheta crosses a flank is stepped again in ``substeps`` parts of tau/K, each
in the mode its start is in: the switch is located to tau/K instead of held to the sample's
start. (Stepped whole, a landing predicted within the delay runs a whole sample of free motion
into the flank, then springs back from a penetration the contact model turns into shaft torque;
over a long delay that error grows with every sample left, and beyond 8 samples it broke the
landing after the reversal of ``paper_fig3_steady``: docs/RESULTS.md.)
"""
from __future__ import annotations

import math

from backlash_common.plant_params import PlantParams
from backlash_plant.model import design_model_zoh

#: the three modes of the reduced model, indexed by sign(dtheta beyond the flank)
_MODES = {1: "positive_contact", 0: "backlash", -1: "negative_contact"}
#: parts of a sample in which dtheta crosses a flank (the switch located to tau/K)
SUBSTEPS = 8


def _rows(params: PlantParams, mode: str, h: float) -> tuple:
    """Rows of Ad (3x3), Bd, fd, gd of the reduced model of ``mode`` at step ``h``, as floats."""
    Ad, Bd, fd, gd = design_model_zoh(params, mode, h)
    return (tuple(map(tuple, Ad.tolist())), tuple(Bd[:, 0].tolist()), tuple(fd[:, 0].tolist()),
            tuple(gd.tolist()))


class ReducedModel:
    """One sample of the reduced model of sec. 4.2 (ZOH at ``tau``), the mode of each step chosen
    by dtheta as in Fig. 2; a sample in which dtheta crosses a flank is stepped again in
    ``substeps`` parts (the module docstring). The delay prediction's model and the closed-loop
    plan's (``SwitchedMPC.plan``)."""

    def __init__(self, params: PlantParams, tau: float, substeps: int = SUBSTEPS):
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps = {substeps!r}: must be an integer >= 1")
        self.substeps = substeps
        self.alpha = params.alpha
        # per mode: rows of Ad (3x3), Bd, fd, gd as plain floats (a few us per predicted step),
        # for a whole sample and for a K-th of one
        self._models = {s: _rows(params, mode, tau) for s, mode in _MODES.items()}
        self._parts = {s: _rows(params, mode, tau / substeps) for s, mode in _MODES.items()}

    def step(self, z0: float, z1: float, z2: float, u: float, T_l: float) -> tuple[float, float, float]:
        """``z_{k+1}`` from ``z_k = (w_m, w_l, dtheta)`` under ``u`` and ``T_l`` over the sample."""
        a = self.alpha
        s = 1 if z2 >= a else -1 if z2 <= -a else 0
        y0, y1, y2 = _step(self._models[s], z0, z1, z2, u, T_l)
        K = self.substeps
        if K > 1 and (1 if y2 >= a else -1 if y2 <= -a else 0) != s:
            # a flank crossed within this sample: step it again in K parts
            parts = self._parts
            y0, y1, y2 = z0, z1, z2
            for _ in range(K):
                y0, y1, y2 = _step(parts[1 if y2 >= a else -1 if y2 <= -a else 0], y0, y1, y2, u, T_l)
        return y0, y1, y2


class DelayPredictor:
    """Prediction of ``z_{k+N}`` from ``z_k`` and the N committed torques (oldest first).

    Parameters
    ----------
    params : PlantParams
        The design model (the controller's, which may differ from the plant).
    tau : float
        Sample time [s].
    delay : int
        N >= 1, in samples.
    substeps : int
        K >= 1: parts of a sample in which dtheta crosses a flank (1: every sample whole).
    """

    def __init__(self, params: PlantParams, tau: float, delay: int, substeps: int = SUBSTEPS):
        if isinstance(delay, bool) or not isinstance(delay, int) or delay < 1:
            raise ValueError(f"delay = {delay!r}: must be an integer >= 1 (samples)")
        self.model = ReducedModel(params, tau, substeps)
        self.delay = delay
        self.substeps = substeps
        self._ring = [0.0] * delay     # committed torques; _ring[_i] is the oldest
        self._i = 0

    def reset(self, u_prev: float) -> None:
        """Before the first sample, every committed torque is ``u_prev`` (the initial torque)."""
        u = float(u_prev)
        if not math.isfinite(u):
            raise ValueError(f"u_prev = {u_prev!r}: must be finite [N m]")
        self._ring = [u] * self.delay
        self._i = 0

    def committed(self) -> list[float]:
        """u_{k-N}, ..., u_{k-1}: the torques acting over [t_k, t_{k+N})."""
        i = self._i
        return self._ring[i:] + self._ring[:i]

    def predict(self, w_m: float, w_l: float, dtheta: float, T_l: float) -> tuple[float, float, float]:
        """``z_{k+N}`` under the committed torques and ``T_l`` held."""
        ring, n, i = self._ring, self.delay, self._i
        step = self.model.step
        z0, z1, z2 = w_m, w_l, dtheta
        for j in range(n):
            z0, z1, z2 = step(z0, z1, z2, ring[(i + j) % n], T_l)
        return z0, z1, z2

    def commit(self, u: float) -> None:
        """The command just computed joins the queue (it acts N samples from now)."""
        self._ring[self._i] = u
        self._i = (self._i + 1) % self.delay


def _step(m: tuple, z0: float, z1: float, z2: float, u: float, T_l: float) -> tuple[float, float, float]:
    """``z+ = Ad z + Bd u + fd T_l + gd`` with the rows ``m`` of one mode (:func:`_rows`)."""
    A, B, F, G = m
    return (A[0][0] * z0 + A[0][1] * z1 + A[0][2] * z2 + B[0] * u + F[0] * T_l + G[0],
            A[1][0] * z0 + A[1][1] * z1 + A[1][2] * z2 + B[1] * u + F[1] * T_l + G[1],
            A[2][0] * z0 + A[2][1] * z1 + A[2][2] * z2 + B[2] * u + F[2] * T_l + G[2])
