"""``estrip plot``: one figure of a headless run, drawn from its result file.

Four panels over the run's simulated time: the min clearance [m] (with the influence distance d0
when the result carries its scene), the number of configurations, the update time [ms] and the
status. matplotlib is an optional dependency (the ``plot`` extra: ``pip install 'estrip[plot]'``):
the app and its Docker image never plot (the browser replay draws with viser's own plot widget),
and matplotlib with its fonts is about 85 MB that the image would carry for nothing. It is
imported only here, only when a figure is drawn, with no pyplot (no GUI backend, no global state).
"""

from __future__ import annotations

import io
import math
from typing import Any

import numpy as np

from .errors import EstripError
from .results import RunResult
from .status import Status

#: Figure size [inches] and resolution [dots per inch]: a PNG is 800 x 800 pixels, an SVG 576 x 576 pt.
FIGURE_SIZE = (8.0, 8.0)
DPI = 100

#: The formats ``--out`` may name, by file suffix.
FORMATS = {".png": "png", ".svg": "svg"}

#: Status rows of the bottom panel, top to bottom, with the app's badge colours.
STATUS_ROWS: tuple[tuple[Status, str], ...] = (
    (Status.VALID, "#2b8a3e"),
    (Status.TASK_SUSPENDED, "#d9a400"),
    (Status.REPLANNING, "#e8590c"),
    (Status.INVALID, "#c92a2a"),
)


def scene_d0(doc: Any) -> float | None:
    """The influence distance d0 [m] of the scene a result document carries, or None."""
    try:
        d0 = doc["scene"]["gains"]["d0"]
    except (KeyError, TypeError):
        return None
    ok = isinstance(d0, (int, float)) and not isinstance(d0, bool) and math.isfinite(d0) and d0 > 0
    return float(d0) if ok else None


def _spans(t: np.ndarray, on: np.ndarray) -> list[tuple[float, float]]:
    """Runs of consecutive steps where ``on`` holds, as (start, width) in time [s]; a step
    covers the time from the previous step's end to its own."""
    start = np.concatenate([[t[0] - (t[1] - t[0]) if len(t) > 1 else t[0] - 1.0], t[:-1]])
    spans = []
    k, n = 0, len(t)
    while k < n:
        if not on[k]:
            k += 1
            continue
        j = k
        while j + 1 < n and on[j + 1]:
            j += 1
        spans.append((float(start[k]), float(t[j] - start[k])))
        k = j + 1
    return spans


def scene_name(doc: Any) -> str | None:
    """The name of the scene a result document carries, or None."""
    try:
        name = doc["scene"]["name"]
    except (KeyError, TypeError):
        return None
    return name if isinstance(name, str) and name else None


def figure_bytes(result: RunResult, fmt: str, d0: float | None = None, title: str | None = None) -> bytes:
    """The figure of ``result`` as a PNG or SVG file's bytes.

    Args:
        fmt: ``"png"`` or ``"svg"``.
        d0: the influence distance [m], drawn as a dashed line in the clearance panel (None: not drawn).
        title: what the run is called in the figure's title (None: the result's name).

    Raises:
        EstripError: matplotlib is not installed.
    """
    try:
        from matplotlib.figure import Figure
        from matplotlib.ticker import MaxNLocator
    except ImportError:
        raise EstripError("estrip plot needs matplotlib: pip install 'estrip[plot]'") from None
    t = result.times
    clearance = result.min_clearance
    fig = Figure(figsize=FIGURE_SIZE, dpi=DPI, layout="constrained")
    ax_c, ax_n, ax_u, ax_s = fig.subplots(4, 1, sharex=True, height_ratios=(3, 2, 2, 1.3))
    summary = result.summary
    valid = np.mean([s.valid for s in result.steps])
    fig.suptitle(
        f"{(title or result.name)[:60]}: {result.robot_label}, {len(t)} steps, valid {100 * valid:.1f} %"
        + (f", {summary['updates']} updates" if isinstance(summary.get("updates"), int) else "")
    )

    finite = np.isfinite(clearance)
    ax_c.plot(t, np.where(finite, clearance, np.nan), color="#2b8a3e", lw=1.6, label="min clearance")
    if d0 is not None:
        ax_c.axhline(d0, color="#868e96", ls="--", lw=1.0, label=f"influence distance d0 = {d0:g} m")
    ax_c.axhline(0.0, color="#c92a2a", lw=0.8, label="contact")
    if not finite.any():
        ax_c.text(0.5, 0.5, "no obstacle: clearance unbounded", transform=ax_c.transAxes, ha="center")
    ax_c.set_ylabel("min clearance [m]")
    ax_c.legend(loc="best", fontsize="small")
    ax_c.grid(alpha=0.3)

    ax_n.step(t, result.n_configs, where="post", color="#1c7ed6", lw=1.4)
    ax_n.set_ylabel("configurations")
    ax_n.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax_n.grid(alpha=0.3)

    ax_u.plot(t, result.update_ms, color="#7048e8", lw=1.0, label="last update of each step")
    if isinstance(summary.get("update_ms_median"), (int, float)):
        ax_u.axhline(summary["update_ms_median"], color="#868e96", ls="--", lw=1.0, label="median of all updates")
    ax_u.set_ylabel("update time [ms]")
    ax_u.set_ylim(bottom=0.0)
    ax_u.legend(loc="upper right", fontsize="small")
    ax_u.grid(alpha=0.3)

    statuses = np.array([str(s) for s in result.statuses])
    for row, (status, color) in enumerate(STATUS_ROWS):
        ax_s.broken_barh(_spans(t, statuses == status.value), (row - 0.4, 0.8), facecolors=color)
    ax_s.set_yticks(range(len(STATUS_ROWS)), [s.value.replace("_", " ") for s, _ in STATUS_ROWS])
    ax_s.set_ylim(len(STATUS_ROWS) - 0.5, -0.5)
    ax_s.set_ylabel("status")
    ax_s.set_xlabel("simulated time t [s]")
    ax_s.grid(alpha=0.3, axis="x")

    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=DPI, metadata={"Software": None} if fmt == "png" else {"Date": None})
    return buf.getvalue()
