"""The controller interface every core controller implements (``SwitchedMPC``, ``PIController``).

As ros2_control's ``ControllerInterface`` separates building (``on_configure``) from running
(``update(time, period)``), a controller is built once (its constructor, or ``from_scenario``)
and then driven sample by sample: ``reset(u_prev)``, then ``update`` at every sample k with the
measurement x_k and the profile values at t_k; ``u_k`` is held over [t_k, t_k+1]
(docs/INTERFACES.md). Nodes and the offline simulator depend on this protocol only.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable


@runtime_checkable
class ControllerInfo(Protocol):
    """What a controller reports about its last ``update``."""

    mode: str           #: active law: ``pi``, or the MPC's positive_contact, ..., negative_backlash
    mode_code: int      #: PI 0; MPC +1/-1 positive/negative contact, +2/-2 backlash (Fig. 2)
    fallback: bool      #: the last update needed the soft-constrained fallback


@runtime_checkable
class Controller(Protocol):
    """A discrete speed controller of the drive train, one call per sample."""

    info: ControllerInfo
    fallback_count: int     #: updates that needed the fallback since ``reset``

    def reset(self, u_prev: float = 0.0) -> None:
        """Clear the memory; u_{k-1} := ``u_prev`` [N m] (the torque holding the initial state)."""

    def update(self, time: float, period: float, w_m: float, w_l: float, dtheta: float,
               w_ref: float, T_l: float) -> float:
        """One sample: measured w_m, w_l [rad/s], dtheta = th_m - th_l [rad], w_ref [rad/s],
        T_l [N m] at t_k = ``time``; returns the motor torque T_m [N m], always finite."""


@runtime_checkable
class Skippable(Protocol):
    """Optional: a controller whose memory covers the samples it was not asked for.

    A real-time node that skips samples (their commands could only be late) calls ``skip(n)``
    before the next ``update``: over the intervals of those n samples the plant holds u_{k-1}
    (docs/INTERFACES.md, the delay contract), so a controller that predicts over the torques it
    committed (the MPC's delay compensation) commits u_{k-1} n times more."""

    def skip(self, n: int) -> None:
        """``n`` >= 1 samples went by without an ``update``."""


@runtime_checkable
class Planning(Protocol):
    """Optional: a controller that predicts its next commands, for the plant to apply when a
    command does not come (docs/INTERFACES.md, the closed-loop plan).

    After ``update`` at sample k, ``plan()`` gives u_{k+1}, ..., u_{k+M} (M = ``plan_horizon``):
    the closed loop predicted with the controller's design model, leaving its memory as it was. A
    real-time node that skipped n samples whose commands the plant took from the last plan calls
    ``resume(n)`` (instead of ``Skippable.skip``) before the next ``update``."""

    plan_horizon: int

    def plan(self) -> tuple:
        """u_{k+1}, ..., u_{k+M} [N m] after the last ``update`` (() if none)."""

    def resume(self, n: int) -> None:
        """``n`` >= 1 samples went by, their commands taken from the last plan."""
