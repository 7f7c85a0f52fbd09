"""The soak's starvation criteria on made-up stats records: they measure what they say and can fail."""

from __future__ import annotations

import math

from .soak import cpu_share, longest_stall


def stats(walls, seqs, cpus, tids=None):
    """Stats records as tests/soak/serve.py writes them (only the fields the criteria read)."""
    tids = tids or [1] * len(walls)
    return [
        {"wall": w, "seq": s, "loop_cpu": None if c is None else [t, c]}
        for w, s, c, t in zip(walls, seqs, cpus, tids, strict=True)
    ]


def test_cpu_share_is_cpu_seconds_per_wall_second():
    rec = stats([0, 1, 2, 3, 4], [0, 10, 20, 30, 40], [5.0, 5.7, 6.4, 7.1, 7.8])
    assert math.isclose(cpu_share(rec, 0, 4), 0.7)
    assert math.isclose(cpu_share(rec, 2, 4), 0.7)


def test_a_starved_loop_has_a_low_share():
    # The loop thread runs 0.7 s per second, then only 0.1 s (others hold the GIL).
    rec = stats([0, 1, 2, 3, 4], [0, 10, 20, 22, 24], [0.0, 0.7, 1.4, 1.5, 1.6])
    assert math.isclose(cpu_share(rec, 0, 2), 0.7)
    assert math.isclose(cpu_share(rec, 2, 4), 0.1)


def test_a_rebuilt_loop_thread_is_not_compared_with_the_old_one():
    # Thread 2 replaces thread 1 at t = 2 with a fresh clock: the pair across it is skipped.
    rec = stats([0, 1, 2, 3], [0, 5, 10, 15], [3.0, 3.5, 0.0, 0.5], tids=[1, 1, 2, 2])
    assert math.isclose(cpu_share(rec, 0, 3), 0.5)
    assert math.isnan(cpu_share(stats([0, 1], [0, 1], [None, None]), 0, 1))


def test_longest_stall():
    rec = stats([0, 1, 2, 3, 4, 5, 6], [0, 1, 1, 1, 1, 2, 3], [0.0] * 7)
    assert longest_stall(rec, 0, 6) == 3.0  # the records at t = 1 ... 4 saw the same update
    assert longest_stall(stats([0, 1, 2], [0, 1, 2], [0.0] * 3), 0, 2) == 0.0
