"""Solver ``explicit_c``: the generated C (codegen.py) built into a cached shared library.

``CExplicitMPC(config, plant_params, tau, control_delay)`` generates ``backlash_mpc.{h,c}``,
compiles them with the system C compiler (``$CC``, else ``cc``, ``gcc`` or ``clang``) into
``<cache>/c/backlash_mpc-<hash>.so`` beside the explicit-region cache (explicit.cache_dir;
``<hash>`` covers the generated source, the compiler and the flags, so any change of either
builds a new library), and calls it through ctypes. ``SwitchedMPC(solver="explicit_c")``
runs its whole ``update`` (switching, point location, law, fallback, clipping) in this C, so
the simulator, the nodes and the tests run the same code that ``backlash codegen`` writes.

No compiler: ``CompilerError`` (a ConfigError) says so in one line.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from backlash_common.validation import ConfigError

from .codegen import FILES, GeneratedMPC, generate
from .design import CONTROLLERS
from .explicit import cache_dir as region_cache_dir

CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-pedantic")
STATUS = {0: "tree", 1: "search", 2: "fallback", 3: "held"}


class CompilerError(ConfigError):
    """No C compiler, or the generated code did not compile (one line)."""


def find_compiler() -> str:
    """Path of the C compiler: ``$CC`` if set, else the first of cc, gcc, clang on PATH."""
    env = os.environ.get("CC")
    names = [env] if env else ["cc", "gcc", "clang"]
    for name in names:
        path = shutil.which(name)
        if path:
            return path
    raise CompilerError("solver 'explicit_c' needs a C compiler: "
                        + (f"$CC = {env!r} not found" if env else "none of cc, gcc, clang on PATH")
                        + " (install one or set CC)")


def _compiler_id(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return out.stdout.splitlines()[0] if out.stdout else cc
    except (OSError, subprocess.SubprocessError):
        return cc


def library_dir(cache=None) -> Path:
    """Where compiled libraries are kept: ``c/`` in the explicit-region cache directory."""
    return region_cache_dir(cache) / "c"


def build_library(gen: GeneratedMPC, cache=None, cc: str | None = None) -> Path:
    """The shared library of ``gen``: from the cache, or compiled (atomically) into it."""
    cc = cc or find_compiler()
    key = hashlib.sha256("\0".join([gen.header, gen.source, _compiler_id(cc), *CFLAGS]).encode())
    name = f"backlash_mpc-{key.hexdigest()[:20]}.so"
    out = library_dir(cache)
    lib = out / name
    if lib.exists():
        return lib
    try:
        out.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix="build-", dir=out))
    except OSError:                          # read-only cache: build in a private folder
        work = Path(tempfile.mkdtemp(prefix="backlash-c-"))
        lib = work / name
        out = None
    try:
        gen.write(work)
        tmp = work / name
        res = subprocess.run([cc, *CFLAGS, "-o", str(tmp), str(work / FILES[1])],
                             capture_output=True, text=True, timeout=300)
        if res.returncode != 0 or not tmp.exists():
            first = (res.stderr or res.stdout).strip().splitlines()
            raise CompilerError(f"{cc} failed on the generated code: "
                                f"{first[0] if first else f'exit {res.returncode}'}")
        if out is None:
            return tmp
        os.replace(tmp, lib)
        return lib
    finally:
        if out is not None:
            shutil.rmtree(work, ignore_errors=True)


class Info(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int), ("region", ctypes.c_int), ("evals", ctypes.c_int),
                ("qp_sets", ctypes.c_int)]


def _state_type(delay: int):
    fields = [("u_prev", ctypes.c_double), ("flank", ctypes.c_int), ("mode", ctypes.c_int),
              ("du", ctypes.c_double), ("x", ctypes.c_double * 6), ("info", Info)]
    if delay:
        fields += [("ring", ctypes.c_double * delay), ("ring_pos", ctypes.c_int)]
    return type(f"State{delay}", (ctypes.Structure,), {"_fields_": fields})


class CExplicitMPC:
    """ctypes binding of one generated controller (see the module doc).

    ``update`` and ``init`` are the C API; ``state`` is the C struct (``u_prev``, ``flank``,
    ``mode``, ``du``, ``x``, ``info.status/region/evals/qp_sets``); ``law(code, x)`` is one
    controller's first move with its ``backlash_mpc_info``.
    """

    def __init__(self, config="paper-tuned", plant_params=None, tau=None, control_delay: int = 0,
                 *, cache_dir=None, generated: GeneratedMPC | None = None):
        from backlash_common.plant_params import SAMPLE_PERIOD
        self.generated = generated if generated is not None else generate(
            config, plant_params, SAMPLE_PERIOD if tau is None else tau, control_delay,
            cache_dir=cache_dir)
        self.library = build_library(self.generated, cache_dir)
        lib = ctypes.CDLL(str(self.library))
        self._lib = lib
        self.State = _state_type(self.generated.control_delay)
        if lib.backlash_mpc_state_bytes() != ctypes.sizeof(self.State):
            raise RuntimeError(f"{self.library}: backlash_mpc_state is {lib.backlash_mpc_state_bytes()} "
                               f"bytes, the binding expects {ctypes.sizeof(self.State)}")
        d = ctypes.c_double
        lib.backlash_mpc_init.argtypes = [ctypes.POINTER(self.State), d]
        lib.backlash_mpc_init.restype = None
        lib.backlash_mpc_update.argtypes = [ctypes.POINTER(self.State), d, d, d, d, d]
        lib.backlash_mpc_update.restype = d
        lib.backlash_mpc_law.argtypes = [ctypes.c_int, ctypes.POINTER(d), ctypes.POINTER(Info)]
        lib.backlash_mpc_law.restype = d
        self.state = self.State()
        self._ref = ctypes.byref(self.state)
        self._update = lib.backlash_mpc_update
        self._law = lib.backlash_mpc_law
        self._x = (d * 6)()
        self._info = Info()
        self._plan = None
        if self.generated.control_delay:     # backlash_mpc_plan: generated with the delay prediction
            lib.backlash_mpc_plan.argtypes = [ctypes.POINTER(self.State), d, d, d, d, d, d, ctypes.c_int,
                                              ctypes.POINTER(d), ctypes.POINTER(ctypes.c_int)]
            lib.backlash_mpc_plan.restype = None
            self._plan = lib.backlash_mpc_plan
        self._plan_out = None
        self.init(0.0)

    def init(self, u_prev: float) -> None:
        self._lib.backlash_mpc_init(self._ref, float(u_prev))

    def update(self, w_m, w_l, dtheta, w_ref, T_l) -> float:
        return self._update(self._ref, w_m, w_l, dtheta, w_ref, T_l)

    def step(self, mpc, time, w_m, w_l, dtheta, w_ref, T_l) -> float:
        """``SwitchedMPC.update`` after its input checks: the C update, then the controller's
        info and counters (``mpc`` is the SwitchedMPC this library was attached to)."""
        u = self._update(self._ref, w_m, w_l, dtheta, w_ref, T_l)
        st = self.state
        mpc._record(st.mode, st.info.status >= 2, u, st.du, time)
        return u

    @property
    def can_plan(self) -> bool:
        """Whether the library has ``backlash_mpc_plan`` (a compensated delay N >= 1)."""
        return self._plan is not None

    def plan(self, w_m, w_l, dtheta, w_ref, T_l, u_applied: float, M: int) -> tuple[list, list]:
        """``backlash_mpc_plan``: (u_{k+1..k+M}, the flank after each) after the update of sample k
        with that measurement; ``u_applied`` = u_{k-N}. The state is left as it was."""
        buf = self._plan_out
        if buf is None or len(buf[0]) != M:
            buf = self._plan_out = ((ctypes.c_double * M)(), (ctypes.c_int * M)())
        out, flanks = buf
        self._plan(self._ref, w_m, w_l, dtheta, w_ref, T_l, u_applied, M, out, flanks)
        return out[:], flanks[:]

    def law(self, code: int, x) -> tuple[float, Info]:
        """Delta u_k of controller ``code`` (+1, -1, +2, -2) at its parameter x, and the info."""
        buf = self._x
        for i, v in enumerate(x):
            buf[i] = float(v)
        du = self._law(int(code), buf, ctypes.byref(self._info))
        return du, self._info


class CLawSolver:
    """One controller of a CExplicitMPC with the solver interface ``solve(x) -> (du, fallback)``."""

    name = "explicit_c"

    def __init__(self, mpc: CExplicitMPC, code: int):
        self.mpc = mpc
        self.code = code

    def solve(self, x) -> tuple[float, bool]:
        du, info = self.mpc.law(self.code, np.asarray(x, dtype=float))
        return du, info.status >= 2


def attach(mpc, cache_dir=None) -> CExplicitMPC:
    """Solver ``explicit_c`` of a SwitchedMPC: its C library (same configuration, design model,
    tau and compensated delay; laws from ``mpc.laws``), and ``mpc.solvers`` made C solvers."""
    delay = mpc.control_delay if mpc.compensate_delay else 0
    gen = generate(mpc.config, mpc.plant_params, mpc.tau, delay, cache_dir=cache_dir,
                   designs=mpc.designs, laws=mpc.laws)
    c = CExplicitMPC(generated=gen, cache_dir=cache_dir)
    mpc.solvers = {n: CLawSolver(c, CONTROLLERS[n][0]) for n in mpc.designs}
    mpc._by_code = {CONTROLLERS[n][0]: s for n, s in mpc.solvers.items()}
    x = np.ctypeslib.as_array(c.state.x)      # the C's last parameter, shared (no copy per step)
    mpc._xc, mpc._xb = x, x[:5]
    return c

