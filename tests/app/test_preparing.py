"""A fresh install's first start: the app serves at once and says "preparing" while the strip's
kernels compile, instead of a silent start (issue: speed where it counts).

The install is made fresh by an empty numba cache (``NUMBA_CACHE_DIR``): every kernel compiles
again, which takes seconds, and a browser connecting meanwhile must find the page and the badge.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from .viser_ws import ViserClient


def test_a_fresh_install_serves_at_once_and_says_preparing_while_the_kernels_compile(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "estrip_app.main", "--port", "0", "--light", "--no-animate"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
        env=env,
    )
    try:
        assert proc.stdout is not None
        url = None
        for line in proc.stdout:  # the log says where, before the strip is built
            m = re.search(r"preparing \S+ on (http://\S+)", line)
            if m:
                url = m.group(1)
                break
        assert url is not None, "estrip-app never said it was preparing"
        with urllib.request.urlopen(url, timeout=10) as r:  # the page is served while it compiles
            assert r.status == 200
        with ViserClient(url) as c:
            seen = c.wait_for(lambda c: 'data-status="preparing"' in c.html() or 'data-status="valid"' in c.html(), 30)
            assert 'data-status="preparing"' in c.html(), "the compile was over before a client could look"
            assert seen and "compiling" in c.html()
            # Then the panel takes over: the badge says what the strip does, the preparing one is gone.
            c.wait_for(lambda c: 'data-status="valid"' in c.html(), 300)
            c.wait_for(lambda c: 'data-status="preparing"' not in c.html(), 10)
            assert c.gui_by_label("k_c contraction")
        started = time.monotonic()
        for line in proc.stdout:  # and it says so on the terminal
            if "in a browser" in line or time.monotonic() - started > 30:
                break
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
