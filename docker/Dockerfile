# The ibvs-companion image: ibvs-companion (the default command), sitl-plant and ibvs-sitl.
#
#   docker/build.sh                                   # builds it here (local base, prefetched wheels)
#   docker build -f docker/Dockerfile --build-arg BASE_IMAGE=python:3.11-slim -t ibvs-companion .
#
# With wheels in docker/wheels/ (docker/build.sh puts them there) the install uses only them;
# without, pip installs the project from source and its dependencies from the package index.
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
LABEL org.ibvs.stage=build
COPY pyproject.toml README.md LICENSE MANIFEST.in /src/
COPY companion /src/companion
COPY sitl_plant /src/sitl_plant
COPY ibvs_sitl /src/ibvs_sitl
COPY configs /src/configs
COPY docker/wheels /wheels
RUN python3 -m venv /opt/ibvs \
 && if ls /wheels/*.whl >/dev/null 2>&1; then \
        /opt/ibvs/bin/pip install --no-cache-dir --no-index --find-links /wheels ibvs-companion; \
    else \
        /opt/ibvs/bin/pip install --no-cache-dir /src; \
    fi \
 && find /opt/ibvs -name __pycache__ -prune -exec rm -rf {} +

FROM ${BASE_IMAGE}
COPY --from=build /opt/ibvs /opt/ibvs
RUN useradd --create-home --uid 1000 ibvs && mkdir -p /runs && chown ibvs /runs
USER ibvs
WORKDIR /home/ibvs
ENV PATH=/opt/ibvs/bin:$PATH PYTHONUNBUFFERED=1
# healthy = the process rewrote its status file within 5 s (the plant: stepping; the companion: its
# state machine running; the recorder: subscribed); both daemons take --status-file
HEALTHCHECK --interval=2s --timeout=2s --start-period=20s --retries=3 \
    CMD python3 -m companion.health /tmp/status.json --max-age 5
STOPSIGNAL SIGTERM
CMD ["ibvs-companion", "--status-file", "/tmp/status.json"]
