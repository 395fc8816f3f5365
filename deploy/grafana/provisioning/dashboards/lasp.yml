# Grafana dashboard provider: the JSON dashboards of deploy/grafana/dashboards, mounted at
# /etc/lasp/dashboards by docker-compose.yml (the run dashboard is lasp-run.json, uid lasp-run).
apiVersion: 1
providers:
  - name: lasp
    orgId: 1
    folder: LASP-Stream
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /etc/lasp/dashboards
      foldersFromFilesStructure: false
