"""Slim the image's virtual environment to what the app uses (run by the Dockerfile's build stage).

    python docker/slim.py /opt/estrip

The environment, installed from PyPI, carries much the app never touches: example-robot-data's
models of ~40 robots (420 MB) where ``estrip robots`` offers 12 built on 4 of them, the C++
headers, CMake files and static libraries of the cmeel wheels (pin, coal, eigenpy, boost:
~230 MB, only needed to compile against them), shared libraries nothing links (most of boost),
debug symbols, the test suites of numpy and numba, pip and setuptools. This removes them:

1. robot models: every robot ``estrip robots`` lists and every shipped scene's robot is
   loaded; of example-robot-data's description directories only theirs stay, and inside
   those the model files (URDF, SRDF, xacro) and mesh files no such robot uses go (the other
   robots' variants: the SO-100 beside the SO-101, the Z1's collision meshes its URDF does not
   name). A used robot's URDF and SRDF, every mesh its geometry loads or its URDF names, and
   every other file (textures and materials, licences, READMEs) stay;
2. build-time files of the cmeel prefix: ``include``, ``cmake``, ``pkgconfig``, docs, man
   pages, ``*.a``, and its command-line tools (``cmeel.prefix/bin`` and their wrappers); and
   of the other packages: C and C++ sources and headers, Cython declarations, type stubs
   (``*.pyi``), but the headers numba's CUDA target compiles with; numpy's f2py, distutils,
   headers and static library; viser's client sources (its built client stays); and the
   commands that needed them (``f2py``, ``numpy-config``, ``viser-build-client``);
3. Pillow's optional codecs the app never uses (AVIF, WebP, FreeType fonts, LittleCMS colour
   management; its core with PNG and JPEG, which textures and glTF use, stays);
4. shared libraries that no Python extension module needs (``ldd`` closure of every extension
   module of the environment): those of the cmeel prefix and those wheels vendor (``*.libs``);
5. debug symbols of every shared object (``strip --strip-unneeded``, binutils of the build stage);
6. ``tests`` packages of numpy, numba and llvmlite; pip, setuptools and wheel;
7. bytecode: pip installs none (``--no-compile``); the check below writes it for the modules it
   imports, which are those the app imports. The kernels the check compiles go (numba caches
   them beside the sources here; the image's cache is the final stage's ``NUMBA_CACHE_DIR``);
8. stale metadata: each ``RECORD`` then lists the files that remain, with their sizes and
   hashes after stripping (boost's alone listed ~2 MB of removed headers).

Then it checks what it promises: every listed robot and every shipped scene's robot loads
(both geometry models), every mesh file of theirs is still there and still loads (trimesh, as
the app draws it), every image a kept COLLADA mesh references is there and decodes, Pillow
still reads and writes PNG and JPEG. Any failure stops the build. It prints the sizes before
and after.
"""

from __future__ import annotations

import argparse
import base64
import csv
import hashlib
import io
import json
import os
import py_compile
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from urllib.parse import unquote

ELF = b"\x7fELF"

#: Files of a robot description directory that are robot models or meshes: those no kept robot
#: uses go (lower-case suffixes). Everything else there (textures, materials, licences) stays.
MODEL_SUFFIXES = {".urdf", ".srdf", ".xacro"}
MESH_SUFFIXES = {".stl", ".dae", ".obj", ".ply", ".off", ".glb", ".gltf", ".3ds", ".fbx", ".wrl"}

#: Build- and type-checking-only files of the packages (C and C++ sources and headers, Cython
#: declarations, type stubs): nothing reads them at run time, but in ``RUNTIME_SOURCES``.
SOURCE_SUFFIXES = {".h", ".hpp", ".c", ".cc", ".cpp", ".cxx", ".pxd", ".pxi", ".pyx", ".pyi"}
#: Where such files are read at run time: numba's CUDA target compiles with its headers.
RUNTIME_SOURCES = ("numba/cuda",)

#: Pillow's optional extension modules the app never uses: AVIF, WebP, FreeType (fonts),
#: LittleCMS (colour profiles). Pillow's plugins report such a codec unsupported when its
#: module is missing; the core (_imaging: PNG, JPEG, ...) stays.
PILLOW_OPTIONAL = ("_avif", "_webp", "_imagingft", "_imagingcms")

#: COLLADA's reference to an image file.
DAE_IMAGE = re.compile(rb"<init_from>\s*([^<]+?)\s*</init_from>")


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
    """What the kept robots use (run in a child process: see :func:`main`), for each robot
    ``estrip robots`` lists and each shipped scene's robot: the mesh files of its geometry
    (resolved). And example-robot-data's model directory, the description directories to keep
    (every directory such a robot's files come from), the files in them the robots use (their
    URDF and SRDF, the meshes their geometry loads or their URDF names), and the images the
    kept COLLADA meshes reference."""
    import example_robot_data.robots_loader as loaders

    from estrip_core import load_robot, load_scene, robot_names, shipped_scenes
    from estrip_core.robot import MOBILE, RobotSpec

    robots_dir = Path(loaders.getModelPath("ur_description/urdf/ur5_robot.urdf")).resolve()
    meshes: dict[str, list[str]] = {}
    used: set[Path] = set()
    # The listed robots, and the shipped scenes' robots (a URDF by package URI uses a model too).
    for name in [*robot_names(), *(load_scene(p).robot for p in shipped_scenes().values())]:
        robot = load_robot(name)
        files = set()
        for model in (robot.collision_model, robot.visual_model):
            for obj in model.geometryObjects:
                if obj.meshPath and os.path.isfile(obj.meshPath):  # primitives have "BOX", "SPHERE", ...
                    files.add(Path(obj.meshPath).resolve())
        meshes[str(name)] = sorted(map(str, files))
        if isinstance(name, RobotSpec):
            descriptions = [Path(name.urdf), *([Path(name.srdf)] if name.srdf else [])]
        else:
            loader = loaders.ROBOTS[MOBILE.get(name, name)]
            home = robots_dir / loader.path
            descriptions = [home / loader.urdf_subpath / loader.urdf_filename]
            if loader.srdf_filename:
                descriptions.append(home / loader.srdf_subpath / loader.srdf_filename)
        descriptions = [d.resolve() for d in descriptions]
        used |= files | set(descriptions) | urdf_meshes(descriptions[0], robots_dir.parent.parent)
    used = {f for f in used if robots_dir in f.parents}
    kept = sorted({f.relative_to(robots_dir).parts[0] for f in used})
    textures = sorted({str(t) for f in used if f.suffix.lower() == ".dae" for t in dae_images(f)})
    return {
        "robots_dir": str(robots_dir),
        "kept": kept,
        "files": sorted(map(str, used)),
        "meshes": meshes,
        "textures": textures,
    }


def urdf_meshes(urdf: Path, share: Path) -> set[Path]:
    """The existing files a URDF's ``<mesh filename>`` names (resolved), as estrip_core's robot
    loader looks for them: ``package://`` in ``share`` (example-robot-data's share directory)
    and the URDF's parent directories, other names beside the URDF."""
    found = set()
    for mesh in ET.parse(urdf).getroot().iter("mesh"):
        ref = mesh.get("filename", "")
        if ref.startswith("package://"):
            rest = ref[len("package://") :]
            candidates = [share / rest, *(parent / rest for parent in list(urdf.parents)[:4])]
        else:
            p = Path(ref.removeprefix("file://"))
            candidates = [p if p.is_absolute() else urdf.parent / p]
        found |= {c.resolve() for c in candidates if c.is_file()}
    return found


def dae_images(dae: Path) -> set[Path]:
    """The existing image files a COLLADA file references (``<init_from>``, resolved; the
    references to image ids that ``<init_from>`` also holds name no file and are skipped)."""
    found = set()
    for ref in DAE_IMAGE.findall(dae.read_bytes()):
        name = unquote(ref.decode(errors="replace")).removeprefix("file://")
        p = Path(name) if os.path.isabs(name) else dae.parent / name
        if p.suffix and p.is_file():
            found.add(p.resolve())
    return found


def keep_robot_models(robots_dir: Path, kept: list[str], used: set[Path]) -> tuple[int, float]:
    """Remove example-robot-data's description directories that are not ``kept``, and in the
    kept ones the model and mesh files that are not ``used``; the number of files removed
    there and their size [MB]."""
    for d in sorted(robots_dir.iterdir()):
        if d.name not in kept:
            remove(d)
    count, size = 0, 0
    for d in kept:
        for f in sorted((robots_dir / d).rglob("*")):
            suffix = f.suffix.lower()
            if f.is_file() and suffix in MODEL_SUFFIXES | MESH_SUFFIXES and f.resolve() not in used:
                count, size = count + 1, size + f.lstat().st_size
                remove(f)
        remove_empty_directories(robots_dir / d)
    return count, size / 1e6


def remove_empty_directories(root: Path) -> None:
    for d in sorted((p for p in root.rglob("*") if p.is_dir() and not p.is_symlink()), reverse=True):
        if not any(d.iterdir()):
            d.rmdir()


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


def remove_package_build_files(site: Path, venv: Path) -> float:
    """C and C++ sources and headers, Cython declarations and type stubs of every package,
    numpy's build tools (f2py, distutils, headers, static library), viser's client sources,
    and the commands that needed them; their size [MB]."""
    before = size_mb(site)
    keep = [site / d for d in RUNTIME_SOURCES]
    for f in sorted(site.rglob("*")):
        if f.suffix.lower() in SOURCE_SUFFIXES and f.is_file() and not any(k in f.parents for k in keep):
            remove(f)
    for rel in ("f2py", "distutils", "_pyinstaller", "_core/include", "_core/lib", "random/_examples"):
        remove(site / "numpy" / rel)
    client = site / "viser" / "client"
    if (client / "build" / "index.html").is_file():  # a regular install serves the build only
        for f in client.iterdir():
            if f.name != "build":
                remove(f)
    for script in ("f2py", "numpy-config", "viser-build-client"):
        remove(venv / "bin" / script)
    return before - size_mb(site)


def remove_pillow_extras(site: Path) -> list[str]:
    """Pillow's optional extension modules (``PILLOW_OPTIONAL``); their names. The libraries
    only they linked go with :func:`remove_unlinked_libraries`."""
    removed = []
    for name in PILLOW_OPTIONAL:
        for f in sorted((site / "PIL").glob(f"{name}.*.so")):
            removed.append(name)
            remove(f)
    return removed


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
    """Remove the shared libraries of the cmeel prefix and those wheels vendor (``*.libs``,
    auditwheel's) that no other ELF file links; their names.

    Raises SystemExit if that leaves a library missing that was not missing before."""
    lib = prefix / "lib"
    libraries = sorted([*lib.glob("lib*.so*"), *site.glob("*.libs/*.so*")])
    candidates = {p.resolve() for p in libraries if p.is_file()}
    needed, missing_before = linked(site, candidates)
    removed = []
    for p in libraries:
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


def check(found: dict) -> None:
    """The project's commands import (and with them the app, viser, pinocchio, coal, numpy),
    numba compiles (llvmlite), every listed robot and every shipped scene's robot loads, every
    mesh of theirs is there and loads, every image the kept COLLADA meshes reference is there
    and decodes, and Pillow reads and writes PNG and JPEG (trimesh's textures and glTF). (The
    image's final stage then runs strip updates: ``estrip bench`` compiles the kernels.)

    Run with bytecode writing on, in an environment pip installed without any (``--no-compile``):
    what it imports gets its ``.pyc``, the modules nothing imports get none. Bytecode is kept
    for what runs: without it, every start of the app would compile ~3 s of Python first."""
    from importlib.metadata import distribution

    import numba
    import trimesh
    from PIL import Image, features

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
    meshes = found["meshes"]
    for name in [*robot_names(), *(load_scene(p).robot for p in shipped_scenes().values())]:
        robot = load_robot(name)
        assert robot.collision_model.ngeoms > 0 and robot.visual_model.ngeoms > 0, name
        for f in meshes[str(name)]:
            if not os.path.isfile(f):
                raise SystemExit(f"slim: robot {name} lost its mesh {f}")
            mesh = trimesh.load(f, force="mesh")
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                raise SystemExit(f"slim: robot {name}: mesh {f} no longer loads")

    sys.dont_write_bytecode = True  # the app imports the few plugins it needs only
    Image.init()  # every plugin imports (those of the removed codecs report them unsupported)
    sys.dont_write_bytecode = False
    for codec in ("jpg", "zlib"):
        if not features.check(codec):
            raise SystemExit(f"slim: Pillow lost its {codec} codec")
    for fmt in ("PNG", "JPEG"):
        out = io.BytesIO()
        Image.new("RGB", (8, 8), (200, 30, 30)).save(out, fmt)
        if Image.open(io.BytesIO(out.getvalue())).convert("RGB").size != (8, 8):
            raise SystemExit(f"slim: Pillow no longer reads back its {fmt}")
    for f in found["textures"]:
        if not os.path.isfile(f):
            raise SystemExit(f"slim: the texture {f} of a kept mesh is gone")
        with Image.open(f) as image:
            image.load()
    print(f"slim: checked {len(robot_names())} robots: {', '.join(robot_names())}; {len(found['textures'])} textures")


def remove_numba_cache(site: Path) -> int:
    """The kernels the check compiled into the packages' ``__pycache__`` (numba's ``*.nbi``
    and ``*.nbc``): the image compiles its own into ``NUMBA_CACHE_DIR``. Their number."""
    files = [f for f in site.rglob("*.nb[ic]") if "__pycache__" in f.parts]
    for f in files:
        remove(f)
    for d in sorted({f.parent for f in files}, reverse=True):
        while d.name != "__pycache__" and not any(d.iterdir()):
            d.rmdir()
            d = d.parent
    return len(files)


def record_row(site: Path, rel: str) -> list[str] | None:
    """The ``RECORD`` row (path, hash, size) of the file ``rel`` as it is now, None if it is gone."""
    path = site / rel
    if not path.is_file():
        return None
    data = path.read_bytes()
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return [rel, f"sha256={digest}", str(len(data))]


def rewrite_records(site: Path) -> float:
    """Each ``*.dist-info/RECORD`` lists the files that remain, with their hashes and sizes
    now (strip rewrote some); the bytes saved [MB]."""
    saved = 0
    for record in sorted(site.glob("*.dist-info/RECORD")):
        text = record.read_text()
        own = str(record.relative_to(site))
        rows = [row for row in csv.reader(text.splitlines()) if row]
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        for row in rows:
            if row[0] == own:
                writer.writerow([own, "", ""])
            elif (now := record_row(site, row[0])) is not None:
                writer.writerow(now)
        record.write_text(out.getvalue())
        saved += len(text.encode()) - len(out.getvalue().encode())
    return saved / 1e6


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
        check(json.loads(Path(a.check).read_text()))
        return 0
    venv = a.venv.resolve()
    site = Path(sysconfig.get_paths(vars={"base": str(venv), "platbase": str(venv)})["purelib"])
    prefix = site / "cmeel.prefix"
    if Path(sys.prefix).resolve() != venv or not prefix.is_dir():
        raise SystemExit(f"slim: run this with {venv}/bin/python (a virtual environment with the cmeel wheels)")
    before = size_mb(venv)
    found = child("survey")
    models, models_mb = keep_robot_models(Path(found["robots_dir"]), found["kept"], set(map(Path, found["files"])))
    remove_build_files(prefix, venv)
    sources_mb = remove_package_build_files(site, venv)
    pillow = remove_pillow_extras(site)
    removed = remove_unlinked_libraries(prefix, site)
    stripped = strip_symbols(venv)
    remove_tests_and_tools(site, venv)
    with tempfile.NamedTemporaryFile("w", suffix=".json") as f:
        json.dump(found, f)
        f.flush()
        child("check", f.name)
    kernels = remove_numba_cache(site)
    records_mb = rewrite_records(site)
    print(
        f"slim: kept robot models {', '.join(found['kept'])} ({len(found['files'])} files they use;"
        f" removed {models} unused model and mesh files there, {models_mb:.1f} MB)"
    )
    print(f"slim: removed sources, headers and stubs ({sources_mb:.1f} MB), Pillow's {', '.join(pillow)}")
    print(f"slim: removed {len(removed)} unlinked libraries; stripped {len(stripped)} shared objects")
    print(f"slim: removed {kernels} cached kernels of the check; RECORD files {records_mb:.1f} MB smaller")
    print(f"slim: {venv}: {before:.0f} MB -> {size_mb(venv):.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
