"""Where the compiled kernels are cached: numba refuses to import a cached function without a
writable directory, so estrip_core.jit finds one (read-only installs, users without a home)."""

from pathlib import Path

import numba
import pytest

from estrip_core import jit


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
    return seen


def test_the_sources_cache_is_used_when_writable(cache_dir):
    _only_writable(cache_dir, [str(Path(jit.__file__).parent)])
    assert jit._cache_dir() and numba.config.CACHE_DIR == ""


def test_a_read_only_install_caches_in_the_users_cache_directory(cache_dir):
    _only_writable(cache_dir, ["/home/someone/.cache"])
    assert jit._cache_dir()
    assert numba.config.CACHE_DIR == "/home/someone/.cache/estrip/numba"


def test_without_a_home_the_temporary_directory_is_used(cache_dir):
    import tempfile

    _only_writable(cache_dir, [tempfile.gettempdir()])
    assert jit._cache_dir()
    assert numba.config.CACHE_DIR.startswith(tempfile.gettempdir()) and "estrip-numba-" in numba.config.CACHE_DIR


def test_nowhere_writable_compiles_without_a_cache(cache_dir):
    seen = _only_writable(cache_dir, [])
    assert not jit._cache_dir() and numba.config.CACHE_DIR == ""
    assert len(seen) == 3  # the sources, the user's cache, the temporary directory


def test_a_given_numba_cache_dir_is_left_alone(cache_dir):
    cache_dir.setattr(numba.config, "CACHE_DIR", "/somewhere/numba")
    seen = _only_writable(cache_dir, [])
    assert jit._cache_dir() and numba.config.CACHE_DIR == "/somewhere/numba" and not seen
