"""The search's progress as Prometheus metrics, read from the job table when ``/metrics`` is scraped.

The workers do the iterations, in many processes on many machines; every committed iteration is
already counted in the ``jobs`` row it belongs to (``save_iteration``). So the search API exports
those sums as counters, the exporter pattern (like postgres_exporter) rather than per-process
counters that would need a push gateway or Prometheus' multiprocess mode, and lose their counts
when a worker restarts. ``rate(websynth_search_iterations_total[5m])`` is iterations per second
over the whole cluster. Rows are never deleted, so the sums only grow, as counters must.

A scrape runs two queries: jobs by status (the status index) and one pass of sums over ``jobs``.
A database that cannot be reached does not fail the scrape: ``websynth_database_up`` is 0 and the
job metrics are left out, so the request metrics of the same endpoint still arrive.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy import func, select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from services.search.jobs import Job, JobStatus

log = logging.getLogger(__name__)

_SUMS = (
    Job.iterations,
    Job.node_count,
    Job.cache_hits,
    Job.cache_misses,
    Job.prompt_tokens,
    Job.completion_tokens,
    Job.model_calls,
    Job.model_failures,
    Job.trajectory_count,
)


class JobMetrics(Collector):
    """Register with ``registry.register(JobMetrics(sessions))``; read at every collection."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def describe(self) -> list[Metric]:
        return []  # metrics read at scrape time: no query when the collector is registered

    def collect(self) -> Iterator[Metric]:
        up = GaugeMetricFamily("websynth_database_up", "Whether the search API could read the job table")
        try:
            with self.sessions() as session:
                by_status = dict(session.execute(select(Job.status, func.count()).group_by(Job.status)).all())
                sums = session.execute(select(*(func.coalesce(func.sum(c), 0) for c in _SUMS))).one()
        except SQLAlchemyError as exc:
            log.warning("metrics: the job table could not be read (%s)", type(exc).__name__)
            up.add_metric([], 0)
            yield up
            return
        up.add_metric([], 1)
        yield up
        jobs = GaugeMetricFamily("websynth_jobs", "Jobs by status", labels=["status"])
        for status in JobStatus:
            jobs.add_metric([status.value], by_status.get(status.value, 0))
        yield jobs
        (iterations, nodes, hits, misses, prompt, completion, calls, failures, trajectories) = map(int, sums)
        yield _counter("websynth_search_iterations", "Search iterations committed, all jobs", iterations)
        yield _counter("websynth_search_nodes", "Search tree nodes stored, all jobs", nodes)
        yield _counter(
            "websynth_page_cache_lookups",
            "World-model predictions looked up in the URL page cache",
            ("result", {"hit": hits, "miss": misses}),
        )
        yield _counter(
            "websynth_search_tokens",
            "Model tokens the jobs used",
            ("kind", {"prompt": prompt, "completion": completion}),
        )
        yield _counter(
            "websynth_search_model_calls",
            "Model calls the jobs made",
            ("outcome", {"ok": calls - failures, "failed": failures}),
        )
        yield _counter("websynth_trajectories", "Trajectories extracted, all jobs", trajectories)


def _counter(name: str, doc: str, value: int | tuple[str, dict[str, int]]) -> CounterMetricFamily:
    if isinstance(value, int):
        return CounterMetricFamily(name, doc, value=value)
    label, values = value
    family = CounterMetricFamily(name, doc, labels=[label])
    for key, count in values.items():
        family.add_metric([key], count)
    return family
