"""The compiled closed loop: law, trigger, recording and ``mj_step`` in one kernel.

At n = 7 the law is a few hundred flops, so calling numpy (or even plain
Python) at 5-10 kHz costs more than MuJoCo's physics (measured: 19-38 us
per evaluation against 5 us per ``mj_step``). This module runs the whole
loop in one numba-compiled function that calls MuJoCo's C ``mj_step``
directly, through its address in the very ``libmujoco`` the Python bindings
loaded, on the ``MjModel``/``MjData`` the plant built (their ``_address``).
The arrays ``qpos``, ``qvel``, ``ctrl``, ``qfrc_gravcomp`` passed in are the
bindings' numpy views of that same ``mjData``.

The kernel is a transcription of ``controller.core.step`` (the reference,
in numpy); ``tests/engine/test_simulate.py`` holds the two together on whole runs.
Everything MuJoCo- or numba-specific stays in this module.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
from functools import lru_cache
from typing import Any

import numpy as np

try:  # numba is a declared dependency; the reference loop is the fallback.
    import numba
    import numba.experimental.function_type  # noqa: F401  (registers first-class function types)
    import numba.extending
    from numba import types as _nbt

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba
    numba = None
    HAVE_NUMBA = False

__all__ = ["HAVE_NUMBA", "MODE_CODES", "mj_step_function", "no_step_function", "run_segment", "replay"]

MODE_CODES = {"petc": 0, "cetc": 1, "time": 2}

_SQRT2 = math.sqrt(2.0)
_BARRIER_FLOOR = 1e-3  # controller.law.BARRIER_FLOOR


def _libmujoco_path() -> str:
    import mujoco

    here = os.path.dirname(mujoco.__file__)
    for pattern in ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"):
        found = sorted(glob.glob(os.path.join(here, pattern)))
        if found:
            return found[0]
    raise RuntimeError(f"libmujoco not found next to the mujoco bindings in {here}")


if HAVE_NUMBA:

    class _MjStep(_nbt.WrapperAddressProtocol):
        """``void mj_step(const mjModel*, mjData*)``, callable from compiled code.

        Passed as an argument (not a global) so that numba can cache the
        kernel on disk: the address is looked up anew in every process.
        """

        def __init__(self) -> None:
            self._lib = ctypes.CDLL(_libmujoco_path())
            self._addr = ctypes.cast(self._lib.mj_step, ctypes.c_void_p).value

        def __wrapper_address__(self) -> int:
            return self._addr

        def signature(self):
            # Pointers travel as intp: same ABI, and _address is an int.
            return _nbt.void(_nbt.intp, _nbt.intp)

    @numba.extending.typeof_impl.register(_MjStep)
    def _typeof_mj_step(val, c):
        # numba would build this type anew at every call (about 20 us, holding the GIL): once is enough
        # (one type for every step of this signature: MuJoCo's and the no-op's).
        return _mj_step_type()

    @lru_cache(maxsize=1)
    def _mj_step_type():
        return _nbt.FunctionType(_nbt.void(_nbt.intp, _nbt.intp))


def bound(dispatcher: Any, args: list) -> Any:
    """``dispatcher``'s compiled entry point for the types of ``args``, once it is compiled for them: a call that
    skips numba's type dispatch (about 10 us of a one-sample call, which a 1 kHz robot loop pays every cycle). The
    dispatcher itself where no such entry point is found."""
    try:
        return dispatcher.overloads[tuple(dispatcher.typeof_pyval(a) for a in args)].entry_point
    except (AttributeError, KeyError, TypeError, ValueError):
        return dispatcher


@lru_cache(maxsize=1)
def mj_step_function():
    """The process-wide handle on MuJoCo's ``mj_step`` for the kernel."""
    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed; use engine='python'")
    return _MjStep()


@lru_cache(maxsize=1)
def no_step_function():
    """A step that does nothing, in ``mj_step``'s place, for a plant the kernel does not step (a real arm).

    The kernel then computes the law, the trigger and the record for one sample and leaves the command in
    ``ctrl``; the caller sends it and puts the next measured state in ``qpos``, ``qvel``
    (``server.engine.simulation``, "the compiled law on another plant").
    """
    if not HAVE_NUMBA:
        raise RuntimeError("numba is not installed; use engine='python'")

    @numba.cfunc(_nbt.void(_nbt.intp, _nbt.intp))
    def _nothing(m, d):  # pragma: no cover - compiled
        return

    class _NoStep(_MjStep):
        def __init__(self) -> None:
            self._fn = _nothing  # kept alive: its address is called
            self._addr = _nothing.address

    return _NoStep()  # typed as _MjStep is (a subclass)


def _run_segment_py(
    mj_step,
    m_ptr,
    d_ptr,
    qpos,
    qvel,
    ctrl,
    qfrc_gravcomp,
    k_start,
    k_end,
    dt,
    spm,
    k_phase,
    mode,
    K,
    rho,
    omega,
    gamma1,
    gamma2,
    T,
    alpha,
    beta0,
    q_lo,
    q_hi,
    dq_lo,
    dq_hi,
    u_lo,
    u_hi,
    eta,
    torque_lo,
    torque_hi,
    gcomp,
    q_ref,
    dq_ref,
    noise_q,
    noise_dq,
    use_noise,
    st_e0,
    st_de0,
    st_chi,
    st_xi,
    st_u,
    st_scal,
    rec_q,
    rec_dq,
    rec_qt,
    rec_dqt,
    rec_u,
    mon_idx,
    mon_uc,
    mon_chi,
    mon_event,
    mon_xi,
    mon_psi_lo,
    mon_psi_hi,
    counters,
):  # pragma: no cover - compiled; its Python twin is controller.core.step
    """Advance the closed loop over base samples k_start..k_end-1.

    Per sample k (t = k dt): read the state (plus noise), record it; at a
    monitoring instant ((k - k_phase) % spm == 0: every spm samples from
    k_phase, the sample where the current period started) update chi exactly, evaluate the law
    (eq:petc_control_policy with eq:petc_saturation_function), test the
    trigger (eq:petc_mechanism) and log; write ``ctrl = u`` (held), call
    ``mj_step``; count a clip if some joint's total torque u_i + g_i left
    [torque_lo_i, torque_hi_i] (g = ``qfrc_gravcomp`` when the plant
    compensates gravity, as ``server.engine.plant`` documents).

    State lives in the ``st_*`` arrays (updated in place): e0, de0 (n), chi
    (2n), xi at the last instant (n), the held u (n), and st_scal[0] = time
    of the last monitoring instant. ``counters[0]`` is the next row of the
    ``mon_*`` arrays, ``counters[1]`` the clip count.
    """
    n = K.shape[0]
    q = np.empty(n)
    dq = np.empty(n)
    xi = np.empty(n)
    eps = np.empty(n)
    uc = np.empty(n)
    for k in range(k_start, k_end):
        for i in range(n):
            if use_noise:
                q[i] = qpos[i] + noise_q[k, i]
                dq[i] = qvel[i] + noise_dq[k, i]
                rec_qt[k, i] = qpos[i]
                rec_dqt[k, i] = qvel[i]
            else:
                q[i] = qpos[i]
                dq[i] = qvel[i]
            rec_q[k, i] = q[i]
            rec_dq[k, i] = dq[i]
        if (k - k_phase) % spm == 0:
            t = k * dt
            first = k == 0
            if first:
                for i in range(n):
                    st_e0[i] = q[i] - q_ref[0, i]
                    st_de0[i] = dq[i] - dq_ref[0, i]
                    st_u[i] = 0.0
                for i in range(2 * n):
                    st_chi[i] = 0.0
            else:
                a = math.exp(-gamma1 * (t - st_scal[0]))
                b = (1.0 - a) * gamma2
                for i in range(n):
                    st_chi[i] = a * st_chi[i] - b * st_xi[i]
                    st_chi[n + i] = a * st_chi[n + i] + b * st_xi[i]
            # eq:petc_TBG
            if t > T:
                p1 = dp1 = p2 = dp2 = 0.0
            else:
                s = t / T
                s2 = s * s
                s3 = s2 * s
                s4 = s3 * s
                s5 = s4 * s
                p1 = -6.0 * s5 + 15.0 * s4 - 10.0 * s3 + 1.0
                dp1 = (-30.0 * s4 + 60.0 * s3 - 30.0 * s2) / T
                p2 = T * (-3.0 * s5 + 8.0 * s4 - 6.0 * s3 + s)
                dp2 = -15.0 * s4 + 32.0 * s3 - 18.0 * s2 + 1.0
            n_xi2 = 0.0
            n_eps2 = 0.0
            n_deps2 = 0.0
            n_chi2 = 0.0
            for i in range(n):
                e = q[i] - q_ref[k, i]
                eps[i] = e - (p1 * st_e0[i] + p2 * st_de0[i])
                r1 = dp1 * st_e0[i] + dp2 * st_de0[i]
                deps = (dq[i] - dq_ref[k, i]) - r1
                xi[i] = deps + K[i] * eps[i]
                n_xi2 += xi[i] * xi[i]
                n_eps2 += eps[i] * eps[i]
                n_deps2 += deps * deps
                # constraint box psi_lo <= xi <= psi_hi (diagnostic)
                lo = dq_lo[i] - dq_ref[k, i]
                v = eta * (q_lo[i] - q_ref[k, i] - e)
                if v > lo:
                    lo = v
                hi = dq_hi[i] - dq_ref[k, i]
                v = eta * (q_hi[i] - q_ref[k, i] - e)
                if v < hi:
                    hi = v
                mon_psi_lo[counters[0], i] = lo - r1 + K[i] * eps[i]
                mon_psi_hi[counters[0], i] = hi - r1 + K[i] * eps[i]
            for i in range(2 * n):
                n_chi2 += st_chi[i] * st_chi[i]
            n_xi = math.sqrt(n_xi2)
            n_eps = math.sqrt(n_eps2)
            n_deps = math.sqrt(n_deps2)
            ups = 4.0 * max(1.0, n_eps, n_deps, n_eps * n_deps)
            den = max(omega - n_xi, _BARRIER_FLOOR * omega)
            gain = rho * (ups + _SQRT2 * math.sqrt(n_chi2)) / den
            du2 = 0.0
            nu2 = 0.0
            for i in range(n):
                tau = -gain * xi[i]
                uc[i] = min(max(tau, u_lo[i]), u_hi[i])
                du2 += (uc[i] - st_u[i]) * (uc[i] - st_u[i])
                nu2 += st_u[i] * st_u[i]
            if first or mode == 2:
                event = True
            else:
                beta = beta0 * (T - t) if t < T else 0.0
                event = math.sqrt(du2) >= alpha * math.sqrt(nu2) + beta
            row = counters[0]
            mon_idx[row] = k
            mon_event[row] = event
            for i in range(n):
                if event:
                    st_u[i] = uc[i]
                mon_uc[row, i] = uc[i]
                mon_xi[row, i] = xi[i]
                st_xi[i] = xi[i]
            for i in range(2 * n):
                mon_chi[row, i] = st_chi[i]
            st_scal[0] = t
            counters[0] = row + 1
        for i in range(n):
            rec_u[k, i] = st_u[i]
            ctrl[i] = st_u[i]
        mj_step(m_ptr, d_ptr)
        clipped = False
        for i in range(n):
            tot = st_u[i] + qfrc_gravcomp[i] if gcomp else st_u[i]
            if tot < torque_lo[i] or tot > torque_hi[i]:
                clipped = True
        if clipped:
            counters[1] += 1


def _replay_py(mj_step, m_ptr, d_ptr, ctrl, u):  # pragma: no cover - compiled
    """Open-loop replay: ``ctrl = u[k]``, ``mj_step``, for every row of u.

    The physics of a recorded run and nothing else; ``benchmarks/bench_sim.py``
    times it as the bare-stepping baseline of the closed loop.
    """
    n = u.shape[1]
    for k in range(u.shape[0]):
        for i in range(n):
            ctrl[i] = u[k, i]
        mj_step(m_ptr, d_ptr)


if HAVE_NUMBA:
    run_segment = numba.njit(nogil=True, cache=True)(_run_segment_py)
    replay = numba.njit(nogil=True, cache=True)(_replay_py)
else:  # pragma: no cover
    run_segment = replay = None
