"""The explicit switched MPC as dependency-free C99: ``backlash_mpc.h`` and ``backlash_mpc.c``.

``generate(config, plant_params, tau)`` writes the four explicit laws (explicit.py: regions and
affine gains, exactly as ``ExplicitSolver`` stores them), their point location (bst.py: a
binary search tree over the region hyperplanes), the Fig. 2 switching with the configuration's
hysteresis (switching.py), the behaviour outside every region, and the increment and torque
clipping of ``SwitchedMPC.update``, as C tables and code (c_template.py).

Outside every region the C solves the same soft fallback as solvers.SoftFallback, exactly: the
hard QP without the parameter-only rows (2 variables), then the QP with one slack (3 variables)
under the same L1 penalty, then with the torque row relaxed too. Each is solved by enumerating
every active set of at most n linearly independent rows (independence decided here, once, by
SVD, and stored as a bit mask): the feasible candidate of least cost is the optimum of a
strictly convex QP, and a candidate satisfying the KKT conditions ends the search early. Why
this rather than an explicit law of the fallback: the fallback is needed precisely where the
stored regions do not reach (outside the feasible set and outside the state box, where an
explicit law computed in the box would have to extrapolate); enumeration is exact for any
state, needs no tables beyond the QP matrices and has a fixed, stated worst case.

With ``control_delay`` N >= 1 the C also carries the delay compensation of delay.py (a ring
of the last N committed torques in the state; the state N samples ahead predicted with the
reduced model of sec. 4.2 and used by the switching and the law).
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from backlash_common.plant_params import SAMPLE_PERIOD, PlantParams

from . import c_template as T
from .c_qp import QP
from .bst import build_tree
from .config import load_config
from .design import CONTROLLERS, design
from .explicit import TOL_LOCATE, _qp_fingerprint, cache_key, explicit_laws

CODEGEN_VERSION = 2
FILES = ("backlash_mpc.h", "backlash_mpc.c")
_SIZES = {"double": 8, "short": 2, "unsigned short": 2, "unsigned char": 1}


@dataclass
class GeneratedMPC:
    """The two files' text and what they hold."""

    header: str
    source: str
    fingerprint: str
    config: str
    control_delay: int
    table_bytes: int
    controllers: dict = field(default_factory=dict)   #: name -> counts (see _controller)

    def write(self, out_dir) -> list[Path]:
        """Write ``backlash_mpc.h`` and ``backlash_mpc.c`` into ``out_dir`` (created if needed)."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = [out / FILES[0], out / FILES[1]]
        paths[0].write_text(self.header, encoding="utf-8")
        paths[1].write_text(self.source, encoding="utf-8")
        return paths


def _num(v) -> str:
    r = repr(float(v))
    if not math.isfinite(float(v)):
        raise ValueError(f"non-finite table entry {r}")
    return r if any(ch in r for ch in ".en") else r + ".0"


class _Tables:
    """C text of ``static const`` arrays, with their sizes in bytes."""

    def __init__(self):
        self.parts: list[str] = []
        self.bytes = 0

    def array(self, ctype: str, name: str, values, per_line: int = 4) -> str:
        vals = list(values)
        if not vals:                      # C forbids empty arrays: one unused entry
            vals = [0]
        fmt = _num if ctype == "double" else (lambda v: str(int(v)))
        items = [fmt(v) for v in vals]
        lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
        body = ",\n    ".join(lines)
        self.parts.append(f"static const {ctype} {name}[{len(vals)}] = {{\n    {body}\n}};\n")
        self.bytes += _SIZES[ctype] * len(vals)
        return name


def _independent_sets(rows: np.ndarray, n: int) -> tuple[list[int], int]:
    """Bit mask (bytes) over the active sets of at most n rows, in itertools.combinations order:
    bit set if the rows are linearly independent. Returns (mask bytes, sets, independent sets)."""
    m = len(rows)
    bits = []
    for size in range(n + 1):
        for S in itertools.combinations(range(m), size):
            if size == 0:
                bits.append(1)
                continue
            sv = np.linalg.svd(rows[list(S)], compute_uv=False)
            bits.append(int(sv.min() > 1e-9 * max(1.0, sv.max())))
    mask = [0] * ((len(bits) + 7) // 8)
    for i, b in enumerate(bits):
        mask[i >> 3] |= b << (i & 7)
    return mask, len(bits), int(sum(bits))


def _leaf_rows(tree, leaf_path):
    """Per leaf entry: (region, rows not implied by the tests on the path to the leaf)."""
    out = []
    for leaf, path in zip(tree.leaves, leaf_path):
        known = set(path)                         # signed plane refs known to hold
        out.append([(j, [r for r in tree.refs[j] if r not in known]) for j in leaf])
    return out


def _paths(tree):
    """Signed plane refs established on the path to each leaf (+p+1: v_p <= 0; -(p+1): v_p > 0)."""
    paths = [None] * len(tree.leaves)

    def walk(i, known):
        if i < 0:
            paths[~i] = known
            return
        p, lo, hi = (int(v) for v in tree.nodes[i])
        walk(lo, known + [p + 1])
        walk(hi, known + [-(p + 1)])

    walk(0 if len(tree.nodes) else -1, [])
    return paths


def _controller(tab: _Tables, name: str, d, law) -> tuple[str, dict]:
    """Tables and descriptor of one controller; returns (descriptor C text, counts)."""
    qp = d.qp
    D = qp.x_scale
    n, m = qp.n_x, qp.G.shape[0]
    tree = build_tree(law, D)
    p = f"bm_{name.lower()}_"
    start = tab.bytes
    tab.array("double", p + "pa", tree.planes.ravel())
    tab.array("double", p + "pc", tree.offsets)
    tab.array("short", p + "ref", [r for refs in tree.refs for r in refs], 12)
    tab.array("unsigned short", p + "rstart",
              np.concatenate([[0], np.cumsum([len(r) for r in tree.refs])]), 12)
    tab.array("double", p + "K", law.K.ravel())
    tab.array("double", p + "k", law.k)
    tab.array("short", p + "node", tree.nodes.ravel(), 12)
    entries = [e for leaf in _leaf_rows(tree, _paths(tree)) for e in leaf]
    lstart = np.concatenate([[0], np.cumsum([len(leaf) for leaf in tree.leaves])])
    tab.array("unsigned short", p + "lstart", lstart, 12)
    tab.array("unsigned short", p + "ereg", [j for j, _ in entries], 12)
    tab.array("unsigned short", p + "estart",
              np.concatenate([[0], np.cumsum([len(rows) for _, rows in entries])]), 12)
    tab.array("short", p + "erow", [r for _, rows in entries for r in rows], 12)
    tab.array("double", p + "H", qp.H.ravel())
    tab.array("double", p + "F", qp.F.ravel())
    tab.array("double", p + "q0", qp.q0)
    tab.array("double", p + "G", qp.G.ravel())
    tab.array("double", p + "W", qp.W)
    tab.array("double", p + "S", qp.S.ravel())
    soft = qp.soft.astype(int)
    state = np.array([not lab.startswith("du[") for lab in qp.labels], dtype=int)
    tab.array("unsigned char", p + "soft", soft, 12)
    tab.array("unsigned char", p + "state", state, 12)
    sets = {}
    for stage, (rows, nz) in {1: (qp.G, 2),
                              2: (np.vstack([np.column_stack([qp.G, -soft]), [0, 0, -1]]), 3),
                              3: (np.vstack([np.column_stack([qp.G, -state]), [0, 0, -1]]), 3)}.items():
        mask, total, indep = _independent_sets(rows, nz)
        tab.array("unsigned char", p + f"ok{stage}", mask, 12)
        sets[stage] = {"sets": total, "independent": indep}
    lam = np.linalg.eigvalsh(qp.H)                       # as solvers.SoftFallback
    heps = max(float(lam.min()), 1e-9 * float(lam.max()))
    grad0 = float(lam.max()) * qp.du_max * 2.0 * math.sqrt(qp.n_z)
    desc = (f"static const bm_ctrl bm_ctrl_{name.lower()} = {{\n"
            f"    {n}, {len(tree.offsets)}, {law.n_regions}, {len(tree.nodes)}, {m},\n"
            f"    {p}pa, {p}pc, {p}ref, {p}rstart, {p}K, {p}k, {p}node,\n"
            f"    {p}lstart, {p}ereg, {p}estart, {p}erow,\n"
            f"    {p}H, {p}F, {p}q0, {p}G, {p}W, {p}S, {p}soft, {p}state,\n"
            f"    {p}ok1, {p}ok2, {p}ok3,\n"
            f"    {_num(heps)}, {_num(grad0)}\n}};\n")
    paths = _paths(tree)
    leaf_cost = [len(path) + sum(len(rows) for _, rows in leaf)
                 for path, leaf in zip(paths, _leaf_rows(tree, paths))]
    worst_inside = int(max(leaf_cost, default=0))
    counts = {"mode": d.mode, "regions": law.n_regions, "laws": law.n_laws,
              "regions_in_mode_domain": int(law.in_mode.sum()),
              "hyperplanes": len(tree.offsets), "rows": tree.n_rows, "nodes": len(tree.nodes),
              "leaves": len(tree.leaves), "depth": tree.depth,
              "max_regions_per_leaf": max(len(leaf) for leaf in tree.leaves),
              "worst_evals_inside": worst_inside, "worst_evals_outside": worst_inside + tree.n_rows,
              "qp_rows": m, "qp_sets": sets, "worst_qp_sets": sum(s["independent"] for s in sets.values()),
              "bounded_regions": all(tree.bounded), "table_bytes": tab.bytes - start}
    return desc, counts


def _fingerprint(cfg, p: PlantParams, tau: float, delay: int, designs) -> str:
    blob = json.dumps({"codegen": CODEGEN_VERSION, "config": cfg.design_dict(),
                       "switching": [cfg.switching.rule, cfg.switching.e_l_hysteresis],
                       "plant": p.to_dict(), "tau": repr(float(tau)), "control_delay": delay,
                       "qp": {n: _qp_fingerprint(d.qp) for n, d in designs.items()}}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _comment(cfg, p, tau, delay, fp, key, counts, table_bytes) -> str:
    sw = cfg.switching
    rule = ("paper (Fig. 2)" if sw.rule == "paper" else
            f"hysteresis, e_l band h = {sw.e_l_hysteresis!r} rad/s")
    lines = [
        f"Configuration: {cfg.name}" + (f" -- {cfg.description}" if cfg.description else ""),
        f"Fingerprint: {fp} (configuration, plant, tau, delay and the four QPs; regions file key {key})",
        "Resolved configuration: " + json.dumps(cfg.to_dict(), sort_keys=True),
        "Design model: " + ", ".join(f"{k} = {v!r}" for k, v in p.to_dict().items())
        + " (J [kg m^2], b [N m s/rad], c [N m/rad], alpha [rad])",
        f"Sample time tau = {tau!r} s; computational delay compensated: {delay} samples.",
        f"Switching: {rule}; contact at dtheta >= +alpha / <= -alpha, else backlash by e_l = w_l - w_ref.",
        "Units: speeds rad/s, angles rad, torques N m.",
        "Parameters: PC/NC x = [w_m, e_l, dtheta, u_{k-1}, w_ref, T_l]; PB/NB x = [w_m, w_l, dtheta, u_{k-1}, T_l].",
        "",
        "ctrl  regions laws (own Fig.2 side)  hyperplanes rows  tree nodes depth  worst evals inside/other  QP sets",
    ]
    for name, c in counts.items():
        lines.append(f"{name:<4}  {c['regions']:>7} {c['laws']:>4} ({c['regions_in_mode_domain']:>2} regions)"
                     f"       {c['hyperplanes']:>11} {c['rows']:>4}  {c['nodes']:>10} {c['depth']:>5}"
                     f"  {c['worst_evals_inside']:>13} / {c['worst_evals_outside']:<5}    {c['worst_qp_sets']}")
    lines += [
        "",
        "Point location: a binary search tree over the distinct region hyperplanes (Toendel et al.",
        "2003, as MPT3); one evaluation = an n-term dot product minus an offset. A state inside a",
        "region costs at most 'inside' evaluations (path + the leaf's remaining rows); any other",
        "state (outside every region, or on a boundary within ~1e-12) at most 'other', the exact",
        f"search of the Python ExplicitSolver (tolerance {TOL_LOCATE!r} in x/x_max units), then:",
        "Outside every region: the soft fallback of the Python controller, solved exactly by",
        "enumerating the active sets of <= 2 (hard) / <= 3 (with slack) independent rows; at most",
        "'QP sets' equality-constrained solves (stages 1 + 2 + 3).",
        f"Tables: {table_bytes} bytes of const arrays (plus four descriptors of pointers).",
        "No dynamic memory, no mutable globals; only <math.h>.",
    ]
    return "".join(f" * {ln}".rstrip() + "\n" for ln in lines).replace("*/", "* /")


def _delay_code(p: PlantParams, tau: float, N: int, tab: _Tables) -> dict:
    """The delay-compensation snippets (delay.DelayPredictor in C); empty for N = 0."""
    if N == 0:
        return {"STATE_DELAY": "", "INIT_DELAY": "", "PREDICT": "", "CALL_PREDICT": "",
                "COMMIT_DELAY": "", "PLAN_DECL": "", "PLAN": ""}
    from backlash_plant.model import design_model_zoh
    from .delay import SUBSTEPS
    for s, mode in ((1, "positive_contact"), (0, "backlash"), (-1, "negative_contact")):
        tag = {1: "pos", 0: "gap", -1: "neg"}[s]
        for name, h in ((f"bm_pred_{tag}", tau), (f"bm_part_{tag}", tau / SUBSTEPS)):
            Ad, Bd, fd, gd = design_model_zoh(p, mode, h)
            tab.array("double", name, np.column_stack([Ad, Bd[:, 0], fd[:, 0], gd]).ravel(), 6)
    return {
        "STATE_DELAY": f"    double ring[{N}];          /* committed torques u_(k-N)..u_(k-1), oldest at ring_pos */\n"
                       "    int ring_pos;\n",
        "INIT_DELAY": f"    for (i = 0; i < {N}; ++i)\n        s->ring[i] = u;\n    s->ring_pos = 0;\n",
        "PREDICT": _PREDICT.replace("@N@", str(N)).replace("@K@", str(SUBSTEPS)),
        "CALL_PREDICT": "    bm_predict(s, &w_m, &w_l, &dtheta, T_l);\n",
        "COMMIT_DELAY": f"    s->ring[s->ring_pos] = u;\n    s->ring_pos = (s->ring_pos + 1) % {N};\n",
        "PLAN_DECL": _PLAN_DECL,
        "PLAN": _PLAN,
    }


_PREDICT = r"""
/* delay.DelayPredictor: [w_m, w_l, dtheta] N samples ahead under the committed torques, T_l held,
 * each step with the reduced model of its mode (contact at or beyond +-alpha); a sample in which
 * dtheta crosses a flank again in K parts, each in the mode its start is in. */
static const double *bm_mode(double z2, const double *pos, const double *gap, const double *neg)
{
    return z2 >= BACKLASH_MPC_ALPHA ? pos : z2 <= -BACKLASH_MPC_ALPHA ? neg : gap;
}

static void bm_pred_step(const double *M, double *z, double u, double T_l)
{
    double y0 = M[0] * z[0] + M[1] * z[1] + M[2] * z[2] + M[3] * u + M[4] * T_l + M[5];
    double y1 = M[6] * z[0] + M[7] * z[1] + M[8] * z[2] + M[9] * u + M[10] * T_l + M[11];
    double y2 = M[12] * z[0] + M[13] * z[1] + M[14] * z[2] + M[15] * u + M[16] * T_l + M[17];
    z[0] = y0;
    z[1] = y1;
    z[2] = y2;
}

/* delay.ReducedModel.step: z one sample on under u, T_l */
static void bm_pred_one(double *z, double u, double T_l)
{
    double y[3];
    int i;
    const double *M = bm_mode(z[2], bm_pred_pos, bm_pred_gap, bm_pred_neg);
    y[0] = z[0];
    y[1] = z[1];
    y[2] = z[2];
    bm_pred_step(M, y, u, T_l);
    if (@K@ > 1 && bm_mode(y[2], bm_pred_pos, bm_pred_gap, bm_pred_neg) != M) {
        y[0] = z[0];      /* a flank crossed within this sample: step it again in K parts */
        y[1] = z[1];
        y[2] = z[2];
        for (i = 0; i < @K@; ++i)
            bm_pred_step(bm_mode(y[2], bm_part_pos, bm_part_gap, bm_part_neg), y, u, T_l);
    }
    z[0] = y[0];
    z[1] = y[1];
    z[2] = y[2];
}

static void bm_predict(const backlash_mpc_state *s, double *w_m, double *w_l, double *dtheta,
                       double T_l)
{
    double z[3];
    int j;
    z[0] = *w_m;
    z[1] = *w_l;
    z[2] = *dtheta;
    for (j = 0; j < @N@; ++j)
        bm_pred_one(z, s->ring[(s->ring_pos + j) % @N@], T_l);
    *w_m = z[0];
    *w_l = z[1];
    *dtheta = z[2];
}
"""

_PLAN_DECL = r"""
/* The closed-loop plan (SwitchedMPC.plan): after the update of sample k with the measurement
 * (w_m, w_l, dtheta, w_ref, T_l), and u_applied = u_(k-N) (the committed torque that acted over
 * [t_k, t_k+1) and left the ring in that update), out[j] = u_(k+1+j), j < M: this law on the
 * reduced model stepped from the measurement under the torques the plant applies, w_ref and T_l
 * held. s is left as it was; flanks[j] (may be NULL): the switching memory after out[j]. */
void backlash_mpc_plan(const backlash_mpc_state *s, double w_m, double w_l, double dtheta,
                       double w_ref, double T_l, double u_applied, int M, double *out, int *flanks);
"""

_PLAN = r"""
void backlash_mpc_plan(const backlash_mpc_state *s, double w_m, double w_l, double dtheta,
                       double w_ref, double T_l, double u_applied, int M, double *out, int *flanks)
{
    backlash_mpc_state c = *s;
    double z[3], a = u_applied, next;
    int j;
    z[0] = w_m;
    z[1] = w_l;
    z[2] = dtheta;
    for (j = 0; j < M; ++j) {
        bm_pred_one(z, a, T_l);
        next = c.ring[c.ring_pos];   /* the torque over the interval after this one */
        out[j] = backlash_mpc_update(&c, z[0], z[1], z[2], w_ref, T_l);
        if (flanks)
            flanks[j] = c.flank;
        a = next;
    }
}
"""


def generate(config="paper-tuned", plant_params: PlantParams | None = None,
             tau: float = SAMPLE_PERIOD, control_delay: int = 0, *, cache_dir=None,
             designs=None, laws=None) -> GeneratedMPC:
    """Generate the C of ``config`` (name, YAML path or MPCConfig) for a design model and tau.

    The regions come from the explicit-region cache (computed and stored if absent), or
    ``designs`` and ``laws`` of a SwitchedMPC built with the same arguments.
    """
    cfg = load_config(config)
    if cfg.gap_estimator is not None:    # the C has the model's gap only (gap_adaptation.py)
        raise ValueError(f"config {cfg.name!r}: its gap_estimator has no generated C; "
                         f"generate the laws of its base configuration instead")
    p = plant_params if plant_params is not None else PlantParams()
    tau = float(tau)
    if not (math.isfinite(tau) and tau > 0.0):
        raise ValueError(f"tau = {tau!r}: must be a finite sample time > 0 s")
    if isinstance(control_delay, bool) or not isinstance(control_delay, int) or control_delay < 0:
        raise ValueError(f"control_delay = {control_delay!r}: must be an integer >= 0 (samples)")
    key = cache_key(cfg.design_dict(), p.to_dict(), tau)
    if designs is None or laws is None:
        designs = design(cfg, p, tau)
        laws, _ = explicit_laws(designs, p.alpha, key, cache=cache_dir)
    u_max = min(d.qp.u_max for d in designs.values())
    tab = _Tables()
    descs, counts = [], {}
    for name in CONTROLLERS:
        desc, counts[name] = _controller(tab, name, designs[name], laws[name])
        descs.append(desc)
    delay = _delay_code(p, tau, control_delay, tab)
    fp = _fingerprint(cfg, p, tau, control_delay, designs)
    comment = _comment(cfg, p, tau, control_delay, fp, key, counts, tab.bytes)
    subst = {"VERSION": str(CODEGEN_VERSION), "COMMENT": comment, "FINGERPRINT": fp,
             "TAU": _num(tau), "U_MAX": _num(u_max), "ALPHA": _num(p.alpha),
             "DELAY": str(control_delay), "TOL_LOCATE": _num(TOL_LOCATE),
             "MMAX": str(max(d.qp.G.shape[0] for d in designs.values()) + 1), "QP": QP, **delay}
    sw = cfg.switching
    if sw.rule == "hysteresis":
        subst["SELECT"] = T.SELECT_HYSTERESIS
        tab.parts.append(f"#define BM_HYSTERESIS {_num(sw.e_l_hysteresis)} /* e_l band [rad/s] */\n")
    else:
        subst["SELECT"] = T.SELECT_PAPER

    def fill(text):
        for k, v in subst.items():
            text = text.replace(f"@{k}@", v)
        return text

    header = fill(T.HEADER)
    source = (fill(T.SOURCE_HEAD) + "\n" + "\n".join(tab.parts) + "\n" + "\n".join(descs)
              + fill(T.SOURCE_BODY))
    left = re.findall(r"@[A-Z_]+@", header + source)
    if left:
        raise RuntimeError(f"codegen: unfilled placeholders {sorted(set(left))}")
    return GeneratedMPC(header=header, source=source, fingerprint=fp, config=cfg.name,
                        control_delay=control_delay, table_bytes=tab.bytes, controllers=counts)


__all__ = ["GeneratedMPC", "generate", "FILES"]
