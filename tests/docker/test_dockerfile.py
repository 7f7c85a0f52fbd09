"""Static checks of the Dockerfile and .dockerignore (tests/docker/run.sh builds and runs the image)."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def instructions(text: str) -> list[tuple[str, str]]:
    """The Dockerfile's instructions as (KEYWORD, arguments), continuation lines joined and
    comments dropped (also those inside a continued instruction, as Docker does)."""
    out: list[tuple[str, str]] = []
    buf = ""
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if s.endswith("\\"):
            buf += s[:-1].strip() + " "
            continue
        keyword, _, args = (buf + s).partition(" ")
        out.append((keyword.upper(), args.strip()))
        buf = ""
    assert not buf, "the Dockerfile ends inside a continued instruction"
    return out


@pytest.fixture(scope="module")
def dockerfile() -> list[tuple[str, str]]:
    return instructions((ROOT / "Dockerfile").read_text())


def args_of(dockerfile, keyword: str) -> list[str]:
    return [a for k, a in dockerfile if k == keyword]


def test_parser_joins_continuations_and_drops_comments():
    text = '# c\nFROM x\nRUN a \\\n  # inside\n  && b\nCMD ["y"]\n'
    assert instructions(text) == [("FROM", "x"), ("RUN", "a && b"), ("CMD", '["y"]')]


def final_stage(dockerfile) -> list[tuple[str, str]]:
    """The instructions of the last stage (the image that ships)."""
    starts = [i for i, (k, _) in enumerate(dockerfile) if k == "FROM"]
    return dockerfile[starts[-1] :]


def test_every_stage_is_python_311_slim_and_the_image_is_the_last(dockerfile):
    assert dockerfile[0][0] == "FROM"
    froms = args_of(dockerfile, "FROM")
    assert all(re.fullmatch(r"python:3\.11-slim( AS \w+)?", f, re.IGNORECASE) for f in froms), froms
    assert froms[-1] == "python:3.11-slim"  # the shipped stage is named by no later FROM
    assert len(froms) == 2, "a build stage and the image"


def test_the_image_copies_only_the_environment_from_the_build_stage(dockerfile):
    """Multi-stage: build tools (binutils), the sources and pip's work stay in the build stage."""
    final = final_stage(dockerfile)
    copies = args_of(final, "COPY")
    assert copies == ["--from=build /opt/estrip /opt/estrip"], copies
    runs = " ".join(args_of(final, "RUN"))
    assert "binutils" not in runs and "pip install" not in runs
    assert "rm -rf /var/lib/apt/lists/*" in runs
    (build_run,) = [a for a in args_of(dockerfile, "RUN") if "pip install" in a]
    assert "docker/slim.py /opt/estrip" in build_run, "the environment is not slimmed"


def test_cmd_is_exec_form_and_binds_all_interfaces_on_estrip_port(dockerfile):
    (cmd,) = args_of(dockerfile, "CMD")
    # No --port: estrip-app serves on ESTRIP_PORT, the port the HEALTHCHECK probes.
    assert json.loads(cmd) == ["estrip-app", "--host", "0.0.0.0"]
    # An ENTRYPOINT in shell form would run the CMD under /bin/sh -c, which does not pass SIGTERM on.
    for entrypoint in args_of(dockerfile, "ENTRYPOINT"):
        assert isinstance(json.loads(entrypoint), list)
    env = " ".join(args_of(final_stage(dockerfile), "ENV"))
    assert re.search(r"\bESTRIP_PORT=8080\b", env), env
    assert "8080" in " ".join(args_of(dockerfile, "EXPOSE")).replace("/tcp", "").split()


def test_runs_as_an_existing_non_root_user(dockerfile):
    keywords = [k for k, _ in dockerfile]
    assert "USER" in keywords, "no USER: the app would run as root"
    last_user = max(i for i, k in enumerate(keywords) if k == "USER")
    assert last_user < keywords.index("CMD")
    user = dockerfile[last_user][1].split(":")[0]
    assert user not in ("root", "0")
    assert "RUN" not in keywords[last_user:], "a RUN after USER would run as the app's user at build time"
    useradd = [shlex.split(c) for run in args_of(dockerfile, "RUN") for c in run.split("&&")]
    useradd = [argv for argv in useradd if argv and argv[0] == "useradd"]
    assert useradd, "the user is not created in the image (useradd)"
    argv = useradd[-1]
    names = {argv[-1]} | ({argv[argv.index("--uid") + 1]} if "--uid" in argv else set())
    assert user in names, f"USER {user} is not the user made by {' '.join(argv)}"


def test_healthcheck_probes_the_app_with_python_on_estrip_port(dockerfile):
    (health,) = args_of(dockerfile, "HEALTHCHECK")
    options, _, cmd = health.partition("CMD ")
    assert cmd, "HEALTHCHECK without CMD"
    argv = json.loads(cmd)  # exec form: no shell needed
    assert argv[0] == "python" and argv[1] == "-c"
    assert "os.environ.get('ESTRIP_PORT', '8080')" in argv[2] and "http://127.0.0.1:" in argv[2]
    assert not any(tool in cmd for tool in ("curl", "wget")), "slim images have neither curl nor wget"
    assert "--timeout=" in options and "--start-period=" in options


def test_the_healthcheck_command_probes_estrip_port(tmp_path):
    """The HEALTHCHECK's own Python, run against a real server: healthy (exit 0) when ESTRIP_PORT
    is the server's port, unhealthy when nothing answers on ESTRIP_PORT."""
    import http.server
    import os
    import subprocess
    import sys
    import threading

    (health,) = args_of(instructions((ROOT / "Dockerfile").read_text()), "HEALTHCHECK")
    code = json.loads(health.partition("CMD ")[2])[2]
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()

    def healthcheck(port: int) -> int:
        env = {**os.environ, "ESTRIP_PORT": str(port)}
        return subprocess.run(
            [sys.executable, "-c", code], env=env, cwd=tmp_path, capture_output=True, timeout=30
        ).returncode

    try:
        assert healthcheck(server.server_address[1]) == 0
        assert healthcheck(_free_port()) != 0
    finally:
        server.shutdown()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_pip_installs_the_project_without_cache_and_not_editable(dockerfile):
    pip = [a for a in args_of(dockerfile, "RUN") if "pip install" in a]
    assert pip, "the project is not installed with pip"
    for run in pip:
        assert "--no-cache-dir" in run
        assert not re.search(r"(\s-e\s|--editable)", run)


def test_build_context_holds_every_copied_path():
    """.dockerignore excludes everything (``*``) and re-includes what the Dockerfile copies."""
    ignore = [ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()]
    ignore = [ln for ln in ignore if ln and not ln.startswith("#")]
    assert ignore[0] == "*"
    allowed = {ln[1:].rstrip("/") for ln in ignore if ln.startswith("!")}
    sources = []
    for keyword, args in instructions((ROOT / "Dockerfile").read_text()):
        if keyword in ("COPY", "ADD") and "--from=" not in args:  # --from copies from a stage, not the context
            parts = [p for p in args.split() if not p.startswith("--")]
            sources += parts[:-1]
    assert sources
    for src in sources:
        assert (ROOT / src).exists(), f"COPY {src}: no such path in the repository"
        assert src.rstrip("/") in allowed, f"COPY {src}: excluded from the build context by .dockerignore"
    # The scenes and the readme (pyproject's readme) must reach the build.
    assert {"static", "README.md", "pyproject.toml"} <= set(sources) | allowed
