"""Parameter identification: recovery on synthetic logs, the MuJoCo plant, bad logs, the CLI."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from testbed.analysis.identification.data import DriveLog, load_log, write_log
from testbed.analysis.identification.excite import Excitation, mujoco_logs
from testbed.analysis.identification.fit import FitOptions, fit
from testbed.analysis.identification.model import ModelParams, RollParams, _continuous, simulate
from testbed.analysis.identification.report import write_outputs
from testbed.analysis.identification.run import identify
from testbed.analysis.identification.validate import multistep_prediction
from testbed.cli import main as cli_main
from testbed.params import load_vehicle
from testbed.plant.base import DEFAULT_NOISE_STD
from testbed.plant.lateral_model import LateralModel, continuous_matrices
from testbed.plant.tyre import TyreParams


def synthetic_log(
    vehicle: str = "cs55",
    speed: float = 10.0,
    seed: int = 0,
    duration: float = 30.0,
    sample: float = 0.02,
    noise: bool = True,
    held: bool = False,
) -> DriveLog:
    """A log of the paper's linear model, simulated at 2 ms and sampled like a real logger.

    With ``held`` the steering is piecewise constant between samples (exact for ``zoh``).
    """
    lat = load_vehicle(vehicle).lateral
    rng = np.random.default_rng(seed)
    fine = 0.002
    n = round(duration / fine)
    # Random steering switching every 0.2–0.6 s, through a 0.05 s first-order lag so that the
    # road-wheel angle is a continuous signal, as a steering-angle sensor sees it.
    hold = round(0.2 / fine)
    cmd = np.repeat(
        rng.choice([-0.02, 0.02], n // hold + 1) * rng.integers(1, 4, n // hold + 1), hold
    )[:n]
    delta = np.zeros(n)
    for k in range(1, n):
        delta[k] = delta[k - 1] + fine / 0.05 * (cmd[k - 1] - delta[k - 1])
    step = round(sample / fine)
    if held:
        delta = np.repeat(delta[::step], step)[:n]
    model = LateralModel.from_params(lat, dt=fine, v=speed)
    x = model.simulate(np.zeros(4), delta[:-1])
    idx = np.arange(0, n, step)
    xs = x[idx]
    if noise:
        xs = xs + np.asarray(DEFAULT_NOISE_STD) * rng.standard_normal(xs.shape)
    psi = xs[:, 2]
    return DriveLog(
        t=idx * fine,
        v=np.full(len(idx), speed),
        delta=delta[idx],
        beta=xs[:, 0],
        r=xs[:, 1],
        psi=psi,
        y=xs[:, 3] - lat.l_s * np.sin(psi),
        source=f"synthetic:{vehicle}@{speed}",
    )


@pytest.mark.parametrize(("vehicle", "speed"), [("cs55", 10.0), ("hatchback", 15.0)])
def test_recovers_known_stiffnesses_within_2_percent(vehicle: str, speed: float) -> None:
    truth = load_vehicle(vehicle).lateral
    log = synthetic_log(vehicle, speed, seed=3)
    # Start 30 % off on both axles, so the fit has to move.
    start = ModelParams(replace(truth, c_f=0.7 * truth.c_f, c_r=1.3 * truth.c_r))
    res = fit(log, start)
    assert res.success
    assert abs(res.value("c_f") / truth.c_f - 1) < 0.02
    assert abs(res.value("c_r") / truth.c_r - 1) < 0.02
    # Sensor noise alone would allow far less than the 2 % (the rest is the first-order hold
    # between 20 ms samples of a signal with kinks).
    assert np.all(res.std > 0) and np.all(res.std / res.estimate < 0.005)


def test_intervals_cover_the_truth_over_seeds() -> None:
    truth = load_vehicle("hatchback").lateral
    z = []
    for seed in range(6):
        # Steering held between samples and a zero-order-hold fit: the model is exact, the
        # sensor noise is the only error, which is what the intervals account for.
        log = synthetic_log("hatchback", 10.0, seed=seed, duration=12.0, held=True)
        res = fit(log, ModelParams(replace(truth, c_f=0.8 * truth.c_f)), FitOptions(hold="zoh"))
        z.append((res.estimate - [truth.c_f, truth.c_r]) / res.std)
    # Standardised errors of a calibrated interval have RMS near 1; over 12 values, well < 2.
    assert 0.3 < float(np.sqrt(np.mean(np.square(z)))) < 2.0


def test_recovers_inertia_and_dead_time_on_a_noiseless_log() -> None:
    truth = load_vehicle("cs55").lateral
    log = synthetic_log("cs55", 15.0, noise=False, duration=12.0)
    # The same log seen through a 0.04 s steering dead time: δ logged 0.04 s early.
    shifted = replace(log, delta=np.interp(log.t + 0.04, log.t, log.delta))
    start = ModelParams(replace(truth, c_f=0.8 * truth.c_f, c_r=1.2 * truth.c_r, I_z=3000.0))
    res = fit(shifted, start, FitOptions(free=("c_f", "c_r", "I_z", "dead_time")))
    assert abs(res.value("c_f") / truth.c_f - 1) < 0.01
    assert abs(res.value("c_r") / truth.c_r - 1) < 0.01
    assert abs(res.value("I_z") / truth.I_z - 1) < 0.01
    assert abs(res.value("dead_time") - 0.04) < 0.003


def test_prediction_error_is_small_with_the_true_model_and_larger_with_a_wrong_one() -> None:
    truth = load_vehicle("cs55").lateral
    log = synthetic_log("cs55", 10.0, noise=False, duration=10.0)
    good = multistep_prediction(log, truth, horizon=12)
    bad = multistep_prediction(log, replace(truth, c_f=0.5 * truth.c_f), horizon=12)
    assert good.rms.shape == (12, 4) and good.states == ("beta", "r", "psi_L", "y_L")
    # Holding the smooth δ over each T_c is the only error of the true model.
    assert np.all(good.nrmse < 0.05), good.nrmse
    assert np.all(bad.nrmse[1:] > 3 * good.nrmse[1:])


@functools.cache
def _mujoco_logs(vehicle: str, speed: float) -> tuple[DriveLog, DriveLog]:
    # One drive per vehicle and speed, shared by the tests that fit it (14 s simulated each).
    est, val, _ = mujoco_logs(load_vehicle(vehicle), speed, Excitation(seed=1).scaled(0.45))
    return est, val


def _mujoco_identify(vehicle: str, speed: float, model: str = "roll"):
    veh = load_vehicle(vehicle)
    est, val = _mujoco_logs(vehicle, speed)
    result = identify(
        est,
        val,
        veh,
        FitOptions(outputs=("r",)),
        relaxation=TyreParams.sigma_alpha,
        model=model,
    )
    errors = {n: result.fit.value(n) / getattr(veh.lateral, n) - 1 for n in ("c_f", "c_r")}
    return result, errors


@pytest.mark.parametrize("vehicle", ["hatchback", "cs55"])
@pytest.mark.parametrize("speed", [10.0, 15.0])
def test_mujoco_plant_stiffnesses_within_10_percent_of_the_tyre_model(
    vehicle: str, speed: float
) -> None:
    result, errors = _mujoco_identify(vehicle, speed)
    assert all(abs(e) < 0.10 for e in errors.values()), errors
    # The model with the body's roll and the plant's relaxation length explains the yaw rate
    # to the noise: the residual is nearly white (+0.8 on the CS55 without the roll).
    assert abs(result.fit.whiteness["r"]) < 0.3, result.fit.whiteness
    # What the controllers need: 0.6 s predictions better than holding the measurement.
    pred = result.prediction["identified"]
    assert np.all(pred.nrmse[1:] < 0.3), pred.nrmse
    # The set written is the controllers' model: the paper's lateral parameters only.
    assert set(result.fit.names) == {"c_f", "c_r"}
    assert result.vehicle.body == load_vehicle(vehicle).body


def test_single_track_fit_absorbs_the_cs55_roll_into_stiffer_axles() -> None:
    # The same CS55 log fitted without the roll (--model single-track): its 1.4 Hz roll mode,
    # inside the excitation band, moves the contact patches sideways against the CG, a yaw
    # moment ∝ (l_r c_r − l_f c_f) the single-track model has no state for; the fit takes it
    # into c_f, c_r, and the residual shows the missing dynamics.
    single, errors = _mujoco_identify("cs55", 10.0, model="single-track")
    assert errors["c_f"] > 0.10 and errors["c_r"] > 0.15, errors
    assert single.fit.whiteness["r"] > 0.5, single.fit.whiteness
    roll, roll_errors = _mujoco_identify("cs55", 10.0)
    assert max(abs(e) for e in roll_errors.values()) < 0.5 * min(errors.values())
    assert roll.fit.nrmse["r"] < 0.6 * single.fit.nrmse["r"], (roll.fit.nrmse, single.fit.nrmse)


def test_roll_model_rolls_as_the_set_says_and_reduces_to_the_paper_model() -> None:
    veh = load_vehicle("cs55")
    # Without roll (and relaxation, lag) the fitted model is the controllers' model exactly.
    a, b, pr = continuous_matrices(veh.lateral, 10.0, 4)
    am, bw, _, _ = _continuous(ModelParams(veh.lateral), 10.0, 4)
    np.testing.assert_allclose(am, a, atol=1e-12)
    np.testing.assert_allclose(bw, np.column_stack([b, pr]), atol=1e-12)
    # With roll: a steady turn rolls the body by the set's roll gradient, outward (φ > 0 in a
    # left turn), and the roll mode is the lightly damped ≈ 1.4 Hz mode of the docs.
    roll = RollParams.from_vehicle(veh)
    t = np.arange(0.0, 8.0, 0.02)
    log = DriveLog(
        t=t,
        v=np.full(t.size, 10.0),
        delta=np.where(t > 0, 0.02, 0.0),
        r=np.zeros(t.size),
        source="steady turn",
    )
    resp = simulate(ModelParams(veh.lateral, roll=roll), log)
    phi, ay = resp.roll[-1, 0], resp.ay[-1]
    assert phi > 0 and ay > 0
    assert abs(np.degrees(phi) / (ay / 9.81) / veh.body.roll_gradient - 1) < 1e-3
    am, _, _, _ = _continuous(ModelParams(veh.lateral, roll=roll), 10.0, 2)
    freq = np.abs(np.linalg.eigvals(am).imag) / (2 * np.pi)
    assert np.any((freq > 1.2) & (freq < 1.6)), freq


def test_recovers_roll_stiffness_and_stiffnesses_from_a_roll_model_log() -> None:
    veh = load_vehicle("cs55")
    roll = RollParams.from_vehicle(veh)
    truth = ModelParams(veh.lateral, roll=replace(roll, stiffness=0.8 * roll.stiffness))
    plain = synthetic_log("cs55", 10.0, seed=5, duration=20.0, noise=False)
    resp = simulate(truth, plain)
    rng = np.random.default_rng(5)
    noisy = replace(
        plain,
        beta=resp.states[:, 0] + DEFAULT_NOISE_STD[0] * rng.standard_normal(plain.n),
        r=resp.states[:, 1] + DEFAULT_NOISE_STD[1] * rng.standard_normal(plain.n),
    )
    start = ModelParams(replace(veh.lateral, c_f=0.8 * veh.lateral.c_f), roll=roll)
    res = fit(noisy, start, FitOptions(free=("c_f", "c_r", "roll_stiffness")))
    assert abs(res.value("c_f") / veh.lateral.c_f - 1) < 0.02
    assert abs(res.value("c_r") / veh.lateral.c_r - 1) < 0.02
    assert abs(res.value("roll_stiffness") / truth.roll.stiffness - 1) < 0.05
    # A roll parameter without the roll model is refused by name.
    with pytest.raises(ValueError, match="roll_stiffness: only with the roll model"):
        fit(noisy, ModelParams(veh.lateral), FitOptions(free=("c_f", "roll_stiffness")))


def test_low_speed_reports_intervals_and_the_prediction_error() -> None:
    low, _ = _mujoco_identify("cs55", 3.5)
    # The intervals as they are: finite and positive.
    assert np.all(np.isfinite(low.fit.std)) and np.all(low.fit.std > 0)
    # Nearly kinematic at 3.5 m/s: the 0.6 s prediction, what the controllers need, is good and
    # hardly depends on the stiffnesses (identified vs the base set).
    ident, base = low.prediction["identified"].nrmse, low.prediction["base"].nrmse
    assert np.all(ident[1:] < 0.3), ident
    assert np.all(np.abs(ident - base) < 0.02), (ident, base)


def test_outputs_a_parameter_set_a_scenario_can_use(tmp_path: Path) -> None:
    log = synthetic_log("hatchback", 10.0, duration=15.0)
    base = load_vehicle("hatchback")
    est, val = log.slice(0, 500), log.slice(500, log.n)
    start = replace(base, lateral=replace(base.lateral, c_f=0.8 * base.lateral.c_f))
    result = identify(est, val, start)
    out = write_outputs(result, tmp_path / "id")
    for f in ("identified.toml", "identification.json", "report.txt", "fit.png", "prediction.png"):
        assert (out / f).stat().st_size > 0
    ident = load_vehicle(out / "identified.toml")
    assert abs(ident.lateral.c_f / base.lateral.c_f - 1) < 0.02
    assert ident.body == base.body and ident.lateral.m == base.lateral.m
    data = json.loads((out / "identification.json").read_text())
    assert set(data["estimates"]) == {"c_f", "c_r"}
    # The set drives a scenario's controllers.
    from testbed.config import load_scenario

    scen_file = tmp_path / "scen.toml"
    scen_file.write_text(
        "\n".join(
            [
                'name = "identified-model"',
                "duration = 4.0",
                "[plant]",
                'kind = "linear"',
                'vehicle = "hatchback"',
                "speed = 5.0",
                "[controller]",
                f'model = "{out / "identified.toml"}"',
            ]
        )
    )
    scen = load_scenario(scen_file)
    assert scen.controller.model.lateral.c_f == ident.lateral.c_f


def _write_csv(tmp_path: Path, log: DriveLog, edit=None) -> Path:
    frame = log.to_frame()
    if edit:
        frame = edit(frame)
    path = tmp_path / "log.csv"
    frame.to_csv(path, index=False)
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda f: f.drop(columns=["r"]), "column 'r': missing"),
        (lambda f: f.assign(t=f["t"].where(f.index != 40, f["t"][39])), "column 't': time not"),
        (lambda f: f.assign(delta=f["delta"].where(f.index != 7, np.nan)), "column 'delta'"),
        (lambda f: f.iloc[:30], "too short"),
        (lambda f: f.assign(v=0.0), "column 'v'"),
    ],
)
def test_bad_logs_exit_2_naming_the_problem(tmp_path: Path, capsys, edit, message) -> None:
    path = _write_csv(tmp_path, synthetic_log(duration=6.0), edit)
    code = cli_main(["identify", "--log", str(path), "--out", str(tmp_path / "o"), "--no-plots"])
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and str(path) in err
    assert not (tmp_path / "o").exists()


def test_cli_on_a_parquet_log(tmp_path: Path) -> None:
    path = write_log(synthetic_log("cs55", 12.0, duration=15.0), tmp_path / "drive.parquet")
    assert load_log(path).n == 750
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "testbed.cli.identify", "--log", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "c_f [N/rad]" in proc.stdout and "NRMSE" in proc.stdout
    ident = tomllib.loads((out / "identified.toml").read_text())
    cs55 = load_vehicle("cs55").lateral
    assert abs(ident["lateral"]["c_r"] / cs55.c_r - 1) < 0.03


# --- A log's model: chosen from the log, the same as the in-process identification's ---------


@pytest.fixture(scope="module")
def cs55_slow(tmp_path_factory) -> Path:
    """``testbed identify`` of the MuJoCo CS55 at 3.5 m/s: its own estimation.csv.

    The manoeuvre at 0.45 of its length (10 s), to keep the tests fast; the issue's full-length
    log gives the same picture (docs/identification.md).
    """
    out = tmp_path_factory.mktemp("cs55-3.5") / "mujoco"
    args = ["identify", "--vehicle", "cs55", "--speed", "3.5", "--duration-scale", "0.45"]
    args += ["--out", str(out), "--no-plots"]
    assert cli_main(args) == 0
    return out


def _identified(out: Path) -> tuple[dict[str, float], dict]:
    data = json.loads((out / "identification.json").read_text())
    est = data["estimates"]
    return {n: est[n]["value"] / est[n]["reference"] - 1 for n in ("c_f", "c_r")}, data


def _identify_log(log: Path, out: Path, *extra: str) -> int:
    return cli_main(["identify", "--log", str(log), "--out", str(out), "--no-plots", *extra])


def test_log_defaults_match_the_in_process_identification_of_the_same_log(
    cs55_slow: Path, tmp_path: Path
) -> None:
    # The case: the command's own log, fitted with `--log` and nothing else. The old
    # default (single-track, no relaxation) put c_r at −64 % against −5.1 % in-process.
    out = tmp_path / "log"
    assert _identify_log(cs55_slow / "estimation.csv", out) == 0
    inproc, mujoco = _identified(cs55_slow)
    errors, data = _identified(out)
    for n in ("c_f", "c_r"):
        assert abs(errors[n] - inproc[n]) < 0.01, (errors, inproc)
    # The model the log recommends, and why, in the report and the JSON.
    choice = data["model_choice"]
    assert (choice["model"], choice["relaxation"], choice["chosen_by"]) == ("roll", 0.4, "log")
    assert len(choice["candidates"]) == 4 and choice["candidates"][0]["model"] == "roll"
    report = (out / "report.txt").read_text()
    assert "model assumed: roll, relaxation 0.4 m: chosen from the log at its mean speed 3.5" in (
        report
    )
    assert "check: with the relaxation length fitted too" in report
    assert data["verdict"]["status"] == "identified"
    # The in-process run says its own reason: the plant's physics.
    assert mujoco["model_choice"]["chosen_by"] == "plant"
    assert "the MuJoCo plant's physics" in (cs55_slow / "report.txt").read_text()
    # Fitted on the very rows the in-process run fitted (its validation log held out), the log
    # path gives its numbers to a fraction of a point (0.2 here, 0.07 on the full-length log:
    # the log path fits β too, the in-process one r only).
    same = tmp_path / "same"
    assert _identify_log(cs55_slow / "estimation.csv", same, "--validation",
                         str(cs55_slow / "validation.csv")) == 0  # fmt: skip
    errors, _ = _identified(same)
    for n in ("c_f", "c_r"):
        assert abs(errors[n] - inproc[n]) < 0.004, (errors, inproc)


def test_a_given_model_the_log_contradicts_is_refused_naming_the_better_one(
    cs55_slow: Path, tmp_path: Path, capsys
) -> None:
    out = tmp_path / "paper"
    code = _identify_log(
        cs55_slow / "estimation.csv", out, "--model", "single-track", "--relaxation", "0"
    )
    assert code == 1
    err = capsys.readouterr().err
    # c_r lands near −64 %, far from its 0.02× search bound: not "at a bound" but a model error.
    assert "AT A BOUND" not in err and "NOT IDENTIFIABLE" in err and "coloured residual" in err
    assert (
        "likely cause: model: single-track, no tyre relaxation assumed (given by --model / "
        "--relaxation), but roll, relaxation 0.4 m explains the log far better"
    ) in err
    _, data = _identified(out)
    assert data["verdict"]["status"] == "not-identifiable"
    assert "given by --model and --relaxation" in data["model_choice"]["reason"]


def test_a_log_of_the_papers_model_chooses_the_papers_model() -> None:
    from testbed.analysis.identification.choose import choose_model

    log = synthetic_log("cs55", 12.0, duration=10.0)
    choice = choose_model(log, load_vehicle("cs55"), FitOptions())
    assert (choice.model, choice.relaxation) == ("single-track", 0.0), choice.reason
    assert choice.best is choice.assumed and choice.better_candidate() is None
    # The others leave the dynamics they add in a coloured residual.
    assert all(max(c.fit.whiteness.values()) > 0.5 for c in choice.candidates[1:])


def test_a_bound_from_a_column_in_other_units_names_the_units(tmp_path: Path, capsys) -> None:
    log = synthetic_log("hatchback", 10.0, duration=8.0)
    path = write_log(replace(log, r=np.degrees(log.r), beta=None), tmp_path / "degs.csv")
    assert _identify_log(path, tmp_path / "o") == 1
    err = capsys.readouterr().err
    assert "AT A BOUND" in err
    assert "likely cause: units: column 'r' reaches" in err and "in deg/s?" in err
    # With a column in other units, no model explains the log: the units are the cause.
    assert "likely cause: model" not in err and "; model:" not in err


def test_a_log_with_hardly_any_steering_names_the_excitation(tmp_path: Path, capsys) -> None:
    # The hatchback's response to steering 0.3 % of the usual size, under the usual sensor
    # noise: the steering varies by 1.2e-4 rad (std), the stiffnesses are lost in the noise.
    log = synthetic_log("hatchback", 10.0, duration=12.0, noise=False)
    rng = np.random.default_rng(0)
    k = 0.003
    faint = replace(
        log,
        delta=k * log.delta,
        beta=k * log.beta + DEFAULT_NOISE_STD[0] * rng.standard_normal(log.n),
        r=k * log.r + DEFAULT_NOISE_STD[1] * rng.standard_normal(log.n),
        psi=None,
        y=None,
    )
    path = write_log(faint, tmp_path / "faint.csv")
    assert _identify_log(path, tmp_path / "o", "--vehicle", "hatchback") == 1
    err = capsys.readouterr().err
    assert "NOT IDENTIFIABLE: c_f: standard error" in err
    assert "likely cause: excitation: the steering varies by 0.00012 rad (std) only" in err
    assert "units:" not in err and "model:" not in err


def test_a_roll_model_the_set_cannot_give_is_refused_before_any_fit(tmp_path: Path, capsys) -> None:
    text = (Path(__file__).parents[1] / "assets/vehicles/hatchback.toml").read_text()
    odd = tmp_path / "odd.toml"
    odd.write_text(
        text.replace("roll_stiffness_front_share = 0.6", "roll_stiffness_front_share = 0.99")
    )
    log = write_log(synthetic_log("hatchback", 10.0, duration=8.0), tmp_path / "log.csv")
    for extra, flag in (
        (["--model", "roll"], "--model roll"),
        (["--fit", "c_f,c_r,roll_stiffness"], "--fit roll_stiffness"),
    ):
        out = tmp_path / "o"
        assert _identify_log(log, out, "--vehicle", str(odd), *extra) == 2
        err = capsys.readouterr().err
        assert f"{flag}: the roll model needs a [body]" in err
        assert "body.roll_stiffness_front_share: 0.99" in err and not out.exists()
    # Without either, the log is fitted by the single-track candidates, and the report says why
    # there is no roll candidate.
    assert _identify_log(log, tmp_path / "st", "--vehicle", str(odd)) == 0
    report = (tmp_path / "st" / "report.txt").read_text()
    assert "no roll candidate (" in report and "[body] gives no roll model" in report
