"""``estrip plot RESULT --out FILE.png|svg``: a figure file of the figure's size, or one clear line and exit 2."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from estrip_core import shipped_results
from estrip_core.plot import DPI, FIGURE_SIZE

ROOT = Path(__file__).resolve().parents[2]
RESULT = shipped_results()["blocked_corridor"]  # statuses change, configurations vary, a replan


def _estrip(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "estrip_core", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def test_png_has_the_figures_size(tmp_path):
    out = tmp_path / "run.png"
    done = _estrip("plot", str(RESULT), "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "plotted to" in done.stdout and done.stderr == ""
    assert _png_size(out.read_bytes()) == (int(FIGURE_SIZE[0] * DPI), int(FIGURE_SIZE[1] * DPI))
    from PIL import Image

    img = Image.open(out).convert("RGB")
    colors = {c for _, c in img.getcolors(1 << 20)}
    # The status band is drawn in the badge colours: valid green and invalid (or replanning) red/orange.
    assert (0x2B, 0x8A, 0x3E) in colors
    assert (0xC9, 0x2A, 0x2A) in colors or (0xE8, 0x59, 0x0C) in colors


def test_svg_root_has_the_figures_size_and_labelled_axes(tmp_path):
    out = tmp_path / "run.svg"
    done = _estrip("plot", str(RESULT), "--out", str(out))
    assert done.returncode == 0, done.stderr
    root = ET.parse(out).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert root.get("width") == f"{FIGURE_SIZE[0] * 72:g}pt" and root.get("height") == f"{FIGURE_SIZE[1] * 72:g}pt"
    text = out.read_text()
    for label in ("min clearance [m]", "configurations", "update time [ms]", "status", "simulated time t [s]"):
        assert f"<!-- {label} -->" in text, f"no axis labelled {label!r}"


def test_a_result_without_its_scene_plots_too(tmp_path):
    doc = json.loads(RESULT.read_text())
    del doc["scene"]
    src = tmp_path / "old.json"
    src.write_text(json.dumps(doc))
    out = tmp_path / "old.png"
    assert _estrip("plot", str(src), "--out", str(out)).returncode == 0
    assert _png_size(out.read_bytes()) == (800, 800)


@pytest.mark.parametrize(
    ("content", "out", "expected"),
    [
        (None, "x.png", "cannot read result"),
        (b"{not json", "x.png", "not valid JSON"),
        (b'{"robot": "mobile_ur5"}', "x.png", "lacks 'nq'"),
        ("scene", "x.png", "lacks 'nq'"),  # a scene file is not a result
        ("result", "x.pdf", "--out must end in .png or .svg"),
        ("result", "no/such/dir/x.png", "cannot write"),
    ],
    ids=["missing", "not json", "not a result", "a scene", "pdf", "no directory"],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, content, out, expected):
    src = tmp_path / "in.json"
    if content == "result":
        src.write_bytes(RESULT.read_bytes())
    elif content == "scene":
        src.write_bytes((ROOT / "static" / "scenes" / "crossing.json").read_bytes())
    elif content is not None:
        src.write_bytes(content)
    done = _estrip("plot", str(src), "--out", str(tmp_path / out))
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("estrip: error: ") and expected in lines[0], done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / out).exists()


def test_without_matplotlib_it_says_how_to_install_it(tmp_path):
    code = (
        "import sys; sys.modules['matplotlib'] = None; sys.modules['matplotlib.figure'] = None; "
        "from estrip_core.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, "plot", str(RESULT), "--out", str(tmp_path / "x.png")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stderr.strip() == "estrip: error: estrip plot needs matplotlib: pip install 'estrip[plot]'"
