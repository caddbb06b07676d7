"""Explicit MPC: the condensed QP of (12)-(16) solved by multi-parametric QP [5].

For ``min 1/2 z'Hz + (F x + q0)'z  s.t.  G z <= W + S x`` the optimiser is a
continuous PWA function of x. With ``n_z = N_u = 2`` decision variables an optimal
active set ``A`` satisfying LICQ has at most two rows, so every candidate (the empty
set, each row, each pair of linearly independent rows) is enumerated. For each, the
KKT system gives affine laws ``z(x) = Kz x + kz`` and ``lambda(x) = Kl x + kl`` and its
critical region is the polyhedron

    G_I z(x) <= W_I + S_I x   (inactive rows primal feasible),
    lambda(x) >= 0            (dual feasible),
    Sp x <= Wp                (parameter-only rows of the hard QP).

A region is kept if its intersection with the controller's state box
``|x| <= x_max`` contains a ball of radius ``R_MIN`` (Chebyshev ball, LP by
``scipy.optimize.linprog`` in coordinates scaled by x_max). Redundant inequalities are
removed (LP per row, without the box: the stored regions are valid also outside the
box). Counting: ``regions`` = kept critical regions; ``laws`` = distinct first-move laws
``Delta u_k = K x + k`` after merging regions with the same affine law.

Point location is vectorised: one mat-vec over all stacked inequalities, a
segmented max (``np.maximum.reduceat``) and an argmin. A point in no region (outside
the feasible set, outside the box where no stored region extends, or in a sliver
thinner than R_MIN) gets the same soft fallback as the online solvers.

Regions are cached in an ``.npz`` file under the cache dir (``$BACKLASH_CACHE_DIR``,
else ``$XDG_CACHE_HOME/backlash/explicit``, else ``~/.cache/backlash/explicit``) named by
a hash of (configuration, plant parameters, tau, format version), so a change of any
of them regenerates the regions. The configuration enters through its controller
sections (``MPCConfig.design_dict``): the switching rule does not change the QPs, so
configurations differing only in it share one file. The file also stores a fingerprint
of each QP's matrices, checked on load.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import linprog

from .design import CondensedQP, ControllerDesign
from .solvers import SoftFallback

FORMAT_VERSION = 1
R_MIN = 1e-6        #: Chebyshev radius (in x/x_max units) below which a region is dropped
TOL_LOCATE = 1e-9   #: inequality tolerance of point location (x/x_max units)
_TOL_LP = 1e-9
_TOL_LAW = 1e-8


@dataclass
class ExplicitLaw:
    """The PWA first-move law of one controller: regions, laws and their counts."""

    name: str
    A: np.ndarray          #: stacked region inequalities, x coordinates (rows unit norm in x/x_max)
    b: np.ndarray
    starts: np.ndarray     #: first row of each region in A
    K: np.ndarray          #: (n_regions, n_x) first-move gains: Delta u_k = K[j] x + k[j]
    k: np.ndarray
    Kz: np.ndarray         #: (n_regions, n_z, n_x) full optimiser
    kz: np.ndarray
    radius: np.ndarray     #: Chebyshev radius inside the box (x/x_max units)
    law_id: np.ndarray     #: index of the distinct first-move law of each region
    in_mode: np.ndarray    #: region meets the controller's own mode domain of dtheta
    active: list = field(default_factory=list)   #: active-set row labels per region
    candidates: int = 0    #: active sets enumerated (LICQ)

    @property
    def n_regions(self) -> int:
        return len(self.starts)

    @property
    def n_laws(self) -> int:
        return int(self.law_id.max()) + 1 if len(self.law_id) else 0

    def locate(self, x) -> int:
        """Index of the region containing x, or -1."""
        v = self.A @ x
        v -= self.b
        viol = np.maximum.reduceat(v, self.starts)
        j = int(viol.argmin())
        return j if viol[j] <= TOL_LOCATE else -1

    def evaluate(self, x):
        """Delta u_k at x, or None outside all regions."""
        j = self.locate(x)
        return None if j < 0 else float(self.K[j] @ x + self.k[j])

    def summary(self) -> dict:
        return {"regions": self.n_regions, "laws": self.n_laws,
                "regions_in_mode_domain": int(self.in_mode.sum()),
                "laws_in_mode_domain": int(len(set(self.law_id[self.in_mode].tolist()))),
                "candidates": self.candidates,
                "active_sets": [list(a) for a in self.active]}


# ------------------------------------------------------------------------- mp-QP
def _chebyshev(A, b, lo, hi):
    """Radius and centre of the largest ball in {A t <= b, lo <= t <= hi} (rows of A unit norm)."""
    n = A.shape[1]
    I = np.eye(n)
    Aub = np.vstack([np.hstack([A, np.ones((len(A), 1))]),
                     np.hstack([I, np.ones((n, 1))]), np.hstack([-I, np.ones((n, 1))])])
    bub = np.concatenate([b, hi, -lo])
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=Aub, b_ub=bub, bounds=[(None, None)] * n + [(None, 1.0)], method="highs")
    if res.status != 0:
        return -np.inf, None
    return float(res.x[-1]), res.x[:n]


def _remove_redundant(A, b):
    """Drop the rows of {A t <= b} implied by the others (LP per row, unbounded space)."""
    keep = list(range(len(A)))
    for i in range(len(A)):
        others = [j for j in keep if j != i]
        if not others:
            continue
        res = linprog(-A[i], A_ub=A[others], b_ub=b[others], bounds=[(None, None)] * A.shape[1],
                      method="highs")
        if res.status == 0 and -res.fun <= b[i] + _TOL_LP:
            keep.remove(i)
    return A[keep], b[keep]


def _normalise(A, b):
    """Unit-norm rows; drop zero rows (returns None if a zero row is violated)."""
    nrm = np.linalg.norm(A, axis=1)
    zero = nrm <= 1e-12
    if np.any(b[zero] < -_TOL_LP):
        return None
    A, b, nrm = A[~zero], b[~zero], nrm[~zero]
    return A / nrm[:, None], b / nrm


def mode_box(design: ControllerDesign, alpha: float):
    """(lo, hi) of the controller's own domain in x/x_max units (dtheta side of Fig. 2)."""
    qp = design.qp
    n = qp.n_x
    lo, hi = -np.ones(n), np.ones(n)
    j = design.model.states.index("dtheta")
    a = alpha / qp.x_scale[j]
    if design.code == +1:
        lo[j] = a
    elif design.code == -1:
        hi[j] = -a
    else:
        lo[j], hi[j] = -a, a
    return lo, hi


def solve_mpqp(design: ControllerDesign, alpha: float) -> ExplicitLaw:
    """Enumerate the critical regions of ``design.qp`` inside its state box (module doc)."""
    qp = design.qp
    H, F, q0, G, W, S = qp.H, qp.F, qp.q0, qp.G, qp.W, qp.S
    m, nz = G.shape
    n = qp.n_x
    D = qp.x_scale                     # x = D t, box |t| <= 1
    Hi = np.linalg.inv(H)
    box_lo, box_hi = -np.ones(n), np.ones(n)
    mlo, mhi = mode_box(design, alpha)
    Sp_t, Wp = qp.Sp * D, qp.Wp
    cands = [()]
    for size in range(1, nz + 1):
        for act in itertools.combinations(range(m), size):
            if np.linalg.matrix_rank(G[list(act)], tol=1e-10) == size:
                cands.append(act)
    regions = []
    for act in cands:
        act = list(act)
        ina = [i for i in range(m) if i not in act]
        if act:
            GA = G[act]
            Mi = np.linalg.inv(GA @ Hi @ GA.T)
            # lambda = -Mi (W_A + S_A x + G_A Hi (F x + q0))
            Kl = -Mi @ (S[act] + GA @ Hi @ F)
            kl = -Mi @ (W[act] + GA @ Hi @ q0)
            Kz = -Hi @ (F + GA.T @ Kl)
            kz = -Hi @ (q0 + GA.T @ kl)
        else:
            Kl, kl = np.zeros((0, n)), np.zeros(0)
            Kz, kz = -Hi @ F, -Hi @ q0
        Ax = np.vstack([G[ina] @ Kz - S[ina], -Kl])
        bx = np.concatenate([W[ina] - G[ina] @ kz, kl])
        At = np.vstack([Ax * D, Sp_t])
        bt = np.concatenate([bx, Wp])
        nb = _normalise(At, bt)
        if nb is None:
            continue
        At, bt = nb
        r, _ = _chebyshev(At, bt, box_lo, box_hi)
        if not r > R_MIN:
            continue
        r_mode, _ = _chebyshev(At, bt, mlo, mhi)
        At, bt = _remove_redundant(At, bt)
        regions.append(dict(act=tuple(act), At=At, bt=bt, Kz=Kz, kz=kz, r=r,
                            in_mode=bool(r_mode > R_MIN)))
    # distinct first-move laws (compared in scaled units: N m per unit of x/x_max)
    laws, law_id = [], []
    for reg in regions:
        key = np.concatenate([reg["Kz"][0] * D, [reg["kz"][0]]])
        for idx, other in enumerate(laws):
            if np.max(np.abs(key - other)) <= _TOL_LAW * (1.0 + np.max(np.abs(other))):
                law_id.append(idx)
                break
        else:
            law_id.append(len(laws))
            laws.append(key)
    sizes = [len(reg["bt"]) for reg in regions]
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.intp) if regions else np.zeros(0, np.intp)
    return ExplicitLaw(
        name=qp.name,
        A=np.vstack([reg["At"] / D for reg in regions]) if regions else np.zeros((0, n)),
        b=np.concatenate([reg["bt"] for reg in regions]) if regions else np.zeros(0),
        starts=starts,
        K=np.array([reg["Kz"][0] for reg in regions]).reshape(-1, n),
        k=np.array([reg["kz"][0] for reg in regions]),
        Kz=np.array([reg["Kz"] for reg in regions]).reshape(-1, nz, n),
        kz=np.array([reg["kz"] for reg in regions]).reshape(-1, nz),
        radius=np.array([reg["r"] for reg in regions]),
        law_id=np.array(law_id, dtype=np.intp),
        in_mode=np.array([reg["in_mode"] for reg in regions], dtype=bool),
        active=[tuple(qp.labels[i] for i in reg["act"]) for reg in regions],
        candidates=len(cands))


# ------------------------------------------------------------------------- cache
def cache_dir(path=None) -> Path:
    """Directory of the region files (argument, $BACKLASH_CACHE_DIR, XDG cache)."""
    if path is not None:
        return Path(path)
    env = os.environ.get("BACKLASH_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "backlash" / "explicit"


def cache_key(config_dict: dict, plant_dict: dict, tau: float) -> str:
    """Hash of (configuration's controller sections, plant parameters, tau, format version)."""
    blob = json.dumps({"format": FORMAT_VERSION, "config": config_dict, "plant": plant_dict,
                       "tau": repr(float(tau))}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def _qp_fingerprint(qp: CondensedQP) -> str:
    h = hashlib.sha256()
    for arr in (qp.H, qp.F, qp.q0, qp.G, qp.W, qp.S, qp.Sp, qp.Wp):
        h.update(np.round(np.asarray(arr, dtype=float), 9).tobytes())
    return h.hexdigest()[:20]


_ARRAYS = ("A", "b", "starts", "K", "k", "Kz", "kz", "radius", "law_id", "in_mode")


def _save(path: Path, laws: dict, meta: dict) -> None:
    arrays = {f"{name}__{a}": getattr(law, a) for name, law in laws.items() for a in _ARRAYS}
    meta = dict(meta)
    meta["laws"] = {name: {"active": [list(x) for x in law.active], "candidates": law.candidates}
                    for name, law in laws.items()}
    arrays["meta"] = np.array(json.dumps(meta))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp.npz", dir=path.parent)
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _load(path: Path, designs: dict, key: str):
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("key") != key or meta.get("format") != FORMAT_VERSION:
                return None
            laws = {}
            for name, d in designs.items():
                if meta["fingerprints"].get(name) != _qp_fingerprint(d.qp):
                    return None
                kw = {a: data[f"{name}__{a}"] for a in _ARRAYS}
                info = meta["laws"][name]
                laws[name] = ExplicitLaw(name=name, active=[tuple(x) for x in info["active"]],
                                         candidates=int(info["candidates"]), **kw)
            return laws
    except (OSError, KeyError, ValueError):
        return None


def explicit_laws(designs: dict, alpha: float, key: str, cache=None, use_cache: bool = True):
    """The four explicit laws, from the cache file ``<key>.npz`` or computed (and stored)."""
    path = cache_dir(cache) / f"mpc-regions-{key}.npz"
    if use_cache and path.exists():
        laws = _load(path, designs, key)
        if laws is not None:
            return laws, path
    laws = {name: solve_mpqp(d, alpha) for name, d in designs.items()}
    meta = {"key": key, "format": FORMAT_VERSION,
            "fingerprints": {name: _qp_fingerprint(d.qp) for name, d in designs.items()}}
    if use_cache:
        try:
            _save(path, laws, meta)
        except OSError:
            pass    # read-only cache: keep the laws in memory
    return laws, path


# ------------------------------------------------------------------------- solver
class ExplicitSolver:
    """Online evaluation of the explicit law: ``solve(x) -> (Delta u_k, fallback)``."""

    name = "explicit"

    def __init__(self, law: ExplicitLaw, qp: CondensedQP, fallback: SoftFallback | None = None):
        self.law = law
        self.qp = qp
        self.fallback = fallback if fallback is not None else SoftFallback(qp)
        self._A = np.ascontiguousarray(law.A)
        self._b = law.b.copy()
        self._starts = law.starts
        self._K = np.ascontiguousarray(law.K)
        self._k = law.k
        self._buf = np.empty(len(law.b))
        if len(self._starts) == 0:
            self._A = np.zeros((1, qp.n_x))
            self._b = -np.ones(1)            # never inside
            self._starts = np.zeros(1, np.intp)
            self._buf = np.empty(1)

    def solve(self, x) -> tuple[float, bool]:
        v = np.dot(self._A, x, out=self._buf)
        v -= self._b
        viol = np.maximum.reduceat(v, self._starts)
        j = viol.argmin()
        if viol[j] <= TOL_LOCATE:
            return float(self._K[j] @ x + self._k[j]), False
        return self.fallback.solve(x), True
