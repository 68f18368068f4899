# Two images from one file (docker/build.sh builds both):
#
#   --target companion   ibvs-companion: the daemon and ibvs-camera, for the drone's companion
#                        computer (x86-64 or arm64); no shell, no harness; <= 350 MB
#   --target sitl        ibvs-sitl: everything (ibvs-sitl, sitl-plant, ibvs-companion, the recorder
#                        of docker/compose.yaml), for SITL runs and CI
#   --target cluster     ibvs-cluster: the SITL image with Ray, the head and workers of a study
#                        (docker/compose.yaml profile "cluster"; docker/build.sh --cluster)
#
#   docker/build.sh                                   # both, here (local base, prefetched wheels)
#   docker/build.sh --platform linux/arm64            # the companion image for arm64 (qemu-user-static)
#   docker build -f docker/Dockerfile --target sitl --build-arg BASE_IMAGE=python:3.11-slim -t ibvs-sitl .
#
# With wheels in docker/wheels/{deps,project}/ (docker/build.sh puts them there) the install uses
# only them; without, pip takes the dependencies and the build backend from the package index.
ARG BASE_IMAGE=python:3.11-slim-bookworm

# the companion's environment: docker/companion-requirements.txt, nothing it does not import
FROM ${BASE_IMAGE} AS companion-deps
COPY docker/companion-requirements.txt /src/requirements.txt
COPY docker/wheels/deps /wheels/deps
RUN python3 -m venv /opt/ibvs \
 && if ls /wheels/deps/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /wheels/deps; else set --; fi \
 && /opt/ibvs/bin/pip install --no-cache-dir --no-deps "$@" -r /src/requirements.txt

# the companion image's file system, made in the base and then copied alone into an empty image
FROM ${BASE_IMAGE} AS companion-root
COPY --from=companion-deps /opt/ibvs /opt/ibvs
COPY pyproject.toml README.md LICENSE MANIFEST.in /src/
COPY ibvs_common /src/ibvs_common
COPY companion /src/companion
COPY sitl_plant /src/sitl_plant
COPY ibvs_sitl /src/ibvs_sitl
COPY configs /src/configs
COPY docker/wheels/project /wheels/project
COPY docker/slim-root.sh /slim-root.sh
RUN if ls /wheels/project/*.whl >/dev/null 2>&1; then set -- /wheels/project/*.whl; else set -- /src; fi \
 && /opt/ibvs/bin/pip install --no-cache-dir --no-index --no-deps "$@" \
 && sh /slim-root.sh /slim

FROM scratch AS companion
COPY --from=companion-root /slim /
USER 1000:1000
WORKDIR /home/ibvs
# MAVLINK20: pymavlink's MAVLink 2 modules are the ones kept (docker/slim-root.sh)
ENV PATH=/opt/ibvs/bin:/usr/bin PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1 MAVLINK20=1
# healthy = the daemon rewrote its status file within 10 s (its state machine is running)
HEALTHCHECK --interval=3s --timeout=15s --start-period=60s --retries=3 \
    CMD ["python3", "-m", "ibvs_common.health", "/tmp/status.json", "--max-age", "10"]
STOPSIGNAL SIGTERM
CMD ["ibvs-companion", "--status-file", "/tmp/status.json"]

# the SITL image: a virtual environment with all the dependencies (cached while they do not change)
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

# the SITL runtime: that environment, the project on top, a non-root user
FROM ${BASE_IMAGE} AS sitl
COPY --from=deps /opt/ibvs /opt/ibvs
COPY --from=companion-root /src /src
COPY --from=companion-root /wheels/project /wheels/project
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
# healthy = the process rewrote its status file within 10 s (the plant: stepping; the companion: its
# state machine running; the recorder: subscribed, then writing the run folder); the daemons take
# --status-file; a loaded 2-core host took more than 2 s to start the check's interpreter
HEALTHCHECK --interval=3s --timeout=15s --start-period=60s --retries=3 \
    CMD python3 -m ibvs_common.health /tmp/status.json --max-age 10
STOPSIGNAL SIGTERM
CMD ["ibvs-companion", "--status-file", "/tmp/status.json"]

# the cluster image: the SITL image with Ray and pyarrow (the cluster extra), for the Ray head and
# workers of docker/compose.yaml's profile "cluster" and a user's own cluster (KubeRay, ray start);
# last in the file, so that building the other targets never reaches it
FROM sitl AS cluster
USER root
COPY docker/wheels/cluster /wheels/cluster
RUN if ls /wheels/cluster/*.whl >/dev/null 2>&1; then set -- --no-index --find-links /wheels/cluster; else set --; fi \
 && /opt/ibvs/bin/pip install --no-cache-dir "$@" "ray[client]>=2.9" "pyarrow>=14" \
 && rm -rf /wheels && find /opt/ibvs -name __pycache__ -prune -exec rm -rf {} +
USER ibvs
# healthy while this node's raylet runs (head or worker); not `ray health-check`, which imports Ray
# (~3 s of CPU a call)
HEALTHCHECK --interval=3s --timeout=10s --start-period=60s --retries=5 \
    CMD ["sh", "-c", "grep -qsx raylet /proc/[0-9]*/comm"]
CMD ["ray", "start", "--head", "--block", "--port", "6379", "--disable-usage-stats"]
