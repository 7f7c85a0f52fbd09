"""The ``estrip`` command: ``estrip robots``, ``estrip run SCENE [--out RESULT]``, ``estrip bench``,
``estrip plot RESULT --out FILE.png|svg``."""

from __future__ import annotations

import argparse
import json
import os
import stat
import sys
import tempfile
from pathlib import Path

from .errors import EstripError


class _Progress:
    """A one-line progress bar on a terminal; silent otherwise."""

    def __init__(self, stream=sys.stderr, width: int = 30):
        self.stream, self.width = stream, width
        self.active = hasattr(stream, "isatty") and stream.isatty()

    def __call__(self, done: int, total: int) -> None:
        if not self.active:
            return
        filled = int(self.width * done / total)
        self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {done}/{total} steps")
        if done == total:
            self.stream.write("\r" + " " * (self.width + 30) + "\r")
        self.stream.flush()


def _kind(mode: int) -> str:
    """What a non-regular file is, for an error message."""
    for test, name in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "a special file"


def regular_target(path: Path) -> Path:
    """The regular file that writing ``path`` means: ``path`` itself, or the file its symlink points to.

    Only regular files (or a new file) are written. A directory, a device, a FIFO or a socket is
    refused, also at the end of a symlink; so is a symlink to nothing (its target is not a file
    anyone asked for) or a symlink loop.

    Raises:
        EstripError: naming the path and what it is.
    """
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return path
    except OSError as exc:
        raise EstripError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None
    if stat.S_ISLNK(st.st_mode):
        target = Path(os.path.realpath(path))
        try:
            st = os.stat(path)
        except FileNotFoundError:
            raise EstripError(
                f"cannot write {str(path)!r}: a symlink to {str(target)!r}, which does not exist (name the file itself)"
            ) from None
        except OSError as exc:  # a loop, a component without permission
            raise EstripError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None
        path = target
    if not stat.S_ISREG(st.st_mode):
        raise EstripError(f"cannot write {str(path)!r}: {_kind(st.st_mode)}, not a regular file")
    return path


def check_writable(path: Path) -> Path:
    """:func:`regular_target` of ``path``, whose directory must exist and be writable: checked
    before a run, so that a long run does not end in a result it cannot keep."""
    target = regular_target(path)
    parent = target.parent
    if not parent.is_dir():
        raise EstripError(f"cannot write {str(path)!r}: no directory {str(parent)!r}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise EstripError(f"cannot write {str(path)!r}: the directory {str(parent)!r} is not writable")
    return target


def write_atomically(path: Path, text: str | bytes) -> None:
    """Write ``text`` (a str as UTF-8, or bytes: a figure) to the regular file ``path`` so that it is
    either its old self or the whole new file.

    The text goes to a new temporary file beside it, which then replaces it (one rename): an
    interrupted run (Ctrl-C, a full disk, a kill) never leaves a truncated result file. A
    symlink is written through (its target is replaced, the link stays); anything that is not a
    regular file is refused before anything is written (:func:`regular_target`), so a rename
    never replaces a directory entry that is not a result file. An existing file keeps its
    permission bits.

    Raises:
        EstripError: naming the file, when it cannot be written.
    """
    target = regular_target(path)
    try:
        old_mode = stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        old_mode = 0o666 & ~umask
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        with open(fd, "wb") as f:
            f.write(text.encode("utf-8") if isinstance(text, str) else text)
            f.flush()
            os.fchmod(f.fileno(), old_mode)
            os.fsync(f.fileno())
        os.replace(tmp, target)
        tmp = None
    except OSError as exc:
        raise EstripError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def _cmd_robots(_: argparse.Namespace) -> int:
    from .robot import load_robot, robot_names

    why = {"srdf": "its SRDF's", "adjacency": "all but adjacent bodies"}
    for name in robot_names():
        robot = load_robot(name)
        pairs = robot.self_pairs
        if pairs is None:  # a robot built by hand, not by load_robot
            print(f"{name:<16} {len(robot.collision_model.collisionPairs):>3} self-collision pairs")
            continue
        base = "; the base's: all but adjacent bodies" if robot.mobile and pairs.source == "srdf" else ""
        touching = f"; {len(pairs.touching)} touching in the reference posture left out" if pairs.touching else ""
        print(f"{name:<16} {pairs.count:>3} self-collision pairs ({why[pairs.source]}{base}{touching})")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from .runner import run_scene
    from .scene import load_scene

    if args.out:
        check_writable(Path(args.out))  # before the run: its result would be lost
    scene = load_scene(args.scene)
    result = run_scene(scene, progress=_Progress())
    if args.out:
        write_atomically(Path(args.out), json.dumps(result))
    s = result["summary"]
    clearance = "none" if s["min_clearance"] is None else f"{s['min_clearance']:.3f} m"
    print(
        f"{scene.name}: {s['steps']} steps, {s['updates']} updates, {s['update_ms_median']:.3f} ms/update median "
        f"({s['updates_per_s']} updates/s), valid {100 * s['valid_fraction']:.1f} %, min clearance {clearance}, "
        f"insertions {s['insertions']}, removals {s['removals']}"
        + (f", task error {1e3 * s['task_error_max']:.3f} mm" if s.get("task_error_max") is not None else "")
        + (f", base error {1e3 * s['base_error_max']:.3f} mm" if s.get("base_error_max") is not None else "")
        + (f", task suspended {s['task_suspended_steps']} steps" if s.get("task_suspended_steps") else "")
        + (f", replans {s['replans']}" if s["replans"] or s.get("replan_failures") else "")
        + (f", route switches {s['switches']}" if s.get("switches") else "")
        + (f", replanning failed {s['replan_failures']}x" if s.get("replan_failures") else "")
        + (f", goal {'reached' if s['reached_goal'] else 'not reached'}" if s.get("reached_goal") is not None else "")
    )
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from .bench import Case, extra_cases, format_table, run_bench, standard_cases

    cases = standard_cases()
    if args.case:
        cases = [c for c in cases + extra_cases() if c.name in args.case]
        unknown = set(args.case) - {c.name for c in cases}
        if unknown:
            names = ", ".join(c.name for c in standard_cases() + extra_cases())
            raise EstripError(f"unknown case(s) {', '.join(sorted(unknown))}; the cases are {names}")
    if args.quick:
        cases = [Case("mobile_ur5", 16, 4)]
    progress = None if args.json else (lambda name: print(f"  {name} ...", file=sys.stderr, flush=True))
    doc = run_bench(cases, updates=args.updates, progress=progress)
    print(json.dumps(doc, indent=1) if args.json else format_table(doc))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from .plot import FORMATS, figure_bytes, scene_d0, scene_name
    from .results import parse_result, read_result_file

    out = Path(args.out)
    fmt = FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise EstripError(f"--out must end in {' or '.join(FORMATS)}, got {str(out)!r}")
    check_writable(out)  # a regular file (or a new one) in a writable directory, as for estrip run
    path = Path(args.result)
    doc = read_result_file(path)
    result = parse_result(doc, name=path.stem, base_dir=path.parent, read_scene=False)  # no robot needed
    write_atomically(out, figure_bytes(result, fmt, d0=scene_d0(doc), title=scene_name(doc)))
    print(f"{result.name}: {len(result.steps)} steps plotted to {out}")
    return 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="estrip", description="Elastic strips (Brock & Khatib) on Pinocchio robots.")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("robots", help="list the robot names and their self-collision pairs").set_defaults(func=_cmd_robots)
    run = sub.add_parser("run", help="run a scene headless")
    run.add_argument("scene", help="scene file (JSON)")
    run.add_argument("--out", help="write the result file (JSON) here (a regular file; a symlink is written through)")
    run.set_defaults(func=_cmd_run)
    bench = sub.add_parser("bench", help="time the certified strip update against the Pinocchio floor")
    bench.add_argument("--json", action="store_true", help="print the results as JSON")
    bench.add_argument("--updates", type=_positive_int, default=300, help="timed updates per case (default 300)")
    bench.add_argument(
        "--case", action="append", help="run only this case (repeatable; also the opt-in mobile_ur5-32x1-points100k)"
    )
    bench.add_argument("--quick", action="store_true", help="only the smallest case (smoke test)")
    bench.set_defaults(func=_cmd_bench)
    plot = sub.add_parser("plot", help="draw a result file: min clearance, configurations, update time, status")
    plot.add_argument("result", help="result file (JSON) of 'estrip run'")
    plot.add_argument("--out", required=True, help="figure file to write: .png or .svg")
    plot.set_defaults(func=_cmd_plot)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except EstripError as exc:
        print(f"estrip: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("estrip: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
