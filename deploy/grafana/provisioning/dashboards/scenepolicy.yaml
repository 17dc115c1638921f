# Loads deploy/grafana/*.json (mounted at /etc/grafana/dashboards) into Grafana's "scenepolicy" folder.
apiVersion: 1
providers:
  - name: scenepolicy
    folder: scenepolicy
    type: file
    allowUiUpdates: false
    options:
      path: /etc/grafana/dashboards
