"""Slim the image's virtual environment to what the app uses (run by the Dockerfile's build stage).

    python docker/slim.py /opt/estrip

The environment, installed from PyPI, carries much the app never touches: example-robot-data's
models of ~40 robots (420 MB) where ``estrip robots`` offers 12 built on 4 of them, the C++
headers, CMake files and static libraries of the cmeel wheels (pin, coal, eigenpy, boost:
~230 MB, only needed to compile against them), shared libraries nothing links (most of boost),
debug symbols, the test suites of numpy and numba, pip and setuptools. This removes them:

1. robot models: every robot ``estrip robots`` lists is loaded and the description
   directories its URDF, SRDF and meshes come from are kept, whole (textures included); the
   other robots' directories go;
2. build-time files of the cmeel prefix: ``include``, ``cmake``, ``pkgconfig``, docs, man
   pages, ``*.a``, and its command-line tools (``cmeel.prefix/bin`` and their wrappers);
3. shared libraries of the cmeel prefix that no Python extension module needs (``ldd``
   closure of every extension module of the environment);
4. debug symbols of every shared object (``strip --strip-unneeded``, binutils of the build stage);
5. ``tests`` packages of numpy, numba and llvmlite; pip, setuptools and wheel;
6. bytecode: pip installs none (``--no-compile``); the check below writes it for the modules it
   imports, which are those the app imports.

Then it checks what it promises: every listed robot loads (both geometry models), every mesh
file of theirs is still there and still loads (trimesh, as the app draws it). Any failure stops
the build. It prints the sizes before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import py_compile
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
from pathlib import Path

ELF = b"\x7fELF"


def size_mb(path: Path) -> float:
    """Bytes of the regular files below ``path`` (symlinks not followed) [MB]."""
    total = sum(p.lstat().st_size for p in path.rglob("*") if p.is_file() and not p.is_symlink())
    return total / 1e6


def remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def is_elf(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            return f.read(4) == ELF
    except OSError:
        return False


def survey() -> dict:
    """What the listed robots use (run in a child process: see :func:`main`): for each robot
    ``estrip robots`` lists, the mesh files of its geometry (resolved), example-robot-data's
    model directory, and the description directories to keep (the robots' URDF and SRDF, and
    every directory a mesh comes from)."""
    import example_robot_data.robots_loader as loaders

    from estrip_core import load_robot, load_scene, robot_names, shipped_scenes
    from estrip_core.robot import ARMS, MOBILE

    robots_dir = Path(loaders.getModelPath("ur_description/urdf/ur5_robot.urdf")).resolve()
    meshes: dict[str, list[str]] = {}
    kept = {loaders.ROBOTS[arm].path for arm in [*ARMS, *MOBILE.values()]}
    # The listed robots, and the shipped scenes' robots (a URDF by package URI uses a model too).
    for name in [*robot_names(), *(load_scene(p).robot for p in shipped_scenes().values())]:
        robot = load_robot(name)
        files = set()
        for model in (robot.collision_model, robot.visual_model):
            for obj in model.geometryObjects:
                if obj.meshPath and os.path.isfile(obj.meshPath):  # primitives have "BOX", "SPHERE", ...
                    files.add(Path(obj.meshPath).resolve())
        meshes[str(name)] = sorted(map(str, files))
        kept |= {f.relative_to(robots_dir).parts[0] for f in files if robots_dir in f.parents}
    return {"robots_dir": str(robots_dir), "kept": sorted(kept), "meshes": meshes}


def keep_robot_models(robots_dir: Path, kept: list[str]) -> None:
    """Remove example-robot-data's description directories that are not ``kept``."""
    for d in sorted(robots_dir.iterdir()):
        if d.name not in kept:
            remove(d)


def remove_build_files(prefix: Path, venv: Path) -> None:
    """Headers, CMake and pkg-config files, static libraries, docs, and the C++ command-line tools."""
    for rel in ("include", "lib/cmake", "share/cmake", "lib/pkgconfig", "share/pkgconfig", "share/doc", "share/man"):
        remove(prefix / rel)
    for a in prefix.rglob("*.a"):
        remove(a)
    tools = prefix / "bin"
    if tools.is_dir():
        for wrapper in (venv / "bin").iterdir():
            if (tools / wrapper.name).exists() and "cmeel_run" in wrapper.read_text(errors="replace"):
                remove(wrapper)
        remove(tools)


def linked(site: Path, exclude: set[Path]) -> tuple[set[Path], set[str]]:
    """What the ELF files of ``site`` (but those in ``exclude``) link, directly or not: the
    libraries found (resolved paths), and "file: library" for each library not found."""
    found: set[Path] = set()
    missing: set[str] = set()
    for path in sorted(site.rglob("*.so*")):
        if not path.is_file() or path.is_symlink() or path.resolve() in exclude or not is_elf(path):
            continue
        out = subprocess.run(["ldd", str(path)], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            name, _, where = line.partition("=>")
            if where.strip() == "not found":
                missing.add(f"{path.relative_to(site)}: {name.strip()}")  # e.g. numba's optional TBB layer
            elif where.strip().startswith("/"):
                found.add(Path(where.split("(")[0].strip()).resolve())
    return found, missing


def remove_unlinked_libraries(prefix: Path, site: Path) -> list[str]:
    """Remove the cmeel prefix's shared libraries no other ELF file links; their names.

    Raises SystemExit if that leaves a library missing that was not missing before."""
    lib = prefix / "lib"
    candidates = {p.resolve() for p in lib.glob("lib*.so*") if p.is_file()}
    needed, missing_before = linked(site, candidates)
    removed = []
    for p in sorted(lib.glob("lib*.so*")):
        if p.resolve() not in needed:
            removed.append(p.name)
            remove(p)
    remove(lib / "console_bridge")  # CMake helpers of a library
    _, missing_after = linked(site, set())
    if missing_after - missing_before:
        raise SystemExit(f"slim: removing libraries broke linking: {sorted(missing_after - missing_before)}")
    return removed


def has_symbols(path: Path) -> bool:
    """Whether an ELF file has a symbol table or debug information to strip."""
    out = subprocess.run(["readelf", "-S", "-W", str(path)], capture_output=True, text=True, check=False).stdout
    return ".symtab" in out or ".debug_info" in out


def strip_symbols(venv: Path) -> list[str]:
    """``strip --strip-unneeded`` the shared objects that have symbols; the stripped ones' names.

    Not the libraries auditwheel vendored (``<package>.libs/``): patchelf rewrote their program
    headers, and strip then makes them unloadable ("ELF load command address/offset not
    page-aligned", seen with numpy's OpenBLAS)."""
    stripped = []
    for path in sorted(venv.rglob("*.so*")):
        if not path.is_file() or path.is_symlink() or not is_elf(path) or path.parent.name.endswith(".libs"):
            continue
        if has_symbols(path):
            subprocess.run(["strip", "--strip-unneeded", str(path)], check=True)
            stripped.append(path.name)
    return stripped


def remove_tests_and_tools(site: Path, venv: Path) -> None:
    for package in ("numpy", "numba", "llvmlite"):  # their test suites; nothing imports them at run time
        for tests in sorted((site / package).rglob("tests"), reverse=True):
            if tests.is_dir():
                remove(tests)
    for name in ("pip", "setuptools", "wheel", "pkg_resources", "_distutils_hack", "distutils-precedence.pth"):
        remove(site / name)
    for info in site.glob("*.dist-info"):
        if info.name.split("-")[0].lower() in ("pip", "setuptools", "wheel"):
            remove(info)
    for script in (venv / "bin").glob("pip*"):
        remove(script)


def check(meshes: dict[str, list[str]]) -> None:
    """The project's commands import (and with them the app, viser, pinocchio, coal, numpy),
    numba compiles (llvmlite), every listed robot loads, and every mesh of theirs is there and
    loads. (The image's final stage then runs strip updates: ``estrip bench`` compiles the kernels.)

    Run with bytecode writing on, in an environment pip installed without any (``--no-compile``):
    what it imports gets its ``.pyc``, the modules nothing imports get none. Bytecode is kept
    for what runs: without it, every start of the app would compile ~3 s of Python first."""
    from importlib.metadata import distribution

    import numba
    import trimesh

    from estrip_core import load_robot, load_scene, robot_names, shipped_scenes

    estrip = distribution("estrip")
    for f in estrip.files or []:  # the project's own bytecode, whole
        if f.suffix == ".py":
            py_compile.compile(str(f.locate()), doraise=True)
    commands = [ep for ep in estrip.entry_points if ep.group == "console_scripts"]
    assert commands, "the estrip distribution has no commands"
    for ep in commands:
        ep.load()
    assert numba.njit(lambda x: x + 1)(1) == 2

    # The listed robots, and the shipped scenes' robots (a URDF by package URI uses a model too).
    for name in [*robot_names(), *(load_scene(p).robot for p in shipped_scenes().values())]:
        robot = load_robot(name)
        assert robot.collision_model.ngeoms > 0 and robot.visual_model.ngeoms > 0, name
        for f in meshes[str(name)]:
            if not os.path.isfile(f):
                raise SystemExit(f"slim: robot {name} lost its mesh {f}")
            mesh = trimesh.load(f, force="mesh")
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                raise SystemExit(f"slim: robot {name}: mesh {f} no longer loads")
    print(f"slim: checked {len(robot_names())} robots: {', '.join(robot_names())}")


def child(step: str, arg: str = "") -> dict:
    """Run ``survey`` or ``check`` in a fresh interpreter of the environment. This process never
    loads the libraries it strips: strip may rewrite a file in place, which would crash a
    process that has it mapped."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}  # see check()
    out = subprocess.run(
        [sys.executable, __file__, f"--{step}", arg], capture_output=True, text=True, check=False, env=env
    )
    sys.stderr.write(out.stderr)
    if step == "check":
        sys.stdout.write(out.stdout)
    if out.returncode != 0:
        raise SystemExit(f"slim: the {step} step failed (exit {out.returncode})")
    return json.loads(out.stdout.strip().splitlines()[-1]) if step == "survey" else {}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python docker/slim.py", description=__doc__.split("\n\n")[0])
    p.add_argument("venv", type=Path, nargs="?", help="the virtual environment to slim (its python runs this)")
    p.add_argument("--survey", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--check", metavar="SURVEY", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    warnings.simplefilter("ignore")
    if a.survey:
        print(json.dumps(survey()))
        return 0
    if a.check:
        check(json.loads(Path(a.check).read_text())["meshes"])
        return 0
    venv = a.venv.resolve()
    site = Path(sysconfig.get_paths(vars={"base": str(venv), "platbase": str(venv)})["purelib"])
    prefix = site / "cmeel.prefix"
    if Path(sys.prefix).resolve() != venv or not prefix.is_dir():
        raise SystemExit(f"slim: run this with {venv}/bin/python (a virtual environment with the cmeel wheels)")
    before = size_mb(venv)
    found = child("survey")
    keep_robot_models(Path(found["robots_dir"]), found["kept"])
    remove_build_files(prefix, venv)
    removed = remove_unlinked_libraries(prefix, site)
    stripped = strip_symbols(venv)
    remove_tests_and_tools(site, venv)
    with tempfile.NamedTemporaryFile("w", suffix=".json") as f:
        json.dump(found, f)
        f.flush()
        child("check", f.name)
    print(f"slim: kept robot models {', '.join(found['kept'])}; removed {len(removed)} unlinked libraries")
    print(f"slim: stripped {len(stripped)} shared objects")
    print(f"slim: {venv}: {before:.0f} MB -> {size_mb(venv):.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
