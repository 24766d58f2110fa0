# Prometheus for the compose stack's `monitoring` profile (docker compose --profile monitoring up -d).
# Every WebSynthesis service serves GET /metrics without a token on the compose network; Flower's
# needs its basic-auth password, which the prometheus container writes to the file below at start.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

scrape_configs:
  - job_name: search          # the REST API: requests, and the jobs' progress read from the database
    static_configs:
      - targets: ["search:8100"]
  - job_name: policy
    static_configs:
      - targets: ["policy:8101"]
  - job_name: world_model
    static_configs:
      - targets: ["world-model:8102"]
  - job_name: reward
    static_configs:
      - targets: ["reward:8103"]
  - job_name: local_llm       # websynth serve openai (cpu profile); down in the other profiles
    static_configs:
      - targets: ["local-llm:8000"]
  - job_name: vllm            # vLLM's own vllm:* series (gpu profile); down in the other profiles
    static_configs:
      - targets: ["vllm:8000"]
  - job_name: flower          # the Celery workers, through Flower's events
    basic_auth:
      username: websynth
      password_file: /prometheus/flower_password
    static_configs:
      - targets: ["flower:5555"]
