# A closed-loop SITL run across containers on a private network, addressed by service name:
# the recorder (writes the configs, routes Zenoh, records the run) and sitl-plant from the SITL
# image, ibvs-companion from the slim companion image, the one a drone would run.
#
#   docker/build.sh                                                    # the images, once
#   docker-compose -f docker/compose.yaml up --abort-on-container-exit --exit-code-from recorder
#   CASE=case6 RUNS_DIR=/tmp/runs docker-compose -f docker/compose.yaml up --abort-on-container-exit
#   COMPANION_IMAGE=ibvs-companion:arm64 docker-compose -f docker/compose.yaml up ...  # arm64, emulated
#   docker-compose -f docker/compose.yaml down
#
# The run folder, RUNS_DIR/<case>-compose/ (RUNS_DIR defaults to runs/ at the repository root),
# gets both configs, both logs, companion.tlog, summary.json, figure.png, telemetry.npz and bag/.
# Start order: recorder
# (healthy once it listens and subscribes), then the plant (healthy once it steps), then the
# companion; the recorder stays healthy and keeps routing until the run folder is written, then its
# exit ends the run and compose stops the others (SIGTERM).
version: "2.4"

x-service: &service
  image: ${SITL_IMAGE:-ibvs-sitl:local}
  volumes:
    - ${RUNS_DIR:-../runs}:/runs
  networks: [sitl]

services:
  recorder:
    <<: *service
    user: root                 # only to create the run folder in the host's RUNS_DIR; runs as ibvs
    entrypoint: ["sh", "-c"]
    command:
      - >-
        mkdir -p "/runs/$$CASE-compose" && chown ibvs "/runs/$$CASE-compose" &&
        exec setpriv --reuid=ibvs --regid=ibvs --init-groups --reset-env
        /opt/ibvs/bin/ibvs-sitl record "$$CASE" "/runs/$$CASE-compose" --output-mode "$$OUTPUT_MODE" --status-file /tmp/status.json
        $${DURATION:+--duration "$$DURATION"} $$( [ "$$CLOCK" = realtime ] && echo --realtime )
    environment:
      CASE: ${CASE:-case1}
      OUTPUT_MODE: ${OUTPUT_MODE:-rates}
      DURATION: ${DURATION:-}
      CLOCK: ${CLOCK:-lockstep}    # or realtime

  plant:
    <<: *service
    command: ["sitl-plant", "--config", "/runs/${CASE:-case1}-compose/plant.toml", "--status-file", "/tmp/status.json",
              "--log-file", "/runs/${CASE:-case1}-compose/plant.log"]
    depends_on:
      recorder: {condition: service_healthy}

  companion:
    <<: *service
    image: ${COMPANION_IMAGE:-ibvs-companion:local}
    command: ["ibvs-companion", "--config", "/runs/${CASE:-case1}-compose/companion.toml", "--status-file", "/tmp/status.json",
              "--log-file", "/runs/${CASE:-case1}-compose/companion.log", "--tlog", "/runs/${CASE:-case1}-compose/companion.tlog"]
    stop_grace_period: 5s      # SIGTERM -> LAND request -> exit 0 well within it
    depends_on:
      plant: {condition: service_healthy}

  # profile "cluster": a study on a Ray cluster in containers, a head and N workers from the
  # cluster image (docker/build.sh --cluster), the study's driver exiting with the study
  #
  #   RAY_AUTH_TOKEN=$(python3 -c 'import secrets; print(secrets.token_hex(32))') STUDY="case6 --runs 50" \
  #     docker-compose -f docker/compose.yaml --profile cluster up --scale worker=2 \
  #     --abort-on-container-exit --exit-code-from study ray-head worker study
  #
  # The table and summary.png go to RUNS_DIR/studies/sweep-<case>-<time>/. The head runs no
  # flights (0 CPUs); each worker takes one at a time (WORKER_CPUS). The study's driver is not a
  # Ray node, so it connects through Ray Client (ray://ray-head:10001).
  ray-head:
    <<: *service
    image: ${CLUSTER_IMAGE:-ibvs-cluster:local}
    profiles: [cluster]
    command: ["ray", "start", "--head", "--block", "--port", "6379", "--num-cpus", "0", "--include-dashboard", "false",
              "--disable-usage-stats", "--object-store-memory", "100000000"]
    environment: &ray-env
      RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:-}   # Ray refuses to start without one
      RAY_USAGE_STATS_ENABLED: "0"
      RAY_HEAD: ray-head
    shm_size: 256m
    # its GCS and raylet running, the GCS port and Ray Client's (which opens a few seconds later)
    # open; not `ray health-check`, which imports Ray: ~3 s of CPU a call, every 3 s in each node,
    # starved a 2-core host of the time a joining raylet needs to register
    healthcheck:
      test: ["CMD-SHELL", "grep -qsx gcs_server /proc/[0-9]*/comm && grep -qsx raylet /proc/[0-9]*/comm && python3 -c \"import socket; [socket.create_connection(('127.0.0.1', p), 5).close() for p in (6379, 10001)]\""]
      interval: 3s
      timeout: 20s
      start_period: 60s
      retries: 5

  worker:
    <<: *service
    image: ${CLUSTER_IMAGE:-ibvs-cluster:local}
    profiles: [cluster]
    # Ray gives a joining raylet 30 s to register with the head (fixed in its code); on a busy host
    # that can pass, and the worker tries again rather than leave the study a node short. Workers
    # scaled up together start 0-7 s apart, so that their raylets do not all start at once.
    command:
      - sh
      - -c
      - >-
        trap 'ray stop --force >/dev/null 2>&1; exit 0' TERM INT;
        sleep $$(( $$(od -An -N1 -tu1 /dev/urandom) % 8 ));
        for try in 1 2 3 4 5; do
        ray start --block --address ray-head:6379 --num-cpus $${WORKER_CPUS:-1} --disable-usage-stats
        --object-store-memory 100000000 & wait $$! && exit 0;
        echo "worker: joining ray-head failed (try $$try of 5), again in 5 s";
        ray stop --force >/dev/null 2>&1; sleep 5;
        done; exit 1
    environment:
      <<: *ray-env
      WORKER_CPUS: ${WORKER_CPUS:-1}
    shm_size: 256m
    # healthy: the image's check, this node's raylet runs (`ray start` ends it if it cannot join)
    depends_on:
      ray-head: {condition: service_healthy}

  study:
    <<: *service
    image: ${CLUSTER_IMAGE:-ibvs-cluster:local}
    profiles: [cluster]
    user: root                 # only to create the study folder in the host's RUNS_DIR; runs as ibvs
    entrypoint: ["sh", "-c"]
    command:
      - >-
        mkdir -p /runs/studies && chown ibvs /runs/studies &&
        exec setpriv --reuid=ibvs --regid=ibvs --init-groups --reset-env env PATH=/opt/ibvs/bin:/usr/bin
        RAY_AUTH_TOKEN="$$RAY_AUTH_TOKEN" RAY_USAGE_STATS_ENABLED=0
        ibvs-sitl sweep $$STUDY --cluster ray://ray-head:10001 --out /runs/studies
    environment:
      <<: *ray-env
      STUDY: ${STUDY:-case6 --runs 50}
    healthcheck: {disable: true}
    depends_on:                # the driver's start-up kept out of the workers' 30 s to join
      ray-head: {condition: service_healthy}
      worker: {condition: service_healthy}

networks:
  sitl: {}
