"""A fleet on one cloud (docs/fleet.md): shared cells and server, on the linear plant."""

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest

from testbed.cli import main
from testbed.config import load_scenario
from testbed.config.fleet import (
    SERVER_POLICIES,
    CellSide,
    FleetConfig,
    ServerTable,
    VehicleOverride,
)
from testbed.config.io import shipped_scenarios
from testbed.config.overrides import parse_assignments
from testbed.errors import BadInput
from testbed.network.cell import Background, CellConfig
from testbed.network.delays import Constant, Gamma
from testbed.sim.experiment import simulate
from testbed.sim.fleet import run_fleet, vehicle_seed
from testbed.sim.server import POLICIES, CloudServer, ServerConfig

INF = CellSide(CellConfig(rate=math.inf))


def _numbers(frame):
    """The frame without its wall-clock columns (the controller's compute time)."""
    return frame.drop(columns=[c for c in frame if c.startswith("controller_")])


def _scenario(name, *sets):
    return load_scenario(name, parse_assignments(["plant.kind=linear", *sets], "--set"))


def _fleet(scenario, **fleet):
    return dataclasses.replace(scenario, fleet=FleetConfig(**fleet))


# -- a fleet of one is the vehicle alone --------------------------------------------------------


@pytest.mark.parametrize("controller", ["proposed", "lqr"])
def test_fleet_of_one_is_linear_sim_bit_for_bit(controller):
    s = load_scenario("linear-sim", parse_assignments(["duration=10"], "--set"))
    alone, _ = simulate(s, controller, 4)
    fleet = run_fleet(_fleet(s, size=1), controller, 4)
    pd.testing.assert_frame_equal(_numbers(fleet.logs[0].frame), _numbers(alone.frame))


FRESHEST = [
    ("paper-sim-loss", ("duration=10",)),  # integer-step delays, loss
    ("cellular-trace", ("duration=10", "network.downlink.apply=tick")),  # a trace in seconds
    (
        "cellular-trace",
        (
            "duration=10",
            "network.downlink.apply=tick",
            "network.uplink.duplicate=0.3",
            'network.downlink.compute={kind="gamma",shape=2.0,scale=0.004}',
        ),
    ),
]


@pytest.mark.parametrize(("name", "sets"), FRESHEST)
@pytest.mark.parametrize("controller", ["proposed", "gonzalez"])
def test_fleet_of_one_on_infinite_cells_is_bit_for_bit(name, sets, controller):
    s = _scenario(name, *sets)
    alone, _ = simulate(s, controller, 2)
    fleet = run_fleet(_fleet(s, size=1, uplink=INF, downlink=INF), controller, 2)
    assert fleet.fleet.uplink is not None and fleet.fleet.downlink is not None
    pd.testing.assert_frame_equal(_numbers(fleet.logs[0].frame), _numbers(alone.frame))
    assert fleet.metrics["cell"]["uplink"]["sent"] == s.n_steps


def _linear_shipped():
    """The shipped scenarios that run on the linear plant (no speed profile), 5 s each.

    A shipped fleet scenario is a fleet already, not a vehicle alone.
    """
    out = []
    for name in shipped_scenarios():
        sc = load_scenario(name)
        if sc.speed.profile is None and sc.fleet is None and sc.platoon is None:
            out.append(name)
    return out


@pytest.mark.parametrize("name", _linear_shipped())
def test_every_shipped_scenario_as_a_fleet_of_one_is_bit_for_bit(name):
    raw = load_scenario(name)
    sets = ["duration=5"]
    if raw.network.downlink.apply == "arrival":  # physics steps: the MuJoCo plant's
        sets.append("network.downlink.apply=tick")
    s = _scenario(name, *sets)
    freshest = {s.network.uplink.rule, s.network.downlink.rule} == {"freshest"}
    for controller in s.controllers:
        alone = _numbers(simulate(s, controller, 1)[0].frame)
        fleet = run_fleet(_fleet(s, size=1), controller, 1)
        pd.testing.assert_frame_equal(_numbers(fleet.logs[0].frame), alone)
        if freshest:
            cells = run_fleet(_fleet(s, size=1, uplink=INF, downlink=INF), controller, 1)
            pd.testing.assert_frame_equal(_numbers(cells.logs[0].frame), alone)


def test_fleet_of_one_on_an_idle_server_is_bit_for_bit():
    s = _scenario("paper-sim-loss", "duration=10")
    alone, _ = simulate(s, "proposed", 1)
    fleet = run_fleet(_fleet(s, size=1, uplink=INF, server=ServerTable()), "proposed", 1)
    pd.testing.assert_frame_equal(_numbers(fleet.logs[0].frame), _numbers(alone.frame))
    assert fleet.metrics["server"]["jobs"] == s.n_steps
    assert fleet.metrics["server"]["late_commands"] == 0


def test_an_idle_server_on_delays_in_seconds_sends_each_command_when_its_packet_arrives():
    """Not at the tick, as the vehicle alone does: the same d^O, a d^I never larger."""
    s = _scenario("cellular-trace", *TRACE)
    alone = simulate(s, "proposed", 2)[0].frame
    fleet = run_fleet(_fleet(s, size=1, uplink=INF, server=ServerTable()), "proposed", 2)
    frame = fleet.logs[0].frame
    np.testing.assert_array_equal(frame["d_O"], alone["d_O"])
    assert (frame["d_I"] <= alone["d_I"]).all()
    assert frame["d_I"].mean() < alone["d_I"].mean()
    assert fleet.metrics["server"]["late_commands"] == 0


# -- seeds ----------------------------------------------------------------------------------------


def test_adding_vehicles_keeps_the_lower_numbered_draws():
    s = _scenario("paper-sim-loss", "duration=5")
    small = run_fleet(_fleet(s, size=2), "proposed", 7)
    large = run_fleet(_fleet(s, size=4), "proposed", 7)
    for i in range(2):
        pd.testing.assert_frame_equal(_numbers(small.logs[i].frame), _numbers(large.logs[i].frame))
    assert vehicle_seed(7, 0) == 7
    assert len({vehicle_seed(7, i) for i in range(50)}) == 50
    # On a shared cell the vehicles' own draws (propagation) stay; the waits change.
    cell = CellSide(CellConfig(rate=1e6))
    a = run_fleet(_fleet(s, size=2, uplink=cell, phase="aligned"), "proposed", 7)
    b = run_fleet(_fleet(s, size=6, uplink=cell, phase="aligned"), "proposed", 7)
    up_a, up_b = a.logs[1].uplink, b.logs[1].uplink
    np.testing.assert_array_equal(up_a["delay"], up_b["delay"])
    np.testing.assert_array_equal(up_a["lost"], up_b["lost"])
    wait_a = (up_a["depart_time"] - up_a["send_time"]).mean()
    wait_b = (up_b["depart_time"] - up_b["send_time"]).mean()
    assert 0 < wait_a < wait_b  # behind one other packet at most, then behind up to five


def test_same_seed_same_numbers():
    s = _scenario("paper-sim-loss", "duration=5")
    cell = CellSide(CellConfig(rate=1e6, background=Background(2e5)))
    config = {"size": 5, "uplink": cell, "downlink": cell}
    server = ServerTable(cores=1, compute=Gamma(2.0, 0.003), policy="edf")
    a = run_fleet(_fleet(s, server=server, **config), "proposed", 3)
    b = run_fleet(_fleet(s, server=server, **config), "proposed", 3)
    drop = ("wall_time_s",)
    strip = [{k: v for k, v in m.items() if not k.startswith("controller_step")}
             for m in (*a.vehicle_metrics, *b.vehicle_metrics)]  # fmt: skip
    assert strip[:5] == strip[5:]
    ma = {k: v for k, v in a.metrics.items() if k not in (*drop, "vehicles")}
    mb = {k: v for k, v in b.metrics.items() if k not in (*drop, "vehicles")}
    assert ma == mb


BOTTLENECK = "fleet-server-bottleneck"


def test_on_a_server_bottleneck_the_three_policies_give_different_late_commands():
    """Jobs released at their packets' arrivals, between ticks, each due at its vehicle's tick."""
    assert SERVER_POLICIES == POLICIES
    s = load_scenario(BOTTLENECK, parse_assignments(["duration=10"], "--set"))
    late, d_i = {}, {}
    for policy in SERVER_POLICIES:
        server = dataclasses.replace(s.fleet.server, policy=policy)
        r = run_fleet(dataclasses.replace(s, fleet=dataclasses.replace(s.fleet, server=server)))
        assert r.metrics["server"]["policy"] == policy
        assert r.metrics["server"]["jobs"] == 9 * s.n_steps
        assert r.metrics["server"]["utilisation"] == pytest.approx(0.9)
        late[policy] = r.metrics["server"]["late_commands"]
        d_i[policy] = r.metrics["vehicles"]["mean_d_I"]["median"]
        assert sum(r.metrics["server"]["late_per_vehicle"]) == late[policy]
    assert len(set(late.values())) == 3, late
    # The earliest deadline first misses fewest; round-robin ignores both release and deadline.
    assert late["edf"] < late["fifo"] < late["round-robin"], late
    assert d_i["edf"] <= d_i["fifo"] < d_i["round-robin"], d_i
    # Alone, the command computed on the packet's arrival is never late and is at the
    # actuator by the vehicle's next tick: d^I = 0 (a tick-released job would add a step).
    alone = run_fleet(dataclasses.replace(s, fleet=dataclasses.replace(s.fleet, size=1)))
    assert alone.metrics["server"]["late_commands"] == 0
    assert alone.vehicle_metrics[0]["mean_d_I"] == 0.0


@pytest.mark.parametrize("policy", SERVER_POLICIES)
def test_the_servers_order_window_by_window_is_its_order_with_every_job_known(policy):
    """Jobs submitted a window (or a step) ahead schedule as if all were known from the start."""
    s = load_scenario(BOTTLENECK, parse_assignments(["duration=5"], "--set"))
    server = dataclasses.replace(s.fleet.server, policy=policy)
    r = run_fleet(dataclasses.replace(s, fleet=dataclasses.replace(s.fleet, server=server)))
    jobs = r.fleet.server.jobs
    assert len(jobs) == 9 * s.n_steps
    dt = s.network.control_period
    # Some jobs are released between ticks, some before their step's window began.
    assert sum(j.release < j.tag * dt for j in jobs) > 0
    assert sum((j.release - r.fleet.phases[j.vehicle]) % dt > 1e-9 for j in jobs) > len(jobs) // 2
    offline = CloudServer(ServerConfig(1, Constant(0.0), policy), 9)
    for j in sorted(jobs, key=lambda j: (j.vehicle, j.tag)):
        offline.submit(j.vehicle, j.release, j.deadline, j.tag, compute=j.finish - j.start)
    again = offline.run_until(math.inf)
    assert [(j.vehicle, j.tag) for j in again] == [(j.vehicle, j.tag) for j in jobs]
    assert [j.start for j in again] == pytest.approx([j.start for j in jobs], abs=1e-12)
    assert offline.late == r.metrics["server"]["late_commands"]


def test_a_late_command_is_still_sent_and_its_lateness_is_in_d_i():
    s = load_scenario(BOTTLENECK, parse_assignments(["duration=5"], "--set"))
    server = dataclasses.replace(s.fleet.server, policy="round-robin")
    r = run_fleet(dataclasses.replace(s, fleet=dataclasses.replace(s.fleet, server=server)))
    for i, log in enumerate(r.logs):
        late = r.fleet.server.late[i]
        d_i = log.frame["d_I"].to_numpy()
        # Each late command shows as a step of d^I (the command is applied a tick later).
        assert int((d_i >= 1).sum()) >= late
        assert int(log.downlink["used"].sum()) > 0
    assert max(r.fleet.server.late) > 0
    assert r.metrics["server"]["lateness_max_s"] > 0


def test_phases_spread_by_default():
    f = FleetConfig(size=4, vehicles=(VehicleOverride(2, phase=0.01),))
    assert [f.phase_of(i, 0.05) for i in range(4)] == pytest.approx([0.0, 0.0125, 0.01, 0.0375])
    assert FleetConfig(size=3, phase="aligned").phase_of(2, 0.05) == 0.0
    g = FleetConfig(size=5, lanes=2, spacing=10.0)
    assert [g.lane_of(i) for i in range(5)] == [0, 1, 0, 1, 0]
    assert [g.start_of(i, 2.0) for i in range(5)] == [2.0, 2.0, 12.0, 12.0, 22.0]


# -- the load of the others ----------------------------------------------------------------------


# Delays in seconds (a trace): a wait moves an arrival past a tick in proportion to its length.
TRACE = ("duration=10", "network.downlink.apply=tick")


def test_the_others_packets_raise_a_vehicles_output_delay_on_a_shared_cell():
    s = _scenario("cellular-trace", *TRACE)
    cell = CellSide(CellConfig(rate=2e6))  # 432-byte packets: 1.73 ms each, 29 per period
    means = []
    for n in (1, 4, 16):
        r = run_fleet(_fleet(s, size=n, uplink=cell, phase="aligned"), "proposed", 5)
        means.append(r.vehicle_metrics[0]["mean_d_O"])
        assert r.metrics["cell"]["uplink"]["sent"] == n * s.n_steps
    alone = run_fleet(_fleet(s, size=1, uplink=INF), "proposed", 5).vehicle_metrics[0]
    # Alone on the cell a packet still takes its own transmission time.
    assert alone["mean_d_O"] < means[0] < means[1] < means[2], (alone["mean_d_O"], means)
    # Ticks spread over the period: at utilisation below one, nobody waits (D/D/1).
    spread = run_fleet(_fleet(s, size=16, uplink=cell), "proposed", 5)
    assert spread.vehicle_metrics[0]["mean_d_O"] == means[0]
    assert spread.metrics["cell"]["uplink"]["wait_p99_s"] == pytest.approx(432 * 8 / 2e6)
    # ... until background traffic takes its share of the cell.
    busy = CellSide(CellConfig(rate=2e6, background=Background(1.2e6)))
    loaded = run_fleet(_fleet(s, size=16, uplink=busy), "proposed", 5)
    assert loaded.vehicle_metrics[0]["mean_d_O"] > means[0]


def test_the_others_jobs_raise_a_vehicles_input_delay_on_a_busy_server():
    s = _scenario("cellular-trace", *TRACE)
    server = ServerTable(cores=1, compute=Gamma(2.0, 0.005))  # 10 ms a job on average
    runs = [run_fleet(_fleet(s, size=n, server=server), "proposed", 5) for n in (1, 4)]
    d_i = [r.vehicle_metrics[0]["mean_d_I"] for r in runs]
    late = [r.metrics["server"]["late_commands"] for r in runs]
    assert d_i[0] < d_i[1], d_i
    assert late[0] < late[1], late
    util = [r.metrics["server"]["utilisation"] for r in runs]
    assert util[1] == pytest.approx(4 * util[0], rel=0.1)
    assert sum(runs[1].metrics["server"]["late_per_vehicle"]) == late[1]
    # Two cores carry the four vehicles' jobs with fewer late commands.
    two = run_fleet(_fleet(s, size=4, server=dataclasses.replace(server, cores=2)), "proposed", 5)
    assert two.metrics["server"]["late_commands"] < late[1]


def test_drop_tail_drops_exactly_what_exceeds_the_limit():
    s = _scenario("paper-sim-loss", "duration=5", "network.uplink.loss=0.0")
    # Six packets at one instant; the cell holds four; each period the queue empties.
    cell = CellSide(CellConfig(rate=2e6, limit_packets=4))
    r = run_fleet(_fleet(s, size=6, uplink=cell, phase="aligned"), "proposed", 5)
    stats = r.metrics["cell"]["uplink"]
    assert stats["dropped"] == 2 * s.n_steps
    dropped = sum(int(log.uplink["dropped"].sum()) for log in r.logs)
    assert dropped == 2 * s.n_steps


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_mean_wait_of_the_fleet_cell_is_md1(rho):
    """Poisson arrivals of fixed-size packets through a fleet's uplink cell stage: M/D/1.

    The cell carries, besides one vehicle's 1-byte packets (a 10^-6 share of the load), Poisson
    background packets of 1200 bytes at utilisation rho, for more than 10^6 packets; their
    mean waiting time is Pollaczek–Khinchine's rho / (2 mu (1 - rho)) within 5 %.
    """
    size, mu = 1200, 1e4  # [byte], packets per second served
    rate = mu * 8 * size
    duration = math.ceil(1.0e6 / (rho * mu)) + 1
    s = load_scenario(
        "linear-sim",
        parse_assignments(["network.uplink.rule=freshest", f"duration={duration}"], "--set"),
    )
    cell = CellSide(CellConfig(rate, background=Background(rho * rate, size)), packet_bytes=1)
    r = run_fleet(_fleet(s, size=1, uplink=cell), "proposed", 0)
    assert r.logs[0].meta["n_steps"] == s.n_steps
    stats = r.fleet.uplink.cell.stats
    assert stats.background_sent >= 1_000_000
    wait = stats.background_wait / stats.background_sent
    assert wait == pytest.approx(rho / (2 * mu * (1 - rho)), rel=0.05)


# -- the run directory and the command line -----------------------------------------------------

FLEET_TOML = """
name = "fleet-test"
duration = 4.0
controllers = ["proposed"]
[plant]
kind = "linear"
[network.uplink]
delay = { kind = "uniform", low = 1, high = 3 }
rule = "freshest"
[network.downlink]
delay = 1
rule = "freshest"
[fleet]
size = 3
spacing = 15.0
[fleet.cell.uplink]
rate = 2e6
limit_packets = 50
background = { kind = "poisson", rate = 2e5 }
[fleet.cell.downlink]
rate = 2e6
[fleet.server]
cores = 1
policy = "round-robin"
compute = { kind = "constant", value = 0.004 }
[[fleet.vehicle]]
index = 2
controller = "lqr"
output_bounds = [1, 4]
"""


def test_testbed_run_writes_the_fleet_directory(tmp_path, capsys):
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET_TOML)
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--seed", "3"]) == 0
    assert "fleet of 3" in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    assert m["fleet_size"] == 3 and m["status"] == "ok"
    for key in ("mean_abs_y_L", "max_abs_y_L", "mean_d_O", "mean_d_I"):
        assert set(m["vehicles"][key]) == {"worst", "median", "p95"}
    assert len(m["exceedance"]["O"]) == 3
    for side in ("uplink", "downlink"):
        assert {"utilisation", "queue_p50", "queue_p99"} <= set(m["cell"][side])
    assert m["server"]["policy"] == "round-robin" and m["server"]["jobs"] == 3 * 80
    table = pd.read_csv(out / "fleet.csv")
    assert list(table["vehicle"]) == [0, 1, 2]
    assert list(table["controller"]) == ["proposed", "proposed", "lqr"]
    assert list(table["start"]) == [0.0, 15.0, 30.0]
    assert table["seed"][0] == 3
    for i in range(3):
        d = out / "vehicles" / str(i)
        assert {p.name for p in d.iterdir()} == {"scenario.toml", "timeseries.csv", "metrics.json"}
        vm = json.loads((d / "metrics.json").read_text())
        assert vm["mean_abs_y_L"] == pytest.approx(table["mean_abs_y_L"][i])
        assert "[fleet]" not in (d / "scenario.toml").read_text()
    assert json.loads((out / "vehicles/2/metrics.json").read_text())["told_h2_O"] == 4
    # The resolved scenario reads back as the same fleet.
    again = load_scenario(out / "scenario.toml")
    assert again.fleet == load_scenario(path).fleet
    # A sweep's key syntax reaches the fleet.
    out5 = tmp_path / "run5"
    assert main(["run", str(path), "--out", str(out5), "--set", "fleet.size=5"]) == 0
    assert len(pd.read_csv(out5 / "fleet.csv")) == 5


BAD = [
    ("size = 3", "size = 0", "fleet.size"),
    ("rate = 2e6\nlimit_packets", "rate = 0\nlimit_packets", "fleet.cell.uplink.rate"),
    ("limit_packets = 50", "limit_packets = 0", "fleet.cell.uplink.limit_packets"),
    ("limit_packets = 50", "limit_bytes = 100", "fleet.cell.uplink.limit_bytes"),
    ('high = 3 }\nrule = "freshest"', 'high = 3 }\nrule = "delay-line"', "network.uplink.rule"),
    ("index = 2", "index = 2\nlane = 1", "fleet.vehicle[0].lane"),
    ("index = 2", "index = 7", "fleet.vehicle[0].index"),
    ("index = 2", "index = 2\nphase = 0.05", "fleet.vehicle[0].phase"),
    ("cores = 1", "cores = 0", "fleet.server.cores"),
    ('policy = "round-robin"', 'policy = "lifo"', "fleet.server.policy"),
    ("spacing = 15.0", "spacing = 15.0\nconvoy = true", "fleet.convoy"),
    ("index = 2", 'index = 2\nvehicle = "no-such-car"', "fleet.vehicle[0].vehicle"),
]


@pytest.mark.parametrize(("old", "new", "key"), BAD)
def test_bad_fleet_input_is_exit_2_naming_the_key(tmp_path, capsys, old, new, key):
    assert old in FLEET_TOML
    path = tmp_path / "bad.toml"
    path.write_text(FLEET_TOML.replace(old, new, 1))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert key in err and str(path) in err and "Traceback" not in err
    assert not out.exists()
    with pytest.raises(BadInput) as exc:
        load_scenario(path)
    assert ".".join(exc.value.key) == key  # the key path is a part of the error


def test_udp_transport_with_a_fleet_is_exit_2(tmp_path, capsys):
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET_TOML)
    assert main(["run", str(path), "--transport", "udp", "--out", str(tmp_path / "r")]) == 2
    assert "--transport udp" in capsys.readouterr().err


def test_a_compute_model_beside_the_server_is_bad_input():
    s = _scenario(
        "paper-sim-loss", 'network.downlink.compute={kind="constant",value=0.001}', "duration=2"
    )
    with pytest.raises(BadInput, match=r"network\.downlink\.compute"):
        run_fleet(_fleet(s, size=2, server=ServerTable(compute=Constant(0.001))), "lqr", 0)


def test_a_fleet_is_never_run_as_one_vehicle(tmp_path):
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET_TOML)
    with pytest.raises(BadInput, match="runs with `testbed run` only"):
        simulate(load_scenario(path), "lqr", 0)


_RAISES = """
from controllers.base import Controller


class Raises(Controller):
    def __init__(self, setup, **options):
        super().__init__(setup.n_states)

    def step(self, k, y, stamp):
        if k == 40:
            raise ZeroDivisionError("on purpose")
        return 0.0
"""


def test_a_vehicle_whose_step_raises_ends_the_fleet_run_with_its_log(tmp_path, capsys):
    (tmp_path / "ctl.py").write_text(_RAISES)
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET_TOML.replace('controller = "lqr"', 'controller = "ctl.py:Raises"'))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out)]) == 1
    assert "ZeroDivisionError: on purpose at step 40" in capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "error" and "on purpose" in m["error"]
    assert [p.name for p in (out / "vehicles").iterdir()] == ["2"]
    vm = json.loads((out / "vehicles/2/metrics.json").read_text())
    assert vm["status"] == "error" and vm["n_steps"] == 41
    assert (out / "vehicles/2/error.log").is_file()


_SWERVES = """
from controllers.base import Controller


class Swerves(Controller):
    def __init__(self, setup, **options):
        super().__init__(setup.n_states)

    def step(self, k, y, stamp):
        return 0.3
"""


def test_a_vehicle_that_stops_leaves_the_others_and_the_cell(tmp_path):
    (tmp_path / "swerve.py").write_text(_SWERVES)
    s = _scenario("cellular-trace", *TRACE)
    lost = VehicleOverride(1, controller=f"{tmp_path}/swerve.py:Swerves")
    cell = CellSide(CellConfig(rate=2e6))
    r = run_fleet(_fleet(s, size=3, uplink=cell, vehicles=(lost,)), "proposed", 5)
    assert r.metrics["vehicles_diverged"] == 1 and r.metrics["status"] == "diverged"
    steps = [log.meta["n_steps"] for log in r.logs]
    assert steps[0] == steps[2] == s.n_steps and steps[1] < s.n_steps
    assert "|y_L| > 5.0 m" in r.logs[1].meta["stop_reason"]
    assert r.metrics["cell"]["uplink"]["sent"] == 2 * s.n_steps + steps[1]
    alone = run_fleet(_fleet(s, size=3, uplink=cell), "proposed", 5)
    # Spread ticks: the others never waited behind vehicle 1, and their runs do not change.
    pd.testing.assert_frame_equal(_numbers(r.logs[0].frame), _numbers(alone.logs[0].frame))


def test_a_bad_override_names_the_vehicle():
    s = _scenario("paper-sim-loss", "duration=2")
    with pytest.raises(BadInput, match=r"fleet\.vehicle\[0\]\.offset: vehicle 1: must be within"):
        run_fleet(_fleet(s, size=2, vehicles=(VehicleOverride(1, offset=5.5),)), "lqr", 0)


def test_a_vehicle_may_have_its_own_vehicle_set_and_road(tmp_path):
    text = FLEET_TOML.replace('controller = "lqr"', 'vehicle = "cs55"\nroad = "straight"')
    path = tmp_path / "fleet.toml"
    path.write_text(text)
    s = load_scenario(path)
    own = s.fleet.override(2)
    assert own.vehicle.name == "cs55" and own.road == "straight"
    r = run_fleet(s, "proposed", 0)
    assert r.fleet.scenarios[2].plant.vehicle.name == "cs55"
    assert r.fleet.scenarios[2].road.path == "straight"
    assert r.fleet.scenarios[1].plant.vehicle.name == s.plant.vehicle.name
    # The straight road: nothing to follow but the initial offset, decaying.
    assert r.vehicle_metrics[2]["mean_abs_y_L"] < r.vehicle_metrics[1]["mean_abs_y_L"]
    # Written inline, read back the same.
    (tmp_path / "again.toml").write_text(s.to_toml())
    assert load_scenario(tmp_path / "again.toml").fleet == s.fleet


def test_measured_compute_times_release_the_jobs_at_the_ticks():
    """The measured time is known once the controller ran: the cloud then steps on its timer."""
    measured = 'network.downlink.compute="measured"'
    s = load_scenario(BOTTLENECK, parse_assignments(["duration=2", measured], "--set"))
    r = run_fleet(s)
    jobs, dt = r.fleet.server.jobs, s.network.control_period
    assert len(jobs) == 9 * s.n_steps
    ticks = [j.tag * dt + r.fleet.phases[j.vehicle] for j in jobs]
    assert [j.release for j in jobs] == pytest.approx(ticks, abs=1e-12)
    assert all(j.finish > j.start for j in jobs)  # the controller's own wall time
    # Wall times make the run not reproducible, and its metrics.json says so, and why.
    assert r.metrics["deterministic"] is False
    assert "network.downlink.compute = 'measured'" in r.metrics["nondeterministic_reason"]
    assert "9 of 9 vehicles, and the server's schedule" in r.metrics["nondeterministic_reason"]
    modelled = run_fleet(load_scenario(BOTTLENECK, parse_assignments(["duration=2"], "--set")))
    assert modelled.metrics["deterministic"] is True
    assert modelled.metrics["nondeterministic_reason"] is None


def test_a_fleet_run_with_measured_compute_times_says_it_is_not_deterministic(tmp_path, capsys):
    """`testbed run` writes ``deterministic: false`` and the reason, and prints the reason."""
    measured = 'network.downlink.compute="measured"'
    out = tmp_path / "m"
    args = ["run", BOTTLENECK, "--set", "duration=1", "--no-rerun", "--out", str(out)]
    assert main([*args, "--set", measured]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["deterministic"] is False
    assert m["nondeterministic_reason"].startswith("network.downlink.compute = 'measured'")
    assert f"not deterministic: {m['nondeterministic_reason']}" in capsys.readouterr().out
    assert main([*args[:-1], str(tmp_path / "d")]) == 0
    d = json.loads((tmp_path / "d" / "metrics.json").read_text())
    assert (d["deterministic"], d["nondeterministic_reason"]) == (True, None)
    assert "not deterministic" not in capsys.readouterr().out


# -- lanes: each its own path parallel to the road ----------------------------------------------


def test_a_two_lane_fleets_row_starts_side_by_side_and_each_car_keeps_its_own_lane():
    s = _scenario("iso-dlc", "duration=5")
    result = run_fleet(_fleet(s, size=4, lanes=2, lane_width=3.5, spacing=15.0), "proposed", 0)
    assert result.metrics["status"] == "ok" and result.error == ""
    frames = [log.frame for log in result.logs]
    assert [len(f) for f in frames] == [s.n_steps] * 4
    # Row 0: vehicles 0 (lane 0) and 1 (lane 1) start at the same station, 3.5 m apart.
    for a, b in ((0, 1), (2, 3)):
        start_a, start_b = frames[a].iloc[0], frames[b].iloc[0]
        assert start_b["pos_x"] == pytest.approx(start_a["pos_x"], abs=1e-9)
        assert start_b["pos_y"] - start_a["pos_y"] == pytest.approx(3.5, abs=1e-9)
    assert frames[2].iloc[0]["pos_x"] - frames[0].iloc[0]["pos_x"] == pytest.approx(15.0)
    # Each tracks its own lane as well as the row's car on the road does (row 1, 15 m ahead,
    # is further into the double lane change in the same 5 s).
    err = [float(np.mean(np.abs(f["y_L"]))) for f in frames]
    assert max(err[:2]) < 0.05 and max(err[2:]) < 0.2
    assert abs(err[1] - err[0]) < 0.01 and abs(err[3] - err[2]) < 0.05
    # Along the straight entry (the first 15 m) the lanes stay 3.5 m apart.
    straight = frames[0]["pos_x"] < 12.0
    gap = frames[1]["pos_y"][straight] - frames[0]["pos_y"][straight]
    np.testing.assert_allclose(gap, 3.5, atol=0.05)
    # Lane 0 is the road itself: vehicle 0 runs as it does alone.
    alone, _ = simulate(s, "proposed", 0)
    pd.testing.assert_frame_equal(_numbers(frames[0]), _numbers(alone.frame))


@pytest.mark.parametrize(
    ("width", "key", "match"),
    [
        (40.0, "lanes", "reaches past the centre of the bend"),
        (30.0, "lane_width", "beyond what the vehicle can drive"),
    ],
)
def test_a_lane_the_vehicle_cannot_drive_is_bad_input(width, key, match):
    s = _fleet(_scenario("iso-dlc", "duration=5"), size=2, lanes=2, lane_width=width)
    with pytest.raises(BadInput, match=match) as err:
        run_fleet(s, "proposed", 0)
    assert err.value.key == ("fleet", key)
    assert "lane 1 (fleet.lanes = 2, fleet.lane_width =" in str(err.value)
