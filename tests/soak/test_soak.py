"""The soak as a test: 8 websocket clients for 2 minutes (after a 30 s warm-up) against the real app.

``ESTRIP_SOAK_MINUTES`` lengthens it; ``python -m tests.soak.soak --minutes 30`` runs it by
hand with the full report. The criteria are in tests/soak/soak.py.
"""

from __future__ import annotations

import os

from .soak import run_soak


def test_soak_8_clients():
    minutes = float(os.environ.get("ESTRIP_SOAK_MINUTES", "2"))
    report = run_soak(minutes=minutes, clients=8)
    print(report.text())
    assert report.sessions >= 8 and report.actions > 1000 * minutes
    assert report.ok, report.text()
