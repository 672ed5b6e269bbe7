"""The MuJoCo SUV as a plant: tyre forces, steering, speed hold or drive/brake, path sensor.

One control period is one call of the compiled kernel (:mod:`testbed.plant.mujoco.kernel`).
Tyre forces are evaluated after ``mj_step1`` from the current positions and velocities and the
normal loads of the previous step (MuJoCo's touch sensors read after ``mj_step2``): the 2 ms lag of
the load is far below the load-transfer time scales.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from testbed.params import VehicleParams
from testbed.plant import suv
from testbed.plant.base import InitialCondition, SensorNoise
from testbed.plant.mujoco import kernel
from testbed.plant.mujoco.actuators import DriveBrake, SpeedHold, SteeringActuator, Timing
from testbed.plant.road import ReferencePath
from testbed.plant.tyre import N_PARAMS, TYRE_MODES, TyreMode, TyreParams, param_array

# The warnings on which MuJoCo resets the simulation state (mj_checkPos/Vel/Acc): after one, the
# car is back at its model's initial pose and the run measures nothing.
RESETTING_WARNINGS = frozenset(
    {
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADQACC,
    }
)
_LOW_SPEED_ZETA = 0.5  # damping ratio of the tyre's standstill spring modes
_SETTLE_TIME = 1.0  # [s] at rest, to find the static ride height once per plant
# 1σ of the longitudinal measurement [v, a_x] [m/s, m/s^2]: GNSS/INS velocity and accelerometer.
LONGITUDINAL_NOISE_STD = (0.02, 0.05)


class MujocoPlant:
    """The MuJoCo SUV on a reference path, with the interface of :class:`testbed.plant.Plant`.

    The car starts at the path's pose at ``initial.s``, ``initial.offset`` to the left and
    ``initial.heading`` off the path, at static ride height, already at ``speed`` with its wheels
    rolling; a drive-torque controller holds the speed (its target can be moved with
    :meth:`set_speed_target`), or, with ``drive`` given, a drive/brake actuator follows the
    acceleration demand passed to :meth:`step`.

    Longitudinal measurement (:meth:`longitudinal`, :meth:`measure_longitudinal`): v, the speed
    of the CG along the heading, and a_x, its mean rate of change over the last control period
    [m/s, m/s^2]; noise of :data:`LONGITUDINAL_NOISE_STD` from a stream of its own, so that the
    lateral measurement's noise is the same with and without it.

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
        drive: the drive/brake actuator; None for the speed hold.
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
        drive: DriveBrake | None = None,
        tyre_overrides: dict[str, float] | None = None,
        scene: str | Path = suv.SCENE_XML,
    ) -> None:
        self._configure(
            vehicle, path, speed, noise, initial, control_period, physics_step, tyre_mode,
            steering, speed_hold, drive, tyre_overrides,
        )  # fmt: skip
        self.model = suv.build_model(vehicle, scene, tyre_mode, physics_step, path)
        self.data = mujoco.MjData(self.model)
        self._attach()
        self._settle()
        self.reset(0)

    def _configure(
        self,
        vehicle: VehicleParams,
        path: ReferencePath,
        speed: float,
        noise: SensorNoise | None,
        initial: InitialCondition | None,
        control_period: float,
        physics_step: float,
        tyre_mode: TyreMode,
        steering: SteeringActuator | None,
        speed_hold: SpeedHold | None,
        drive: DriveBrake | None,
        tyre_overrides: dict[str, float] | None,
    ) -> None:
        """Check and keep the arguments of the constructor (all but the scene)."""
        if not (math.isfinite(speed) and speed >= 0):
            raise ValueError(f"speed: must be a finite number >= 0 m/s, got {speed!r}")
        if tyre_mode not in TYRE_MODES:
            raise ValueError(f"tyre_mode: got {tyre_mode!r}; allowed: {', '.join(TYRE_MODES)}")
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
        self.drive = drive
        self._tyre_overrides = dict(tyre_overrides or {})

    def _attach(self, prefix: str = "") -> None:
        """Find the car of ``prefix`` in the model and lay out its kernel's arrays."""
        self.layout = suv.layout(self.vehicle)
        self._entry = kernel.entry_points()
        d, m = self.data, self.model
        chassis = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}chassis")
        joints = [j for j in range(m.njnt) if m.body_rootid[m.jnt_bodyid[j]] == chassis]
        sizes = {int(mujoco.mjtJoint.mjJNT_FREE): (7, 6), int(mujoco.mjtJoint.mjJNT_BALL): (4, 3)}
        q0, v0 = int(m.jnt_qposadr[joints[0]]), int(m.jnt_dofadr[joints[0]])
        nq = sum(sizes.get(int(m.jnt_type[j]), (1, 1))[0] for j in joints)
        nv = sum(sizes.get(int(m.jnt_type[j]), (1, 1))[1] for j in joints)
        q1, v1 = q0 + nq, v0 + nv
        # The car's own slices of qpos and qvel (all of them for a car alone).
        self._qslice, self._vslice = slice(q0, q1), slice(v0, v1)
        self._qpos, self._qvel = d.qpos[q0:q1], d.qvel[v0:v1]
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
        self._setup_kernel_arrays(self._tyre_overrides, prefix)
        self._std = np.asarray(self.noise.std)
        path = self.path
        path_arrays = (path.x, path.y, path.s, path.heading)
        self._path_arrays = tuple(np.ascontiguousarray(a, dtype=float) for a in path_arrays)
        # The same ±10 m search window as ReferencePath.project.
        self._window = int(10.0 / float(np.mean(np.diff(path.s)))) + 2
        self._rng = np.random.default_rng(0)
        self._dead = round(self.steering.dead_time / self.timing.physics_step)

    # --- construction ---------------------------------------------------------------------

    def _setup_kernel_arrays(self, overrides: dict[str, float], prefix: str = "") -> None:
        m, v, body = self.model, self.vehicle, self.vehicle.body
        name = mujoco.mjtObj

        def find(kind: mujoco.mjtObj, what: str) -> int:
            return mujoco.mj_name2id(m, kind, prefix + what)

        idx = np.zeros(kernel.N_INT, dtype=np.int64)
        for i, c in enumerate(suv.CORNERS):
            idx[kernel.I_WHEEL + i] = find(name.mjOBJ_BODY, f"wheel_{c}")
            idx[kernel.I_KNUCKLE + i] = find(name.mjOBJ_BODY, f"knuckle_{c}")
            idx[kernel.I_SPIN + i] = m.jnt_dofadr[find(name.mjOBJ_JOINT, f"spin_{c}")]
            idx[kernel.I_TOUCH + i] = m.sensor_adr[find(name.mjOBJ_SENSOR, f"load_{c}")]
        idx[kernel.I_CTRL_FL] = find(name.mjOBJ_ACTUATOR, "steer_fl")
        idx[kernel.I_CTRL_FR] = find(name.mjOBJ_ACTUATOR, "steer_fr")
        idx[kernel.I_CHASSIS] = find(name.mjOBJ_BODY, "chassis")
        idx[kernel.I_TYRES] = 1 if self.tyre_mode == "magic-formula" else 0
        self._idx = idx
        self._spin_qpos = np.array(
            [m.jnt_qposadr[find(name.mjOBJ_JOINT, f"spin_{c}")] for c in suv.CORNERS]
        )

        par = np.zeros(kernel.N_PAR)
        par[kernel.P_RATE] = self.steering.rate_limit
        par[kernel.P_TAU] = self.steering.time_constant
        par[kernel.P_MAX] = self.steering.max_angle
        par[kernel.P_WB] = v.lateral.wheelbase
        par[kernel.P_HALF_TRACK] = body.track_front / 2
        par[kernel.P_VREF] = self.speed
        par[kernel.P_KP] = self.speed_hold.kp
        par[kernel.P_KI] = self.speed_hold.ki
        par[kernel.P_MASS] = v.lateral.m
        par[kernel.P_RADIUS] = body.wheel_radius
        par[kernel.P_FMAX] = body.mu * v.lateral.m * suv.GRAVITY
        if self.drive is not None:  # switched on after the settling, which uses the hold
            par[kernel.P_DRIVE_TAU] = self.drive.time_constant
            par[kernel.P_DRIVE_MAX] = self.drive.max_accel
            par[kernel.P_BRAKE_MAX] = self.drive.max_decel
            par[kernel.P_HOLD_SPEED] = self.drive.hold_speed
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
        mujoco.mj_resetData(self.model, self.data)
        vref = self._settle_start()
        self._run(np.zeros(round(_SETTLE_TIME / self.timing.physics_step)))
        self._settle_end(vref)

    def _settle_start(self) -> float:
        """Before settling: the car at rest on the speed hold; its speed target, kept."""
        self._reset_internal(self.layout.wheel_load.copy())
        vref = float(self._par[kernel.P_VREF])
        self._par[kernel.P_VREF] = 0.0
        return vref

    def _settle_end(self, vref: float) -> None:
        """After settling: keep the rest pose and loads, restore the speed target and drive."""
        self._par[kernel.P_VREF] = vref
        self._rest_qpos = self._qpos.copy()
        self._rest_fz = self._fz.copy()
        self._par[kernel.P_DRIVE_MODE] = 0.0 if self.drive is None else 1.0

    def _reset_internal(self, fz: np.ndarray) -> None:
        self._st = np.zeros(kernel.N_STATE)
        self._kappa = np.zeros(4)
        self._alpha = np.zeros(4)
        self._fz = fz
        # Commands of the physics steps ahead: the first `dead` entries are those already sent.
        self._queue = np.zeros(self._dead + self.timing.substeps)
        self._commands = np.zeros(self.timing.substeps)
        self._demand = np.zeros(self.timing.substeps)  # this period's demand, per physics step
        self._k = 0
        self._warning: str | None = None
        self._failed = False
        self._warn_counts = self.data.warning.number.copy()
        self._cache: np.ndarray | None = None
        self._station = 0.0
        self._hint = -1
        self._hint_preview = -1

    def _run(self, commands: np.ndarray) -> int:
        return kernel.advance(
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
        self._reset_data()
        self._rng = np.random.default_rng(seed)
        self._rng_long = np.random.default_rng((seed, 16))
        self._par[kernel.P_VREF] = self.speed
        self._par[kernel.P_ACCEL_CMD] = 0.0
        self._reset_internal(self._rest_fz.copy())
        ic = self.initial
        px, py, heading = self.path.pose_at(ic.s, ic.offset)
        yaw = heading + ic.heading
        qpos = self._rest_qpos.copy()
        qpos[0], qpos[1] = px, py
        rest_yaw = kernel.yaw_of(qpos[3:7])
        turn = np.array([math.cos((yaw - rest_yaw) / 2), 0.0, 0.0, math.sin((yaw - rest_yaw) / 2)])
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, turn, qpos[3:7])
        qpos[3:7] = quat
        self._qpos[:] = qpos
        self._qvel[:] = 0.0
        self._qvel[0] = self.speed * math.cos(yaw)
        self._qvel[1] = self.speed * math.sin(yaw)
        spin_dof = self._idx[kernel.I_SPIN : kernel.I_SPIN + 4]
        d.qvel[spin_dof] = self.speed / self.vehicle.body.wheel_radius
        mujoco.mj_forward(m, d)
        self._v_last = self.speed
        self._a_x = 0.0

    def _reset_data(self) -> None:
        """MuJoCo's state back to the model's (the whole model's, for a car alone)."""
        mujoco.mj_resetData(self.model, self.data)

    def set_speed_target(self, speed: float) -> None:
        """Move the speed hold's target to ``speed`` [m/s] (no effect with a drive/brake)."""
        self._par[kernel.P_VREF] = float(speed)

    def step(self, steering: float, accel: float | None = None) -> None:
        """Advance one control period.

        Args:
            steering: road-wheel steering angle commanded at the actuator [rad].
            accel: acceleration demand at the drive/brake actuator [m/s^2]; ignored with the
                speed hold. A non-finite demand is applied as 0 and reported in ``warning``.
        """
        self._set_accel(accel)
        command = float(steering) if math.isfinite(steering) else 0.0
        if self._dead:
            self._demand.fill(command)
            self._advance(steering)
        else:
            self._commands.fill(command)
            self._run_period(steering)

    @property
    def substeps(self) -> int:
        """Physics steps per control period."""
        return self.timing.substeps

    def _set_accel(self, accel: float | None) -> None:
        if self.drive is not None:
            a = 0.0 if accel is None else float(accel)
            self._par[kernel.P_ACCEL_CMD] = a if math.isfinite(a) else 0.0
            if not math.isfinite(a) and self._warning is None:
                self._warning = f"non-finite acceleration demand at t = {self._k * self.dt:.3f} s"

    def step_commands(self, commands: np.ndarray, accel: float | None = None) -> None:
        """Advance one control period with a steering demand [rad] per physics step.

        Args:
            commands: (substeps,) the demand reaching the actuator at each physics step of the
                period (a command that arrives within the period acts from the next step).
            accel: acceleration demand for the period [m/s^2] (as in :meth:`step`).
        """
        self._set_accel(accel)
        c = np.asarray(commands, dtype=float)
        if c.shape != (self.timing.substeps,):
            raise ValueError(f"commands: need shape ({self.timing.substeps},), got {c.shape}")
        finite = np.isfinite(c)
        self._demand[:] = np.where(finite, c, 0.0)
        worst = float(c[~finite][0]) if not finite.all() else float(c[-1])
        if self._dead:
            self._advance(worst)
        else:
            self._commands[:] = self._demand
            self._run_period(worst)

    def _advance(self, steering: float) -> None:
        # The actuator's dead time: the demand enters a queue of `dead` physics steps.
        n, dead, queue = self.timing.substeps, self._dead, self._queue
        queue[dead:] = self._demand
        self._commands[:] = queue[:n]
        queue[:dead] = queue[n:]  # numpy copies overlapping slices correctly
        self._run_period(steering)

    def _run_period(self, steering: float) -> None:
        self._period_done(steering, self._run(self._commands))

    def _period_done(self, steering: float, bad: int) -> None:
        """After the physics of a period: time, speed, and the check for numerical trouble."""
        self._k += 1
        self._cache = None
        v = self.forward_speed()
        self._a_x = (v - self._v_last) / self.dt
        self._v_last = v
        if not self._failed:
            self._check(steering, bad)

    def _check(self, steering: float, bad: int) -> None:
        counts = self.data.warning.number
        t = self._k * self.dt
        new = counts > self._warn_counts
        if np.any(new):
            self._warn_counts = counts.copy()
            kinds = [mujoco.mjtWarning(int(i)) for i in np.flatnonzero(new)]
            resets = [k for k in kinds if k in RESETTING_WARNINGS]
            text = (
                f"MuJoCo warning {(resets or kinds)[0].name} in the period ending at t = {t:.3f} s"
            )
            if kernel.MUJOCO_MESSAGE:
                text += f": {kernel.MUJOCO_MESSAGE.pop()}"
            if resets:
                # MuJoCo has reset the state: what follows is no simulation of the car.
                self._failed = True
                self._warning = f"{text} (MuJoCo reset the simulation state)"
            elif self._warning is None:
                self._warning = text
        elif self._warning is not None:
            return
        elif bad:
            t_bad = t - self.dt + bad * self.timing.physics_step
            self._warning = f"non-finite velocities at t = {t_bad:.3f} s"
        elif not math.isfinite(steering):
            self._warning = f"non-finite steering command at t = {t:.3f} s"

    def _compute(self) -> np.ndarray:
        qpos, qvel = self._qpos, self._qvel
        x, y = float(qpos[0]), float(qpos[1])
        q = qpos[3:7]
        yaw = kernel.yaw_of(q)
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = float(qvel[0]), float(qvel[1])
        forward, lateral = c * vx + s * vy, -s * vx + c * vy
        beta = math.atan2(lateral, forward) if forward > 0.1 else 0.0
        w, qx, qy, qz = q
        # Yaw rate: world-z component of the body-frame angular velocity.
        row = (2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy))
        r = row[0] * qvel[3] + row[1] * qvel[4] + row[2] * qvel[5]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
            return np.full(4, np.nan)
        arrays = self._path_arrays
        i, station, _, path_heading = kernel.project(x, y, self._hint, self._window, *arrays)
        ls = self.vehicle.lateral.l_s
        j, _, y_l, _ = kernel.project(
            x + ls * c, y + ls * s, self._hint_preview, self._window, *arrays
        )
        self._hint, self._hint_preview, self._station = i, j, station
        return np.array([beta, r, kernel.wrap_angle(yaw - path_heading), y_l])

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
        q = self._qpos
        return float(q[0]), float(q[1]), kernel.yaw_of(q[3:7])

    def station(self) -> float:
        """Arc length of the CG's projection on the path [m]."""
        self.state()
        return self._station

    @property
    def steering_applied(self) -> float:
        """Road-wheel angle of the bicycle model after the actuator's dynamics [rad]."""
        return float(self._st[kernel.S_DELTA])

    @property
    def warning(self) -> str | None:
        """A description of numerical trouble since reset (NaN, MuJoCo warnings), else None."""
        return self._warning

    @property
    def failed(self) -> bool:
        """Whether MuJoCo reset the state since :meth:`reset` (``warning`` says when and why)."""
        return self._failed

    def longitudinal(self) -> np.ndarray:
        """True [v, a_x] (2,) [m/s, m/s^2]: forward speed, its mean rate over the last period."""
        return np.array([self._v_last, self._a_x])

    def measure_longitudinal(self) -> np.ndarray:
        """Noisy [v, a_x] (2,) [m/s, m/s^2] as the sensor samples them now."""
        noise = np.asarray(LONGITUDINAL_NOISE_STD) * self._rng_long.standard_normal(2)
        return self.longitudinal() + noise

    @property
    def drive_force(self) -> float:
        """Force of the drive/brake actuator after its lag, before the standstill fade [N]."""
        return float(self._st[kernel.S_FORCE])

    # --- extras for tests, identification and recording ---------------------------------------

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._k * self.dt

    def forward_speed(self) -> float:
        """Speed of the CG along the heading [m/s]."""
        q, v = self._qpos, self._qvel
        yaw = kernel.yaw_of(q[3:7])
        return float(math.cos(yaw) * v[0] + math.sin(yaw) * v[1])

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
        return self.data.qvel[self._idx[kernel.I_SPIN : kernel.I_SPIN + 4]].copy()


__all__ = ["LONGITUDINAL_NOISE_STD", "MujocoPlant"]
