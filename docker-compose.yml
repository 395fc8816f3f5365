# The one topology of the LASP-Stream benchmark. `docker compose up` runs it in containers;
# `lasp bench` reads this same file and runs every service as a local process (volumes are
# mapped to host paths, service host names to 127.0.0.1, ports to free ones), so the two
# cannot drift. Configure a run in .env (see .env.example): one variable changes the CPU
# share (LASP_CPUS) or the latency profile (LASP_PROFILE). No top-level `name:` (compose v1
# rejects it): the project name is the folder's, or `-p NAME` / COMPOSE_PROJECT_NAME.

x-lasp-service: &lasp-service
  image: lasp-stream:latest
  build: .
  # Every service runs from the one image (Dockerfile), chosen by its command. The image's
  # user is uid 10001; LASP_UID/LASP_GID let the containers write ./runs as your own user.
  user: "${LASP_UID:-10001}:${LASP_GID:-10001}"
  # ipc: host — Zenoh moves large payloads (a 6-camera frame is megabytes) through POSIX
  # shared memory in /dev/shm when sender and receiver are on one host. Each container has
  # its own IPC namespace and /dev/shm by default, so without a shared one every frame would
  # be copied over the TCP link through the router (measured: 3 MB one-way 0.3 ms with shared
  # memory, 2.6 ms without). Services on other hosts still use TCP; LASP_ZENOH_SHM=false
  # turns shared memory off. (ipc: shareable on the router with ipc: "service:router"
  # elsewhere would confine it to the stack, at the cost of a start-order constraint.)
  ipc: host
  environment: &lasp-env
    LASP_RUN: ${LASP_RUN:-bench}
    LASP_DATA: /data
    LASP_ZENOH_MODE: client
    LASP_ZENOH_CONNECT: tcp/router:${LASP_ROUTER_PORT:-7447}
    LASP_ZENOH_MULTICAST: "false"
    LASP_ZENOH_LEASE_MS: "1000"
    LASP_ZENOH_SHM: ${LASP_ZENOH_SHM:-true}
    # wall (real time) or sim: the services in lockstep virtual time (docs/architecture.md#6-time)
    LASP_CLOCK: ${LASP_CLOCK:-wall}
    LASP_SIM_TIMEOUT: ${LASP_SIM_TIMEOUT:-60}  # sim: wall s a member may take per round
    # Zenoh's own authentication (empty = off): every session presents this user/password;
    # the router admits only the credentials listed in LASP_ZENOH_AUTH_FILE (docs/deploy.md).
    LASP_ZENOH_USER: ${LASP_ZENOH_USER:-}
    LASP_ZENOH_PASSWORD: ${LASP_ZENOH_PASSWORD:-}
  volumes:
    - ${LASP_DATA_HOST:-./data/synth}:/data:ro
    - ${LASP_RUNS_HOST:-./runs}:/runs
  depends_on:
    router:
      condition: service_healthy
  restart: "no"

services:
  router:
    <<: *lasp-service
    command: ["lasp", "serve", "router", "--listen", "tcp/0.0.0.0:${LASP_ROUTER_PORT:-7447}",
              "--metrics-port", "9100"]
    environment:
      <<: *lasp-env
      LASP_ZENOH_MODE: router
      LASP_ZENOH_AUTH_FILE: ${LASP_ZENOH_AUTH_FILE:-}  # lines user:password, e.g. under /runs
    depends_on: {}
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', ${LASP_ROUTER_PORT:-7447}), 2)"]
      interval: 2s
      timeout: 3s
      retries: 30
    ports:
      - "${LASP_ROUTER_PORT:-7447}:${LASP_ROUTER_PORT:-7447}"

  inputs:  # one-shot: the noisy-GT stand-in's results, for LASP_DETECTOR=replay (seconds)
    <<: *lasp-service
    command: ["lasp", "results", "noisy-gt", "--data", "/data",
              "--out", "/runs/inputs/noisy_gt.json", "--seed", "0"]

  scorer:
    <<: *lasp-service
    command: ["lasp", "serve", "scorer", "--out", "/runs/${LASP_RUN:-bench}",
              "--grace-ms", "${LASP_GRACE_MS:-50}", "--metrics-port", "9101"]
    environment:
      <<: *lasp-env
      # empty: the report names what the workers said they run (plugin description)
      LASP_DETECTOR_LABEL: ${LASP_DETECTOR_LABEL:-}
      LASP_LIVE_EVERY: ${LASP_LIVE_EVERY:-5}  # seconds between live mAP/NDS gauges
    healthcheck: &metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9101/metrics', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 12

  detector:
    <<: *lasp-service
    command: ["lasp", "serve", "detector", "--name", "detector-0",
              "--detector", "${LASP_DETECTOR:-lasp}",
              "--checkpoint", "${LASP_CHECKPOINT:-/models/lasp_small.pt}",
              "--precision", "${LASP_PRECISION:-fp32}",
              "--results", "${LASP_RESULTS:-/runs/inputs/noisy_gt.json}",
              "--profile", "${LASP_PROFILE:-orin}", "--rate", "${LASP_RATE:-1.0}",
              "--seed", "${LASP_SEED:-0}",
              "--metrics-port", "9102"]
    environment:
      <<: *lasp-env
      LASP_CPUS: ${LASP_CPUS:-1.0}  # the share it must find itself under (else it refuses)
      # on the simulated clock: latency per frame from the profile or measured x factor
      LASP_SIM_LATENCY: ${LASP_SIM_LATENCY:-profile}
      LASP_SIM_FACTOR: ${LASP_SIM_FACTOR:-1}
    # The CPU share as a CFS quota with a short period (docs/architecture.md#3-processes): `cpus:` would take the
    # kernel's 100 ms period, and a spent quota would freeze the whole container (its
    # receiving threads too) for up to half of it. Literal numbers, 1 CPU (compose v1 and v2
    # read an interpolated quota differently); another share: `lasp compose cpus 0.5`
    # writes docker-compose.override.yml, which docker compose reads by itself. The detector
    # refuses to start under a quota other than its LASP_CPUS.
    cpu_period: 10000
    cpu_quota: 10000
    volumes:  # the data and runs mounts of every service, plus the shipped checkpoints
      - ${LASP_DATA_HOST:-./data/synth}:/data:ro
      - ${LASP_RUNS_HOST:-./runs}:/runs
      - ${LASP_MODELS_HOST:-./deploy/models}:/models:ro
    depends_on:
      router: {condition: service_healthy}
      inputs: {condition: service_completed_successfully}
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9102/metrics', timeout=2)"]

  # compensators: begin
  # One service per method of shared/compensation/registry.py, in its order, all answering
  # from the one detector stream: written by `lasp compose methods` (edit the registry,
  # not these lines; tests/test_method_registry.py fails when they are stale).
  compensator-zero-hold:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "zero-hold",
              "--metrics-port", "9103"]
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9103/metrics', timeout=2)"]

  compensator-constant-velocity:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "constant-velocity",
              "--metrics-port", "9104"]
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9104/metrics', timeout=2)"]

  # the report's "kalman (held)" row
  compensator-kalman-held:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "kalman-held",
              "--metrics-port", "9108"]
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9108/metrics', timeout=2)"]

  compensator-kalman:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "kalman",
              "--metrics-port", "9105"]
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9105/metrics', timeout=2)"]

  compensator-trajectory:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "trajectory",
              "--metrics-port", "9106"]
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9106/metrics', timeout=2)"]

  # compensators: end

  replayer:
    <<: *lasp-service
    command: ["lasp", "serve", "replayer", "--split", "${LASP_SPLIT:-val}",
              "--rate", "${LASP_RATE:-1.0}",
              "--wait-for", "scorer,detector-0,compensator-zero-hold,compensator-constant-velocity,compensator-kalman-held,compensator-kalman,compensator-trajectory",
              "--metrics-port", "9107"]
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9107/metrics', timeout=2)"]
    depends_on:
      router: {condition: service_healthy}
      scorer: {condition: service_started}
      detector: {condition: service_started}
      compensator-zero-hold: {condition: service_started}
      compensator-constant-velocity: {condition: service_started}
      compensator-kalman-held: {condition: service_started}
      compensator-kalman: {condition: service_started}
      compensator-trajectory: {condition: service_started}

  # Monitoring: not part of a local `lasp bench` run (label lasp.bench: skip). For a local
  # run, point a Prometheus at deploy/prometheus/local.yml instead (see that file).
  prometheus:
    image: prom/prometheus:v2.53.0
    # The scrape config is a template: every target gets the label run=$LASP_RUN, which the
    # dashboard's run variable selects (Prometheus itself does not expand variables).
    environment:
      LASP_RUN: ${LASP_RUN:-bench}
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        sed "s/__LASP_RUN__/$${LASP_RUN}/g" /etc/prometheus/prometheus.yml
        > /prometheus/prometheus.run.yml &&
        exec /bin/prometheus --config.file=/prometheus/prometheus.run.yml
        --storage.tsdb.path=/prometheus --storage.tsdb.retention.time=${LASP_PROMETHEUS_RETENTION:-15d}
        --web.listen-address=:9090
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheus-data:/prometheus
    ports: ["${LASP_PROMETHEUS_PORT:-9090}:9090"]
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/ready"]
      interval: 5s
      timeout: 3s
      retries: 12
    labels:
      lasp.bench: skip  # monitoring, not part of a local `lasp bench` run

  grafana:
    image: grafana/grafana:11.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /etc/lasp/dashboards/lasp-run.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/etc/lasp/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports: ["${LASP_GRAFANA_PORT:-3000}:3000"]
    depends_on:
      prometheus: {condition: service_healthy}
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 5s
      timeout: 3s
      retries: 12
    labels:
      lasp.bench: skip

volumes:
  prometheus-data:
  grafana-data:
