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
