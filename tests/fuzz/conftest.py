"""Hypothesis settings shared by the fuzz suites.

The examples are derandomised (the same inputs every run: a fuzz test must not be flaky in CI).
For a longer, random hunt: ``ESTRIP_FUZZ_SCALE=20 ESTRIP_FUZZ_RANDOM=1 pytest tests/fuzz``.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

SCALE = float(os.environ.get("ESTRIP_FUZZ_SCALE", "1"))
RANDOM = os.environ.get("ESTRIP_FUZZ_RANDOM", "") not in ("", "0")


def fuzz_settings(max_examples: int) -> settings:
    """Bounded, deterministic hypothesis settings (``max_examples`` scaled by ESTRIP_FUZZ_SCALE)."""
    return settings(
        max_examples=max(1, int(max_examples * SCALE)),
        deadline=None,
        derandomize=not RANDOM,
        database=None,
        print_blob=True,
        suppress_health_check=[
            HealthCheck.function_scoped_fixture,
            HealthCheck.too_slow,
            HealthCheck.data_too_large,
            HealthCheck.filter_too_much,
            HealthCheck.large_base_example,
        ],
    )
