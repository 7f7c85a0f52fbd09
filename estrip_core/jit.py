"""The decorator of the compiled kernels (numba), and where their compiled code is kept.

The hot path of a strip update is many small geometric problems (a few thousand segment-obstacle
pairs, a few hundred bubbles, a few dozen self-collision pairs, per update); in numpy each is a
chain of array calls whose fixed cost (~1-5 us each) dominated the arithmetic: the measured
update was 2.2 ms for 32 configurations x 8 obstacles, ~1300 Python-level calls per update, with
a flat profile. Compiled loops over the pairs do the same arithmetic without that overhead.

- ``cache=True``: compiled code is kept on disk, so only the first run on a machine pays the
  compilation (~7 s for all kernels on the 2-core CI machine), not every process. Two numba
  behaviours need care, both handled by :func:`_cache_dir`: it refuses to import a cached
  function that has no writable directory (a read-only install run by a user without a home,
  as in a container), and it notices a change to the file of a cached function only, not to
  the compiled helpers it calls from other files (an edited ``distance.clearance`` would leave
  the hull kernel running the old one). So the cache lives in a directory named after a hash
  of every source file of this package: any edit starts a fresh cache. A cache that can be
  read but not written (compiled into an image run with a read-only root filesystem) is
  copied into the first writable place (~2 MB, milliseconds) and used there, instead of
  compiling everything again (:func:`_seed`).
- ``nogil=True``: the kernels release the GIL, so the app's server thread runs meanwhile.
- ``error_model="numpy"``: a division by zero gives inf/nan as in numpy instead of raising;
  every kernel guards its divisions, and a NaN input yields NaN distances, never an exception.
- no ``fastmath``: IEEE semantics (inf and NaN comparisons) are part of the certificates.

Inside kernels, helpers take tuples and scalars rather than arrays where they are called per
element: every array argument costs reference counting per call (measured 1.7x on the
clearance kernel), which neither LLVM nor ``inline="always"`` removed.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba


def _writable(directory: Path) -> bool:
    try:
        directory.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=directory).close()
    except OSError:
        return False
    return True


def _private(directory: Path) -> bool:
    """A directory only this user can write: a shared one (a fixed name under /tmp) could be
    planted by another user, and numba unpickles its cache index."""
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = directory.stat()
    except OSError:
        return False
    if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
        return False
    return _writable(directory)


def _has_cache(directory: Path) -> bool:
    """Whether ``directory`` holds a numba cache (index files, ``*.nbi``)."""
    try:
        return directory.is_dir() and any(directory.rglob("*.nbi"))
    except OSError:
        return False


def _seed(source: Path, dest: Path) -> None:
    """Copy the files of the cache ``source`` that ``dest`` lacks into ``dest``.

    numba loads cached code only from a directory it can write (its check creates a temporary
    file there), so a read-only cache is of no use in place. Its relative layout is kept: the
    copies are found as if they had been compiled in ``dest`` (numba checks each index against
    the source file's modification time and size, which are the same). Each file is copied to
    a temporary name and renamed, so that another process seeding at the same time never reads
    half a file. A failure leaves ``dest`` without some entries: those are compiled, as before.
    """
    try:
        for path in sorted(source.rglob("*")):
            target = dest / path.relative_to(source)
            if not path.is_file() or target.exists():
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
            shutil.copyfile(path, tmp)
            os.replace(tmp, target)
    except OSError:
        pass


def sources_hash() -> str:
    """A short hash of every Python source of this package (what the compiled code depends on)."""
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def _cache_dir() -> bool:
    """Point numba's cache at ``<base>/estrip-<sources_hash()>``; False when no base is writable.

    The base: ``NUMBA_CACHE_DIR`` when set, else the ``__pycache__`` beside the sources, else
    the user's cache directory, else a private per-user directory under the temporary
    directory. The first of them that holds a cache but is read-only seeds the one chosen
    (:func:`_seed`). Sets ``numba.config.CACHE_DIR`` for the process (numba has no per-function
    setting): other numba code compiled after this import caches there too, harmlessly.
    """
    candidates: list[tuple[Path, bool]] = []  # (base, must be private)
    if numba.config.CACHE_DIR:  # type: ignore[attr-defined]  # numba.config sets its settings at import
        candidates.append((Path(numba.config.CACHE_DIR), False))  # type: ignore[attr-defined]
    candidates.append((Path(__file__).parent / "__pycache__", False))
    cache_home = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    if os.path.isabs(cache_home):
        candidates.append((Path(cache_home) / "estrip" / "numba", False))
    try:
        user = str(os.getuid()) if hasattr(os, "getuid") else "user"
        candidates.append((Path(tempfile.gettempdir()) / f"estrip-numba-{user}", True))
    except OSError:  # no usable temporary directory
        pass
    name = f"estrip-{sources_hash()}"
    seed: Path | None = None  # a cache found read-only
    for base, private in candidates:
        if private and not _private(base):
            continue
        if _writable(base / name):
            if seed is not None:
                _seed(seed, base / name)
            numba.config.CACHE_DIR = str(base / name)  # type: ignore[attr-defined]
            return True
        if seed is None and _has_cache(base / name):
            seed = base / name
    return False  # compile in every process: slower to start, the same results


_F = TypeVar("_F", bound=Callable[..., Any])
_CACHE = _cache_dir()

#: Compiles a kernel (typed as the identity: a compiled kernel is called like the Python one).
jit = cast(Callable[[_F], _F], numba.njit(cache=_CACHE, nogil=True, error_model="numpy"))
#: For small helpers taking many arrays: inlined into the caller by numba itself.
jit_inline = cast(Callable[[_F], _F], numba.njit(cache=_CACHE, nogil=True, error_model="numpy", inline="always"))
