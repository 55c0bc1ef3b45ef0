"""The kernel race (:mod:`ffarm.physics.dispatch`): after its warm-up it calls the faster of two equivalent
functions, re-timing the other only every ``probe_every`` calls."""

from __future__ import annotations

import time

from ffarm.physics.dispatch import FastestOf


def test_the_race_runs_the_faster_function_but_for_warm_up_and_probes():
    calls = {"slow": 0, "fast": 0}

    def slow(x: int) -> int:
        calls["slow"] += 1
        time.sleep(0.01)
        return 2 * x

    def fast(x: int) -> int:
        calls["fast"] += 1
        return 2 * x

    race = FastestOf(slow, fast)
    n = 10 * FastestOf.probe_every
    assert [race(k) for k in range(n)] == [2 * k for k in range(n)]
    # Two untimed warm-up calls each, then a probe of the slower every probe_every calls (10 + 2 here);
    # a bound 5 times that, so that a busy machine's stall of the fast function cannot fail the test.
    assert 2 <= calls["slow"] <= 5 * (2 + n // FastestOf.probe_every)
    assert calls["fast"] == n - calls["slow"]
    assert race.cost[0] > race.cost[1]


def test_a_single_function_is_called_untimed():
    race = FastestOf(abs)
    assert race(-3) == 3 and race.calls == [0]


def test_one_thread_gives_the_serial_kernel_alone():
    """A scoring worker beside others (ffarm.physics.dispatch.one_thread): no race, the serial kernel runs."""
    import numba

    from ffarm.physics.dispatch import PARALLEL_MIN, FastestOf, kernel_for, one_thread

    serial, parallel = (lambda: "serial"), (lambda: "parallel")
    before = numba.get_num_threads()
    try:
        assert kernel_for(PARALLEL_MIN - 1, serial, parallel) is serial
        if before > 1:
            assert isinstance(kernel_for(PARALLEL_MIN, serial, parallel), FastestOf)
        one_thread()
        assert numba.get_num_threads() == 1 and kernel_for(4 * PARALLEL_MIN, serial, parallel) is serial
    finally:
        numba.set_num_threads(before)
