"""The platoon on the point-mass plant: CACC through the cloud and its string stability."""

import itertools
import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

from controllers.base import ControllerSetup, PlatoonData
from controllers.cacc import CACC, PredictiveCACC
from testbed.analysis.string_stability import CaccLoop, gamma, gamma_peak, min_time_gap
from testbed.cli import main
from testbed.config import load_scenario
from testbed.config.io import SCENARIOS_DIR
from testbed.config.overrides import parse_assignments
from testbed.errors import BadInput
from testbed.plant.longitudinal import PointMassPlatoon, point_mass_matrices
from testbed.sim import build
from testbed.sim.platoon import follower_setup, measured_boundary, run_platoon

SINE = SCENARIOS_DIR / "platoon-sine.toml"
STEP = SCENARIOS_DIR / "platoon-step.toml"
DT, TAU = 0.05, 0.1


def _scenario(path=SINE, *settings):
    return load_scenario(str(path), parse_assignments(list(settings), "--set"))


def _delay(low, high=None):
    if high is None:
        return f"{{kind='constant',low={low},unit='steps'}}"
    return f"{{kind='uniform',low={low},high={high},unit='steps'}}"


def test_the_zoh_discretisation_is_the_exact_solution_over_a_period():
    phi, gam = point_mass_matrices(TAU, DT)
    z0, u = np.array([3.0, 20.0, -0.5]), 1.7

    def f(_t, z):
        return [z[1], z[2], (u - z[2]) / TAU]

    exact = solve_ivp(f, (0.0, DT), z0, rtol=1e-12, atol=1e-12).y[:, -1]
    assert np.allclose(phi @ z0 + gam * u, exact, rtol=0, atol=1e-9)
    beta = math.exp(-DT / TAU)
    closed = [DT**2 / 2 - TAU * DT + TAU**2 * (1 - beta), DT - TAU * (1 - beta), 1 - beta]
    assert np.allclose(gam, closed, rtol=1e-12)


def test_the_platoon_plant_records_the_first_collision():
    p = PointMassPlatoon([0.0, -5.0], [10.0, 13.0], TAU, DT, length=4.0)
    assert p.collision is None and p.gaps()[0] == pytest.approx(1.0)
    for _ in range(20):
        p.step(np.zeros(2))
    assert p.collision == (7, 1)  # 1 m closed at 3 m/s: gone at 0.33 s, seen at step 7


def test_the_measured_boundary_is_within_10_percent_of_the_analytic_one():
    # 2 steps up + 2 down (0.2 s of loop delay at T_c = 0.05 s), Ploeg's gains, τ = 0.1 s.
    analytic = min_time_gap(CaccLoop(DT, TAU, kp=0.2, kd=0.7, delay=4))
    assert 0.9 < analytic < 1.1  # the frequency sweep: h* = 1.003 s
    sc = _scenario(SINE, "platoon.followers=2")
    measured = measured_boundary(sc, 0.7 * analytic, 1.3 * analytic, tol=0.01 * analytic)
    assert abs(measured / analytic - 1) <= 0.10
    assert abs(measured / analytic - 1) <= 0.02  # as measured: −0.9 %


def test_the_boundary_grows_with_the_delay():
    hs = [min_time_gap(CaccLoop(DT, TAU, delay=d)) for d in (0, 2, 4, 6)]
    assert all(a < b for a, b in itertools.pairwise(hs))


@pytest.mark.parametrize("h", [0.8, 1.2])
def test_a_sine_is_amplified_as_the_transfer_function_says(h):
    sc = _scenario(SINE, "platoon.followers=2", f"platoon.time_gap={h}")
    amp = run_platoon(sc).metrics["amplification"][1]
    expected = abs(gamma(CaccLoop(DT, TAU, delay=4), h, [2 * math.pi / 12.0])[0])
    assert amp == pytest.approx(expected, abs=0.01)
    assert (amp > 1) == (h < 1.0)


def test_with_equal_constant_delays_the_radar_and_the_cloud_gap_are_the_same():
    cloud = run_platoon(_scenario(SINE, "platoon.gap=cloud")).metrics
    radar = run_platoon(_scenario(SINE, "platoon.gap=radar")).metrics
    assert np.allclose(cloud["gap_error_norm"], radar["gap_error_norm"], rtol=1e-9)


def test_with_random_delays_the_two_gap_sources_differ():
    d = _delay(1, 4)
    sets = (f"network.uplink.delay={d}", f"network.downlink.delay={d}")
    cloud = run_platoon(_scenario(SINE, "platoon.gap=cloud", *sets)).metrics
    radar = run_platoon(_scenario(SINE, "platoon.gap=radar", *sets)).metrics
    assert cloud["gap_error_norm"] != radar["gap_error_norm"]
    assert 1.0 < cloud["mean_d_O"][0] < 2.5  # uniform 1-4 steps; the freshest is kept


@pytest.mark.parametrize("gap", ["cloud", "radar"])
def test_the_delay_compensation_lowers_the_amplification(gap):
    plain = run_platoon(_scenario(SINE, f"platoon.gap={gap}")).metrics
    comp = run_platoon(_scenario(SINE, f"platoon.gap={gap}", "platoon.compensation=true"))
    assert comp.metrics["controller"] == "cacc-predictive"
    assert comp.metrics["worst_amplification"] < plain["worst_amplification"] - 0.02


def test_without_delay_the_prediction_is_the_plain_cacc():
    d = _delay(0)
    sets = (f"network.uplink.delay={d}", f"network.downlink.delay={d}")
    plain = run_platoon(_scenario(SINE, *sets)).records
    comp = run_platoon(_scenario(SINE, "platoon.compensation=true", *sets)).records
    for a, b in zip(plain, comp, strict=True):
        assert np.allclose(a.u_cmd, b.u_cmd, rtol=0, atol=1e-9)


def test_a_string_unstable_platoon_that_collides_ends_with_the_collision_event(tmp_path):
    out = tmp_path / "crash"
    args = ["platoon.time_gap=0.2", "platoon.standstill=0.5", "platoon.sine_amplitude=5"]
    sets = [f"network.uplink.delay={_delay(6)}", f"network.downlink.delay={_delay(6)}"]
    code = main(
        ["run", str(SINE), "--out", str(out)] + [x for s in args + sets for x in ("--set", s)]
    )
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["collisions"] == 1 and m["stop_reason"].startswith("collision: follower")
    assert m["n_steps"] < m["n_steps_planned"] and m["min_gap"] <= 0


def test_the_run_directory_and_its_metrics(tmp_path):
    out = tmp_path / "run"
    assert main(["run", str(STEP), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    table = pd.read_csv(out / "platoon.csv")
    assert set(table["vehicle"]) == {0, 1, 2, 3, 4}
    # ‖e_i‖₂ from the written timeseries is the metric's
    sc = load_scenario(str(out / "scenario.toml"))
    h, r = sc.platoon.time_gap, sc.platoon.standstill
    norms = []
    for i in range(1, 5):
        rows = table[table["vehicle"] == i]
        e = rows["gap"] - r - h * rows["v"]
        norms.append(math.sqrt(float((e**2).sum()) * DT))
    assert np.allclose(norms, m["gap_error_norm"], rtol=1e-6)
    assert m["amplification"][0] is None
    assert m["worst_amplification"] == pytest.approx(
        max(norms[j] / norms[j - 1] for j in (1, 2, 3))
    )
    assert m["string_stable"] is True and m["collisions"] == 0
    # the leader follows the step: 20 → 22 m/s
    lead = table[table["vehicle"] == 0]["v"].to_numpy()
    assert lead[0] == pytest.approx(20.0) and lead[-1] == pytest.approx(22.0, abs=0.01)


def test_a_cacc_of_ones_own_is_built_by_the_contract(tmp_path):
    src = tmp_path / "mine.py"
    src.write_text(
        "from controllers.cacc import CACC\n"
        "class Mine(CACC):\n"
        "    seen = []\n"
        "    def observe_predecessor(self, packet, stamp):\n"
        "        Mine.seen.append(stamp)\n"
        "        super().observe_predecessor(packet, stamp)\n"
    )
    sc = _scenario(STEP, f"platoon.controller={src}:Mine", "duration=5")
    plain = run_platoon(_scenario(STEP, "duration=5"))
    mine = run_platoon(sc)
    assert mine.metrics["controller"] == plain.metrics["controller"] == "cacc"  # its name
    assert np.array_equal(plain.records[2].u_cmd, mine.records[2].u_cmd)


def test_a_controller_that_raises_ends_the_run_with_exit_1_and_its_message(tmp_path, capsys):
    src = tmp_path / "broken.py"
    src.write_text(
        "from controllers.cacc import CACC\n"
        "class Broken(CACC):\n"
        "    def step(self, k, y, stamp):\n"
        "        if k == 30:\n"
        "            raise RuntimeError('no gap')\n"
        "        return super().step(k, y, stamp)\n"
    )
    out = tmp_path / "r"
    code = main(["run", str(STEP), "--set", f"platoon.controller={src}:Broken", "--out", str(out)])
    assert code == 1
    err = capsys.readouterr().err
    assert "RuntimeError: no gap at step 30" in err and "Traceback" not in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "error" and m["n_steps"] == 30
    log = (out / "error.log").read_text()  # the message, then the traceback into the user's file
    assert "RuntimeError: no gap" in log and "broken.py" in log and "vehicle 1" in log


def test_metrics_json_is_strict_json_even_where_an_amplification_is_infinite(tmp_path):
    # 0.2 s before the leader's step: no gap error yet, every norm 0 and each ratio 0 / 0.
    out = tmp_path / "r"
    assert main(["run", str(STEP), "--set", "duration=0.2", "--out", str(out)]) == 0
    text = (out / "metrics.json").read_text()
    json.loads(text, parse_constant=lambda name: pytest.fail(f"{name} in metrics.json"))


@pytest.mark.parametrize("name", ["cacc", "cacc-predictive"])
def test_a_built_in_cacc_may_be_named(name):
    m = run_platoon(_scenario(STEP, f"platoon.controller={name}", "duration=2")).metrics
    assert m["controller"] == name and m["status"] == "ok"


def test_the_follower_setup_is_plain_data():
    setup = follower_setup(_scenario(STEP), 3)
    assert isinstance(setup, ControllerSetup) and setup.index == 3
    assert setup.platoon == PlatoonData(2, 1.2, 2.0, 4.0, "cloud", 0.1)
    assert setup.state_names == ("x", "v", "a") and setup.n_states == 3
    assert CACC(setup).n_states == PredictiveCACC(setup).n_states == 3
    with pytest.raises(ValueError, match="time_gap"):
        PlatoonData(0, 0.0, 2.0, 4.0)
    with pytest.raises(ValueError, match="platoon"):
        CACC(build.controller_setup(load_scenario("linear-sim")))


def test_the_analytic_peak_is_above_one_below_the_boundary():
    loop = CaccLoop(DT, TAU, delay=4)
    h = min_time_gap(loop)
    assert gamma_peak(loop, 0.95 * h)[0] > 1.0 >= gamma_peak(loop, 1.05 * h)[0] - 1e-9


@pytest.mark.parametrize(
    ("setting", "key"),
    [
        ("platoon.time_gap=0", "platoon.time_gap"),
        ("platoon.time_gap=-0.5", "platoon.time_gap"),
        ("platoon.followers=0", "platoon.followers"),
        ("platoon.gap=lidar", "platoon.gap"),
        ("plant.kind=linear", "plant.kind"),
        ("speed.control=pi", "speed.control"),
        ("platoon.controller=missing.py:X", "platoon.controller"),
        ("platoon.kp=-1", "platoon.kp"),
        ("platoon.actuator_lag=0", "platoon.actuator_lag"),
        ("platoon.steering=proposed", "platoon.steering"),  # a point mass is not steered
        ("platoon.controller=lqr", "platoon.controller"),  # a lateral controller keeps no gap
        ("platoon.controller=nosuch", "platoon.controller"),
        ("platoon.model_lag=-0.1", "platoon.model_lag"),
    ],
)
def test_bad_platoon_input_is_exit_2_naming_the_key(tmp_path, capsys, setting, key):
    out = tmp_path / "r"
    assert main(["run", str(STEP), "--set", setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{key}:" in err and "Traceback" not in err
    assert not out.exists()


def test_the_point_masses_without_a_platoon_are_bad_input(tmp_path, capsys):
    assert (
        main(["run", "linear-sim", "--set", "plant.kind=point-mass", "--out", str(tmp_path / "r")])
        == 2
    )
    assert "plant.kind:" in capsys.readouterr().err
    with pytest.raises(BadInput, match=r"plant\.kind"):
        build.plant(_scenario(STEP))


@pytest.mark.parametrize("flag", [["--controller", "lqr"], ["--transport", "udp"], ["--viewer"]])
def test_options_a_platoon_does_not_take_are_exit_2(tmp_path, flag):
    assert main(["run", str(STEP), *flag, "--out", str(tmp_path / "r")]) == 2


def test_a_sweep_of_a_platoon_takes_no_controllers_option(tmp_path, capsys):
    out = tmp_path / "sw"
    assert (
        main(["sweep", str(STEP), "--controllers", "lqr", "--seeds", "1", "--out", str(out)]) == 2
    )
    assert "platoon.controller" in capsys.readouterr().err and not out.exists()


def test_the_followers_are_told_model_lag_while_the_vehicles_keep_actuator_lag():
    told = _scenario(SINE, "platoon.actuator_lag=0.3", "platoon.model_lag=0.1")
    setup = follower_setup(told, 1)
    phi, gamma = point_mass_matrices(0.1, DT)
    assert np.array_equal(setup.model.A, phi) and np.array_equal(setup.model.B, gamma)
    assert setup.platoon is not None and setup.platoon.actuator_lag == 0.1
    same = follower_setup(_scenario(SINE, "platoon.actuator_lag=0.3"), 1)
    assert same.platoon is not None and same.platoon.actuator_lag == 0.3  # default: the plant's
    # Plain CACC does not use τ: the model lag changes the predictive CACC's runs alone.
    short = ("duration=20",)
    plain = [run_platoon(_scenario(SINE, *short, "platoon.actuator_lag=0.3", *m)) for m in
             [(), ("platoon.model_lag=0.1",)]]  # fmt: skip
    assert np.array_equal(plain[0].records[2].u_cmd, plain[1].records[2].u_cmd)
    predictive = [
        run_platoon(
            _scenario(SINE, *short, "platoon.actuator_lag=0.3", "platoon.compensation=true", *m)
        )
        for m in [(), ("platoon.model_lag=0.1",)]
    ]
    assert not np.array_equal(predictive[0].records[2].u_cmd, predictive[1].records[2].u_cmd)
