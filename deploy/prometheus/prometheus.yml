# Prometheus for the compose stack (docker-compose.yml): scrapes every LASP service on the
# compose network by its service name and metrics port (the --metrics-port of its command).
# The compose prometheus service replaces __LASP_RUN__ with $LASP_RUN before starting, so
# every series carries run="<run>" like a local run's (deploy/prometheus/local.yml).
#
# honor_labels: every sample already carries service="<name>" (added by the service's own
# exporter, e.g. service="detector-0"); keep it instead of renaming it exported_service.
# The target labels below still give `up` a service label for the liveness panel.
global:
  scrape_interval: 2s
  scrape_timeout: 2s
  evaluation_interval: 2s

scrape_configs:
  - job_name: lasp
    honor_labels: true
    static_configs:
      - targets: ["router:9100"]
        labels: {service: router, run: __LASP_RUN__}
      - targets: ["scorer:9101"]
        labels: {service: scorer, run: __LASP_RUN__}
      - targets: ["detector:9102"]
        labels: {service: detector, run: __LASP_RUN__}
      - targets: ["compensator-zero-hold:9103"]
        labels: {service: compensator-zero-hold, run: __LASP_RUN__}
      - targets: ["compensator-constant-velocity:9104"]
        labels: {service: compensator-constant-velocity, run: __LASP_RUN__}
      - targets: ["compensator-kalman-held:9108"]
        labels: {service: compensator-kalman-held, run: __LASP_RUN__}
      - targets: ["compensator-kalman:9105"]
        labels: {service: compensator-kalman, run: __LASP_RUN__}
      - targets: ["compensator-trajectory:9106"]
        labels: {service: compensator-trajectory, run: __LASP_RUN__}
      - targets: ["replayer:9107"]
        labels: {service: replayer, run: __LASP_RUN__}

  - job_name: prometheus
    static_configs:
      - targets: ["127.0.0.1:9090"]
