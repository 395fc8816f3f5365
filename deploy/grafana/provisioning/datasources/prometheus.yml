# Grafana datasource: the compose stack's Prometheus (deploy/prometheus/prometheus.yml).
# The dashboards refer to it by uid; timeInterval is the scrape interval, so Grafana's
# $__rate_interval always spans enough samples for rate().
apiVersion: 1
datasources:
  - name: Prometheus
    uid: lasp-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 2s
      httpMethod: POST
