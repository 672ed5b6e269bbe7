"""The MuJoCo plant's compiled kernel: one control period of physics steps in machine code.

The kernel (:func:`advance`) runs every physics step of a control period: the steering
actuator (rate limit, first-order lag; the dead time is applied to the command before it),
MuJoCo's ``mj_step1``, the drive torque (of the speed hold, or of the drive/brake actuator
following an acceleration demand), the Magic Formula tyre forces of
:mod:`testbed.plant.tyre` at the four contacts, and ``mj_step2``. MuJoCo's own functions are
called through their C entry points in the very library the Python bindings loaded
(:func:`entry_points` checks its version against ``mujoco.__version__``). The integer index and
parameter arrays it reads are laid out by the ``I_*``, ``P_*`` and ``S_*`` constants below.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import mujoco
import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from testbed.plant.tyre import wheel_step

# --- calling MuJoCo's C API from numba -------------------------------------------------------


@intrinsic
def _call_md(typingctx, fn, m, d):
    """Call a C function ``void f(const mjModel*, mjData*)`` given its address and the pointers."""
    sig = types.void(types.intp, types.intp, types.intp)

    def codegen(context, builder, signature, args):
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.VoidType(), [i64, i64])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1], args[2]])
        return context.get_dummy_value()

    return sig, codegen


def entry_points() -> tuple[int, int]:
    """Addresses of ``mj_step1`` and ``mj_step2`` in the library the Python bindings loaded.

    The bindings ship ``libmujoco.so.<version>`` (``libmujoco.<version>.dylib`` on macOS) beside
    themselves; the library opened here must be that one, or the kernel would step a different
    MuJoCo than the one that built the model.

    Raises:
        RuntimeError: no such library, or its version is not ``mujoco.__version__``.
    """
    pkg = Path(mujoco.__file__).parent
    version = mujoco.__version__
    exact = [pkg / f"libmujoco.so.{version}", pkg / f"libmujoco.{version}.dylib"]
    candidates = [p for p in exact if p.exists()] or sorted(pkg.glob("libmujoco*.so*")) + sorted(
        pkg.glob("libmujoco*.dylib")
    )
    if not candidates:
        raise RuntimeError(
            f"the MuJoCo library of the Python bindings {version} is not in {pkg}: "
            "reinstall mujoco (pip install --force-reinstall mujoco)"
        )
    lib = ctypes.CDLL(str(candidates[0]))
    lib.mj_versionString.restype = ctypes.c_char_p
    found = lib.mj_versionString().decode()
    if found != mujoco.mj_versionString():
        raise RuntimeError(
            f"{candidates[0]} is MuJoCo {found}, but the Python bindings are "
            f"{mujoco.mj_versionString()}: reinstall mujoco"
        )
    step1 = ctypes.cast(lib.mj_step1, ctypes.c_void_p).value
    step2 = ctypes.cast(lib.mj_step2, ctypes.c_void_p).value
    if step1 is None or step2 is None:
        raise RuntimeError(f"{candidates[0]} has no mj_step1 / mj_step2")
    return step1, step2


# MuJoCo's last warning text. Numerical trouble is reported through each plant's `warning` (and
# so in a run's metrics); a sweep must not litter the working directory with MuJoCo's log file
# (MUJOCO_LOG.TXT). A handler the user set is left alone.
MUJOCO_MESSAGE: list[str] = []


def _keep_mujoco_warning(message: str) -> None:
    """Keep MuJoCo's warning text instead of writing it to MUJOCO_LOG.TXT."""
    MUJOCO_MESSAGE[:] = [message]


if mujoco.get_mju_user_warning() is None:
    mujoco.set_mju_user_warning(_keep_mujoco_warning)


# Layout of the kernel's integer index array.
I_WHEEL, I_KNUCKLE, I_SPIN, I_TOUCH = 0, 4, 8, 12
I_CTRL_FL, I_CTRL_FR, I_CHASSIS, I_TYRES, N_INT = 16, 17, 18, 19, 20
# Layout of the kernel's parameter array.
(
    P_RATE,
    P_TAU,
    P_MAX,
    P_WB,
    P_HALF_TRACK,
    P_VREF,
    P_KP,
    P_KI,
    P_MASS,
    P_RADIUS,
    P_FMAX,
    P_DRIVE_MODE,
    P_ACCEL_CMD,
    P_DRIVE_TAU,
    P_DRIVE_MAX,
    P_BRAKE_MAX,
    P_HOLD_SPEED,
    N_PAR,
) = range(18)
# Layout of the kernel's actuator/controller state.
S_RATE, S_DELTA, S_INTEG, S_FORCE, N_STATE = 0, 1, 2, 3, 4
# P_DRIVE_MODE: 0 = the speed hold on P_VREF, 1 = the drive/brake actuator on P_ACCEL_CMD.


@numba.njit(cache=True, inline="always")
def _steer(
    command: float, lag: float, rate_step: float, idx: np.ndarray, par: np.ndarray,
    st: np.ndarray, ctrl: np.ndarray,
) -> None:  # fmt: skip
    """One car's steering actuator and Ackermann geometry for one physics step."""
    wb, half_t = par[P_WB], par[P_HALF_TRACK]
    u = min(max(command, -par[P_MAX]), par[P_MAX])
    st[S_RATE] += min(max(u - st[S_RATE], -rate_step), rate_step)
    st[S_DELTA] += lag * (st[S_RATE] - st[S_DELTA])
    t = math.tan(st[S_DELTA])
    ctrl[idx[I_CTRL_FL]] = math.atan(wb * t / (wb - half_t * t))
    ctrl[idx[I_CTRL_FR]] = math.atan(wb * t / (wb + half_t * t))


@numba.njit(cache=True, inline="always")
def _forces(
    h: float, drive_lag: float, v0: int, idx: np.ndarray, par: np.ndarray, st: np.ndarray,
    kappa_t: np.ndarray, alpha_t: np.ndarray, fz: np.ndarray, tyre_p: np.ndarray,
    damping: np.ndarray, qvel: np.ndarray, xpos: np.ndarray, xmat: np.ndarray,
    cvel: np.ndarray, subtree_com: np.ndarray, xfrc: np.ndarray, qfrc: np.ndarray,
) -> None:  # fmt: skip
    """One car's drive torque and tyre forces after ``mj_step1`` (``v0``: its free joint's dof)."""
    ch = idx[I_CHASSIS]
    # Forward speed of the chassis along its heading.
    cx, cy = xmat[ch, 0], xmat[ch, 3]
    norm = math.sqrt(cx * cx + cy * cy)
    forward = (qvel[v0] * cx + qvel[v0 + 1] * cy) / norm
    if par[P_DRIVE_MODE] == 0.0:
        # Speed hold.
        err = par[P_VREF] - forward
        st[S_INTEG] += err * h
        fmax = par[P_FMAX]
        if par[P_KI] > 0.0:
            lim = fmax / (par[P_MASS] * par[P_KI])
            st[S_INTEG] = min(max(st[S_INTEG], -lim), lim)
        force = par[P_MASS] * (par[P_KP] * err + par[P_KI] * st[S_INTEG])
        force = min(max(force, -fmax), fmax)
    else:
        # Drive/brake actuator: the demand, limited, through a first-order lag.
        demand = par[P_MASS] * min(max(par[P_ACCEL_CMD], -par[P_BRAKE_MAX]), par[P_DRIVE_MAX])
        st[S_FORCE] += drive_lag * (demand - st[S_FORCE])
        force = st[S_FORCE]
        if force < 0.0:
            # A brake opposes the motion and holds the car at standstill instead of pushing
            # it backwards: near rest its force is that of a stiff damper whose full force
            # (the largest brake force) is reached at P_HOLD_SPEED, never more than demanded.
            hold = par[P_MASS] * par[P_BRAKE_MAX] * abs(forward) / par[P_HOLD_SPEED]
            force = -min(-force, hold) if forward >= 0.0 else min(-force, hold)
    torque = 0.25 * force * par[P_RADIUS]
    for i in range(4):
        qfrc[idx[I_SPIN + i]] = torque

    if idx[I_TYRES] != 0:
        root_com = subtree_com[ch]
        radius = par[P_RADIUS]
        for i in range(4):
            b, k = idx[I_WHEEL + i], idx[I_KNUCKLE + i]
            # Wheel heading in the road plane (flat road, normal +z).
            hx, hy = xmat[k, 0], xmat[k, 3]
            hn = math.sqrt(hx * hx + hy * hy)
            hx /= hn
            hy /= hn
            # Velocity of the wheel centre, then of the contact point moving with the knuckle.
            rx = xpos[b, 0] - root_com[0]
            ry = xpos[b, 1] - root_com[1]
            rz = xpos[b, 2] - root_com[2]
            wx, wy, wz = cvel[b, 0], cvel[b, 1], cvel[b, 2]
            vcx = cvel[b, 3] + wy * rz - wz * ry
            vcy = cvel[b, 4] + wz * rx - wx * rz
            dz = -xpos[b, 2]  # contact point directly below the centre, on the road
            vpx = vcx + cvel[k, 1] * dz
            vpy = vcy - cvel[k, 0] * dz
            kappa_t[i], alpha_t[i], fx, fy = wheel_step(
                kappa_t[i], alpha_t[i], vpx * hx + vpy * hy, -vpx * hy + vpy * hx,
                qvel[idx[I_SPIN + i]], radius, fz[i], tyre_p[i], damping[i, 0],
                damping[i, 1], h,
            )  # fmt: skip
            f0 = fx * hx - fy * hy
            f1 = fx * hy + fy * hx
            xfrc[b, 0] = f0
            xfrc[b, 1] = f1
            xfrc[b, 2] = 0.0
            # Moment of the force at the contact point about the wheel centre: (0, 0, dz) × f.
            xfrc[b, 3] = -dz * f1
            xfrc[b, 4] = dz * f0
            xfrc[b, 5] = 0.0


@numba.njit(cache=True)
def _lags(h: float, par: np.ndarray) -> tuple[float, float, float]:
    """The steering lag, the drive lag and the steering rate limit per physics step."""
    lag = 1.0 - math.exp(-h / par[P_TAU]) if par[P_TAU] > 0.0 else 1.0
    drive_lag = 1.0 - math.exp(-h / par[P_DRIVE_TAU]) if par[P_DRIVE_TAU] > 0.0 else 1.0
    return lag, drive_lag, par[P_RATE] * h


@numba.njit(cache=True)
def advance(
    step1: int,
    step2: int,
    m_addr: int,
    d_addr: int,
    commands: np.ndarray,
    h: float,
    idx: np.ndarray,
    par: np.ndarray,
    st: np.ndarray,
    kappa_t: np.ndarray,
    alpha_t: np.ndarray,
    fz: np.ndarray,
    tyre_p: np.ndarray,
    damping: np.ndarray,
    qvel: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    cvel: np.ndarray,
    subtree_com: np.ndarray,
    xfrc: np.ndarray,
    qfrc: np.ndarray,
    ctrl: np.ndarray,
    sensordata: np.ndarray,
) -> int:
    """Run ``len(commands)`` physics steps; see the module docstring. Arrays are MuJoCo's own.

    Returns:
        0, or 1 + the index of the first step after which the velocities were not finite.
    """
    lag, drive_lag, rate_step = _lags(h, par)
    bad = 0
    for n in range(commands.shape[0]):
        _steer(commands[n], lag, rate_step, idx, par, st, ctrl)
        _call_md(step1, m_addr, d_addr)
        _forces(
            h, drive_lag, 0, idx, par, st, kappa_t, alpha_t, fz, tyre_p, damping, qvel, xpos,
            xmat, cvel, subtree_com, xfrc, qfrc,
        )  # fmt: skip
        _call_md(step2, m_addr, d_addr)
        for i in range(4):
            fz[i] = sensordata[idx[I_TOUCH + i]]
        if bad == 0 and not math.isfinite(np.sum(qvel)):
            bad = n + 1
    return bad


@numba.njit(cache=True)
def advance_fleet(
    step1: int,
    step2: int,
    m_addr: int,
    d_addr: int,
    commands: np.ndarray,
    h: float,
    free: np.ndarray,
    idx: np.ndarray,
    par: np.ndarray,
    st: np.ndarray,
    kappa_t: np.ndarray,
    alpha_t: np.ndarray,
    fz: np.ndarray,
    tyre_p: np.ndarray,
    damping: np.ndarray,
    qvel: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    cvel: np.ndarray,
    subtree_com: np.ndarray,
    xfrc: np.ndarray,
    qfrc: np.ndarray,
    ctrl: np.ndarray,
    sensordata: np.ndarray,
) -> int:
    """:func:`advance` for N cars of one model: one ``mj_step1`` / ``mj_step2`` per step for all.

    Every per-car array has the car as its first axis (``commands`` (N, steps), ``idx`` (N,
    N_INT), ``par`` (N, N_PAR), ``st`` (N, N_STATE), ``kappa_t``, ``alpha_t``, ``fz`` (N, 4),
    ``tyre_p`` (N, 4, N_PARAMS), ``damping`` (N, 4, 2)); ``free`` (N,) is the dof address of
    each car's free joint; the indices in ``idx`` are the model's own.

    Returns:
        0, or 1 + the index of the first step after which the velocities were not finite.
    """
    n_cars = commands.shape[0]
    lags = np.empty((n_cars, 3))
    for c in range(n_cars):
        lags[c, 0], lags[c, 1], lags[c, 2] = _lags(h, par[c])
    bad = 0
    for n in range(commands.shape[1]):
        for c in range(n_cars):
            _steer(commands[c, n], lags[c, 0], lags[c, 2], idx[c], par[c], st[c], ctrl)
        _call_md(step1, m_addr, d_addr)
        for c in range(n_cars):
            _forces(
                h, lags[c, 1], free[c], idx[c], par[c], st[c], kappa_t[c], alpha_t[c], fz[c],
                tyre_p[c], damping[c], qvel, xpos, xmat, cvel, subtree_com, xfrc, qfrc,
            )  # fmt: skip
        _call_md(step2, m_addr, d_addr)
        for c in range(n_cars):
            for i in range(4):
                fz[c, i] = sensordata[idx[c, I_TOUCH + i]]
        if bad == 0 and not math.isfinite(np.sum(qvel)):
            bad = n + 1
    return bad


@numba.njit(cache=True)
def project(
    px: float,
    py: float,
    hint: int,
    window: int,
    x: np.ndarray,
    y: np.ndarray,
    s: np.ndarray,
    heading: np.ndarray,
) -> tuple[int, float, float, float]:
    """:meth:`ReferencePath.project` in machine code: (index, s [m], offset [m], heading [rad]).

    Searches ``window`` samples either side of ``hint`` (the whole path when ``hint`` < 0).
    """
    n = x.shape[0]
    lo, hi = (0, n) if hint < 0 else (max(hint - window, 0), min(hint + window, n))
    best, i = np.inf, lo
    for j in range(lo, hi):
        d2 = (x[j] - px) ** 2 + (y[j] - py) ** 2
        if d2 < best:
            best, i = d2, j
    c, sn = math.cos(heading[i]), math.sin(heading[i])
    ex, ey = px - x[i], py - y[i]
    station = min(max(s[i] + ex * c + ey * sn, 0.0), s[n - 1])
    return i, station, -ex * sn + ey * c, np.interp(station, s, heading)


def yaw_of(q: np.ndarray) -> float:
    """Yaw [rad] of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_angle(a: float) -> float:
    """``a`` [rad] wrapped into [-π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


__all__ = [
    "MUJOCO_MESSAGE",
    "advance",
    "advance_fleet",
    "entry_points",
    "project",
    "wrap_angle",
    "yaw_of",
]
