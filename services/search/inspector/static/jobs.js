// The job list: status, progress and a link to each job's inspector page; refreshed every two
// seconds while a job on the page is queued or running, every ten otherwise (new submissions).
"use strict";

const LIST_POLL_MS = 2000;
const IDLE_POLL_MS = 10000;
const PAGE_SIZE = 50;
const budgets = new Map(); // job id -> its iteration budget (from the job's detail)

function listQuery() {
  const params = new URLSearchParams(location.search);
  const query = new URLSearchParams({ limit: String(PAGE_SIZE), offset: params.get("offset") || "0" });
  if (params.get("status")) query.set("status", params.get("status"));
  return query;
}

function progressCell(job) {
  const budget = budgets.get(job.id);
  const bar = wsElement("div", { class: "bar" }, wsElement("div", { class: "bar-fill" }));
  if (budget) bar.firstChild.style.width = `${Math.min(100, (100 * job.iterations) / budget)}%`;
  if (WS_FINISHED.has(job.status)) bar.firstChild.style.width = "100%";
  const done = wsNumber(job.iterations);
  const text = budget ? `${done} / ${wsNumber(budget)} iterations` : `${done} iterations`;
  return wsElement("td", { class: "progress" }, bar, wsElement("span", { class: "muted", text }));
}

function row(job) {
  const link = wsElement("a", { href: `jobs/${encodeURIComponent(job.id)}`, text: job.id.slice(0, 8), title: job.id });
  const objective = job.objective.length > 90 ? `${job.objective.slice(0, 89)}…` : job.objective;
  return wsElement("tr", { "data-job-id": job.id },
    wsElement("td", {}, link),
    wsElement("td", {}, wsElement("span", { class: `badge status-${job.status}`, text: job.status })),
    wsElement("td", { class: "objective", title: job.objective, text: objective }),
    progressCell(job),
    wsElement("td", { class: "num", text: wsNumber(job.nodes) }),
    wsElement("td", { class: "num", text: job.best_value.toFixed(2) }),
    wsElement("td", { class: "muted", text: job.stop_reason || job.error || "" }),
    wsElement("td", { class: "muted", text: new Date(job.created_at).toLocaleString() }));
}

async function refresh() {
  const page = await wsApi.get(`v1/jobs?${listQuery()}`);
  const open = page.items.filter((j) => !WS_FINISHED.has(j.status) && !budgets.has(j.id));
  for (const job of open) {
    const detail = await wsApi.get(`v1/jobs/${encodeURIComponent(job.id)}`);
    budgets.set(job.id, detail.settings.iterations);
  }
  document.getElementById("job-rows").replaceChildren(...page.items.map(row));
  document.getElementById("empty").hidden = page.items.length > 0;
  const offset = page.offset;
  document.getElementById("count").textContent = page.total
    ? `jobs ${offset + 1}–${offset + page.items.length} of ${page.total}`
    : "";
  const pager = document.getElementById("pager");
  pager.replaceChildren();
  if (offset > 0) pager.append(wsElement("a", { href: `?offset=${Math.max(0, offset - PAGE_SIZE)}`, text: "← newer" }));
  if (page.next_offset !== null) pager.append(wsElement("a", { href: `?offset=${page.next_offset}`, text: "older →" }));
  document.body.dataset.jobs = String(page.items.length);
  return page.items.some((j) => !WS_FINISHED.has(j.status));
}

async function loop() {
  for (;;) {
    let running = false;
    try {
      running = await refresh();
    } catch (error) {
      wsShowError(`could not list the jobs: ${error.message}`);
    }
    await new Promise((resolve) => setTimeout(resolve, running ? LIST_POLL_MS : IDLE_POLL_MS));
  }
}

loop();
