# The one topology of the LASP-Stream benchmark. `docker compose up` runs it in containers;
# `lasp bench` reads this same file and runs every service as a local process (volumes are
# mapped to host paths, service host names to 127.0.0.1, ports to free ones), so the two
# cannot drift. Configure a run in .env (see .env.example): one variable changes the CPU
# share (LASP_CPUS) or the latency profile (LASP_PROFILE).
name: lasp-stream

x-lasp-service: &lasp-service
  image: lasp-stream:latest
  build: .
  ipc: host  # Zenoh's shared memory between containers on one host
  environment: &lasp-env
    LASP_RUN: ${LASP_RUN:-bench}
    LASP_DATA: /data
    LASP_ZENOH_MODE: client
    LASP_ZENOH_CONNECT: tcp/router:${LASP_ROUTER_PORT:-7447}
    LASP_ZENOH_MULTICAST: "false"
    LASP_ZENOH_LEASE_MS: "1000"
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
    depends_on: {}
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', ${LASP_ROUTER_PORT:-7447}), 2)"]
      interval: 2s
      timeout: 3s
      retries: 30
    ports:
      - "${LASP_ROUTER_PORT:-7447}:${LASP_ROUTER_PORT:-7447}"

  inputs:  # one-shot: the stand-in detector's results (until a trained model is the default)
    <<: *lasp-service
    command: ["lasp", "results", "noisy-gt", "--data", "/data",
              "--out", "${LASP_RESULTS:-/runs/inputs/noisy_gt.json}", "--seed", "0"]

  scorer:
    <<: *lasp-service
    command: ["lasp", "serve", "scorer", "--out", "/runs/${LASP_RUN:-bench}",
              "--grace-ms", "${LASP_GRACE_MS:-50}", "--metrics-port", "9101"]
    environment:
      <<: *lasp-env
      LASP_DETECTOR_LABEL: ${LASP_DETECTOR_LABEL:-replay of noisy ground truth (not a detector)}
    healthcheck: &metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9101/metrics', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 12

  detector:
    <<: *lasp-service
    command: ["lasp", "serve", "detector", "--name", "detector-0",
              "--detector", "${LASP_DETECTOR:-replay}",
              "--results", "${LASP_RESULTS:-/runs/inputs/noisy_gt.json}",
              "--profile", "${LASP_PROFILE:-orin}", "--metrics-port", "9102"]
    cpus: ${LASP_CPUS:-1.0}
    depends_on:
      router: {condition: service_healthy}
      inputs: {condition: service_completed_successfully}
    healthcheck:
      <<: *metrics-health
      test: ["CMD", "python", "-c", "import urllib.request as u; u.urlopen('http://127.0.0.1:9102/metrics', timeout=2)"]

  compensator-zero-hold:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "zero-hold", "--metrics-port", "9103"]

  compensator-constant-velocity:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "constant-velocity",
              "--metrics-port", "9104"]

  compensator-kalman:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "kalman", "--metrics-port", "9105"]

  compensator-trajectory:
    <<: *lasp-service
    command: ["lasp", "serve", "compensator", "--method", "trajectory", "--metrics-port", "9106"]

  replayer:
    <<: *lasp-service
    command: ["lasp", "serve", "replayer", "--split", "${LASP_SPLIT:-val}",
              "--rate", "${LASP_RATE:-1.0}",
              "--wait-for", "scorer,detector-0,compensator-zero-hold,compensator-constant-velocity,compensator-kalman,compensator-trajectory",
              "--metrics-port", "9107"]
    depends_on:
      router: {condition: service_healthy}
      scorer: {condition: service_started}
      detector: {condition: service_started}
      compensator-zero-hold: {condition: service_started}
      compensator-constant-velocity: {condition: service_started}
      compensator-kalman: {condition: service_started}
      compensator-trajectory: {condition: service_started}

  prometheus:
    image: prom/prometheus:v2.53.0
    command: ["--config.file=/etc/prometheus/prometheus.yml"]
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports: ["9090:9090"]
    labels:
      lasp.bench: skip  # monitoring, not part of a local `lasp bench` run

  grafana:
    image: grafana/grafana:11.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports: ["3000:3000"]
    depends_on: [prometheus]
    labels:
      lasp.bench: skip
