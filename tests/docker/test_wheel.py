"""A regular (non-editable) install, as in the Docker image, finds the shipped scenes and the app.

The wheel is built from a copy of the sources with pip (build isolation: pip fetches setuptools
as ``pip install .`` does), unpacked, and imported from a folder that has no ``static/`` beside
it: ``shipped_scenes()`` must then list the scenes packaged as ``estrip_core/scenes``, and the
scenes that name meshes and point clouds (``../environments/...``) must load them from the
environments packaged beside them as ``estrip_core/environments``, and the app's sources (the
``app/`` folder) must be the package ``estrip_app`` that the ``estrip-app`` entry point names,
with no top-level ``app`` package.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_wheel_ships_the_scenes_and_shipped_scenes_finds_them(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("estrip_core", "app", "static"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", str(tmp_path / "dist"), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert build.returncode == 0, f"pip wheel failed:\n{build.stdout}\n{build.stderr}"
    (wheel,) = (tmp_path / "dist").glob("estrip-*.whl")

    expected = sorted(p.name for p in (ROOT / "static" / "scenes").glob("*.json"))
    environments = sorted(p.name for p in (ROOT / "static" / "environments").iterdir())
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        assert sorted(n.split("/")[-1] for n in names if n.startswith("estrip_core/scenes/")) == expected
        for scene in expected:
            assert z.read(f"estrip_core/scenes/{scene}") == (ROOT / "static" / "scenes" / scene).read_bytes()
        packaged = sorted(n.split("/")[-1] for n in names if n.startswith("estrip_core/environments/"))
        assert packaged == environments and environments
        replays = sorted(p.name for p in (ROOT / "static" / "replays").glob("*.json"))
        assert replays and sorted(n.split("/")[-1] for n in names if n.startswith("estrip_core/replays/")) == replays
        dist_info = wheel.name.split("-py")[0] + ".dist-info"
        assert {n.split("/")[0] for n in names} == {"estrip_core", "estrip_app", dist_info}
        app_sources = sorted(p.name for p in (ROOT / "app").glob("*.py"))
        assert sorted(n.split("/")[-1] for n in names if n.startswith("estrip_app/")) == app_sources
        entry_points = z.read(f"{dist_info}/entry_points.txt").decode()
        assert "estrip-app = estrip_app.main:main" in entry_points
        site = tmp_path / "site"
        z.extractall(site)

    probe = (
        "import json, importlib.util, estrip_core, estrip_core.scene as s, estrip_app.main as m; "
        "scenes = [s.load_scene(p) for p in s.shipped_scenes().values()]; "
        "files = [o.geometry.source for scene in scenes for o in scene.obstacles if o.geometry]; "
        "print(json.dumps([estrip_core.__file__, str(s.shipped_scenes_dir()), sorted(s.shipped_scenes()), files, "
        "m.__file__, importlib.util.find_spec('app') is None]))"
    )
    run = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(site)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    module, scenes_dir, found, files, app_main, no_app = json.loads(run.stdout.strip().splitlines()[-1])
    assert Path(module).parent == site / "estrip_core", "imported the source tree, not the unpacked wheel"
    assert Path(scenes_dir) == site / "estrip_core" / "scenes"
    assert found == [n.removesuffix(".json") for n in expected]
    assert files and all(Path(f).parent == site / "estrip_core" / "environments" for f in files), files
    assert Path(app_main) == site / "estrip_app" / "main.py"
    assert no_app, "a top-level 'app' package is importable beside the wheel's"

    # The shipped results (for the app's replay) load from the wheel, the files their scenes
    # name (../environments/...) from the environments packaged beside them, and replay.
    probe = (
        "import json, estrip_core as e; rs = {n: e.load_result(p) for n, p in e.shipped_results().items()}; "
        "print(json.dumps({n: [str(e.shipped_results()[n]), e.ResultReplay(r).state(0).n_configs, "
        "[o.geometry.source for o in r.scene.obstacles if o.geometry]] for n, r in rs.items()}))"
    )
    run = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(site)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    loaded = json.loads(run.stdout.strip().splitlines()[-1])
    assert sorted(f"{n}.json" for n in loaded) == replays
    for path, n_configs, files in loaded.values():
        assert Path(path).parent == site / "estrip_core" / "replays" and n_configs >= 1
        assert all(Path(f).parent == site / "estrip_core" / "environments" for f in files), files
    assert any(files for _, _, files in loaded.values()), "no shipped result names a file"
