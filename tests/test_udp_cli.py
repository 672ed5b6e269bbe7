"""Bad input to the real-time commands: one line naming the option, exit code 2."""

from __future__ import annotations

import pytest

from testbed.cli import main


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["vehicle", "paper-sim", "--listen", "localhost"], "--listen"),
        (["vehicle", "paper-sim", "--listen", "127.0.0.1:70000"], "--listen"),
        (["vehicle", "paper-sim", "--speedup", "0"], "--speedup"),
        (["vehicle", "paper-sim", "--budget", "1.5"], "--budget"),
        (["vehicle", "paper-sim", "--rt-priority", "100"], "--rt-priority"),
        (["vehicle", "paper-sim", "--watchdog", "0"], "--watchdog"),
        (["cloud", "paper-sim", "--connect", "nowhere"], "--connect"),
        (["cloud", "paper-sim", "-c", "nope", "--connect", "127.0.0.1:1"], "--controller 'nope'"),
        (["run", "paper-sim", "-c", "gonzalez", "--transport", "udp"], "--controller gonzalez"),
        (["run", "paper-sim", "--transport", "udp", "--spawn"], "--spawn"),
        (["run", "speed-ramp", "--transport", "udp"], "[speed]"),
        (["vehicle", "stop-and-go", "--listen", "127.0.0.1:0"], "[speed]"),
        (["cloud", "speed-ramp", "--connect", "127.0.0.1:1"], "[speed]"),
    ],
)
def test_bad_input_names_the_option(argv, names, capsys, tmp_path):
    assert main([*argv, *(["--out", str(tmp_path / "r")] if argv[0] != "cloud" else [])]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and names in err, err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["vehicle", "paper-sim", "--seed", "-1"], "--seed"),
        (["vehicle", "paper-sim", "--duration", "0"], "--duration"),
        (["vehicle", "paper-sim", "--rerun", "some"], "--rerun"),
        (["cloud", "paper-sim", "--connect", "127.0.0.1:1", "--connect-timeout", "0"], "--connect"),
    ],
)
def test_the_shared_options_are_bounded_as_in_run(argv, names, capsys):
    assert main(argv) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"argument {names}" in last, last


@pytest.mark.parametrize(
    ("argv", "rerun"),
    [([], "all"), (["--rerun", "first"], "first"), (["--no-rerun"], "none")],
)
def test_the_vehicle_takes_the_recording_options_of_run(argv, rerun):
    from testbed.cli import build_parser

    for command in (["vehicle", "paper-sim"], ["run", "paper-sim", "--transport", "udp"]):
        assert build_parser().parse_args([*command, *argv]).rerun == rerun


def test_a_busy_port_is_bad_input(capsys, tmp_path):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        code = main(
            ["vehicle", "paper-sim", "--listen", f"127.0.0.1:{port}", "--out", str(tmp_path / "r")]
        )
    assert code == 2 and "cannot bind" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("downlink", "names"),
    [({"apply": "arrival"}, "downlink.apply"), ({"compute": "measured"}, "downlink.compute")],
)
def test_downlink_options_of_the_simulated_loop_only_are_refused(downlink, names):
    from testbed.config import load_scenario
    from testbed.config.io import scenario_from_dict
    from testbed.errors import BadInput
    from testbed.sim.realtime import check_realtime_scenario

    d = load_scenario("paper-sim").to_dict()
    d["network"]["downlink"].update(rule="freshest", **downlink)
    with pytest.raises(BadInput, match=names):
        check_realtime_scenario(scenario_from_dict(d))
