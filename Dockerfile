# The WebSynthesis image: every service, the worker and the CLI (`websynth ...`).
#
#   docker build -t websynthesis .                  core: services, worker, API, scripted demo
#   docker build -t websynthesis-local --target local .   + torch (CPU) and transformers, for
#                                                   `websynth serve openai` over a local checkpoint
#   docker build -t websynthesis-eval --target eval .     + Chromium, Playwright, MiniWoB++ and the
#                                                   plots, for `websynth eval worker`
#
# The source stays in /app and is installed in editable mode: the migrations (migrations/,
# alembic.ini) are found beside the code, which a plain site-packages install would leave behind.

FROM python:3.11-slim AS app
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HF_HUB_OFFLINE=1
WORKDIR /app
COPY pyproject.toml README.md alembic.ini ./
COPY common ./common
COPY services ./services
COPY cli ./cli
COPY example_site ./example_site
COPY migrations ./migrations
COPY browser_env ./browser_env
COPY collection ./collection
COPY evaluation ./evaluation
RUN pip install -e . \
    && useradd --create-home --uid 10001 websynth \
    && mkdir -p /data/out \
    && chown -R websynth /data
USER websynth
WORKDIR /data
CMD ["websynth", "--help"]

# The image of the cpu profile's local OpenAI-compatible server: the same project plus the
# `local` extra. torch comes from PyTorch's CPU index first; PyPI's default build is the CUDA one.
FROM app AS local
ARG TORCH_VERSION=2.13.0
USER root
RUN pip install "torch==${TORCH_VERSION}" --index-url https://download.pytorch.org/whl/cpu \
    && pip install -e "/app[local]"
USER websynth

# The evaluation worker's image: the local image plus the browser and eval extras and Debian's
# Chromium, which Playwright drives by path (`playwright install` would need the internet).
FROM local AS eval
USER root
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends chromium \
    && rm -rf /var/lib/apt/lists/* \
    && pip install -e "/app[local,browser,eval]"
ENV WEBSYNTH_CHROMIUM=/usr/bin/chromium
USER websynth
