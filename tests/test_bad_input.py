"""Bad input across every command: the mistakes a user makes, each refused before any work.

Every case runs the real command line in-process in an empty directory holding the files below,
and must end with exit code 2, one line on stderr naming the file or option (and what is
allowed), no traceback, and nothing written. Each fails before any simulation, in milliseconds
once the command's modules are imported.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from testbed.cli import main
from testbed.config.io import SCENARIOS_DIR

GOOD = (SCENARIOS_DIR / "linear-sim.toml").read_text()
UPLINK = 'delay = { kind = "uniform", low = 4, high = 7 }'


def _trace_scenario(file: str) -> str:
    return GOOD.replace(UPLINK, f'delay = {{ kind = "trace", file = "{file}" }}', 1)


FILES: dict[str, str | bytes] = {
    "a-file": "x",
    "empty.toml": "",
    "garbage.toml": bytes(range(128, 256)) * 3,
    "syntax.toml": "name = \n[[[",
    "unknown-key.toml": GOOD + "\nbogus = 1\n",
    "bad-type.toml": GOOD.replace("duration = 20.0", "duration = 'x'"),
    "empty.csv": "",
    "garbage.csv": bytes(range(128, 256)) * 3,
    "header.csv": "send_time,delay\n",
    "columns.csv": "a,b\n1,2\n",
    "text.csv": "send_time,delay\n0,abc\n0.05,0.1\n",
    "negative.csv": "send_time,delay\n0,-0.1\n0.05,0.1\n",
    "decreasing.csv": "send_time,delay\n1,0.1\n0.5,0.1\n0.7,0.1\n",
    "log-columns.csv": "t,v,delta\n0,1,0\n",
    "waypoints-nan.csv": "x,y\n0,0\n1,nan\n2,0\n3,0\n4,0\n",
    "path-missing.toml": GOOD.replace('path = "straight"', 'path = "nope.csv"'),
    "path-nan.toml": GOOD.replace('path = "straight"', 'path = "waypoints-nan.csv"'),
    "trace-missing.toml": _trace_scenario("nope.csv"),
    "trace-empty.toml": _trace_scenario("empty.csv"),
    "trace-negative.toml": _trace_scenario("negative.csv"),
    "gains-keys.toml": 'name = "g"\nn_states = 4\n',
    "gains-missing.toml": GOOD.replace('gains = "paper-sim"', 'gains = "nope.toml"'),
    "vehicle-keys.toml": 'name = "v"\n',
    "controller.py": "class Other:\n    pass\n",
}

# (argv, what the message must name). The argv's files are those above.
CASES = [
    # run: scenarios, their files, controllers, options, outputs
    (["run", "nope"], "no such scenario"),
    (["run", "empty.toml"], "empty.toml: empty scenario file"),
    (["run", "garbage.toml"], "garbage.toml: not a text file"),
    (["run", "syntax.toml"], "syntax.toml: not valid TOML"),
    (["run", "unknown-key.toml"], "controller.bogus: unknown key; allowed keys"),
    (["run", "bad-type.toml"], "duration: must be a number"),
    (["run", "path-missing.toml"], "nope.csv: waypoint file not found"),
    (["run", "path-nan.toml"], "column y: 'nan' is not a finite number"),
    (["run", "trace-missing.toml"], "nope.csv: trace file not found"),
    (["run", "trace-empty.toml"], "empty.csv: the trace is empty"),
    (["run", "trace-negative.toml"], "column delay: must be >= 0, got -0.1"),
    (["run", "gains-missing.toml"], "controller.gains"),
    (["run", "linear-sim", "-c", "nope"], "unknown controller 'nope'; allowed"),
    (["run", "linear-sim", "-c", "controller.py:Missing"], "has no attribute 'Missing'"),
    (["run", "linear-sim", "-c", "controller.py:Other"], "not a subclass"),
    (["run", "linear-sim", "--seed", "x"], "argument --seed/-s: must be an integer"),
    (["run", "linear-sim", "--plant", "bogus"], "argument --plant: invalid choice"),
    (["run", "linear-sim", "--out", "a-file"], "--out a-file: exists and is not a directory"),
    (["run", "linear-sim", "--video", "a-file/x.mp4"], "--video a-file/x.mp4: "),
    (["run", "linear-sim", "--video", "."], "--video .: must name an .mp4 file"),
    (["run", "linear-sim", "--video-ghosts"], "--video-ghosts: needs --video FILE.mp4"),
    (["run", "linear-sim", "--transport", "udp", "--watchdog", "0"], "--watchdog: must be"),
    (["run", "linear-sim", "--transport", "udp", "--give-up", "0"], "--give-up: must be"),
    # sweep and reproduce
    (["sweep", "linear-sim", "--grid", "nosuch.key=1,2"], "--grid nosuch.key=1: nosuch: unknown"),
    (["sweep", "linear-sim", "--scheduler", "notanaddress"], "argument --scheduler"),
    (["sweep", "linear-sim", "--scheduler", "tcp://host:0"], "port in 1..65535"),
    (["sweep", "linear-sim", "--format", "jpg"], "argument --format: invalid choice"),
    (["reproduce", "--scheduler", "bogus://h:1"], "argument --scheduler"),
    (["reproduce", "--seeds", "0"], "argument --seeds: must be an integer in [1,"),
    # view, check-controller, bench, list
    (["view", "nope"], "nope: no such file or directory"),
    (["view", "a-file"], "a-file: not a Rerun recording (.rrd)"),
    (["check-controller", "controller.py:Missing"], "has no attribute 'Missing'"),
    (["check-controller", "proposed", "--scenario", "nope"], "no such scenario"),
    (["check-controller", "proposed", "--set", "noeq"], "--set noeq: must be KEY=VALUE"),
    (["check-controller", "proposed", "--seed", "-1"], "--seed: must be an integer in [0,"),
    (["check-controller", "proposed", "--duration", "nan"], "--duration: must be a number in"),
    (["bench", "--only", "bogus"], "--only: unknown topic 'bogus'; allowed"),
    (["bench", "--json", "."], "--json .: is a directory"),
    (["list", "extra"], "unrecognized arguments: extra"),
    # identify: logs, parameter sets, options (all before the MuJoCo plant drives)
    (["identify", "--log", "nope.csv"], "nope.csv: file not found"),
    (["identify", "--log", "garbage.csv"], "garbage.csv: not a text file"),
    (["identify", "--log", "header.csv"], "header.csv: no data rows"),
    (["identify", "--log", "log-columns.csv"], "column 'r': missing required column"),
    (["identify", "--vehicle", "vehicle-keys.toml"], "vehicle-keys.toml"),
    (["identify", "--holdout", "2"], "argument --holdout: must be a number in [0.05, 0.7]"),
    (["identify", "--horizon", "0"], "argument --horizon: must be an integer >= 1"),
    (["identify", "--amplitude", "-1"], "argument --amplitude: must be a number in (0, 0.2]"),
    (["identify", "--relaxation", "nan"], "argument --relaxation: must be a number in [0, 10]"),
    (["identify", "--duration-scale", "1e9"], "argument --duration-scale: must be a number in"),
    (["identify", "--control-period", "1e9"], "argument --control-period: must be a number in"),
    (["identify", "--seed", "-1"], "argument --seed: must be an integer in [0,"),
    (["identify", "--speed", "0.3"], "argument --speed: must be a number in (0.5, 60]"),
    (["identify", "--fit", "c_f,c_f"], "--fit: a name given twice"),
    (["identify", "--fit", ","], "--fit: name at least one; allowed"),
    (["identify", "--fit", "roll_stiffness", "--model", "single-track"], "only with the roll"),
    (["identify", "--noise", "bogus"], "--noise: got 'bogus'; allowed"),
    # certify and design
    (["certify"], "vehicle: give a SCENARIO or --vehicle"),
    (["certify", "trace-missing.toml"], "nope.csv: trace file not found"),
    (["certify", "paper-sim", "--gains", "gains-keys.toml"], "gains-keys.toml"),
    (["certify", "paper-sim", "--uncertainty", "2"], "uncertainty: relative band must be in"),
    (["certify", "paper-sim", "--lqr", "1", "2"], "lqr: give 5 numbers"),
    (["certify", "paper-sim", "--worst"], "worst, speed-band: need --method switched"),
    (["certify", "paper-sim", "--map", "0", "0"], "argument --map: must be an integer in"),
    (["design", "paper-sim", "--beta", "2"], "--beta: must be a decay rate in (0, 1]"),
    (["design", "paper-sim", "--iterations", "0"], "--iterations: must be >= 1"),
    (["design", "paper-sim", "--speeds", "10,5"], "--speeds: must increase strictly"),
    (["design", "paper-sim", "--recipe", "30"], "--recipe: goes with --speeds"),
    (["design", "paper-sim", "--h2-max", "10"], "--h2-max: goes with --objective range"),
    (["design", "paper-sim", "--objective", "range"], "--h2-max: goes with --objective range"),
    (
        ["design", "paper-sim", "--speeds", "5,10", "--objective", "range", "--h2-max", "9"],
        "--objective range: a gain schedule",
    ),
    (["design", "paper-sim", "--out", "a-file/x"], "a-file is a file, not a directory"),
    # network
    (["network"], "name an action; allowed: stats, fit"),
    (["network", "bogus"], "argument ACTION: invalid choice"),
    (["network", "stats", "nope.csv"], "nope.csv: trace file not found"),
    (["network", "stats", "empty.csv"], "empty.csv: the trace is empty"),
    (["network", "stats", "columns.csv"], "missing column 'send_time'; a trace needs"),
    (["network", "stats", "text.csv"], "row 1, column delay: not a number ('abc')"),
    (["network", "stats", "decreasing.csv"], "decreases (0.5 after 1); send times must"),
    (["network", "stats", "linear-sim", "--packets", "5"], "--packets: must be in [10,"),
    (["network", "stats", "linear-sim", "--seed", "-1"], "--seed: must be an integer >= 0"),
    (["network", "stats", "text.csv", "--out", "a-file/x"], "a-file is a file"),
    (["network", "fit", "header.csv"], "header.csv: the trace has no rows"),
    (["network", "fit", "header.csv", "--out", "a-file"], "--out a-file: exists and is not"),
    # outputs where nothing can be created, whoever runs the tests (root passes os.access)
    (["certify", "paper-sim", "--out", "/proc/testbed-out"], "--out /proc/testbed-out: "),
    (["run", "linear-sim", "--out", "/proc/testbed-out"], "--out /proc/testbed-out: "),
    (["sweep", "linear-sim", "--out", "/proc/testbed-out"], "--out /proc/testbed-out: "),
    (["network", "fit", "text.csv", "--out", "/proc/testbed-out"], "--out /proc/testbed-out: "),
    (["bench", "--json", "/proc/testbed.json"], "--json /proc/testbed.json: "),
    # vehicle and cloud (before anything binds or connects)
    (["vehicle", "paper-sim", "--listen", "bogus"], "--listen 'bogus': expected HOST:PORT"),
    (["vehicle", "paper-sim", "--budget", "2"], "--budget: must be in (0, 0.9]"),
    (["vehicle", "paper-sim", "--out", "a-file"], "--out a-file: exists and is not"),
    (["cloud", "paper-sim"], "the following arguments are required: --connect"),
    (["cloud", "paper-sim", "--connect", "127.0.0.1:0"], "port 0 is no address to connect"),
    (["cloud", "paper-sim", "--connect", "127.0.0.1:5", "-c", "nope"], "unknown controller"),
    (["cloud", "paper-sim", "--connect", "127.0.0.1:5", "--log", "."], "--log .: is a dir"),
]


@pytest.fixture
def inputs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    for name, content in FILES.items():
        data = content if isinstance(content, bytes) else content.encode()
        (tmp_path / name).write_bytes(data)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _refused(argv: list[str], named: str, where: Path, capsys) -> None:
    before = sorted(where.rglob("*"))
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("testbed"), err
    assert named in lines[0], err
    assert sorted(where.rglob("*")) == before  # nothing written, no directory left


@pytest.mark.parametrize(("argv", "named"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_refused_in_one_line_before_any_work(argv, named, inputs, capsys):
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    _refused(argv, named, inputs, capsys)
    # A command run in-process leaves the process as it found it: Ctrl-C still interrupts.
    assert {s: signal.getsignal(s) for s in handlers} == handlers


def test_a_scheduler_that_does_not_answer_leaves_no_sweep_directory(inputs, capsys, monkeypatch):
    import distributed

    def unreachable(address):
        raise OSError(f"Timed out trying to connect to {address} after 30 s")

    monkeypatch.setattr(distributed, "Client", unreachable)
    argv = ["sweep", "linear-sim", "--seeds", "1", "--duration", "1"]
    argv += ["--scheduler", "tcp://127.0.0.1:1", "--no-progress"]
    _refused(argv, "--scheduler tcp://127.0.0.1:1: cannot connect", inputs, capsys)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads and searches every file")
@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["run", "locked/s.toml"], "cannot read: Permission denied"),
        (["network", "stats", "locked/t.csv"], "cannot read: Permission denied"),
        (["run", "linear-sim", "--out", "sealed/x"], "--out sealed/x: cannot be looked at"),
        (["bench", "--json", "sealed/x.json"], "--json sealed/x.json: cannot be looked at"),
        (["run", "linear-sim", "-c", "sealed/c.py:C"], "cannot be looked at"),
        (["view", "sealed/x"], "sealed/x: cannot be looked at"),
    ],
)
def test_unreadable_inputs_and_unsearchable_outputs(argv, named, inputs, capsys):
    locked, sealed = inputs / "locked", inputs / "sealed"
    locked.mkdir()
    (locked / "s.toml").write_text(GOOD)
    (locked / "t.csv").write_text("send_time,delay\n0,0.1\n")
    for f in locked.iterdir():
        f.chmod(0)
    sealed.mkdir(mode=0)
    try:
        _refused(argv, named, inputs, capsys)
    finally:
        sealed.chmod(0o755)
