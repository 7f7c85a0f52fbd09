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


def test_base_image_is_python_311_slim(dockerfile):
    assert dockerfile[0][0] == "FROM"
    assert args_of(dockerfile, "FROM") == ["python:3.11-slim"]


def test_cmd_is_exec_form_and_binds_all_interfaces_on_8080(dockerfile):
    (cmd,) = args_of(dockerfile, "CMD")
    assert json.loads(cmd) == ["estrip-app", "--host", "0.0.0.0", "--port", "8080"]
    # An ENTRYPOINT in shell form would run the CMD under /bin/sh -c, which does not pass SIGTERM on.
    for entrypoint in args_of(dockerfile, "ENTRYPOINT"):
        assert isinstance(json.loads(entrypoint), list)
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


def test_healthcheck_probes_the_app_with_python(dockerfile):
    (health,) = args_of(dockerfile, "HEALTHCHECK")
    options, _, cmd = health.partition("CMD ")
    assert cmd, "HEALTHCHECK without CMD"
    argv = json.loads(cmd)  # exec form: no shell needed
    assert argv[0] == "python" and "http://127.0.0.1:8080/" in argv[-1]
    assert not any(tool in cmd for tool in ("curl", "wget")), "slim images have neither curl nor wget"
    assert "--timeout=" in options and "--start-period=" in options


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
        if keyword in ("COPY", "ADD"):
            parts = [p for p in args.split() if not p.startswith("--")]
            sources += parts[:-1]
    assert sources
    for src in sources:
        assert (ROOT / src).exists(), f"COPY {src}: no such path in the repository"
        assert src.rstrip("/") in allowed, f"COPY {src}: excluded from the build context by .dockerignore"
    # The scenes and the readme (pyproject's readme) must reach the build.
    assert {"static", "README.md", "pyproject.toml"} <= set(sources) | allowed
