# The ibvs-companion image: ibvs-companion (the default command), sitl-plant and ibvs-sitl.
#
#   docker/build.sh                                   # builds it here (local base, prefetched wheels)
#   docker build -f docker/Dockerfile --build-arg BASE_IMAGE=python:3.11-slim -t ibvs-companion .
#
# With wheels in docker/wheels/{deps,project}/ (docker/build.sh puts them there) the install uses
# only them; without, pip takes the dependencies and the build backend from the package index.
ARG BASE_IMAGE=python:3.11-slim-bookworm

# stage 1: a virtual environment with the dependencies only (cached while they do not change)
FROM ${BASE_IMAGE} AS deps
COPY pyproject.toml /src/pyproject.toml
COPY docker/wheels/deps /wheels/deps
RUN python3 -m venv /opt/ibvs \
 && if ls /wheels/deps/*.whl >/dev/null 2>&1; then \
        /opt/ibvs/bin/pip install --no-cache-dir --no-index /wheels/deps/*.whl; \
    else \
        python3 -c "import tomllib; print('\n'.join(tomllib.load(open('/src/pyproject.toml', 'rb'))['project']['dependencies']))" > /src/requirements.txt \
        && /opt/ibvs/bin/pip install --no-cache-dir -r /src/requirements.txt; \
    fi \
 && find /opt/ibvs -name __pycache__ -prune -exec rm -rf {} +

# stage 2: the runtime: that environment, the project on top, a non-root user
FROM ${BASE_IMAGE}
COPY --from=deps /opt/ibvs /opt/ibvs
COPY pyproject.toml README.md LICENSE MANIFEST.in /src/
COPY ibvs_common /src/ibvs_common
COPY companion /src/companion
COPY sitl_plant /src/sitl_plant
COPY ibvs_sitl /src/ibvs_sitl
COPY configs /src/configs
COPY docker/wheels/project /wheels/project
RUN if ls /wheels/project/*.whl >/dev/null 2>&1; then \
        /opt/ibvs/bin/pip install --no-cache-dir --no-index --no-deps /wheels/project/*.whl; \
    else \
        /opt/ibvs/bin/pip install --no-cache-dir --no-deps /src; \
    fi \
 && rm -rf /src /wheels \
 && useradd --create-home --uid 1000 ibvs && mkdir -p /runs && chown ibvs /runs
USER ibvs
WORKDIR /home/ibvs
ENV PATH=/opt/ibvs/bin:$PATH PYTHONUNBUFFERED=1
# healthy = the process rewrote its status file within 5 s (the plant: stepping; the companion: its
# state machine running; the recorder: subscribed); the daemons take --status-file
# a loaded 2-core host took more than 2 s to start the check's interpreter: room for that
HEALTHCHECK --interval=3s --timeout=15s --start-period=60s --retries=3 \
    CMD python3 -m ibvs_common.health /tmp/status.json --max-age 10
STOPSIGNAL SIGTERM
CMD ["ibvs-companion", "--status-file", "/tmp/status.json"]
