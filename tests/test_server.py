"""The cloud server: cores, compute times and the three scheduling policies."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.errors import BadInput
from testbed.network.delays import Constant, Uniform
from testbed.sim.server import CloudServer, ServerConfig

C = 0.01  # [s] compute time of one controller step


def _late_counts(policy: str) -> tuple[int, list[int]]:
    server = CloudServer(ServerConfig(1, Constant(C), policy), n_vehicles=3)
    order = []
    # Window 1: vehicles 0 and 1 at once; 1's tick comes soon.
    server.submit(0, 0.0, 0.05)
    server.submit(1, 0.0, 0.012)
    order += [j.vehicle for j in server.run_until(0.05)]
    # Window 2: all three at once; 1 and 2 are due soon.
    for v, deadline in ((0, 0.1), (1, 0.062), (2, 0.072)):
        server.submit(v, 0.05, deadline)
    order += [j.vehicle for j in server.run_until(0.1)]
    return server.late, order


def test_the_three_policies_serve_in_their_order_and_differ_in_late_commands():
    assert _late_counts("fifo") == (3, [0, 1, 0, 1, 2])
    assert _late_counts("edf") == (0, [1, 0, 1, 2, 0])
    assert _late_counts("round-robin") == (2, [0, 1, 2, 0, 1])


def test_cores_work_in_parallel_and_a_busy_server_delays_the_others():
    server = CloudServer(ServerConfig(2, Constant(C)), n_vehicles=4)
    for v in range(4):
        server.submit(v, 0.0, 0.05)
    finish = sorted(j.finish for j in server.run_until(0.05))
    assert finish == pytest.approx([C, C, 2 * C, 2 * C])
    alone = CloudServer(ServerConfig(1, Constant(C)), n_vehicles=4)
    alone.submit(3, 0.0, 0.05)
    assert alone.run_until(0.05)[0].finish == pytest.approx(C)  # without the others: C


def test_a_job_released_after_the_window_waits_and_a_more_urgent_one_can_overtake_it():
    server = CloudServer(ServerConfig(1, Constant(0.03), "edf"), n_vehicles=3)
    server.submit(0, 0.0, 0.2)
    server.submit(1, 0.06, 0.3)
    assert [j.vehicle for j in server.run_until(0.05)] == [0]  # 1 not yet released
    server.submit(2, 0.06, 0.1)
    second = server.run_until(0.1)
    assert [j.vehicle for j in second] == [2, 1]  # 2's deadline first
    assert second[0].start == pytest.approx(0.06)
    assert second[1].start == pytest.approx(0.09) and not second[1].late


def test_compute_times_from_the_model_are_deterministic_by_seed():
    def finishes(seed):
        s = CloudServer(ServerConfig(1, Uniform(0.001, 0.004)), 5, np.random.default_rng(seed))
        for v in range(5):
            s.submit(v, 0.0, 0.05)
        return [j.finish for j in s.run_until(0.05)]

    assert finishes(4) == finishes(4) and finishes(4) != finishes(5)


@pytest.mark.parametrize(
    ("kwargs", "key"), [({"cores": 0}, "cores"), ({"policy": "lifo"}, "policy")]
)
def test_bad_server_settings_are_refused_naming_the_key(kwargs, key):
    with pytest.raises(BadInput, match=f"^{key}:"):
        ServerConfig(**kwargs)


def test_a_vehicles_jobs_run_one_at_a_time_even_on_free_cores():
    server = CloudServer(ServerConfig(2, Constant(C)), n_vehicles=2)
    server.submit(0, 0.0, 0.05, tag=0)
    server.submit(0, 0.001, 0.05, tag=1)  # its next step, released while the first runs
    jobs = server.run_until(0.05)
    assert [(j.tag, j.start) for j in jobs] == [(0, 0.0), (1, pytest.approx(C))]
    server.submit(1, 0.06, 0.1)
    server.submit(0, 0.06, 0.1)
    server.withdraw(0)  # vehicle 0 left: its job not started is dropped
    assert [j.vehicle for j in server.run_until(0.1)] == [1]
