"""The soak as a test: 8 websocket clients for 2 minutes (after a 2-minute warm-up) against the real app.

``ESTRIP_SOAK_MINUTES`` lengthens it; ``python -m tests.soak.soak --minutes 30`` runs it by
hand with the full report. The criteria are in tests/soak/soak.py.

The memory bounds, from the soaks' records on the development machine (issue 16):

- Before the fix the app's RSS grew 13.7 MB in a 10-minute soak (the issue: 12.6 MB), front-
  loaded: 8.8 MB in the 2 minutes after a 30 s warm-up, 5.3 MB in the 2 minutes after a
  2-minute warm-up. That growth was memory malloc kept (arenas), not live memory: the live heap
  fell by 2.9 MB in the same window. After the fix the first minutes under load still settle
  (~9 MB in the 2 minutes after 30 s, as before: the working set), hence the 2-minute warm-up,
  after which the fixed app's RSS grew 2.6 MB in 2 minutes. RSS bound: 4 MB.
- A live leak of today's size added on purpose (22 kB/s, 1.3 MB/min) raised the RSS by only
  3.3 MB in that window (it reused memory the app had kept): under the RSS bound. The live heap
  (:func:`tests.soak.soak.heap_floor`) grew 2.07 MB with it, 0.49 MB without (1.40 MB in a later
  window). Heap bound: 1.8 MB (thin margins both ways: one run each).
- Two CI runs then failed the heap bound (+2.9 and +2.8 MB; RSS +0.1 and +0.4), and 3-minute
  soaks here grew +10.8 and +11.4 MB, in steps of 3-6 MB that came with planner searches: the
  strip's kinematics kept one pin ``Data`` (~150 kB) per configuration of the largest batch a
  search had certified. With a fixed pool (larger batches in chunks) the same soaks: +0.1 MB
  (2 minutes) and -0.5 MB (3 minutes). The bound stays.
"""

from __future__ import annotations

import os

from .soak import run_soak

#: Warm-up before the RSS is measured [s]: the working set settles in about 2 minutes.
WARMUP_S = 120.0

#: RSS growth allowed in the 2 minutes after the warm-up [MB] (see the module docstring).
CI_GROWTH_MB = 4.0

#: Live-heap growth allowed in the same 2 minutes [MB].
CI_HEAP_GROWTH_MB = 1.8


def test_soak_8_clients():
    minutes = float(os.environ.get("ESTRIP_SOAK_MINUTES", "2"))
    report = run_soak(
        minutes=minutes,
        clients=8,
        warmup_s=WARMUP_S,
        max_growth_mb=CI_GROWTH_MB,
        max_heap_growth_mb=CI_HEAP_GROWTH_MB,
    )
    print(report.text())
    assert report.sessions >= 8 and report.actions > 1000 * minutes
    assert report.ok, report.text()
