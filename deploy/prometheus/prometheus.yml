# Scrapes /metrics of every service replica of deploy/compose.yaml (each process counts its own):
# the compose service name `api` resolves to one address per replica.
global:
  scrape_interval: 10s
  evaluation_interval: 10s
scrape_configs:
  - job_name: scenepolicy
    metrics_path: /metrics
    dns_sd_configs:
      - names: [api]
        type: A
        port: 8000
        refresh_interval: 15s
