"""DAQP's C API called directly (ctypes), for the MPC's hot-started update + solve.

The ``daqp`` Python package's ``Model.update`` / ``Model.solve`` wrap two C calls
(``daqp_update_ldp``, ``daqp_solve``) in argument conversion, typed-memoryview set-up, result
copies and an info dict; on this machine that wrapper cost about as much as the solve itself
(docs/mpc.md). The extension module exports DAQP's C functions, so :class:`DirectModel` calls
them on its own workspace and the caller's buffers: the same functions on the same data as
``Model``, hence the same iterates bit for bit.

The structs are those of DAQP 0.11's ``types.h`` / ``api.h`` (``DAQPProblem``, ``DAQPSettings``,
``DAQPResult``); the workspace is opaque (a zeroed buffer larger than it, whose settings
pointer is found where ``allocate_daqp_settings`` writes it). :func:`available` checks all of
this once per process against ``daqp.Model`` (the default settings field by field, then a
sequence of hot-started solves compared bit for bit) and returns False if anything differs
(another DAQP version): the caller then uses ``daqp.Model``.
"""

from __future__ import annotations

import ctypes
import time
import weakref

import llvmlite.binding as llvm
import numpy as np
from numba import njit, types

_P = ctypes.c_void_p
_I = ctypes.c_int
_D = ctypes.c_double
UPDATE_V, UPDATE_D, UPDATE_SENSE = 4, 8, 16  # DAQP_UPDATE_* of constants.h
WORKSPACE_BYTES = 8192  # > sizeof(DAQPWorkspace) (about 400 bytes in 0.11)


class _Problem(ctypes.Structure):
    _fields_ = [("n", _I), ("m", _I), ("ms", _I), ("H", _P), ("f", _P), ("A", _P),
                ("bupper", _P), ("blower", _P), ("sense", _P), ("break_points", _P),
                ("nh", _I), ("problem_type", _I)]


class _Result(ctypes.Structure):
    _fields_ = [("x", _P), ("lam", _P), ("fval", _D), ("soft_slack", _D), ("exitflag", _I),
                ("iter", _I), ("nodes", _I), ("solve_time", _D), ("setup_time", _D)]


_SETTINGS = (("primal_tol", _D), ("dual_tol", _D), ("zero_tol", _D), ("pivot_tol", _D),
             ("progress_tol", _D), ("cycle_tol", _I), ("iter_limit", _I), ("fval_bound", _D),
             ("eps_prox", _D), ("eta_prox", _D), ("rho_soft", _D), ("rel_subopt", _D),
             ("abs_subopt", _D), ("sing_tol", _D), ("refactor_tol", _D), ("time_limit", _D),
             ("w_soft", _D), ("eq_reduction", _I), ("presolve", _I))


class _Settings(ctypes.Structure):
    _fields_ = list(_SETTINGS)


# DAQP's C functions called by name from compiled code (its extension module loaded into the
# process's symbol table, as plants/kernel.py does for MuJoCo), so that the callers cache
_update_ldp = types.ExternalFunction("daqp_update_ldp", types.int32(types.int32, types.intp,
                                                                     types.intp))
_daqp_solve = types.ExternalFunction("daqp_solve", types.void(types.intp, types.intp))
RES_EXITFLAG, RES_ITER = 8, 9  # int32 slots of DAQPResult's exitflag and iter (bytes 32, 36)
# the C library's clock (what time.perf_counter reads on Linux), for the solve time
_clock_gettime = types.ExternalFunction("clock_gettime", types.int32(types.int32, types.intp))
_CLOCK = time.CLOCK_MONOTONIC

_LIB: ctypes.CDLL | None = None
_SETTINGS_OFFSET = -1  # byte offset of the settings pointer in the workspace
_STATE: bool | None = None  # result of the check, once per process


def _load() -> ctypes.CDLL:
    import daqp

    lib = ctypes.CDLL(daqp.__file__)
    for name, res, args in (("daqp_default_settings", None, [_P]),
                            ("allocate_daqp_settings", None, [_P]),
                            ("setup_daqp_main", _I, [_P, _P, _P, _I]),
                            ("daqp_update_ldp", _I, [_I, _P, _P]),
                            ("daqp_solve", None, [_P, _P]),
                            ("free_daqp_workspace", None, [_P]),
                            ("free_daqp_ldp", None, [_P])):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


try:  # the symbols of the compiled callers resolved before any cached one is linked
    import daqp as _daqp_module

    llvm.load_library_permanently(_daqp_module.__file__)
except (ImportError, RuntimeError):  # no DAQP: available() is False, nothing calls solve_into
    pass


def _free(lib: ctypes.CDLL, work: np.ndarray) -> None:
    addr = work.ctypes.data
    lib.free_daqp_workspace(addr)
    lib.free_daqp_ldp(addr)


class DirectModel:
    """One DAQP workspace driven through the C API: ``setup`` once, then ``solve(cold)``.

    The problem's arrays are the caller's and are read where they are at every solve (the
    caller writes ``f``, ``bupper``, ``blower`` in place between solves), exactly as
    ``daqp.Model`` would read them after ``update(f=..., bupper=..., blower=...)``.

    Parameters
    ----------
    h, f, a, bupper, blower : the QP ``min ½x'Hx + f'x, blower <= [x; Ax] <= bupper`` (float64,
        C-contiguous; the first ``len(bupper) - len(a)`` bounds are simple bounds).
    sense : int32 zeros, one per bound (the cold-start working set; only read).
    settings : DAQP settings by name (e.g. ``eps_prox``, ``iter_limit``).
    """

    def __init__(self, h, f, a, bupper, blower, sense, settings: dict) -> None:
        lib = _LIB if _LIB is not None else _load()
        arrays = (h, f, a, bupper, blower)
        if any(x.dtype != np.float64 or not x.flags.c_contiguous for x in arrays) or \
                sense.dtype != np.int32 or not sense.flags.c_contiguous:
            raise ValueError("DirectModel: arrays must be C-contiguous float64 (sense int32)")
        self._keep = (h, f, a, bupper, blower, sense)
        n, m = h.shape[0], bupper.shape[0]
        self.n, self.m = n, m
        self._work = np.zeros(WORKSPACE_BYTES, np.uint8)
        w = self._work.ctypes.data
        lib.allocate_daqp_settings(w)
        ptr = int(self._work[_SETTINGS_OFFSET:_SETTINGS_OFFSET + 8].view(np.uint64)[0])
        st = _Settings.from_address(ptr)
        for key, val in settings.items():
            setattr(st, key, val)
        self._prob = _Problem(n, m, m - a.shape[0], h.ctypes.data, f.ctypes.data,
                              a.ctypes.data if a.size else None, bupper.ctypes.data,
                              blower.ctypes.data, sense.ctypes.data, None, 0, 0)
        self._x = np.zeros(n)
        self._lam = np.zeros(max(m, 1))
        self._res_buf = np.zeros(ctypes.sizeof(_Result), np.uint8)  # the DAQPResult
        res = _Result.from_buffer(self._res_buf)
        res.x, res.lam = self._x.ctypes.data, self._lam.ctypes.data
        self._res_i32 = self._res_buf.view(np.int32)
        t_setup = _D(0.0)
        self.setup_flag = lib.setup_daqp_main(ctypes.addressof(self._prob), w,
                                              ctypes.addressof(t_setup), 0)
        self._finalizer = weakref.finalize(self, _free, lib, self._work)
        if self.setup_flag < 0:
            self._finalizer()
        self.x = self._x
        # what a compiled caller passes to :func:`solve_into` (fresh: no update before the
        # first solve, which daqp.Model's setup + solve does not have either)
        self.fresh = True
        self._ts = np.zeros(4, np.int64)  # two struct timespec
        self.handle = (w, ctypes.addressof(self._prob), self._res_buf.ctypes.data,
                       self._res_i32, self._x, self._ts)

    def solve(self, cold: bool = False) -> tuple[int, int, float]:
        """Refresh the LDP from the (rewritten) f and bounds and solve, hot-started from the
        previous working set unless ``cold``; the solution is in ``x``. Returns (exit flag,
        iterations, µs of update + solve)."""
        out = solve_into(*self.handle, self.fresh, cold, self._x)
        self.fresh = False
        return out


@njit(cache=True)
def clock_us(ts: np.ndarray) -> float:
    """The monotonic clock in µs (what ``time.perf_counter`` reads, times 1e6), through the
    struct timespec ``ts[0:2]``: for compiled callers timing themselves."""
    _clock_gettime(_CLOCK, ts.ctypes.data)
    return ts[0] * 1e6 + ts[1] * 1e-3


@njit(cache=True)
def solve_into(work: int, prob: int, res: int, res_i32: np.ndarray, x: np.ndarray,
               ts: np.ndarray, fresh: bool, cold: bool, y: np.ndarray) -> tuple[int, int, float]:
    """``DirectModel.solve`` for compiled callers (``DirectModel.handle`` are the first six
    arguments): update the LDP from f and the bounds (not on the ``fresh`` first solve) and
    solve; a solution with exit flag > 0 is copied to ``y``. Returns (exit flag, iterations,
    µs of update + solve).
    """
    _clock_gettime(_CLOCK, ts.ctypes.data)
    if not fresh:
        _update_ldp(UPDATE_V | UPDATE_D | (UPDATE_SENSE if cold else 0), work, prob)
    _daqp_solve(res, work)
    _clock_gettime(_CLOCK, ts[2:].ctypes.data)
    flag, it = res_i32[RES_EXITFLAG], res_i32[RES_ITER]
    if flag > 0:
        for i in range(y.shape[0]):  # (a loop: a slice assignment compiles in its error message)
            y[i] = x[i]
    return flag, it, ((ts[2] - ts[0]) * 1e9 + (ts[3] - ts[1])) * 1e-3


def _check() -> bool:
    """The structs and the workspace's settings pointer as :class:`DirectModel` assumes them,
    checked against ``daqp.Model``: default settings field by field, then 200 hot-started
    solves of a random QP sequence (with a cold restart) bit for bit."""
    global _LIB, _SETTINGS_OFFSET
    import daqp

    lib = _load()
    st = _Settings()
    lib.daqp_default_settings(ctypes.addressof(st))
    ref = daqp.Model().settings
    if any(getattr(st, k) != v for k, v in ref.items()) or set(ref) - {k for k, _ in _SETTINGS}:
        return False
    probe = np.zeros(WORKSPACE_BYTES, np.uint8)
    lib.allocate_daqp_settings(probe.ctypes.data)
    words = np.flatnonzero(probe.view(np.uint64))
    if len(words) != 1:
        return False
    ptr = int(probe.view(np.uint64)[words[0]])
    if any(getattr(_Settings.from_address(ptr), k) != v for k, v in ref.items()):
        return False
    lib.free_daqp_workspace(probe.ctypes.data)
    _LIB, _SETTINGS_OFFSET = lib, int(words[0]) * 8
    rng = np.random.default_rng(14)
    n, m_a = 12, 30
    lh = rng.standard_normal((n, n))
    h = lh @ lh.T + 0.1 * np.eye(n)
    a = rng.standard_normal((m_a, n))
    f = np.zeros(n)
    bu = np.zeros(n + m_a)
    bl = np.zeros(n + m_a)
    sense = np.zeros(n + m_a, np.int32)
    settings = {"eps_prox": 0.0, "iter_limit": 500}
    model = daqp.Model()
    model.settings = settings
    for k in range(200):
        f[:] = 3.0 * rng.standard_normal(n)
        bu[:n], bl[:n] = 1.0, -1.0
        bu[n:] = rng.uniform(-0.3, 1.0, m_a)
        bl[n:] = bu[n:] - rng.uniform(0.0, 2.0, m_a)
        cold = k % 50 == 49
        if k == 0:
            model.setup(h, f, a, bu, bl)
            direct = DirectModel(h, f, a, bu, bl, sense, settings)
        else:
            model.update(f=f, bupper=bu, blower=bl, **({"sense": sense} if cold else {}))
        x, _, flag, info = model.solve()
        flag_c, it_c, _ = direct.solve(cold)
        if flag != flag_c or info["iterations"] != it_c or (flag > 0 and
                                                         not np.array_equal(x, direct.x)):
            _LIB = None
            return False
    return True


def available() -> bool:
    """Whether :class:`DirectModel` matches ``daqp.Model`` here (checked once per process)."""
    global _STATE
    if _STATE is None:
        try:
            _STATE = _check()
        except (OSError, AttributeError, ImportError):
            _STATE = False
    return _STATE


__all__ = ["DirectModel", "available", "solve_into"]
