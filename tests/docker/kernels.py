"""Did the compiled kernels come from the cache? Run inside the container (tests/docker/run.sh).

    python -m tests.docker.kernels [--steps 20]

Runs the first ``--steps`` time steps of every shipped scene headless (every task mode, the
replanner, self-collision) and reads the bubbles the display draws (``warm_kernels``: every
kernel the app uses), then reads the statistics numba keeps per
compiled function: a cache hit means its machine code was loaded, a miss that it was compiled
in this process. Prints one line and exits 1 if any kernel was compiled, i.e. the image's
compiled kernels were not used (on a read-only root filesystem numba refuses a cache in place:
estrip_core.jit copies it to a writable directory), or if none was used at all.

First, when the cache in use is such a copy (``NUMBA_CACHE_DIR`` is the image's), it compares
the copy with the image's cache file by file: a difference means that a process that ran before
(the app itself) compiled kernels into it (exit 1 too).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import os
import pkgutil
import sys
import time
from pathlib import Path

import numba
from numba.core.registry import CPUDispatcher


def kernels() -> dict[str, CPUDispatcher]:
    """Every compiled function of estrip_core, by qualified name."""
    import estrip_core

    out = {}
    for info in pkgutil.iter_modules(estrip_core.__path__, "estrip_core."):
        if info.name.endswith(".__main__"):  # the command line, run on import
            continue
        module = importlib.import_module(info.name)
        for name, value in vars(module).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == info.name:
                out[f"{info.name}.{name}"] = value
    return out


def copy_of_the_image(image_base: Path) -> tuple[Path, Path, list[str]] | None:
    """When the cache in use is a copy of the image's (seeded by estrip_core.jit), the two
    directories and the files in which they differ (none: nobody compiled anything since the
    copy, the app included). None when the image's cache is used in place."""
    used = Path(numba.config.CACHE_DIR)
    image = image_base / used.name
    if used == image:
        return None

    def digests(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()
        }

    a, b = digests(image), digests(used)
    return image, used, sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.docker.kernels")
    p.add_argument("--steps", type=int, default=20, help="time steps of each shipped scene")
    a = p.parse_args(argv)
    from estrip_core.runner import warm_kernels
    from estrip_core.scene import shipped_scenes

    status = 0
    if os.environ.get("NUMBA_CACHE_DIR"):  # the image's cache: before anything here could compile
        copy = copy_of_the_image(Path(os.environ["NUMBA_CACHE_DIR"]))
        if copy is None:
            print(f"kernels: the image's cache {numba.config.CACHE_DIR} is used in place")
        else:
            image, used, differ = copy
            print(
                f"kernels: {used} is a copy of the image's {image}: "
                + (f"{len(differ)} files differ ({', '.join(differ[:5])}): compiled since" if differ else "identical")
            )
            status = 1 if differ else 0

    t0 = time.perf_counter()
    warm_kernels(a.steps)
    elapsed = time.perf_counter() - t0
    hits, misses = {}, {}
    for name, dispatcher in kernels().items():
        stats = dispatcher.stats
        hits[name] = sum(stats.cache_hits.values())
        misses[name] = sum(stats.cache_misses.values())
    used = sorted(n for n in hits if hits[n] or misses[n])
    compiled = sorted(n for n in misses if misses[n])
    print(
        f"kernels: {len(used)} of {len(hits)} used, {sum(hits.values())} loaded from the cache, "
        f"{sum(misses.values())} compiled ({', '.join(compiled) or 'none'}); numba cache {numba.config.CACHE_DIR}; "
        f"{len(shipped_scenes())} scenes x {a.steps} steps in {elapsed:.1f} s"
    )
    return 1 if status or compiled or not used else 0


if __name__ == "__main__":
    sys.exit(main())
