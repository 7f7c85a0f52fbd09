"""The soak as a test: 8 websocket clients for 2 minutes (after a 2-minute warm-up) against the real app.

``ESTRIP_SOAK_MINUTES`` lengthens it; ``python -m tests.soak.soak --minutes 30`` runs it by
hand with the full report. The criteria are in tests/soak/soak.py.

The memory bound. Before issue 16's fix the app's RSS grew by 13.7 MB in a 10-minute soak
(1.4 MB/min on average; the issue: 12.6 MB, 1.26 MB/min), front-loaded: in the soak's record
of that run it grew 8.8 MB in the 2 minutes after a 30 s warm-up and 5.3 MB in the 2 minutes
after a 2-minute warm-up. After the fix the first minutes under load still settle (~9 MB in
the 2 minutes after 30 s: the working set, the same before and after), so this test warms up
for 2 minutes, where the fixed app grew 2.7 MB in the next 2; a leak of today's size adds
2.5-5.3 MB to that. The bound, 4 MB, lies between: a leak of 1.3 MB/min added on purpose made
this test fail (see the closing note of issue 16).
"""

from __future__ import annotations

import os

from .soak import run_soak

#: Warm-up before the RSS is measured [s]: the working set settles in about 2 minutes.
WARMUP_S = 120.0

#: RSS growth allowed in the 2 minutes after the warm-up [MB] (see the module docstring).
CI_GROWTH_MB = 4.0


def test_soak_8_clients():
    minutes = float(os.environ.get("ESTRIP_SOAK_MINUTES", "2"))
    report = run_soak(minutes=minutes, clients=8, warmup_s=WARMUP_S, max_growth_mb=CI_GROWTH_MB)
    print(report.text())
    assert report.sessions >= 8 and report.actions > 1000 * minutes
    assert report.ok, report.text()
