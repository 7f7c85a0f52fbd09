"""Where the compiled kernels are cached. numba refuses to import a cached function without a
writable directory, and notices edits to the cached function's own file only, so
estrip_core.jit keys the cache by a hash of every source and finds a writable, safe place."""

import os
import tempfile
from pathlib import Path

import numba
import pytest

from estrip_core import jit

NAME = f"estrip-{jit.sources_hash()}"
SOURCES = str(Path(jit.__file__).parent)


@pytest.fixture
def cache_dir(monkeypatch):
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", "/home/someone/.cache")
    return monkeypatch


def _only_writable(monkeypatch, allowed):
    seen = []

    def writable(directory: Path) -> bool:
        seen.append(str(directory))
        return any(str(directory).startswith(a) for a in allowed)

    monkeypatch.setattr(jit, "_writable", writable)
    monkeypatch.setattr(jit, "_private", lambda directory: True)
    return seen


def test_the_sources_cache_is_used_when_writable(cache_dir):
    _only_writable(cache_dir, [SOURCES])
    assert jit._cache_dir() and numba.config.CACHE_DIR == f"{SOURCES}/__pycache__/{NAME}"


def test_a_read_only_install_caches_in_the_users_cache_directory(cache_dir):
    _only_writable(cache_dir, ["/home/someone/.cache"])
    assert jit._cache_dir() and numba.config.CACHE_DIR == f"/home/someone/.cache/estrip/numba/{NAME}"


def test_without_a_home_a_private_temporary_directory_is_used(cache_dir):
    _only_writable(cache_dir, [f"{tempfile.gettempdir()}/estrip-numba-"])  # (the sources may be under /tmp too)
    assert jit._cache_dir()
    assert numba.config.CACHE_DIR == f"{tempfile.gettempdir()}/estrip-numba-{os.getuid()}/{NAME}"


def test_no_usable_temporary_directory_is_not_an_import_error(cache_dir):
    def no_tmp():
        raise FileNotFoundError("No usable temporary directory found")

    cache_dir.setattr(tempfile, "gettempdir", no_tmp)
    _only_writable(cache_dir, ["/home/someone/.cache"])
    assert jit._cache_dir() and numba.config.CACHE_DIR.startswith("/home/someone/.cache")
    _only_writable(cache_dir, [])
    assert not jit._cache_dir()


def test_nowhere_writable_compiles_without_a_cache(cache_dir):
    seen = _only_writable(cache_dir, [])
    assert not jit._cache_dir() and numba.config.CACHE_DIR == ""
    assert len(seen) == 3  # the sources, the user's cache, the temporary directory


def test_a_given_numba_cache_dir_gets_the_sources_subdirectory(cache_dir):
    cache_dir.setattr(numba.config, "CACHE_DIR", "/somewhere/numba")
    _only_writable(cache_dir, ["/somewhere"])
    assert jit._cache_dir() and numba.config.CACHE_DIR == f"/somewhere/numba/{NAME}"


def test_a_shared_temporary_directory_another_user_could_write_is_refused(tmp_path):
    planted = tmp_path / "estrip-numba-planted"
    planted.mkdir()
    planted.chmod(0o777)  # world-writable: anyone could have put a cache index there
    assert not jit._private(planted)
    fresh = tmp_path / "estrip-numba-fresh"
    assert jit._private(fresh) and fresh.stat().st_mode & 0o777 == 0o700


def test_any_source_edit_changes_the_cache_directory(tmp_path, monkeypatch):
    for path in Path(SOURCES).glob("*.py"):
        (tmp_path / path.name).write_bytes(path.read_bytes())
    monkeypatch.setattr(jit, "__file__", str(tmp_path / "jit.py"))
    assert jit.sources_hash() == NAME.removeprefix("estrip-")
    helper = tmp_path / "vec3.py"  # a helper other kernels call: its own edit must count too
    helper.write_text(helper.read_text() + "\n# edited\n")
    assert jit.sources_hash() != NAME.removeprefix("estrip-")


# -- a cache compiled into a read-only image ------------------------------------------------------
# Each process below is a fresh interpreter (numba's cache decisions are made once per process).
# "Read-only" is real for an ordinary user (chmod) and, as root writes through permission bits,
# also simulated: every temporary file (the writability probe of estrip_core.jit and of numba
# alike) fails in a read-only directory, as on a read-only root filesystem.
KERNEL = "from estrip_core.jit import jit\n\n\n@jit\ndef twice(x):\n    return 2.0 * x\n"

CHILD = """
import errno, json, os, sys, tempfile
read_only = json.loads(os.environ["TEST_READ_ONLY"])
real = tempfile.TemporaryFile
def temporary_file(*args, dir=None, **kwargs):
    if dir is not None and any(os.path.abspath(dir).startswith(r) for r in read_only):
        raise OSError(errno.EROFS, "Read-only file system", str(dir))
    return real(*args, dir=dir, **kwargs)
tempfile.TemporaryFile = temporary_file
if os.environ.get("TEST_NO_SEED"):  # every copy fails: estrip_core.jit cannot seed
    import shutil
    shutil.copyfile = lambda *a, **k: (_ for _ in ()).throw(OSError("seeding disabled"))
import numba, kernel
assert kernel.twice(1.5) == 3.0
stats = kernel.twice.stats
print(json.dumps({"cache_dir": numba.config.CACHE_DIR, "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values())}))
"""


def _child(tmp_path: Path, read_only: list[Path], **env: str) -> dict:
    import json
    import subprocess
    import sys

    environ = {
        **os.environ,
        "PYTHONPATH": str(tmp_path / "mods"),
        "PYTHONDONTWRITEBYTECODE": "1",
        "TMPDIR": str(tmp_path / "tmp"),
        "XDG_CACHE_HOME": str(tmp_path / "home-cache"),
        "TEST_READ_ONLY": json.dumps([str(p) for p in read_only]),
    }
    environ.pop("NUMBA_CACHE_DIR", None)
    environ.update(env)
    proc = subprocess.run([sys.executable, "-c", CHILD], env=environ, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _files(directory: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(directory)): (p.stat().st_size, p.stat().st_mtime_ns) for p in directory.rglob("*")}


def test_a_read_only_cache_is_copied_to_a_private_directory_and_used(tmp_path):
    """The image's kernels are compiled at build time into NUMBA_CACHE_DIR; the container runs
    with a read-only root filesystem, where numba would compile everything again (~7 s)."""
    (tmp_path / "mods").mkdir()
    (tmp_path / "mods" / "kernel.py").write_text(KERNEL)
    (tmp_path / "tmp").mkdir()
    image = tmp_path / "image-cache"

    built = _child(tmp_path, [], NUMBA_CACHE_DIR=str(image))  # the image build: compiles, caches
    assert built["misses"] == 1 and built["cache_dir"] == str(image / NAME)
    assert any(image.rglob("*.nbi")) and any(image.rglob("*.nbc"))

    # The container: the cache, the sources' directories and the home are read-only; /tmp is not.
    read_only = [image, tmp_path / "mods", tmp_path / "home-cache", Path(SOURCES)]
    for path in (image, *image.rglob("*")):
        path.chmod(0o555 if path.is_dir() else 0o444)
    before = _files(image)
    try:
        without = _child(tmp_path, read_only, NUMBA_CACHE_DIR=str(image), TEST_NO_SEED="1")
        assert without["misses"] == 1 and without["hits"] == 0  # numba refuses the cache in place
        run = _child(tmp_path, read_only, NUMBA_CACHE_DIR=str(image))
    finally:
        for path in (image, *image.rglob("*")):
            path.chmod(0o755 if path.is_dir() else 0o644)
    private = tmp_path / "tmp" / f"estrip-numba-{os.getuid()}" / NAME
    assert run["cache_dir"] == str(private)
    assert run["hits"] == 1 and run["misses"] == 0, run  # loaded from the copy, not compiled
    assert _files(image) == before  # the image's cache is only read
    assert {p.name for p in private.rglob("*.nbi")} == {p.name for p in image.rglob("*.nbi")}
    assert not list(private.rglob("*.tmp"))  # copied to temporary names, all renamed

    again = _child(tmp_path, read_only, NUMBA_CACHE_DIR=str(image))  # a second start: already there
    assert again["hits"] == 1 and again["misses"] == 0


def test_seeding_keeps_what_the_destination_has(tmp_path):
    source, dest = tmp_path / "ro", tmp_path / "rw"
    (source / "sub").mkdir(parents=True)
    (source / "sub" / "a.nbi").write_text("image")
    (source / "b.nbc").write_text("image")
    (dest / "sub").mkdir(parents=True)
    (dest / "sub" / "a.nbi").write_text("compiled here")  # e.g. for another CPU: not overwritten
    jit._seed(source, dest)
    assert (dest / "sub" / "a.nbi").read_text() == "compiled here" and (dest / "b.nbc").read_text() == "image"
    assert jit._has_cache(source) and not jit._has_cache(tmp_path / "missing")


def test_a_read_only_cache_seeds_the_first_writable_candidate(cache_dir, tmp_path):
    image = tmp_path / "image" / NAME
    image.mkdir(parents=True)
    (image / "k.nbi").write_text("index")
    cache_dir.setattr(numba.config, "CACHE_DIR", str(tmp_path / "image"))
    _only_writable(cache_dir, [str(tmp_path / "home")])
    cache_dir.setenv("XDG_CACHE_HOME", str(tmp_path / "home"))
    seeded = []
    cache_dir.setattr(jit, "_seed", lambda source, dest: seeded.append((source, dest)))
    assert jit._cache_dir()
    assert seeded == [(image, tmp_path / "home" / "estrip" / "numba" / NAME)]
