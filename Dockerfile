# The live elastic-strip app (estrip-app) on port 8080 (ESTRIP_PORT).
#   docker build -t estrip .
#   docker run -p 8080:8080 estrip        # then open http://127.0.0.1:8080
# The app binds 0.0.0.0 inside the container (its default outside one is loopback: viser has no
# login), so publish the port only where the network is trusted. It runs with a read-only root
# filesystem and no capabilities (README, "Docker"):
#   docker run --read-only --tmpfs /tmp --cap-drop=ALL --security-opt no-new-privileges -p 8080:8080 estrip
# CI builds and probes this image with podman, run that way: tests/docker/run.sh.

# -- build stage: the project in a virtual environment, slimmed to what the app uses ------------
FROM python:3.11-slim AS build

ENV PYTHONDONTWRITEBYTECODE=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

# binutils: strip and readelf for docker/slim.py; libgomp1: the pin wheel's Python module links
# OpenMP's runtime but does not bundle it (slim images lack it). Their versions are those of the
# base image's Debian release: a pin would break the build whenever Debian's security updates
# replace them, hence DL3008 is ignored. Neither reaches the final image but libgomp1 (below).
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends binutils libgomp1 \
    && rm -rf /var/lib/apt/lists/*

# A regular (non-editable) install with the dependency ranges of pyproject.toml: the shipped
# scenes travel inside the package (estrip_core/scenes), the robot models (meshes included) come
# with the example-robot-data wheel, so nothing is fetched at run time. No bytecode from pip:
# docker/slim.py writes it for the modules the app imports, and removes what the app never uses
# (the other robots' models and the kept ones' unused meshes, C++ headers and build files,
# sources and type stubs, Pillow's optional codecs, unlinked libraries, symbols, tests, pip) and
# checks that every robot `estrip robots` lists and every shipped scene's robot still loads.
COPY pyproject.toml README.md /src/
COPY estrip_core /src/estrip_core
COPY app /src/app
COPY static /src/static
COPY docker /src/docker
RUN python -m venv /opt/estrip \
    && /opt/estrip/bin/python -m pip install --no-cache-dir --no-compile /src \
    && /opt/estrip/bin/python /src/docker/slim.py /opt/estrip

# -- the image: python:3.11-slim, OpenMP's runtime, the environment ----------------------------
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PATH=/opt/estrip/bin:$PATH \
    ESTRIP_PORT=8080

# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/* /var/log/apt /var/log/dpkg.log \
    && useradd --create-home --uid 10001 --user-group --shell /usr/sbin/nologin estrip

COPY --from=build /opt/estrip /opt/estrip

# The strip's kernels (numba) are compiled here, once, into a cache the image ships: a
# container's first update does not wait ~7 s for them. The bench compiles those of its cases,
# warm_kernels those the app's presets use: a headless run of every shipped scene (the exact GJK
# clearances, the planner's, ...) and the bubbles the display draws (~1 min). The root filesystem may be read-only at run time, where numba
# will not use a cache in place: estrip_core.jit then copies it (~4 MB) into a private
# directory under /tmp (a tmpfs) and loads it from there. A host with another CPU recompiles
# there, once per container. (The chown is of that cache alone, in the same layer: no copy.)
ENV NUMBA_CACHE_DIR=/home/estrip/.cache/numba
RUN estrip bench --quick > /dev/null \
    && python -c "from estrip_core.runner import warm_kernels; warm_kernels()" \
    && chown -R estrip:estrip /home/estrip/.cache

USER 10001:10001
WORKDIR /home/estrip
EXPOSE 8080

# Healthy when the app's web server answers with 200 on ESTRIP_PORT, the port estrip-app serves
# on by default (python's stdlib: slim has no curl). Set the port with -e ESTRIP_PORT=N.
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; url = 'http://127.0.0.1:%s/' % os.environ.get('ESTRIP_PORT', '8080'); sys.exit(urllib.request.urlopen(url, timeout=4).status != 200)"]

# Exec form: estrip-app is PID 1 and gets `docker stop`'s SIGTERM itself (it stops cleanly, exit 0).
# No --port: it serves on ESTRIP_PORT, the port the HEALTHCHECK probes.
CMD ["estrip-app", "--host", "0.0.0.0"]
