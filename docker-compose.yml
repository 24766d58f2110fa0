# The WebSynthesis stack. Copy .env.example to .env and generate its secrets first (the command is
# at the top of .env.example): compose refuses to start while a password or the API token is empty.
#
#   docker compose --profile gpu up -d --scale worker=8   vLLM on the GPU serves the three roles
#   docker compose --profile cpu up -d                    a local OpenAI-compatible server on CPU
#   docker compose up -d                                  no model server: point the roles at a
#                                                         hosted endpoint (or the scripted backend)
#   docker compose --profile monitoring ...               adds Flower, Prometheus and Grafana
#
# The roles reach whichever model server runs as http://llm:8000/v1 (both carry the alias
# `llm`). A model service only turns healthy once its model answers (LLM_READY_URL), and the
# worker waits for all three, so no job starts while vLLM is still loading weights.
#
# No container reads .env whole (no env_file): each gets the settings below, which hold no secret,
# and only the secrets it uses, each named in its own `environment:`. The search API is published
# on SEARCH_BIND (127.0.0.1 unless .env says otherwise) and always requires its token.

# Every WEBSYNTH_* setting of .env.example that is not a secret, for every app container. A value
# left out (a bare name) is taken from .env, or stays unset (the setting's default) when .env lacks it.
x-settings: &settings
  WEBSYNTH_LOG_LEVEL:
  WEBSYNTH_OUTPUT_DIR:
  WEBSYNTH_SEARCH__HOST:
  WEBSYNTH_SEARCH__PORT:
  WEBSYNTH_SEARCH__QUEUE:
  WEBSYNTH_SEARCH__RECONCILE_INTERVAL_S:
  WEBSYNTH_SEARCH__QUEUED_GRACE_S:
  WEBSYNTH_SEARCH__LEASE_TIMEOUT_S:
  WEBSYNTH_SEARCH__MAX_REQUEUES:
  WEBSYNTH_SEARCH__MAX_ATTEMPTS:
  WEBSYNTH_SEARCH__MAX_START_PAGE_BYTES:
  WEBSYNTH_SEARCH__MAX_BULK_JOBS:
  WEBSYNTH_SEARCH__ITERATIONS:
  WEBSYNTH_SEARCH__MAX_DEPTH:
  WEBSYNTH_SEARCH__WALL_TIME_S:
  WEBSYNTH_SEARCH__MAX_TOKENS:
  WEBSYNTH_SEARCH__EXPLORATION:
  WEBSYNTH_SEARCH__VALUE_THRESHOLD:
  WEBSYNTH_SEARCH__TRAJECTORY_THRESHOLD:
  WEBSYNTH_SEARCH__FAILURE_THRESHOLD:
  WEBSYNTH_SEARCH__CLOSING_STEP:
  WEBSYNTH_SEARCH__COMPARER:
  WEBSYNTH_SEARCH__K:
  WEBSYNTH_SEARCH__PARALLEL:
  WEBSYNTH_SEARCH__URL_FIRST:
  WEBSYNTH_SEARCH__CACHE_SCOPE:
  WEBSYNTH_SEARCH__CACHE_TTL_S:
  WEBSYNTH_POLICY__HOST:
  WEBSYNTH_POLICY__PORT:
  WEBSYNTH_POLICY__URL:
  WEBSYNTH_POLICY__LLM__BACKEND:
  WEBSYNTH_POLICY__LLM__BASE_URL:
  WEBSYNTH_POLICY__LLM__MODEL:
  WEBSYNTH_POLICY__LLM__TEMPERATURE:
  WEBSYNTH_POLICY__LLM__MAX_TOKENS:
  WEBSYNTH_POLICY__LLM__TIMEOUT_S:
  WEBSYNTH_POLICY__K:
  WEBSYNTH_POLICY__SAMPLES_PER_ROUND:
  WEBSYNTH_POLICY__MAX_ROUNDS:
  WEBSYNTH_WORLD_MODEL__HOST:
  WEBSYNTH_WORLD_MODEL__PORT:
  WEBSYNTH_WORLD_MODEL__URL:
  WEBSYNTH_WORLD_MODEL__LLM__BACKEND:
  WEBSYNTH_WORLD_MODEL__LLM__BASE_URL:
  WEBSYNTH_WORLD_MODEL__LLM__MODEL:
  WEBSYNTH_WORLD_MODEL__LLM__TEMPERATURE:
  WEBSYNTH_WORLD_MODEL__LLM__MAX_TOKENS:
  WEBSYNTH_WORLD_MODEL__LLM__TIMEOUT_S:
  WEBSYNTH_REWARD__HOST:
  WEBSYNTH_REWARD__PORT:
  WEBSYNTH_REWARD__URL:
  WEBSYNTH_REWARD__LLM__BACKEND:
  WEBSYNTH_REWARD__LLM__BASE_URL:
  WEBSYNTH_REWARD__LLM__MODEL:
  WEBSYNTH_REWARD__LLM__TEMPERATURE:
  WEBSYNTH_REWARD__LLM__MAX_TOKENS:
  WEBSYNTH_REWARD__LLM__TIMEOUT_S:
  WEBSYNTH_LOCAL_LLM__MAX_CONCURRENCY:
  WEBSYNTH_LOCAL_LLM__MAX_QUEUE:
  WEBSYNTH_LOCAL_LLM__THREADS:
  WEBSYNTH_WEBARENA__SHOPPING:
  WEBSYNTH_WEBARENA__SHOPPING_ADMIN:
  WEBSYNTH_WEBARENA__REDDIT:
  WEBSYNTH_WEBARENA__GITLAB:
  WEBSYNTH_WEBARENA__WIKIPEDIA:
  WEBSYNTH_WEBARENA__MAP:
  WEBSYNTH_WEBARENA__HOMEPAGE:
  WEBSYNTH_WEBARENA__AUTH_DIR:
  WEBSYNTH_WEBARENA__LITE_FILE:
  WEBSYNTH_WEBARENA__TEST_FILE:
  WEBSYNTH_WEBARENA__RULES:
  WEBSYNTH_WEBARENA__JUDGE__BACKEND:
  WEBSYNTH_WEBARENA__JUDGE__MODEL:
  WEBSYNTH_WEBARENA__JUDGE__BASE_URL:
  WEBSYNTH_EVAL__QUEUE:
  WEBSYNTH_EVAL__TRACE_DIR:
  WEBSYNTH_EVAL__PARSING_FAILURE_THRESHOLD:
  WEBSYNTH_EVAL__REPEATING_ACTION_THRESHOLD:

# The URLs that carry a password, built here from .env's parts; only the containers that connect
# get them. The passwords go into URLs: letters and digits only (the generated ones are hex).
x-database-url: &database-url >-
  postgresql+psycopg://${POSTGRES_USER:-websynth}:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (the command at the top of .env.example generates it)}@postgres:5432/${POSTGRES_DB:-websynth}
x-broker-url: &broker-url >-
  amqp://${RABBITMQ_DEFAULT_USER:-websynth}:${RABBITMQ_DEFAULT_PASS:?set RABBITMQ_DEFAULT_PASS in .env (the command at the top of .env.example generates it)}@rabbitmq:5672//
x-redis-url: &redis-url >-
  redis://:${REDIS_PASSWORD:?set REDIS_PASSWORD in .env (the command at the top of .env.example generates it)}@redis:6379/0

x-app: &app
  image: ${APP_IMAGE:-websynthesis:latest}
  build:
    context: .
    target: app
  environment: *settings
  restart: unless-stopped
  volumes:
    - websynth-out:/data/out

# a model service: healthy when its own /healthz answers and, if LLM_READY_URL is set, its model too
x-model-service: &model-service
  <<: *app
  depends_on:
    redis:
      condition: service_healthy
  stop_grace_period: 30s

services:
  postgres:
    image: ${POSTGRES_IMAGE:-postgres:16-alpine}
    environment:
      POSTGRES_USER: ${POSTGRES_USER:-websynth}
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env (the command at the top of .env.example generates it)}
      POSTGRES_DB: ${POSTGRES_DB:-websynth}
    restart: unless-stopped
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U \"$${POSTGRES_USER}\" -d \"$${POSTGRES_DB}\""]
      interval: 5s
      timeout: 5s
      retries: 10
      start_period: 10s

  redis:
    image: ${REDIS_IMAGE:-redis:7-alpine}
    # the page cache and Celery's results: evict only keys that carry a TTL, never Celery's own
    command:
      - redis-server
      - --requirepass
      - ${REDIS_PASSWORD:?set REDIS_PASSWORD in .env (the command at the top of .env.example generates it)}
      - --appendonly
      - "yes"
      - --maxmemory-policy
      - volatile-lru
    environment:
      REDISCLI_AUTH: ${REDIS_PASSWORD}  # the healthcheck's redis-cli reads the password from here
    restart: unless-stopped
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 5s
      retries: 10
      start_period: 5s

  # the Celery broker: a dead worker's unacked job comes back as soon as its connection drops
  rabbitmq:
    image: ${RABBITMQ_IMAGE:-rabbitmq:3.13-management-alpine}
    environment:
      RABBITMQ_DEFAULT_USER: ${RABBITMQ_DEFAULT_USER:-websynth}
      RABBITMQ_DEFAULT_PASS: ${RABBITMQ_DEFAULT_PASS:?set RABBITMQ_DEFAULT_PASS in .env (the command at the top of .env.example generates it)}
      RABBITMQ_SERVER_ADDITIONAL_ERL_ARGS: ${RABBITMQ_SERVER_ADDITIONAL_ERL_ARGS:-}
    restart: unless-stopped
    volumes:
      - rabbitmqdata:/var/lib/rabbitmq
    healthcheck:
      test: ["CMD", "rabbitmq-diagnostics", "-q", "ping"]
      interval: 10s
      timeout: 10s
      retries: 12
      start_period: 30s

  # one-shot: the schema, before anything that reads or writes the database starts
  migrate:
    <<: *app
    command: ["websynth", "db", "upgrade"]
    environment:
      <<: *settings
      WEBSYNTH_DATABASE_URL: *database-url
    restart: "no"
    depends_on:
      postgres:
        condition: service_healthy

  search:
    <<: *app
    command: ["websynth", "serve", "search"]
    environment:
      <<: *settings
      WEBSYNTH_DATABASE_URL: *database-url
      WEBSYNTH_BROKER_URL: *broker-url
      WEBSYNTH_REDIS_URL: *redis-url
      WEBSYNTH_SEARCH__AUTH_TOKEN: ${WEBSYNTH_SEARCH__AUTH_TOKEN:?set WEBSYNTH_SEARCH__AUTH_TOKEN in .env (the command at the top of .env.example generates it)}
    # on the host's loopback unless SEARCH_BIND says otherwise (0.0.0.0: every interface)
    ports:
      - "${SEARCH_BIND:-127.0.0.1}:${SEARCH_HOST_PORT:-8100}:8100"
    depends_on:
      migrate:
        condition: service_completed_successfully
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
      rabbitmq:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8100/healthz', timeout=5)"]
      interval: 10s
      timeout: 10s
      retries: 6
      start_period: 20s

  # scale with `--scale worker=N`: no container_name, no host ports
  worker:
    <<: *app
    # each worker runs this many jobs at once (prefork processes); scale out with --scale worker=N
    command: ["websynth", "worker", "--concurrency", "${WORKER_CONCURRENCY:-1}"]
    environment:
      <<: *settings
      WEBSYNTH_DATABASE_URL: *database-url
      WEBSYNTH_BROKER_URL: *broker-url
      WEBSYNTH_REDIS_URL: *redis-url
      # the worker calls the model services: their tokens, when they have one
      WEBSYNTH_POLICY__AUTH_TOKEN:
      WEBSYNTH_WORLD_MODEL__AUTH_TOKEN:
      WEBSYNTH_REWARD__AUTH_TOKEN:
    stop_signal: SIGTERM
    stop_grace_period: 120s
    depends_on:
      migrate:
        condition: service_completed_successfully
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
      rabbitmq:
        condition: service_healthy
      policy:
        condition: service_healthy
      world-model:
        condition: service_healthy
      reward:
        condition: service_healthy

  # evaluation episodes in headless Chromium, on their own queue (WEBSYNTH_EVAL__QUEUE) so they
  # scale apart from the search workers: `--scale eval-worker=N`; one browser per process
  eval-worker:
    <<: *app
    image: ${EVAL_IMAGE:-websynthesis-eval:latest}
    build:
      context: .
      target: eval
    command: ["websynth", "eval", "worker", "--concurrency", "${EVAL_WORKER_CONCURRENCY:-1}"]
    environment:
      <<: *settings
      WEBSYNTH_DATABASE_URL: *database-url
      WEBSYNTH_BROKER_URL: *broker-url
      # a run may ask the policy service (websynth eval run --policy-url): its token
      WEBSYNTH_POLICY__AUTH_TOKEN:
    stop_signal: SIGTERM
    stop_grace_period: 120s
    depends_on:
      migrate:
        condition: service_completed_successfully
      postgres:
        condition: service_healthy
      rabbitmq:
        condition: service_healthy

  policy:
    <<: *model-service
    command: ["websynth", "serve", "policy"]
    environment:
      <<: *settings
      WEBSYNTH_POLICY__AUTH_TOKEN:
      WEBSYNTH_POLICY__LLM__API_KEY:
      SERVICE_PORT: "8101"
      LLM_READY_URL: ${POLICY_LLM_READY_URL-http://llm:8000/v1/models}
    healthcheck: &model-healthcheck
      test:
        - CMD
        - python
        - -c
        - >-
          import os, urllib.request as u;
          port = os.environ['SERVICE_PORT'];
          u.urlopen('http://localhost:' + port + '/healthz', timeout=5);
          ready = os.environ.get('LLM_READY_URL');
          ready and u.urlopen(ready, timeout=5)
      interval: 15s
      timeout: 10s
      retries: 80
      start_period: 30s

  world-model:
    <<: *model-service
    command: ["websynth", "serve", "world-model"]
    environment:
      <<: *settings
      WEBSYNTH_WORLD_MODEL__AUTH_TOKEN:
      WEBSYNTH_WORLD_MODEL__LLM__API_KEY:
      SERVICE_PORT: "8102"
      LLM_READY_URL: ${WORLD_MODEL_LLM_READY_URL-http://llm:8000/v1/models}
    healthcheck: *model-healthcheck

  reward:
    <<: *model-service
    command: ["websynth", "serve", "reward"]
    environment:
      <<: *settings
      WEBSYNTH_REWARD__AUTH_TOKEN:
      WEBSYNTH_REWARD__LLM__API_KEY:
      SERVICE_PORT: "8103"
      LLM_READY_URL: ${REWARD_LLM_READY_URL-http://llm:8000/v1/models}
    healthcheck: *model-healthcheck

  # --- gpu profile: one vLLM engine, one base model, a LoRA adapter per role -------------------
  vllm:
    image: ${VLLM_IMAGE:-vllm/vllm-openai:v0.33.0}
    profiles: ["gpu"]
    # the image's entrypoint is `vllm serve`: the command starts with the model path
    command: >-
      ${VLLM_MODEL:-/models/Qwen2.5-7B-Instruct}
      --served-model-name ${VLLM_SERVED_MODEL_NAME:-qwen2.5-7b}
      --host 0.0.0.0 --port 8000
      --enable-lora --max-loras 3 --max-lora-rank ${VLLM_MAX_LORA_RANK:-64}
      --lora-modules ${VLLM_LORA_MODULES:-policy=/adapters/policy world_model=/adapters/world_model reward=/adapters/reward}
      --generation-config vllm
      ${VLLM_EXTRA_ARGS:-}
    # only what vLLM needs: it reads VLLM_* variables as its own settings
    environment:
      HF_HUB_OFFLINE: ${HF_HUB_OFFLINE:-1}
    restart: unless-stopped
    ipc: host
    volumes:
      - ${MODELS_DIR:-./models}:/models:ro
      - ${ADAPTERS_DIR:-./adapters}:/adapters:ro
      - vllm-cache:/root/.cache/vllm
    networks:
      default:
        aliases: [llm]
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: ${VLLM_GPU_COUNT:-all}
              capabilities: [gpu]
    healthcheck:
      test: ["CMD", "python3", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/health', timeout=5)"]
      interval: 15s
      timeout: 10s
      retries: 10
      # weights, torch.compile and CUDA graphs take minutes for a 7B model
      start_period: 900s

  # --- cpu profile: the local OpenAI-compatible server over a checkpoint (transformers) --------
  local-llm:
    <<: *app
    image: ${LOCAL_LLM_IMAGE:-websynthesis-local:latest}
    build:
      context: .
      target: local
    profiles: ["cpu"]
    # one checkpoint answers to the model name each role asks for (the same .env lines the gpu
    # profile's adapters are named by), so switching profiles needs no edits
    command: >-
      websynth serve openai --host 0.0.0.0 --port 8000 --device cpu
      --model-path ${LOCAL_LLM_MODEL_PATH:-/models/Qwen2.5-0.5B-Instruct}
      --model ${LOCAL_LLM_MODEL:-qwen2.5-0.5b}
      --alias ${WEBSYNTH_POLICY__LLM__MODEL:-policy}
      --alias ${WEBSYNTH_WORLD_MODEL__LLM__MODEL:-world_model}
      --alias ${WEBSYNTH_REWARD__LLM__MODEL:-reward}
      ${LOCAL_LLM_EXTRA_ARGS:-}
    volumes:
      - ${MODELS_DIR:-./models}:/models:ro
      - ${ADAPTERS_DIR:-./adapters}:/adapters:ro
    networks:
      default:
        aliases: [llm]
    # /health answers 200 only once the model is loaded (/health/live: the process is up)
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://localhost:8000/health', timeout=5)"]
      interval: 15s
      timeout: 10s
      retries: 10
      start_period: 300s

  # --- monitoring profile: Flower (the Celery workers), Prometheus, Grafana ----------------------
  # docker compose --profile monitoring up -d (with any other profile). Flower and Grafana are
  # published on the host's loopback (MONITORING_BIND), each behind its own generated password.
  flower:
    image: ${FLOWER_IMAGE:-mher/flower:2.0}
    profiles: ["monitoring"]
    command: ["celery", "flower", "--port=5555"]
    environment:
      CELERY_BROKER_URL: *broker-url
      FLOWER_BASIC_AUTH: websynth:${FLOWER_PASSWORD:?set FLOWER_PASSWORD in .env (the command at the top of .env.example generates it)}
      FLOWER_PURGE_OFFLINE_WORKERS: "300"
    restart: unless-stopped
    ports:
      - "${MONITORING_BIND:-127.0.0.1}:${FLOWER_HOST_PORT:-5555}:5555"
    depends_on:
      rabbitmq:
        condition: service_healthy
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - >-
          import base64, os, urllib.request as u;
          auth = base64.b64encode(os.environ['FLOWER_BASIC_AUTH'].encode()).decode();
          u.urlopen(u.Request('http://localhost:5555/healthcheck', headers={'Authorization': 'Basic ' + auth}), timeout=5)
      interval: 15s
      timeout: 10s
      retries: 5
      start_period: 20s

  # scrapes every service's /metrics (deploy/prometheus/prometheus.yml); Flower's with its password
  prometheus:
    image: ${PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0}
    profiles: ["monitoring"]
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        printf %s "$$FLOWER_PASSWORD" > /prometheus/flower_password &&
        exec /bin/prometheus --config.file=/etc/prometheus/prometheus.yml --storage.tsdb.path=/prometheus
        --storage.tsdb.retention.time=${PROMETHEUS_RETENTION:-15d}
    environment:
      FLOWER_PASSWORD: ${FLOWER_PASSWORD:?set FLOWER_PASSWORD in .env (the command at the top of .env.example generates it)}
    restart: unless-stopped
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - prometheusdata:/prometheus
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://localhost:9090/-/ready"]
      interval: 15s
      timeout: 10s
      retries: 5
      start_period: 20s

  # the dashboard of deploy/grafana/dashboards, over Prometheus, provisioned at start
  grafana:
    image: ${GRAFANA_IMAGE:-grafana/grafana:11.1.0}
    profiles: ["monitoring"]
    environment:
      GF_SECURITY_ADMIN_USER: admin
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:?set GRAFANA_ADMIN_PASSWORD in .env (the command at the top of .env.example generates it)}
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_AUTH_ANONYMOUS_ENABLED: "false"
    restart: unless-stopped
    ports:
      - "${MONITORING_BIND:-127.0.0.1}:${GRAFANA_HOST_PORT:-3000}:3000"
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafanadata:/var/lib/grafana
    depends_on:
      prometheus:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://localhost:3000/api/health"]
      interval: 15s
      timeout: 10s
      retries: 5
      start_period: 20s

volumes:
  pgdata:
  redisdata:
  rabbitmqdata:
  vllm-cache:
  websynth-out:
  prometheusdata:
  grafanadata:
