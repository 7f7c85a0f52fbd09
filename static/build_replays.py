"""Build the shipped result files for the app's replay (run from the repository: ``python static/build_replays.py``).

Each is ``estrip run static/scenes/NAME.json``'s result, made small enough to ship (a few hundred kB
in all): every k-th step is kept (the last one always), numbers are rounded to 4 decimals (0.1 mm,
0.1 mrad: what a replay draws, not what a judge checks), and the files its scene names are written
relative to ``static/replays`` (``../environments/...``), so that they resolve beside the shipped
environments both in the repository and in an installed wheel (package data ``estrip_core/replays``).
The key ``shipped`` says how a file was thinned. The files are committed; this script is how they
were made (the update times in them are the machine's of that run).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from estrip_core import load_scene, run_scene

STATIC = Path(__file__).resolve().parent
OUT = STATIC / "replays"

#: Scene name -> every how many steps one is kept.
SHIPPED = {"crossing": 5, "blocked_corridor": 5, "execute_moving": 5, "workshop": 10}

DECIMALS = 4


def _rounded(x: Any) -> Any:
    if isinstance(x, float):
        return round(x, DECIMALS)
    if isinstance(x, list):
        return [_rounded(v) for v in x]
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    return x


def _relative_files(scene: dict[str, Any]) -> dict[str, Any]:
    """The scene with the files its obstacles name relative to ``OUT`` (they are absolute)."""
    obstacles = []
    for o in scene["obstacles"]:
        if "file" in o:
            o = {**o, "file": os.path.relpath(o["file"], OUT)}
        obstacles.append(o)
    if isinstance(scene["robot"], dict):
        raise SystemExit("a robot from files would need its paths made relative too")
    return {**scene, "obstacles": obstacles}


def build(name: str, every: int) -> Path:
    result = run_scene(load_scene(STATIC / "scenes" / f"{name}.json"))
    steps = result["steps"]
    kept = steps[every - 1 :: every]
    if kept[-1] is not steps[-1]:
        kept.append(steps[-1])
    doc = {
        **result,
        "steps": [_rounded(s) for s in kept],
        "scene": _relative_files(result["scene"]),
        "shipped": {"scene": f"static/scenes/{name}.json", "every": every, "decimals": DECIMALS},
    }
    path = OUT / f"{name}.json"
    path.write_text(json.dumps(doc, separators=(",", ":")))
    return path


def main() -> None:
    OUT.mkdir(exist_ok=True)
    for name, every in SHIPPED.items():
        path = build(name, every)
        print(f"{path.relative_to(STATIC.parent)}: {path.stat().st_size / 1024:.0f} kB")


if __name__ == "__main__":
    main()
