# Loads deploy/grafana/dashboards/*.json (mounted at /var/lib/grafana/dashboards) into Grafana.
apiVersion: 1
providers:
  - name: websynthesis
    folder: WebSynthesis
    type: file
    allowUiUpdates: true
    options:
      path: /var/lib/grafana/dashboards
