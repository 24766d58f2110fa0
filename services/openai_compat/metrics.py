"""The local OpenAI-compatible server's Prometheus series, in a registry of its own.

Besides what every service counts (requests by status, latency), a serving engine is judged by
its queue and by the work it does for nobody: requests cancelled because their client went away,
and the tokens the model still decoded after the cancel (at most one step per row). Those last
numbers come from the backend's own ``stats`` when it keeps them (the transformers backend does).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from prometheus_client import Counter, Gauge, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily
from prometheus_client.registry import Collector

from services.http import HttpMetrics, service_registry
from services.openai_compat.admission import Admission

_SECONDS = (0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600)


class _BackendStats(Collector):
    """Reads the backend's decode counters at scrape time (the backend may still be loading)."""

    def __init__(self, backend: Callable[[], Any]) -> None:
        self.backend = backend

    def collect(self) -> Iterator[CounterMetricFamily]:
        stats = getattr(self.backend(), "stats", None)
        if stats is None:
            return
        yield CounterMetricFamily(
            "websynth_llm_decoded_tokens",
            "Tokens the model decoded, all rows, cancelled generations included",
            value=stats.tokens,
        )
        yield CounterMetricFamily(
            "websynth_llm_tokens_after_cancel",
            "Tokens decoded between a cancel and the generation's stop (at most one step per row)",
            value=stats.tokens_after_cancel,
        )


class ServerMetrics:
    def __init__(self, admission: Admission, backend: Callable[[], Any]) -> None:
        self.registry = service_registry()
        self.http = HttpMetrics(self.registry)  # queueing included in the duration
        self.queue_wait = Histogram(
            "websynth_llm_queue_wait_seconds",
            "Time a chat completion waited for a generating slot",
            buckets=_SECONDS,
            registry=self.registry,
        )
        self.prompt_tokens = Counter(
            "websynth_llm_prompt_tokens", "Prompt tokens of answered requests", registry=self.registry
        )
        self.completion_tokens = Counter(
            "websynth_llm_completion_tokens", "Completion tokens of answered requests", registry=self.registry
        )
        self.cancelled = Counter(
            "websynth_llm_cancelled",
            "Chat completions cancelled before they were answered, by why and where they were",
            ["reason", "stage"],  # reason: client_disconnected; stage: queued or generating
            registry=self.registry,
        )
        self.rejected = Counter(
            "websynth_llm_rejected",
            "Chat completions refused with a 503 before any work, by why",
            ["reason"],  # queue_full or loading
            registry=self.registry,
        )
        queue_depth = Gauge(
            "websynth_llm_queue_depth", "Chat completions waiting for a slot", registry=self.registry
        )
        queue_depth.set_function(lambda: admission.waiting)
        running = Gauge(
            "websynth_llm_requests_running", "Chat completions generating now", registry=self.registry
        )
        running.set_function(lambda: admission.running)
        self.registry.register(_BackendStats(backend))

    def observe_request(self, method: str, handler: str, status: int, seconds: float) -> None:
        """What ``services.http.MetricsMiddleware`` calls for every answer."""
        self.http.observe(method, handler, status, seconds)

    def render(self) -> bytes:
        return generate_latest(self.registry)
