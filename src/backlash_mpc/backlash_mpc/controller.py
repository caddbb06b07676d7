"""Switched MPC controller (paper, sec. 4): the controller interface of docs/INTERFACES.md.

``SwitchedMPC(config, plant_params, tau, solver)`` designs the four controllers of
sec. 4.3 (design.py) once; each ``update`` picks one by the rule of Fig. 2
(switching.py), solves its QP (or evaluates its explicit law) at the measured state,
and returns ``T_m = u_k = u_{k-1} + Delta u_k``, clipped to ``|T_m| <= x_max[u]``.

Measurements must be finite: ``update`` raises ValueError on NaN/inf inputs (the
controller never guesses a state) and on a period different from the design tau.
The output itself is always finite and within the torque limit; when the hard QP is
infeasible the soft fallback of solvers.py is used and counted (``fallback_count``).

Live retuning (mpc_node, ``ros2 param set``): :meth:`SwitchedMPC.redesign` builds a new
controller (weights, horizons, configuration, solver, explicit regions) without touching the
running one, so a worker thread can run it while the old law keeps controlling;
:meth:`SwitchedMPC.take_over` then swaps it in between two samples, keeping the memory
(u_{k-1}, the switching memory, the committed torques of the delay prediction).

Closed-loop plan (``plan_horizon`` M >= 1, ``Planning``): after ``update`` at sample k,
:meth:`SwitchedMPC.plan` gives u_{k+1}, ..., u_{k+M}: this controller's own law on its design
model stepped from x_k (delay.ReducedModel, the torques the plant will apply, w_ref and T_l held at
t_k), its memory restored afterwards; :meth:`SwitchedMPC.resume` takes up the memory of a planned
sample after an outage whose commands the plant took from the plan (docs/INTERFACES.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backlash_common.plant_params import SAMPLE_PERIOD, PlantParams

from .config import DEFAULT_CONFIG, MPCConfig, load_config
from .delay import DelayPredictor, ReducedModel
from .design import CONTROLLERS, MODE_NAMES, design
from .solvers import SOLVERS, SoftFallback, SolverFailure
from .switching import Switch

SOLVER_NAMES = ("daqp", "osqp", "explicit", "explicit_c")


@dataclass
class MPCInfo:
    """What the last ``update`` did."""

    mode: str = ""          #: positive_contact, negative_contact, positive_backlash, negative_backlash
    mode_code: int = 0      #: +1, -1, +2, -2 (docs/INTERFACES.md)
    fallback: bool = False  #: the hard QP was infeasible and the soft fallback was used
    du: float = 0.0         #: Delta u_k [N m]
    time: float = float("nan")


class SwitchedMPC:
    """Switched MPC of the drive train with backlash (four controllers, Fig. 2 switching).

    Parameters
    ----------
    config : str, path or MPCConfig
        Named configuration (``available_configs()``), YAML path, or an MPCConfig.
    plant_params : PlantParams, optional
        Design model parameters (Table 1 by default).
    tau : float
        Sample time of the design [s]; ``update`` refuses any other period.
    solver : {"daqp", "osqp", "explicit", "explicit_c"}
        Online QP solver or the explicit (multi-parametric) law; ``explicit_c`` runs the whole
        update in the generated C of the explicit law (codegen.py, explicit_c.py).
    cache_dir : path, optional (keyword)
        Where the explicit regions are cached (default: see explicit.cache_dir).
    control_delay : int, optional (keyword)
        N >= 0 samples of computational delay: the command computed from sample k acts over
        [t_{k+N}, t_{k+N+1}). With N >= 1 and ``compensate_delay`` the controller acts on the
        state N samples ahead, predicted with its design model and the committed torques
        (delay.py); the Fig. 2 switching then uses the predicted state.
    compensate_delay : bool, optional (keyword)
        False: act on the measured state as if there were no delay (for comparison).
    designs : dict, optional (keyword)
        ``design(config, plant_params, tau)`` already computed (``redesign(apart=True)``).
    plan_horizon : int, optional (keyword)
        M >= 0: :meth:`plan` predicts the next M commands in closed loop (0: no plan). Needs
        ``compensate_delay`` (or no delay) and no gap estimator.
    """

    def __init__(self, config="paper-tuned", plant_params: PlantParams | None = None,
                 tau: float = SAMPLE_PERIOD, solver: str = "daqp", *, cache_dir=None,
                 control_delay: int = 0, compensate_delay: bool = True, designs: dict | None = None,
                 plan_horizon: int = 0):
        if solver not in SOLVER_NAMES:
            raise ValueError(f"solver = {solver!r}: must be one of {', '.join(map(repr, SOLVER_NAMES))}")
        self.config: MPCConfig = load_config(config)
        self.plant_params = plant_params if plant_params is not None else PlantParams()
        tau = float(tau)
        if not (math.isfinite(tau) and tau > 0.0):
            raise ValueError(f"tau = {tau!r}: must be a finite sample time > 0 s")
        self.tau = tau
        self.solver_name = solver
        self.cache_dir = cache_dir
        # designs: design(config, plant_params, tau) computed elsewhere (redesign's child process)
        self.designs = designs if designs is not None else design(self.config, self.plant_params, tau)
        self.fallbacks = {name: SoftFallback(d.qp) for name, d in self.designs.items()}
        self.laws = None
        self.regions_file = None
        if solver in ("explicit", "explicit_c"):
            from .explicit import cache_key, explicit_laws
            key = cache_key(self.config.design_dict(), self.plant_params.to_dict(), tau)
            self.laws, self.regions_file = explicit_laws(self.designs, self.plant_params.alpha, key,
                                                         cache=cache_dir)
        solvers = self._make_solvers(solver, self.fallbacks)
        self.solvers = solvers
        self._by_code = {CONTROLLERS[n][0]: solvers[n] for n in solvers}
        self.u_max = min(d.qp.u_max for d in self.designs.values())
        self._switch = Switch(self.config.switching, self.plant_params.alpha)
        self._xc = np.zeros(6)       # [w_m, e_l, dtheta, u_{k-1}, w_ref, T_l]
        self._xb = np.zeros(5)       # [w_m, w_l, dtheta, u_{k-1}, T_l]
        self.info = MPCInfo()
        if isinstance(control_delay, bool) or not isinstance(control_delay, int) or control_delay < 0:
            raise ValueError(f"control_delay = {control_delay!r}: must be an integer >= 0 (samples)")
        self.control_delay = control_delay
        self.compensate_delay = bool(compensate_delay)
        self._predictor = (DelayPredictor(self.plant_params, tau, control_delay)
                           if control_delay and self.compensate_delay else None)
        self._c = None
        if solver == "explicit_c":
            if self.config.gap_estimator is not None:
                raise ValueError("solver = 'explicit_c': the generated C has no gap estimator; "
                                 "use solver 'explicit' with a gap_estimator configuration")
            from .explicit_c import attach
            self._c = attach(self, cache_dir)
        self._gap = None
        if self.config.gap_estimator is not None:   # the laws on the estimated gap (gap_adaptation.py)
            from .gap_adaptation import GapAdaptation
            self._gap = GapAdaptation(self)
        if isinstance(plan_horizon, bool) or not isinstance(plan_horizon, int) or plan_horizon < 0:
            raise ValueError(f"plan_horizon = {plan_horizon!r}: must be an integer >= 0 (samples)")
        if plan_horizon and control_delay and not self.compensate_delay:
            raise ValueError("plan_horizon >= 1 needs compensate_delay with a control delay: the plan steps "
                             "the torques the plant will apply, which only the delay prediction keeps")
        if plan_horizon and self._gap is not None:
            raise ValueError("plan_horizon >= 1: not with a gap_estimator configuration (the plan would "
                             "feed predicted samples to the estimator)")
        self.plan_horizon = plan_horizon
        self._model = ReducedModel(self.plant_params, tau) if plan_horizon else None
        # the plan's own solvers (and fallbacks): an active-set or ADMM solver warm-starts from its
        # last solve, so planning with the loop's solvers would move the loop's next solution
        # (by 1e-11 N m with DAQP); explicit_c restores its whole state
        self._plan_by_code = None
        if plan_horizon and self._c is None:
            plan_solvers = self._make_solvers(solver, {n: SoftFallback(d.qp) for n, d in self.designs.items()})
            self._plan_by_code = {CONTROLLERS[n][0]: plan_solvers[n] for n in plan_solvers}
        self.reset()

    @classmethod
    def from_scenario(cls, scenario, config: str | None = None, solver: str | None = None,
                      **kwargs) -> "SwitchedMPC":
        """The MPC a scenario asks for: designed with its ``controller_model`` (its ``plant`` when
        that is absent), tau = its ``period``; ``config`` and ``solver`` default to its ``mpc:``
        section, then paper-tuned and daqp; ``control_delay`` to the scenario's."""
        model = getattr(scenario, "controller_model", None)
        kwargs.setdefault("control_delay", getattr(scenario, "control_delay", 0))
        return cls(config or scenario.mpc.get("config", DEFAULT_CONFIG),
                   plant_params=scenario.plant if model is None else model,
                   tau=scenario.period, solver=solver or scenario.mpc.get("solver", "daqp"), **kwargs)

    # ------------------------------------------------------------------ interface
    def reset(self, u_prev: float = 0.0) -> None:
        """Clear the memory; u_{k-1} := u_prev (must be finite and within the torque limit)."""
        u = float(u_prev)
        if not math.isfinite(u) or abs(u) > self.u_max:
            raise ValueError(f"u_prev = {u_prev!r}: must be a finite torque within "
                             f"+-{self.u_max:g} N m")
        self._u = u
        self._switch.reset()
        if self._predictor is not None:
            self._predictor.reset(u)
        if self._c is not None:
            self._c.init(u)
        if self._gap is not None:
            self._gap.reset(u)
        self.fallback_count = 0
        self.steps = 0
        self.info = MPCInfo()
        # plan(): the last update's sample (time, w_m, w_l, dtheta, w_ref, T_l) and the torque
        # over its interval (u_{k-N}); resume(): what the last plan went through
        self._sample = None
        self._applied = u
        self._planned = ()

    def update(self, time, period, w_m, w_l, dtheta, w_ref, T_l) -> float:
        """One sample: measured state -> motor torque T_m = u_{k-1} + Delta u_k [N m].

        Raises ValueError if ``period`` differs from the design tau or a measurement
        is not finite.
        """
        if not abs(float(period) - self.tau) <= 1e-9 * self.tau:
            raise ValueError(f"period = {period!r} s: this controller was designed for "
                             f"tau = {self.tau!r} s; redesign it with tau={period!r}")
        w_m, w_l, dtheta, w_ref, T_l = (float(w_m), float(w_l), float(dtheta), float(w_ref),
                                        float(T_l))
        # a finite sum proves every term finite (NaN and inf propagate); only an overflowing
        # sum of finite values needs the term-by-term test
        if not math.isfinite(w_m + w_l + dtheta + w_ref + T_l) and not (
                math.isfinite(w_m) and math.isfinite(w_l) and math.isfinite(dtheta)
                and math.isfinite(w_ref) and math.isfinite(T_l)):
            raise ValueError(f"non-finite measurement: w_m={w_m!r}, w_l={w_l!r}, "
                             f"dtheta={dtheta!r}, w_ref={w_ref!r}, T_l={T_l!r}")
        if self.plan_horizon:
            self._keep(time, w_m, w_l, dtheta, w_ref, T_l)
        return self._step(time, w_m, w_l, dtheta, w_ref, T_l)

    def _step(self, time, w_m, w_l, dtheta, w_ref, T_l) -> float:
        """``update`` after its checks (floats, finite; also each planned sample of :meth:`plan`)."""
        if self._c is not None:          # explicit_c: the whole step in the generated C
            return self._c.step(self, time, w_m, w_l, dtheta, w_ref, T_l)
        if self._gap is not None:        # gap_estimator: the laws on the estimated gap
            return self._gap.step(self, time, w_m, w_l, dtheta, w_ref, T_l)
        pred = self._predictor
        if pred is not None:
            w_m, w_l, dtheta = pred.predict(w_m, w_l, dtheta, T_l)
        e_l = w_l - w_ref
        code = self._switch.select(dtheta, e_l)
        u_prev = self._u
        u, fb = self._solve(code, w_m, w_l, dtheta, w_ref, T_l, u_prev)
        if pred is not None:
            pred.commit(u)
        self._record(code, fb, u, u - u_prev, time)
        return u

    def skip(self, n: int) -> None:
        """``n`` samples went by without an ``update`` (a real-time node skipped them): the plant
        holds u_{k-1} over their intervals, so u_{k-1} joins the committed torques of the delay
        prediction n times (``Skippable``; without compensation nothing changes)."""
        m = min(int(n), self.control_delay)
        if m <= 0:
            return
        u = self._u
        c = self._c
        if c is not None:
            st = c.state
            if hasattr(st, "ring"):
                N = len(st.ring)
                for _ in range(m):
                    st.ring[st.ring_pos] = u
                    st.ring_pos = (st.ring_pos + 1) % N
            return
        pred = self._predictor
        if pred is not None:
            for _ in range(m):
                pred.commit(u)
        if self._gap is not None:
            self._gap.skip(n, u)

    def _make_solvers(self, solver: str, fallbacks: dict) -> dict:
        """One solver per controller of :attr:`designs` (``solver``; explicit: on :attr:`laws`)."""
        if solver in ("explicit", "explicit_c"):
            from .explicit import ExplicitSolver
            return {n: ExplicitSolver(self.laws[n], d.qp, fallbacks[n]) for n, d in self.designs.items()}
        cls = SOLVERS[solver]
        return {n: cls(d.qp, fallbacks[n]) for n, d in self.designs.items()}

    # ------------------------------------------------------------------ closed-loop plan
    def _keep(self, time, w_m, w_l, dtheta, w_ref, T_l) -> None:
        """What :meth:`plan` starts from: sample k and the torque over [t_k, t_k+1) (u_{k-N}, the
        oldest committed torque, about to leave the ring; with N = 0, u_k: set by plan)."""
        self._sample = (time, w_m, w_l, dtheta, w_ref, T_l)
        self._planned = ()                # a plan from an earlier sample is no longer the plant's
        c = self._c
        if c is not None:
            st = c.state
            self._applied = st.ring[st.ring_pos] if hasattr(st, "ring") else None
        else:
            pred = self._predictor
            self._applied = pred._ring[pred._i] if pred is not None else None

    def plan(self) -> tuple:
        """u_{k+1}, ..., u_{k+M} (M = ``plan_horizon``) after ``update`` at sample k: the closed
        loop predicted, this law on the design model (delay.ReducedModel) stepped from x_k under
        the torques the plant applies over [t_k, t_{k+M}) (the committed ones, then u_k, then the
        plan's own), w_ref and T_l held at t_k (a step of either cannot be foreseen). The memory
        (u_{k-1}, switching, committed torques, counters, info) is that after sample k again
        afterwards, so a plan changes no later ``update``; what :meth:`resume` needs of each planned
        sample is kept (until the next ``update``). () before the first update."""
        M, smp = self.plan_horizon, self._sample
        if not M or smp is None:
            return ()
        t, z0, z1, z2, w_ref, T_l = smp
        c = self._c
        if c is not None and c.can_plan:      # the whole plan in the generated C, on a copy of its state
            out, flanks = c.plan(z0, z1, z2, w_ref, T_l, self._applied, M)
            self._planned = (out, flanks)
            return tuple(out)
        mem = self._memory()
        info, fb, steps = self.info, self.fallback_count, self.steps
        saved = (info.mode, info.mode_code, info.fallback, info.du, info.time)   # _record writes in place
        ring = mem[2]
        # the torque over each interval from t_k: u_{k-N}, u_{k-N+1}, ..., u_k, then the plan's
        applied = [self._applied] + ring if ring is not None else [mem[0]]
        model, tau, update = self._model.step, self.tau, self._step
        sw = self._switch
        out, flanks = [], []
        by_code = self._by_code
        if self._plan_by_code is not None:
            self._by_code = self._plan_by_code
        try:
            for j in range(M):
                z0, z1, z2 = model(z0, z1, z2, applied[j], T_l)
                u = update(t + (j + 1) * tau, z0, z1, z2, w_ref, T_l)
                applied.append(u)
                out.append(u)
                flanks.append(c.state.flank if c is not None else sw.flank)
        finally:
            self._by_code = by_code
            self._set_memory(*mem)
            self.fallback_count, self.steps = fb, steps
            self.info = info
            info.mode, info.mode_code, info.fallback, info.du, info.time = saved
        self._planned = (out, flanks)      # resume: the memory after planned sample j
        return tuple(out)

    def resume(self, n: int) -> None:
        """``n`` >= 1 samples went by without an ``update`` and the plant applied the last plan's
        commands for them (``Planning``): the memory is that after planned sample n (beyond the
        plan, after its last, then :meth:`skip` for the rest: the plant holds its last entry). No
        plan: :meth:`skip`."""
        n = int(n)
        if n <= 0:
            return
        if not self._planned:
            self.skip(n)
            return
        out, flanks = self._planned
        m = min(n, len(out))
        ring = self._memory()[2]          # u_{k-N+1} .. u_k: no update since the plan
        # the torques over the intervals from t_{k+1}: those, then the plan's; the last N acting
        # after planned sample m are the committed ones then
        self._set_memory(out[m - 1], flanks[m - 1], (ring + out)[m:m + len(ring)] if ring is not None else None)
        self._planned = ()
        self.steps += m
        if n > m:
            self.skip(n - m)

    def _solve(self, code: int, w_m: float, w_l: float, dtheta: float, w_ref: float, T_l: float,
               u_prev: float, hold: bool = False) -> tuple[float, bool]:
        """u_k = u_{k-1} + Delta u_k of law ``code`` (its state vector filled in place: contact
        [w_m, e_l, dtheta, u_{k-1}, w_ref, T_l], backlash [w_m, w_l, dtheta, u_{k-1}, T_l]), clipped
        to +-u_max, and whether the fallback was used (``hold``: Delta u = 0)."""
        if code == 1 or code == -1:
            x = self._xc
            x[0] = w_m
            x[1] = w_l - w_ref
            x[2] = dtheta
            x[3] = u_prev
            x[4] = w_ref
            x[5] = T_l
        else:
            x = self._xb
            x[0] = w_m
            x[1] = w_l
            x[2] = dtheta
            x[3] = u_prev
            x[4] = T_l
        try:
            du, fb = (0.0, False) if hold else self._by_code[code].solve(x)
        except SolverFailure:
            du, fb = 0.0, True            # hold the torque rather than stall
        if not math.isfinite(du):
            du, fb = 0.0, True
        u = u_prev + du
        um = self.u_max
        if u > um:
            u = um
        elif u < -um:
            u = -um
        return u, fb

    def _record(self, code: int, fb: bool, u: float, du: float, time) -> None:
        """A sample's bookkeeping, whoever computed it: the memory u_{k-1} := u, the counters and
        :attr:`info`."""
        self._u = u
        self.steps += 1
        if fb:
            self.fallback_count += 1
        info = self.info
        info.mode = MODE_NAMES[code]
        info.mode_code = code
        info.fallback = fb
        info.du = du
        info.time = time

    # ------------------------------------------------------------------ retuning
    def redesign(self, config=None, solver: str | None = None,
                 compensate_delay: bool | None = None, *, apart: bool = False) -> "SwitchedMPC":
        """A new controller for this one's design model, tau and control delay, with ``config``
        (name, path or MPCConfig), ``solver`` and ``compensate_delay`` (None: this one's): the
        whole design of sec. 4.3, explicit regions included. Reads only this controller's
        construction arguments, so it may run in a thread while this one keeps updating;
        ``apart``: the design (and an explicit law's regions) are computed in a child process
        (design_apart.py: no GIL taken from the loop), only the solvers are built here."""
        config = self.config if config is None else load_config(config)
        solver = self.solver_name if solver is None else solver
        designs = None
        if apart:
            from .design_apart import design_apart
            designs = design_apart(config, self.plant_params, self.tau, solver, self.cache_dir)
        return SwitchedMPC(config, self.plant_params, self.tau, solver, cache_dir=self.cache_dir, designs=designs,
                           control_delay=self.control_delay, plan_horizon=self.plan_horizon,
                           compensate_delay=self.compensate_delay if compensate_delay is None
                           else compensate_delay)

    def take_over(self, new: "SwitchedMPC") -> None:
        """From the next ``update`` on this controller runs ``new``'s law (``new`` from
        :meth:`redesign`), with its own memory: u_{k-1} (eq. 13's input state, so the torque is
        continuous), the last flank of the switching rule, the committed torques u_{k-N}..u_{k-1}
        of the delay prediction (when only the new law predicts: u_{k-1} held over the delay, as
        after a reset), the gap estimate of a ``gap_estimator`` configuration (if both have the
        same estimator settings; else the new one starts from its prior) and the counters. One assignment of the attribute table: the object the
        node (and an estimator front end) holds stays the same."""
        if not isinstance(new, SwitchedMPC) or new is self:
            raise TypeError(f"new = {new!r}: must be another SwitchedMPC (from redesign)")
        if new.tau != self.tau or new.control_delay != self.control_delay or new.plant_params != self.plant_params:
            raise ValueError("new: designed for another plant model, tau or control delay; use redesign")
        u, flank, ring = self._memory()
        new._set_memory(u, flank, ring)
        old_gap, new_gap = getattr(self, "_gap", None), getattr(new, "_gap", None)
        if new_gap is not None:
            if old_gap is not None and self.config.gap_estimator == new.config.gap_estimator:
                new._gap = old_gap           # the gap learned so far carries over
            else:
                new_gap.reset(u)             # a new estimator starts from its prior, as at a reset
        new.fallback_count, new.steps = self.fallback_count, self.steps
        new.info = self.info
        self.__dict__ = new.__dict__

    def _memory(self) -> tuple:
        """(u_{k-1}, last flank, committed torques oldest first or None)."""
        c = self._c
        if c is not None:
            st = c.state
            ring = None
            if hasattr(st, "ring"):
                n, i = len(st.ring), st.ring_pos
                ring = [st.ring[(i + j) % n] for j in range(n)]
            return float(st.u_prev), int(st.flank), ring
        pred = self._predictor
        return self._u, self._switch.flank, (pred.committed() if pred is not None else None)

    def _set_memory(self, u: float, flank: int, ring) -> None:
        self._u = u
        self._switch.flank = flank
        pred = self._predictor
        if pred is not None:
            pred.reset(u)
            if ring is not None:
                pred._ring, pred._i = list(ring), 0
        c = self._c
        if c is not None:
            c.init(u)
            st = c.state
            st.flank = flank
            if hasattr(st, "ring") and ring is not None:
                for j, v in enumerate(ring):
                    st.ring[j] = v
                st.ring_pos = 0

    # ------------------------------------------------------------------ extras
    @property
    def u_prev(self) -> float:
        """u_{k-1}: the last torque returned (or set by reset)."""
        return self._u

    def region_counts(self) -> dict:
        """Explicit solver only: per controller {regions, laws, ...} (explicit.ExplicitLaw.summary)."""
        if self.laws is None:
            raise RuntimeError("region counts exist only for solver='explicit'")
        return {n: law.summary() for n, law in self.laws.items()}
