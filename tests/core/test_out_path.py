"""``estrip run --out PATH`` writes only regular files, atomically, and refuses anything else.

The atomic write renames a temporary file onto PATH: unchecked, that rename replaces whatever
PATH is (a symlink instead of its target; run as root, a device node). Here each kind of PATH
is made in a temporary directory (never a real device: FIFOs and sockets stand for the special
files; /dev/null is only looked at, never written) and the command must write through a
symlink to a regular file, or refuse with one line and exit code 2, leaving PATH as it was.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from estrip_core import cli
from estrip_core.errors import EstripError

ROOT = Path(__file__).resolve().parents[2]

SCENE = {
    "robot": "mobile_ur5",
    "path": [[0, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0], [3, 0, 0, 0, -1.2, 1.5, -0.3, 1.57, 0]],
    "n_configs": 8,
    "obstacles": [{"name": "ball", "shape": "sphere", "radius": 0.2, "position": [1.5, 1.5, 0.8]}],
    "duration": 0.04,
    "dt": 0.02,
    "updates_per_step": 1,
}


@pytest.fixture
def scene(tmp_path) -> Path:
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(SCENE))
    return path


@pytest.fixture
def no_run(monkeypatch):
    """Fails the test if the scene is run: a refused PATH is refused before the run."""
    import estrip_core.runner as runner

    def refuse(*args, **kwargs):
        raise AssertionError("the scene ran although its --out path is refused")

    monkeypatch.setattr(runner, "run_scene", refuse)


def _run(capsys, scene: Path, out: Path) -> tuple[int, str]:
    capsys.readouterr()
    code = cli.main(["run", str(scene), "--out", str(out)])
    err = capsys.readouterr().err
    return code, err


def _refused(code: int, err: str, *needles: str) -> None:
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("estrip: error: cannot write "), err
    for needle in needles:
        assert needle in lines[0], lines[0]


def _mkfifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def test_a_new_file_and_an_existing_one_are_written(capsys, scene, tmp_path):
    out = tmp_path / "r.json"
    assert _run(capsys, scene, out)[0] == 0
    assert json.loads(out.read_text())["summary"]["steps"] == 2
    out.write_text("{}")
    os.chmod(out, 0o600)
    assert _run(capsys, scene, out)[0] == 0
    assert json.loads(out.read_text())["summary"]["steps"] == 2
    assert stat.S_IMODE(out.stat().st_mode) == 0o600  # an existing file keeps its permission bits
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "scene.json"]  # no temporary left


def test_a_symlink_to_a_file_is_written_through(capsys, scene, tmp_path):
    target = tmp_path / "results" / "run1.json"
    target.parent.mkdir()
    target.write_text('{"old": true}')
    link = tmp_path / "latest.json"
    link.symlink_to(Path("results") / "run1.json")  # relative, as `ln -s` makes them
    code, err = _run(capsys, scene, link)
    assert code == 0, err
    assert link.is_symlink() and os.readlink(link) == str(Path("results") / "run1.json")  # the link stays
    assert json.loads(target.read_text())["summary"]["steps"] == 2  # its target has the result
    assert sorted(p.name for p in target.parent.iterdir()) == ["run1.json"]


def _directory(p: Path) -> Path:
    p.mkdir()
    return p


def _link_to(name: str, make=None):
    """A maker of a symlink at the path to ``name`` beside it (made first by ``make``, if given)."""

    def link(p: Path) -> Path:
        if make is not None:
            make(p.with_name(name))
        p.symlink_to(name)
        return p

    return link


@pytest.mark.parametrize(
    "make, needles",
    [
        (_directory, ("a directory", "not a regular file")),
        (_mkfifo, ("a FIFO", "not a regular file")),
        (_link_to("fifo", _mkfifo), ("fifo'", "a FIFO")),
        (_link_to("d", _directory), ("a directory",)),
        (_link_to("missing.json"), ("a symlink to", "missing.json", "does not exist")),
        (_link_to("r.json"), ("r.json",)),  # a symlink to itself: a loop
    ],
    ids=["directory", "fifo", "symlink to a fifo", "symlink to a directory", "dangling symlink", "symlink loop"],
)
def test_what_is_not_a_regular_file_is_refused_before_the_run(capsys, scene, tmp_path, no_run, make, needles):
    out = make(tmp_path / "r.json")
    before = sorted((p.name, p.is_symlink(), stat.S_IFMT(p.lstat().st_mode)) for p in tmp_path.iterdir())
    code, err = _run(capsys, scene, out)
    _refused(code, err, *needles)
    after = sorted((p.name, p.is_symlink(), stat.S_IFMT(p.lstat().st_mode)) for p in tmp_path.iterdir())
    assert after == before  # nothing replaced, nothing created
    assert not (tmp_path / "missing.json").exists()


def test_a_socket_is_refused(capsys, scene, no_run):
    # A socket's path must be short (108 bytes): tmp_path can be longer.
    d = Path(tempfile.mkdtemp(prefix="estrip-sock-"))
    try:
        out = d / "r.json"
        with socket.socket(socket.AF_UNIX) as s:
            s.bind(str(out))
            code, err = _run(capsys, scene, out)
            _refused(code, err, "a socket")
            assert stat.S_ISSOCK(out.lstat().st_mode)
    finally:
        shutil.rmtree(d)


def test_a_device_is_recognised_without_being_written():
    """/dev/null only looked at (lstat): the check that refuses it never opens it."""
    with pytest.raises(EstripError, match="a character device, not a regular file"):
        cli.regular_target(Path("/dev/null"))
    with pytest.raises(EstripError, match="a character device"):
        cli.check_writable(Path("/dev/null"))


def test_a_missing_directory_is_refused_before_the_run(capsys, scene, tmp_path, no_run):
    code, err = _run(capsys, scene, tmp_path / "no" / "r.json")
    _refused(code, err, "no directory")


def test_a_fifo_is_refused_by_the_command_without_blocking(scene, tmp_path):
    """The real command: opening a FIFO for writing would block until a reader came."""
    out = _mkfifo(tmp_path / "r.json")
    proc = subprocess.run(
        [sys.executable, "-m", "estrip_core", "run", str(scene), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "a FIFO" in proc.stderr and "Traceback" not in proc.stderr
    assert stat.S_ISFIFO(out.lstat().st_mode)


def _unprivileged(fn) -> dict:
    """``fn()`` (a dict) as it would be for an ordinary user: as root, in a forked child that
    became uid/gid 65534 (root writes to a read-only directory all the same); else here."""
    if os.geteuid() != 0:
        return fn()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: drop root, run, report through the pipe, never return to pytest
        code = 1
        try:
            os.close(r)
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            with os.fdopen(w, "w") as f:
                f.write(json.dumps(fn()))
            code = 0
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r) as f:
        text = f.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0 and text, "the unprivileged child failed"
    return json.loads(text)


def test_a_file_in_a_read_only_directory_is_refused_and_kept(tmp_path, capfd):
    # As root the child is uid 65534: the directory and the scene must be reachable by it.
    base = Path(tempfile.mkdtemp(prefix="estrip-ro-", dir="/tmp"))
    try:
        os.chmod(base, 0o755)
        scene = base / "scene.json"
        scene.write_text(json.dumps(SCENE))
        ro = base / "ro"
        ro.mkdir()
        out = ro / "r.json"
        out.write_text('{"previous": true}')
        os.chmod(out, 0o666)  # the file itself is writable, its directory is not
        os.chmod(ro, 0o555)

        def attempt() -> dict:
            import estrip_core.runner as runner

            runner.run_scene = None  # refused before the run, or this fails with a TypeError
            code = cli.main(["run", str(scene), "--out", str(out)])
            try:
                cli.write_atomically(out, '{"new": true}')  # the write itself refuses too
                direct = "written"
            except EstripError as exc:
                direct = str(exc)
            return {"code": code, "direct": direct}

        capfd.readouterr()
        got = _unprivileged(attempt)
        err = capfd.readouterr().err
        assert got["code"] == 2, err
        _refused(got["code"], err, "r.json", "is not writable")
        assert "Permission denied" in got["direct"]
        assert json.loads(out.read_text()) == {"previous": True}
        assert [p.name for p in ro.iterdir()] == ["r.json"]
    finally:
        os.chmod(base / "ro", 0o755)
        shutil.rmtree(base)
