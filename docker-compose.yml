# The WebSynthesis stack. Copy .env.example to .env first: every setting below comes from it.
#
#   docker compose --profile gpu up -d --scale worker=8   vLLM on the GPU serves the three roles
#   docker compose --profile cpu up -d                    a local OpenAI-compatible server on CPU
#   docker compose up -d                                  no model server: point the roles at a
#                                                         hosted endpoint (or the scripted backend)
#
# The roles reach whichever model server runs as http://llm:8000/v1 (both carry the alias
# `llm`). A model service only turns healthy once its model answers (LLM_READY_URL), and the
# worker waits for all three, so no job starts while vLLM is still loading weights.

x-app: &app
  image: ${APP_IMAGE:-websynthesis:latest}
  build:
    context: .
    target: app
  env_file: .env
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
    env_file: .env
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
    command: ["redis-server", "--appendonly", "yes", "--maxmemory-policy", "volatile-lru"]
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
    env_file: .env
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
    restart: "no"
    depends_on:
      postgres:
        condition: service_healthy

  search:
    <<: *app
    command: ["websynth", "serve", "search"]
    ports:
      - "${SEARCH_HOST_PORT:-8100}:8100"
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

  policy:
    <<: *model-service
    command: ["websynth", "serve", "policy"]
    environment:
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
      SERVICE_PORT: "8102"
      LLM_READY_URL: ${WORLD_MODEL_LLM_READY_URL-http://llm:8000/v1/models}
    healthcheck: *model-healthcheck

  reward:
    <<: *model-service
    command: ["websynth", "serve", "reward"]
    environment:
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

volumes:
  pgdata:
  redisdata:
  rabbitmqdata:
  vllm-cache:
  websynth-out:
