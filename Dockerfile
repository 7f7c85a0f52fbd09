# The live elastic-strip app (estrip-app) on port 8080.
#   docker build -t estrip .
#   docker run -p 8080:8080 estrip        # then open http://127.0.0.1:8080
# The app binds 0.0.0.0 inside the container (its default outside one is loopback: viser has no
# login), so publish the port only where the network is trusted. CI builds and probes this
# image with podman: tests/docker/run.sh.
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_ROOT_USER_ACTION=ignore

# libgomp1: the pin wheel's Python module links OpenMP's runtime but does not bundle it (slim
# images lack it). Its version is the one of the base image's Debian release: a pin would break
# the build whenever Debian's security updates replace it, hence DL3008 is ignored for it.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --create-home --uid 10001 --user-group --shell /usr/sbin/nologin estrip

# The project with the dependency ranges of pyproject.toml. A regular (non-editable) install:
# the shipped scenes travel inside the package (estrip_core/scenes), and the robot models
# (meshes included) come with the example-robot-data wheel, so nothing is fetched at run time.
# The sources are only needed to build the wheel and are deleted after the install.
COPY pyproject.toml README.md /tmp/estrip/
COPY estrip_core /tmp/estrip/estrip_core
COPY app /tmp/estrip/app
COPY static /tmp/estrip/static
# The strip's kernels (numba) are compiled here, once, into a cache the app's user owns: a
# container's first update does not wait ~7 s for them (a host with another CPU recompiles
# them there, once; the directory stays writable for that).
ENV NUMBA_CACHE_DIR=/home/estrip/.cache/numba
RUN python -m pip install --no-cache-dir /tmp/estrip \
    && rm -rf /tmp/estrip \
    && estrip bench --quick > /dev/null \
    && chown -R estrip:estrip /home/estrip/.cache

USER 10001:10001
WORKDIR /home/estrip
EXPOSE 8080

# Healthy when the app's web server answers with 200 (python's stdlib: slim has no curl).
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8080/', timeout=4).status != 200)"]

# Exec form: estrip-app is PID 1 and gets `docker stop`'s SIGTERM itself (it stops cleanly, exit 0).
CMD ["estrip-app", "--host", "0.0.0.0", "--port", "8080"]
