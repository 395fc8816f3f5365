# Prometheus for local `lasp bench` runs (no containers): scrapes the metrics endpoints a run
# lists in runs/<run>/targets.json (Prometheus file_sd format, written by `lasp bench` at
# start; every target labelled service=<compose service> and run=<run>).
#
# Prometheus accepts a `*` only in the last path segment of a file_sd pattern, so it cannot
# read runs/*/targets.json directly: link each run you want to watch into targets/ beside
# this file (paths here are relative to this file; targets/ is not versioned):
#
#   mkdir -p deploy/prometheus/targets
#   ln -sf "$PWD/runs/RUN/targets.json" deploy/prometheus/targets/RUN.json
#   prometheus --config.file=deploy/prometheus/local.yml --storage.tsdb.path=.cache/prometheus \
#       --web.listen-address=127.0.0.1:9090
#
# A link made before the run starts is read within refresh_interval; one made after is
# picked up at once. Grafana (deploy/grafana) then shows the run with its run variable.
global:
  scrape_interval: 2s
  scrape_timeout: 2s
  evaluation_interval: 2s

scrape_configs:
  - job_name: lasp
    # every sample already carries service="<name>" from the service's own exporter
    honor_labels: true
    file_sd_configs:
      - files: ["targets/*.json"]
        refresh_interval: 5s
