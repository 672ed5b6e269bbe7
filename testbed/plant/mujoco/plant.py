"""The MuJoCo SUV as a plant: tyre forces, steering actuator, speed hold, path-frame sensor.

One control period is one call of a numba kernel that runs every physics step of the period in
machine code: the steering actuator (rate limit, first-order lag; the dead time is applied to the
command before it), MuJoCo's ``mj_step1``, the drive torque of the speed hold, the Magic Formula
tyre forces of :mod:`testbed.plant.tyre` at the four contacts, and ``mj_step2``. MuJoCo's own
functions are called from the kernel through their C entry points, so that a physics step costs
little more than MuJoCo's own step.

Tyre forces are evaluated after ``mj_step1`` from the current positions and velocities and the
normal loads of the previous step (MuJoCo's touch sensors read after ``mj_step2``): the 2 ms lag of
the load is far below the load-transfer time scales.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from testbed.config.params import BodyParams, VehicleParams
from testbed.plant import suv
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.road import ReferencePath
from testbed.plant.tyre import N_PARAMS, TyreParams, param_array, wheel_step

TyreMode = Literal["magic-formula", "native"]


@dataclass(frozen=True)
class SteeringActuator:
    """An electric power steering seen from the road wheels.

    Command → dead time → rate limit → first-order lag (all three time-invariant, so the order of
    the dead time among them does not matter).

    Attributes:
        rate_limit: largest road-wheel steering rate [rad/s].
        time_constant: first-order lag [s]; 0 for none.
        dead_time: pure delay [s]; rounded to whole physics steps.
        max_angle: largest road-wheel angle of the bicycle model [rad].
    """

    rate_limit: float = 1.0
    time_constant: float = 0.05
    dead_time: float = 0.0
    max_angle: float = 0.6

    def __post_init__(self) -> None:
        for name in ("rate_limit", "max_angle"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"steering.{name}: must be a finite number > 0, got {value!r}")
        for name in ("time_constant", "dead_time"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"steering.{name}: must be a finite number >= 0, got {value!r}")

    @classmethod
    def from_body(cls, body: BodyParams) -> SteeringActuator:
        """The actuator documented in a parameter set's body table."""
        return cls(
            body.steer_rate_max, body.steer_time_constant, body.steer_dead_time, body.steer_max
        )


@dataclass(frozen=True)
class SpeedHold:
    """PI drive-torque controller holding the longitudinal speed; torque split to four wheels.

    The force demand is m (k_p e + k_i ∫e) with e the speed error, limited to μ m g.

    Attributes:
        kp: proportional gain [1/s].
        ki: integral gain [1/s^2].
    """

    kp: float = 2.0
    ki: float = 1.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"speed_hold.{name}: must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class Timing:
    """Physics step and control period, the second an integer multiple of the first.

    Attributes:
        control_period: T_c [s].
        physics_step: MuJoCo time step [s].
    """

    control_period: float = 0.05
    physics_step: float = 0.002

    def __post_init__(self) -> None:
        for name in ("control_period", "physics_step"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0 s, got {value!r}")
        ratio = self.control_period / self.physics_step
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(
                f"control_period: {self.control_period} s must be an integer multiple of "
                f"physics_step {self.physics_step} s"
            )

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return round(self.control_period / self.physics_step)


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


def _mujoco_entry_points() -> tuple[int, int]:
    """Addresses of ``mj_step1`` and ``mj_step2`` in the library the bindings use."""
    pkg = Path(mujoco.__file__).parent
    candidates = sorted(pkg.glob("libmujoco.so*")) + sorted(pkg.glob("libmujoco*.dylib"))
    if not candidates:
        raise RuntimeError(f"libmujoco not found next to the mujoco bindings in {pkg}")
    lib = ctypes.CDLL(str(candidates[-1]))
    step1 = ctypes.cast(lib.mj_step1, ctypes.c_void_p).value
    step2 = ctypes.cast(lib.mj_step2, ctypes.c_void_p).value
    assert step1 is not None and step2 is not None
    return step1, step2


# MuJoCo's last warning text. Numerical trouble is reported through each plant's `warning` (and
# so in a run's metrics); a sweep must not litter the working directory with MuJoCo's log file
# (MUJOCO_LOG.TXT). A handler the user set is left alone.
_MUJOCO_MESSAGE: list[str] = []


def _keep_mujoco_warning(message: str) -> None:
    """Keep MuJoCo's warning text instead of writing it to MUJOCO_LOG.TXT."""
    _MUJOCO_MESSAGE[:] = [message]


if mujoco.get_mju_user_warning() is None:
    mujoco.set_mju_user_warning(_keep_mujoco_warning)


# Layout of the kernel's integer index array.
_I_WHEEL, _I_KNUCKLE, _I_SPIN, _I_TOUCH = 0, 4, 8, 12
_I_CTRL_FL, _I_CTRL_FR, _I_CHASSIS, _I_TYRES, _N_INT = 16, 17, 18, 19, 20
# Layout of the kernel's parameter array.
(
    _P_RATE,
    _P_TAU,
    _P_MAX,
    _P_WB,
    _P_HALF_TRACK,
    _P_VREF,
    _P_KP,
    _P_KI,
    _P_MASS,
    _P_RADIUS,
    _P_FMAX,
    _N_PAR,
) = range(12)
# Layout of the kernel's actuator/controller state.
_S_RATE, _S_DELTA, _S_INTEG, _N_STATE = 0, 1, 2, 3


@numba.njit(cache=True)
def _advance(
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
    lag = 1.0 - math.exp(-h / par[_P_TAU]) if par[_P_TAU] > 0.0 else 1.0
    rate_step = par[_P_RATE] * h
    wb, half_t = par[_P_WB], par[_P_HALF_TRACK]
    ch = idx[_I_CHASSIS]
    bad = 0
    for n in range(commands.shape[0]):
        # Steering actuator and Ackermann geometry.
        u = min(max(commands[n], -par[_P_MAX]), par[_P_MAX])
        st[_S_RATE] += min(max(u - st[_S_RATE], -rate_step), rate_step)
        st[_S_DELTA] += lag * (st[_S_RATE] - st[_S_DELTA])
        t = math.tan(st[_S_DELTA])
        ctrl[idx[_I_CTRL_FL]] = math.atan(wb * t / (wb - half_t * t))
        ctrl[idx[_I_CTRL_FR]] = math.atan(wb * t / (wb + half_t * t))

        _call_md(step1, m_addr, d_addr)

        # Speed hold: forward speed of the chassis along its heading.
        cx, cy = xmat[ch, 0], xmat[ch, 3]
        norm = math.sqrt(cx * cx + cy * cy)
        forward = (qvel[0] * cx + qvel[1] * cy) / norm
        err = par[_P_VREF] - forward
        st[_S_INTEG] += err * h
        fmax = par[_P_FMAX]
        if par[_P_KI] > 0.0:
            lim = fmax / (par[_P_MASS] * par[_P_KI])
            st[_S_INTEG] = min(max(st[_S_INTEG], -lim), lim)
        force = par[_P_MASS] * (par[_P_KP] * err + par[_P_KI] * st[_S_INTEG])
        force = min(max(force, -fmax), fmax)
        torque = 0.25 * force * par[_P_RADIUS]
        for i in range(4):
            qfrc[idx[_I_SPIN + i]] = torque

        if idx[_I_TYRES] != 0:
            root_com = subtree_com[ch]
            radius = par[_P_RADIUS]
            for i in range(4):
                b, k = idx[_I_WHEEL + i], idx[_I_KNUCKLE + i]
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
                    qvel[idx[_I_SPIN + i]], radius, fz[i], tyre_p[i], damping[i, 0],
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

        _call_md(step2, m_addr, d_addr)

        for i in range(4):
            fz[i] = sensordata[idx[_I_TOUCH + i]]
        if bad == 0 and not math.isfinite(np.sum(qvel)):
            bad = n + 1
    return bad


@numba.njit(cache=True)
def _project(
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


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


_LOW_SPEED_ZETA = 0.5  # damping ratio of the tyre's standstill spring modes
_SETTLE_TIME = 1.0  # [s] at rest, to find the static ride height once per plant


class MujocoPlant:
    """The MuJoCo SUV on a reference path, with the interface of :class:`testbed.plant.Plant`.

    The car starts at the path's pose at ``initial.s``, ``initial.offset`` to the left and
    ``initial.heading`` off the path, at static ride height, already at ``speed`` with its wheels
    rolling; a drive-torque controller holds the speed.

    Measurement, true and noisy: β (side-slip of the CG velocity against the heading, 0 below
    0.1 m/s where it is undefined), r (yaw rate), ψ_L = yaw − path heading at the CG's projection,
    y_L = signed offset from the path of the preview point ``l_s`` ahead of the CG along the
    heading [rad, rad/s, rad, m]; white Gaussian noise of ``noise.std`` seeded by :meth:`reset`.

    Args:
        vehicle: parameter set.
        path: reference path.
        speed: scenario speed [m/s], >= 0.
        noise: sensor noise.
        initial: initial condition relative to the path.
        control_period: T_c [s].
        physics_step: MuJoCo step [s]; T_c must be an integer multiple of it.
        tyre_mode: ``magic-formula`` or ``native`` (MuJoCo friction, for comparison).
        steering: steering actuator; from ``vehicle.body`` when None.
        speed_hold: drive-torque controller gains.
        tyre_overrides: Magic Formula parameters to override for all wheels (e.g. relaxation
            lengths); the cornering stiffnesses always follow the set's c_f, c_r.
        scene: MJCF scene holding the SUV.
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        path: ReferencePath,
        speed: float,
        noise: SensorNoise | None = None,
        initial: InitialCondition | None = None,
        control_period: float = 0.05,
        physics_step: float = 0.002,
        tyre_mode: TyreMode = "magic-formula",
        steering: SteeringActuator | None = None,
        speed_hold: SpeedHold | None = None,
        tyre_overrides: dict[str, float] | None = None,
        scene: str | Path = suv.SCENE_XML,
    ) -> None:
        if not (math.isfinite(speed) and speed >= 0):
            raise ValueError(f"speed: must be a finite number >= 0 m/s, got {speed!r}")
        if tyre_mode not in ("magic-formula", "native"):
            raise ValueError(f"tyre_mode: must be 'magic-formula' or 'native', got {tyre_mode!r}")
        self.timing = Timing(control_period, physics_step)
        self.dt = self.timing.control_period
        self.speed = float(speed)
        self.path = path
        self.vehicle = vehicle
        self.noise = noise if noise is not None else SensorNoise()
        self.initial = initial if initial is not None else InitialCondition()
        self.tyre_mode = tyre_mode
        self.steering = (
            steering if steering is not None else SteeringActuator.from_body(vehicle.body)
        )
        self.speed_hold = speed_hold if speed_hold is not None else SpeedHold()
        self.model = suv.build_model(vehicle, scene, tyre_mode, physics_step, path)
        self.data = mujoco.MjData(self.model)
        self.layout = suv.layout(vehicle)
        self._entry = _mujoco_entry_points()
        d = self.data
        # The arrays live in MjData's fixed buffer: one set of views serves every step.
        self._m_addr, self._d_addr = self.model._address, d._address
        self._views = (
            d.qvel,
            d.xpos,
            d.xmat,
            d.cvel,
            d.subtree_com,
            d.xfrc_applied,
            d.qfrc_applied,
            d.ctrl,
            d.sensordata,
        )
        self._setup_kernel_arrays(tyre_overrides or {})
        self._std = np.asarray(self.noise.std)
        path_arrays = (path.x, path.y, path.s, path.heading)
        self._path_arrays = tuple(np.ascontiguousarray(a, dtype=float) for a in path_arrays)
        # The same ±10 m search window as ReferencePath.project.
        self._window = int(10.0 / float(np.mean(np.diff(path.s)))) + 2
        self._rng = np.random.default_rng(0)
        self._dead = round(self.steering.dead_time / physics_step)
        self._settle()
        self.reset(0)

    # --- construction ---------------------------------------------------------------------

    def _setup_kernel_arrays(self, overrides: dict[str, float]) -> None:
        m, v, body = self.model, self.vehicle, self.vehicle.body
        name = mujoco.mjtObj
        idx = np.zeros(_N_INT, dtype=np.int64)
        for i, c in enumerate(suv.CORNERS):
            idx[_I_WHEEL + i] = mujoco.mj_name2id(m, name.mjOBJ_BODY, f"wheel_{c}")
            idx[_I_KNUCKLE + i] = mujoco.mj_name2id(m, name.mjOBJ_BODY, f"knuckle_{c}")
            jnt = mujoco.mj_name2id(m, name.mjOBJ_JOINT, f"spin_{c}")
            idx[_I_SPIN + i] = m.jnt_dofadr[jnt]
            sensor = mujoco.mj_name2id(m, name.mjOBJ_SENSOR, f"load_{c}")
            idx[_I_TOUCH + i] = m.sensor_adr[sensor]
        idx[_I_CTRL_FL] = mujoco.mj_name2id(m, name.mjOBJ_ACTUATOR, "steer_fl")
        idx[_I_CTRL_FR] = mujoco.mj_name2id(m, name.mjOBJ_ACTUATOR, "steer_fr")
        idx[_I_CHASSIS] = mujoco.mj_name2id(m, name.mjOBJ_BODY, "chassis")
        idx[_I_TYRES] = 1 if self.tyre_mode == "magic-formula" else 0
        self._idx = idx
        self._spin_qpos = np.array(
            [
                m.jnt_qposadr[mujoco.mj_name2id(m, name.mjOBJ_JOINT, f"spin_{c}")]
                for c in suv.CORNERS
            ]
        )

        par = np.zeros(_N_PAR)
        par[_P_RATE] = self.steering.rate_limit
        par[_P_TAU] = self.steering.time_constant
        par[_P_MAX] = self.steering.max_angle
        par[_P_WB] = v.lateral.wheelbase
        par[_P_HALF_TRACK] = body.track_front / 2
        par[_P_VREF] = self.speed
        par[_P_KP] = self.speed_hold.kp
        par[_P_KI] = self.speed_hold.ki
        par[_P_MASS] = v.lateral.m
        par[_P_RADIUS] = body.wheel_radius
        par[_P_FMAX] = body.mu * v.lateral.m * suv.GRAVITY
        self._par = par

        loads = self.layout.wheel_load
        lat = v.lateral
        front = TyreParams.for_axle(lat.c_f, 2 * loads[0], body.mu, **overrides)
        rear = TyreParams.for_axle(lat.c_r, 2 * loads[2], body.mu, **overrides)
        self.tyres = (front, front, rear, rear)
        self._tyre_p = param_array(list(self.tyres))
        assert self._tyre_p.shape == (4, N_PARAMS)
        # Low-speed damping: a fraction of the critical damping of the standstill tyre springs,
        # against the spin inertia (longitudinal) and a quarter of the car (lateral).
        damping = np.zeros((4, 2))
        m_spin = body.wheel_inertia / body.wheel_radius**2
        for i, p in enumerate(self.tyres):
            k_x = p.p_kx * p.fz0 / p.sigma_kappa
            k_y = float(p.cornering_stiffness(p.fz0)) / p.sigma_alpha
            damping[i, 0] = 2 * _LOW_SPEED_ZETA * math.sqrt(k_x * m_spin)
            damping[i, 1] = 2 * _LOW_SPEED_ZETA * math.sqrt(k_y * lat.m / 4)
        self._damping = damping

    def _settle(self) -> None:
        """Let the car settle at rest once; :meth:`reset` starts from this ride height."""
        d = self.data
        mujoco.mj_resetData(self.model, d)
        self._reset_internal(self.layout.wheel_load.copy())
        vref = self._par[_P_VREF]
        self._par[_P_VREF] = 0.0
        n = round(_SETTLE_TIME / self.timing.physics_step)
        self._run(np.zeros(n))
        self._par[_P_VREF] = vref
        self._rest_qpos = d.qpos.copy()
        self._rest_fz = self._fz.copy()

    def _reset_internal(self, fz: np.ndarray) -> None:
        self._st = np.zeros(_N_STATE)
        self._kappa = np.zeros(4)
        self._alpha = np.zeros(4)
        self._fz = fz
        # Commands of the physics steps ahead: the first `dead` entries are those already sent.
        self._queue = np.zeros(self._dead + self.timing.substeps)
        self._commands = np.zeros(self.timing.substeps)
        self._k = 0
        self._warning: str | None = None
        self._warn_counts = self.data.warning.number.copy()
        self._cache: np.ndarray | None = None
        self._station = 0.0
        self._hint = -1
        self._hint_preview = -1

    def _run(self, commands: np.ndarray) -> int:
        return _advance(
            self._entry[0],
            self._entry[1],
            self._m_addr,
            self._d_addr,
            commands,
            self.timing.physics_step,
            self._idx,
            self._par,
            self._st,
            self._kappa,
            self._alpha,
            self._fz,
            self._tyre_p,
            self._damping,
            *self._views,
        )

    # --- the Plant interface ----------------------------------------------------------------

    def reset(self, seed: int) -> None:
        """Return to the initial condition; reseed the sensor noise with ``seed``."""
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        self._rng = np.random.default_rng(seed)
        self._reset_internal(self._rest_fz.copy())
        ic = self.initial
        px, py, heading = self.path.pose_at(ic.s, ic.offset)
        yaw = heading + ic.heading
        qpos = self._rest_qpos.copy()
        qpos[0], qpos[1] = px, py
        rest_yaw = _yaw(qpos[3:7])
        turn = np.array([math.cos((yaw - rest_yaw) / 2), 0.0, 0.0, math.sin((yaw - rest_yaw) / 2)])
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, turn, qpos[3:7])
        qpos[3:7] = quat
        d.qpos[:] = qpos
        d.qvel[:] = 0.0
        d.qvel[0] = self.speed * math.cos(yaw)
        d.qvel[1] = self.speed * math.sin(yaw)
        spin_dof = self._idx[_I_SPIN : _I_SPIN + 4]
        d.qvel[spin_dof] = self.speed / self.vehicle.body.wheel_radius
        mujoco.mj_forward(m, d)

    def step(self, steering: float) -> None:
        """Advance one control period with ``steering`` [rad] commanded at the actuator."""
        n = self.timing.substeps
        command = float(steering) if math.isfinite(steering) else 0.0
        commands, queue, dead = self._commands, self._queue, self._dead
        if dead:
            queue[dead:] = command
            commands[:] = queue[:n]
            queue[:dead] = queue[n:]  # numpy copies overlapping slices correctly
        else:
            commands.fill(command)
        bad = self._run(commands)
        self._k += 1
        self._cache = None
        if self._warning is None:
            self._check(steering, bad)

    def _check(self, steering: float, bad: int) -> None:
        counts = self.data.warning.number
        t = self._k * self.dt
        if np.any(counts > self._warn_counts):
            kind = mujoco.mjtWarning(int(np.argmax(counts > self._warn_counts))).name
            self._warning = f"MuJoCo warning {kind} in the period ending at t = {t:.3f} s"
            if _MUJOCO_MESSAGE:
                self._warning += f": {_MUJOCO_MESSAGE.pop()}"
        elif bad:
            t_bad = t - self.dt + bad * self.timing.physics_step
            self._warning = f"non-finite velocities at t = {t_bad:.3f} s"
        elif not math.isfinite(steering):
            self._warning = f"non-finite steering command at t = {t:.3f} s"

    def _compute(self) -> np.ndarray:
        d = self.data
        x, y = float(d.qpos[0]), float(d.qpos[1])
        q = d.qpos[3:7]
        yaw = _yaw(q)
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = float(d.qvel[0]), float(d.qvel[1])
        forward, lateral = c * vx + s * vy, -s * vx + c * vy
        beta = math.atan2(lateral, forward) if forward > 0.1 else 0.0
        w, qx, qy, qz = q
        # Yaw rate: world-z component of the body-frame angular velocity.
        row = (2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy))
        r = row[0] * d.qvel[3] + row[1] * d.qvel[4] + row[2] * d.qvel[5]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return np.full(4, np.nan)
        arrays = self._path_arrays
        i, station, _, path_heading = _project(x, y, self._hint, self._window, *arrays)
        ls = self.vehicle.lateral.l_s
        j, _, y_l, _ = _project(x + ls * c, y + ls * s, self._hint_preview, self._window, *arrays)
        self._hint, self._hint_preview, self._station = i, j, station
        return np.array([beta, r, _wrap(yaw - path_heading), y_l])

    def state(self) -> np.ndarray:
        """True [β, r, ψ_L, y_L] (4,) [rad, rad/s, rad, m]."""
        if self._cache is None:
            self._cache = self._compute()
        return self._cache.copy()

    def measure(self) -> np.ndarray:
        """Noisy [β, r, ψ_L, y_L] (4,) [rad, rad/s, rad, m]."""
        return self.state() + self._std * self._rng.standard_normal(4)

    def pose(self) -> tuple[float, float, float]:
        """World pose (x [m], y [m], yaw [rad]) of the CG."""
        d = self.data
        return float(d.qpos[0]), float(d.qpos[1]), _yaw(d.qpos[3:7])

    def station(self) -> float:
        """Arc length of the CG's projection on the path [m]."""
        self.state()
        return self._station

    @property
    def steering_applied(self) -> float:
        """Road-wheel angle of the bicycle model after the actuator's dynamics [rad]."""
        return float(self._st[_S_DELTA])

    @property
    def warning(self) -> str | None:
        """A description of numerical trouble since reset (NaN, MuJoCo warnings), else None."""
        return self._warning

    # --- extras for tests, identification and recording ---------------------------------------

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._k * self.dt

    def forward_speed(self) -> float:
        """Speed of the CG along the heading [m/s]."""
        d = self.data
        yaw = _yaw(d.qpos[3:7])
        return float(math.cos(yaw) * d.qvel[0] + math.sin(yaw) * d.qvel[1])

    def wheel_loads(self) -> np.ndarray:
        """Normal loads (4,) of the tyres fl, fr, rl, rr at the last step [N]."""
        return self._fz.copy()

    @property
    def low_speed_damping(self) -> np.ndarray:
        """Low-speed damping (4, 2) of the tyres, longitudinal and lateral [N s/m]."""
        return self._damping.copy()

    def tyre_slips(self) -> tuple[np.ndarray, np.ndarray]:
        """Transient slips (κ' (4,) [-], α' (4,) [rad]) of the tyres fl, fr, rl, rr."""
        return self._kappa.copy(), self._alpha.copy()

    def spin_rates(self) -> np.ndarray:
        """Wheel spin rates (4,) fl, fr, rl, rr [rad/s]."""
        return self.data.qvel[self._idx[_I_SPIN : _I_SPIN + 4]].copy()


__all__ = ["MujocoPlant", "SpeedHold", "SteeringActuator", "Timing"]
