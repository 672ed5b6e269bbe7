"""Excitation signals, and identification logs from the MuJoCo plant.

The plant is driven open-loop (no controller, no network delay) on a straight road at the
scenario speed by a steering command made of steps, a chirp and a pseudo-random binary sequence
(PRBS), of small amplitude so that the tyres stay in their linear range. The held-out manoeuvre
is a different signal (a doublet and a PRBS of another seed and another switching time), so the
validation does not reward a model that only fits one input's spectrum.

The logged steering is the road-wheel angle the tyres see: the mean of the two front knuckles'
angles (what a road-wheel angle sensor reports). The plant's knuckle servo has no lag of its
own (assets/suv/README.md), so this is the actuator output
(:attr:`MujocoPlant.steering_applied`) to O(δ³); logging the knuckles keeps a real car's
convention and made the earlier 30 Hz servo's ≈ 10 ms lag visible (a model fitted to the
actuator output with that lag left out was biased soft by −10 to −12 %). The mean of the two
Ackermann angles is the bicycle angle to third order in δ, and it is what the linear model's
axle force K (δ_fl + δ_fr) / 2 needs. The speed is the CG's forward speed, β, r, ψ and y come
from the plant's noisy sensor (``y`` is the CG's offset, y_L − l_s sin ψ_L on a straight road).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from testbed.analysis.identification.data import DriveLog
from testbed.params import VehicleParams
from testbed.plant.base import SensorNoise

__all__ = [
    "MAX_AMPLITUDE",
    "MIN_AMPLITUDE",
    "TARGET_AY",
    "Excitation",
    "estimation_signal",
    "mujoco_logs",
    "prbs",
    "steering_amplitude",
    "validation_signal",
]

# Target lateral acceleration of the excitation: 1 m/s^2 (0.1 g) keeps the axle slip angles
# near m a_y / (c_f + c_r) ≈ 0.3° on both vehicles, deep in the tyres' linear range.
TARGET_AY = 1.0  # [m/s^2]
MIN_AMPLITUDE = 0.003  # [rad]
# At walking speeds 1 m/s^2 needs large angles; cap them where Ackermann geometry is still a
# small effect (0.06 rad ≈ 3.4° at the road wheel).
MAX_AMPLITUDE = 0.06  # [rad]


@dataclass(frozen=True)
class Excitation:
    """The identification manoeuvre.

    Attributes:
        amplitude: steering amplitude [rad]; None to choose it from the speed (TARGET_AY).
        step_time: duration of the step sequence [s] (four steps: +A, 0, −A, 0).
        chirp_time: duration of the chirp [s].
        chirp_band: (f0, f1) chirp frequencies [Hz].
        prbs_time: duration of the PRBS [s].
        prbs_hold: PRBS minimum switching time [s].
        validation_time: duration of the held-out manoeuvre [s].
        settle_time: straight running before the log starts [s] (not logged).
        seed: random seed of the PRBS and of the sensor noise.
    """

    amplitude: float | None = None
    step_time: float = 6.0
    chirp_time: float = 8.0
    chirp_band: tuple[float, float] = (0.1, 2.5)
    prbs_time: float = 8.0
    prbs_hold: float = 0.3
    validation_time: float = 8.0
    settle_time: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.amplitude is not None and not (0 < self.amplitude <= 0.2):
            raise ValueError(f"amplitude: must be in (0, 0.2] rad, got {self.amplitude!r}")
        for name in ("step_time", "chirp_time", "prbs_time", "settle_time"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"{name}: must be >= 0 s, got {getattr(self, name)!r}")
        if self.step_time + self.chirp_time + self.prbs_time < 2.0:
            raise ValueError("step_time + chirp_time + prbs_time: must be >= 2 s to identify")
        if not self.validation_time >= 2.0:
            raise ValueError(f"validation_time: must be >= 2 s, got {self.validation_time!r}")
        f0, f1 = self.chirp_band
        if not (0 < f0 < f1 <= 10):
            raise ValueError(f"chirp_band: need 0 < f0 < f1 <= 10 Hz, got {self.chirp_band}")
        if not self.prbs_hold > 0:
            raise ValueError(f"prbs_hold: must be > 0 s, got {self.prbs_hold!r}")

    def scaled(self, factor: float) -> Excitation:
        """The same manoeuvre with every duration multiplied by ``factor`` (short tests)."""
        from dataclasses import replace

        return replace(
            self,
            step_time=self.step_time * factor,
            chirp_time=self.chirp_time * factor,
            prbs_time=self.prbs_time * factor,
            validation_time=self.validation_time * factor,
        )


def steering_amplitude(vehicle: VehicleParams, speed: float) -> float:
    """δ giving TARGET_AY in steady state: a_y = v² δ / (L + K v²), K the understeer gradient."""
    lat = vehicle.lateral
    big_l = lat.wheelbase
    k_us = lat.m * (lat.l_r * lat.c_r - lat.l_f * lat.c_f) / (big_l * lat.c_f * lat.c_r)
    amp = TARGET_AY * (big_l + k_us * speed**2) / speed**2
    return float(np.clip(amp, MIN_AMPLITUDE, MAX_AMPLITUDE))


def prbs(n: int, hold: int, rng: np.random.Generator) -> np.ndarray:
    """±1 sequence (n,) switching at random multiples of ``hold`` samples (at least one hold)."""
    out = np.empty(n)
    k, level = 0, 1.0
    while k < n:
        length = hold * int(rng.integers(1, 4))
        out[k : k + length] = level
        level = -level
        k += length
    return out


def estimation_signal(exc: Excitation, amplitude: float, dt: float) -> np.ndarray:
    """Steps, chirp, PRBS: the steering command (n,) [rad] at period dt."""
    rng = np.random.default_rng(exc.seed)
    n_step = round(exc.step_time / dt)
    quarter = max(n_step // 4, 1)
    steps = np.concatenate([np.full(quarter, s) for s in (1.0, 0.0, -1.0, 0.0)])[:n_step]
    t = np.arange(round(exc.chirp_time / dt)) * dt
    f0, f1 = exc.chirp_band
    dur = max(exc.chirp_time, dt)
    # Linear chirp; its envelope rises over the first cycle so that it starts without a jump.
    phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t**2 / dur)
    chirp = np.sin(phase) * np.clip(t * f0, 0.0, 1.0) ** 0 * np.minimum(1.0, t / 0.5)
    n_prbs = round(exc.prbs_time / dt)
    pr = prbs(n_prbs, max(round(exc.prbs_hold / dt), 1), rng)
    return amplitude * np.concatenate([steps, chirp, pr])


def validation_signal(exc: Excitation, amplitude: float, dt: float) -> np.ndarray:
    """A doublet then a PRBS of another seed and switching time (n,) [rad]."""
    rng = np.random.default_rng(exc.seed + 7919)
    n = round(exc.validation_time / dt)
    seg = max(round(1.0 / dt), 1)
    doublet = np.concatenate([np.full(seg, 1.0), np.full(seg, -1.0), np.zeros(seg)])
    pr = prbs(max(n - len(doublet), 0), max(round(1.7 * exc.prbs_hold / dt), 1), rng)
    return amplitude * np.concatenate([doublet, pr])[:n]


def _steer_qpos(plant: object) -> np.ndarray:
    """Addresses (2,) in qpos of the front knuckles' steering hinges of a MujocoPlant."""
    import mujoco

    m = plant.model  # type: ignore[attr-defined]
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"steer_{c}") for c in ("fl", "fr")]
    return np.array([m.jnt_qposadr[i] for i in ids])


def mujoco_logs(
    vehicle: VehicleParams,
    speed: float,
    excitation: Excitation | None = None,
    noise: SensorNoise | None = None,
    tyre_mode: str = "magic-formula",
    sample_period: float = 0.02,
    physics_step: float = 0.002,
    tyre_overrides: dict[str, float] | None = None,
) -> tuple[DriveLog, DriveLog, dict[str, object]]:
    """Drive the MuJoCo plant through the estimation and the held-out manoeuvres.

    Args:
        vehicle: the plant's parameter set.
        speed: forward speed [m/s].
        excitation: the manoeuvre; defaults when None.
        noise: sensor noise; the plant's default (RTK-GNSS/INS accuracy) when None.
        tyre_mode: the plant's tyre model.
        sample_period: command and logging period [s] (an integer multiple of physics_step).
        physics_step: MuJoCo step [s].
        tyre_overrides: Magic Formula parameters to override (e.g. ``sigma_alpha``), to study
            what shapes the identified values.

    Returns:
        (estimation log, held-out log, metadata: amplitude, plant warning, …).

    Raises:
        RuntimeError: when the plant reports numerical trouble during the manoeuvre.
    """
    from testbed.plant.linear import InitialCondition
    from testbed.plant.mujoco.plant import MujocoPlant
    from testbed.plant.road import straight

    exc = excitation or Excitation()
    if not (np.isfinite(speed) and speed > 0.5):
        raise ValueError(f"speed: must be > 0.5 m/s to identify the lateral model, got {speed!r}")
    amp = exc.amplitude if exc.amplitude is not None else steering_amplitude(vehicle, speed)
    dt = sample_period
    logs = []
    for label, signal in (
        ("estimation", estimation_signal(exc, amp, dt)),
        ("validation", validation_signal(exc, amp, dt)),
    ):
        n_settle = round(exc.settle_time / dt)
        commands = np.concatenate([np.zeros(n_settle), signal])
        # Road length: the whole run at speed, and the search window beyond it.
        length = speed * len(commands) * dt + 60.0
        plant = MujocoPlant(
            vehicle,
            straight(total=length, ds=0.05),
            speed,
            noise=noise,
            initial=InitialCondition(offset=0.0, heading=0.0, s=5.0),
            control_period=dt,
            physics_step=physics_step,
            tyre_mode=tyre_mode,  # type: ignore[arg-type]
            tyre_overrides=tyre_overrides,
        )
        plant.reset(exc.seed if label == "estimation" else exc.seed + 1)
        ls = vehicle.lateral.l_s
        steer_qpos = _steer_qpos(plant)
        rows = np.empty((len(commands), 6))
        for k, u in enumerate(commands):
            # The sample at t_k is taken before the command of period k is applied.
            meas = plant.measure()
            rows[k] = (
                plant.forward_speed(),
                float(np.mean(plant.data.qpos[steer_qpos])),
                meas[0],
                meas[1],
                meas[2],
                meas[3] - ls * np.sin(meas[2]),
            )
            plant.step(float(u))
        if plant.warning is not None:
            raise RuntimeError(f"MuJoCo plant, {label} manoeuvre: {plant.warning}")
        rows = rows[n_settle:]
        t = np.arange(len(rows)) * dt
        logs.append(
            DriveLog(
                t=t,
                v=rows[:, 0],
                delta=rows[:, 1],
                beta=rows[:, 2],
                r=rows[:, 3],
                psi=rows[:, 4],
                y=rows[:, 5] - rows[0, 5],
                source=f"mujoco:{vehicle.name}@{speed:g}m/s:{label}",
            )
        )
    meta = {
        "source": "mujoco",
        "vehicle": vehicle.name,
        "speed": speed,
        "amplitude": amp,
        "tyre_mode": tyre_mode,
        "sample_period": dt,
        "physics_step": physics_step,
        "tyre_overrides": dict(tyre_overrides or {}),
        "excitation": {
            "step_time": exc.step_time,
            "chirp_time": exc.chirp_time,
            "chirp_band": list(exc.chirp_band),
            "prbs_time": exc.prbs_time,
            "prbs_hold": exc.prbs_hold,
            "validation_time": exc.validation_time,
            "seed": exc.seed,
        },
    }
    return logs[0], logs[1], meta
