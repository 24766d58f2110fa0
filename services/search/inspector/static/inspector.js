// The tree inspector: one job's search tree drawn with d3 (tidy tree layout, zoom and pan), the
// node panel, the highlighted trajectories and, while the job runs, polling for progress.
// Served by the search API it reads /v1/jobs/{id}/inspector and /v1/jobs/{id}/nodes/{n}; as a
// standalone file (websynth demo, websynth show --html) the same data is inlined in #ws-data.
"use strict";

const POLL_MS = 1000;
const LABEL_LIMIT = 400; // above this many nodes the actions are shown on hover only
const GLYPHS = { goal: "★", stop: "■", max_depth: "⊥", failed: "✕", unexpandable: "⊘" };
const CACHE_TEXT = {
  hit: "from the URL cache (an earlier branch predicted this URL first)",
  miss: "predicted by the world model and stored in the URL cache",
};

const body = document.body;
const standalone = body.dataset.mode === "standalone";
const inline = standalone ? JSON.parse(document.getElementById("ws-data").textContent) : null;
const jobId = standalone ? inline.view.job.id : body.dataset.jobId;

const state = {
  view: null,
  byId: new Map(),
  selected: null,
  highlight: "best",
  transform: null,
  drawn: false,
  lastProgress: "",
  detailCache: new Map(),
};

const source = {
  async view() {
    return standalone ? inline.view : wsApi.get(`v1/jobs/${encodeURIComponent(jobId)}/inspector`);
  },
  async job() {
    return standalone ? inline.view.job : wsApi.get(`v1/jobs/${encodeURIComponent(jobId)}`);
  },
  async node(id) {
    if (standalone) return inline.details[String(id)];
    return wsApi.get(`v1/jobs/${encodeURIComponent(jobId)}/nodes/${id}`);
  },
};

// --- header and progress ------------------------------------------------------------------------

function terminalKind(n) {
  if (n.terminal_reason) return n.terminal_reason;
  if (n.unexpandable_reason) return "unexpandable";
  return null;
}

function renderHeader(job) {
  document.title = `${job.objective.slice(0, 60)} · job ${job.id.slice(0, 8)} · WebSynthesis`;
  document.getElementById("objective").textContent = job.objective;
  const status = document.getElementById("status");
  status.textContent = job.cancel_requested && !WS_FINISHED.has(job.status) ? `${job.status} (cancelling)` : job.status;
  status.className = `badge status-${job.status}`;
  document.getElementById("job-id").textContent = job.id;
  const stop = [];
  if (job.stop_reason) stop.push(`stopped: ${job.stop_reason}`);
  if (job.start_url) stop.push(job.start_url);
  document.getElementById("stop").textContent = stop.join(" · ");
  const error = document.getElementById("job-error");
  error.textContent = job.error || "";
  error.hidden = !job.error;
}

// Every poll, not only when the tree changed: a slow model call is exactly when nothing else moves.
function renderPhase(job) {
  const phase = document.getElementById("phase");
  phase.textContent = job.status === "running" ? wsPhaseText(job.progress.phase) : "";
  phase.hidden = !phase.textContent;
}

function renderStats(job) {
  const p = job.progress;
  const budget = job.settings && job.settings.iterations;
  const set = (id, text) => (document.getElementById(id).textContent = text);
  set("s-iterations", budget ? `${wsNumber(p.iterations)} / ${wsNumber(budget)}` : wsNumber(p.iterations));
  set("s-nodes", wsNumber(p.nodes));
  set("s-best", p.best_value.toFixed(2));
  const lookups = p.cache_hits + p.cache_misses;
  set("s-cache", lookups ? `${wsNumber(p.cache_hits)} / ${wsNumber(lookups)}` : "0");
  set("s-tokens", wsNumber(job.cost.total_tokens));
  const calls = wsNumber(job.cost.model_calls);
  set("s-calls", job.cost.model_failures ? `${calls} (${wsNumber(job.cost.model_failures)} failed)` : calls);
  const bar = document.getElementById("s-bar");
  bar.style.width = budget ? `${Math.min(100, (100 * p.iterations) / budget)}%` : "0";
  const live = document.getElementById("live");
  live.hidden = WS_FINISHED.has(job.status) || standalone;
}

function renderTimeline(points) {
  const svg = d3.select("#timeline");
  const width = 220;
  const height = 52;
  const m = { l: 24, r: 8, t: 6, b: 14 };
  svg.attr("viewBox", `0 0 ${width} ${height}`).selectAll("*").remove();
  const tMax = Math.max(1e-3, d3.max(points, (d) => d.t_s) || 0);
  const x = d3.scaleLinear([0, tMax], [m.l, width - m.r]);
  const y = d3.scaleLinear([0, 1], [height - m.b, m.t]);
  svg.append("g").attr("class", "axis").attr("transform", `translate(${m.l},0)`).call(d3.axisLeft(y).ticks(2).tickSize(2));
  svg.append("text").attr("class", "axis-label").attr("x", width - m.r).attr("y", height - 2).attr("text-anchor", "end")
    .text(`${tMax < 10 ? tMax.toFixed(1) : Math.round(tMax)} s`);
  svg.append("text").attr("class", "axis-label").attr("x", m.l).attr("y", height - 2).text("0");
  if (!points.length) return;
  const line = d3.line().x((d) => x(d.t_s)).y((d) => y(d.best_value)).curve(d3.curveStepAfter);
  svg.append("path").attr("class", "timeline-line").attr("d", line(points));
  svg.append("g").selectAll("circle").data(points.filter((d, i) => i < points.length - 1 || d.best_value > 0))
    .join("circle").attr("class", "timeline-dot").attr("r", 2).attr("cx", (d) => x(d.t_s)).attr("cy", (d) => y(d.best_value))
    .append("title").text((d) => `${d.best_value.toFixed(2)} at ${d.t_s.toFixed(1)} s (${d.nodes} nodes)`);
}

// --- highlight choices --------------------------------------------------------------------------

function highlightOptions(view) {
  const best = view.best;
  const options = [{ key: "none", label: "no highlight", path: [] }];
  const bestLabel = best.source === "valuable"
    ? `best trajectory (valuable #${best.ordinal}, value ${best.value.toFixed(2)})`
    : `best line of the tree${best.value === null ? "" : ` (value ${best.value.toFixed(2)})`}`;
  options.push({ key: "best", label: bestLabel, path: best.node_path });
  for (const t of view.trajectories) {
    options.push({ key: `t${t.ordinal}`, label: `${t.kind} #${t.ordinal} · value ${t.value.toFixed(2)} · ${t.node_path.length} nodes`, path: t.node_path });
  }
  return options;
}

function renderHighlightSelect(view) {
  const select = document.getElementById("highlight");
  const options = highlightOptions(view);
  if (!options.some((o) => o.key === state.highlight)) state.highlight = "best";
  select.replaceChildren(...options.map((o) => wsElement("option", { value: o.key, text: o.label, selected: o.key === state.highlight })));
  select.onchange = () => {
    state.highlight = select.value;
    applyHighlight();
  };
  const counts = d3.rollup(view.trajectories, (v) => v.length, (t) => t.kind);
  document.getElementById("traj-count").textContent =
    `${counts.get("valuable") || 0} valuable, ${counts.get("rollback") || 0} rollback trajectories`;
}

function applyHighlight() {
  const option = highlightOptions(state.view).find((o) => o.key === state.highlight);
  const path = option ? option.path : [];
  const nodes = new Set(path);
  const edges = new Set();
  for (let i = 1; i < path.length; i++) {
    const a = path[i - 1];
    const b = path[i];
    edges.add(`${a}-${b}`);
    edges.add(`${b}-${a}`); // a rollback walks back up S -> P
  }
  const svg = d3.select("#tree");
  svg.classed("highlighting", nodes.size > 0);
  svg.selectAll("g.node").classed("hl", (d) => nodes.has(d.data.id));
  svg.selectAll("path.link").classed("hl", (d) => edges.has(`${d.source.data.id}-${d.target.data.id}`));
  svg.selectAll("g.node.hl").raise();
}

// --- the tree -----------------------------------------------------------------------------------

// A left-to-right tidy tree. Rows are a fixed distance apart; the distance between depths is
// chosen so that the tree, fitted to the height of the view, also fills its width.
function layout(nodes) {
  const root = d3.stratify().id((d) => d.id).parentId((d) => d.parent_id)(nodes);
  const big = nodes.length > LABEL_LIMIT;
  const dx = big ? 9 : 26;
  d3.tree().nodeSize([dx, 1]).separation((a, b) => (a.parent === b.parent ? 1 : 1.4))(root);
  const [x0, x1] = d3.extent(root.descendants(), (d) => d.x);
  const { width, height } = document.getElementById("tree").getBoundingClientRect();
  const k = Math.min(1.4, (height - 48) / Math.max(x1 - x0 + dx, 1));
  const font = Math.min(11 / k, dx * 0.8); // as the zoom handler sets it
  const labels = (big ? 2 : 36) * 0.6 * font + 20; // room for the deepest labels, in layout units
  const dy = Math.max(big ? 60 : 180, Math.min(600, ((width - 48) / k - labels) / Math.max(root.height, 1)));
  for (const d of root.descendants()) d.y = d.depth * dy;
  return { root, big, dx, font };
}

function radius(visits, maxVisits) {
  return 3.5 + 11 * Math.sqrt(Math.max(visits, 0) / Math.max(maxVisits, 1));
}

function drawTree(view) {
  const svg = d3.select("#tree");
  const { root, big, dx, font } = layout(view.nodes);
  state.rowSpacing = dx;
  const maxVisits = d3.max(view.nodes, (n) => n.visits) || 1;
  const color = d3.scaleSequential(d3.interpolateViridis).domain([0, 1]);
  let viewport = svg.select("g.viewport");
  if (viewport.empty()) {
    viewport = svg.append("g").attr("class", "viewport");
    viewport.append("g").attr("class", "links");
    viewport.append("g").attr("class", "nodes");
    const zoom = d3.zoom().scaleExtent([0.02, 4]).on("zoom", (event) => {
      state.transform = event.transform;
      viewport.attr("transform", event.transform);
      // zoomed out, labels grow in layout units (up to the row spacing) so they stay readable
      const font = Math.min(11 / event.transform.k, state.rowSpacing * 0.8);
      viewport.select("g.nodes").style("font-size", `${Math.max(font, 1)}px`);
    });
    svg.call(zoom).on("dblclick.zoom", null);
    state.zoom = zoom;
    svg.on("click", (event) => {
      if (event.target === svg.node()) select(null);
    });
  }
  const link = d3.linkHorizontal().x((d) => d.y).y((d) => d.x);
  viewport.select("g.links").selectAll("path.link")
    .data(root.links(), (d) => `${d.source.data.id}-${d.target.data.id}`)
    .join("path")
    .attr("class", (d) => `link${d.target.data.terminal_reason === "failed" ? " failed" : ""}`)
    .attr("d", link);

  const nodes = viewport.select("g.nodes").selectAll("g.node")
    .data(root.descendants(), (d) => d.data.id)
    .join((enter) => {
      const g = enter.append("g").attr("data-id", (d) => d.data.id);
      g.append("circle");
      g.append("text").attr("class", "label").attr("dy", "0.32em");
      g.append("title");
      g.on("click", (event, d) => {
        event.stopPropagation();
        select(d.data.id);
      });
      return g;
    });
  nodes
    .attr("class", (d) => {
      const kind = terminalKind(d.data);
      return `node${kind ? ` t-${kind}` : ""}${d.data.id === state.selected ? " selected" : ""}`;
    })
    .attr("transform", (d) => `translate(${d.y},${d.x})`);
  nodes.select("circle")
    .attr("r", (d) => radius(d.data.visits, maxVisits))
    .attr("fill", (d) => (d.data.terminal_reason === "failed" ? "#d9d9d9" : color(d.data.value)));
  nodes.select("text.label")
    .attr("x", (d) => radius(d.data.visits, maxVisits) + 4)
    .text((d) => {
      const glyph = GLYPHS[terminalKind(d.data)] || "";
      if (big) return glyph;
      const action = d.data.action || "start page";
      return `${glyph ? `${glyph} ` : ""}${action.length > 34 ? `${action.slice(0, 33)}…` : action}`;
    });
  nodes.select("title").text((d) => {
    const n = d.data;
    const lines = [`node ${n.id}: ${n.action || "start page"}`, `value ${n.value.toFixed(3)} · visits ${n.visits}`];
    if (n.score !== null) lines.push(`reward score ${n.score}`);
    const kind = terminalKind(n);
    if (kind) lines.push(kind === "unexpandable" ? `unexpandable: ${n.unexpandable_reason}` : `terminal: ${kind}`);
    return lines.join("\n");
  });
  state.byId = new Map(view.nodes.map((n) => [n.id, n]));
  if (!state.drawn) {
    viewport.select("g.nodes").style("font-size", `${font}px`); // so the fit measures the labels
    fit();
  }
  applyHighlight();
}

function fit() {
  const svg = d3.select("#tree");
  const box = svg.select("g.viewport").node().getBBox();
  const { width, height } = svg.node().getBoundingClientRect();
  const pad = 24;
  const k = Math.min(1.4, (width - 2 * pad) / Math.max(box.width, 1), (height - 2 * pad) / Math.max(box.height, 1));
  const tx = pad - box.x * k + Math.max(0, (width - 2 * pad - box.width * k) / 2);
  const ty = pad - box.y * k + Math.max(0, (height - 2 * pad - box.height * k) / 2);
  svg.call(state.zoom.transform, d3.zoomIdentity.translate(tx, ty).scale(k));
}

// --- the node panel -----------------------------------------------------------------------------

function field(name, label, ...content) {
  return wsElement("div", { class: "field", "data-field": name }, wsElement("h3", { text: label }), ...content);
}

function pageLines(detail) {
  const added = new Set(detail.diff ? detail.diff.added : []);
  const changed = new Map(detail.diff ? detail.diff.changed.map((c) => [c.id, c.before]) : []);
  const lines = detail.observation.split("\n");
  return lines.map((line) => {
    const match = /^\t*\[([^\]]+)\]/.exec(line);
    const id = match ? match[1] : null;
    const cls = id && added.has(id) ? "line added" : id && changed.has(id) ? "line changed" : "line";
    const el = wsElement("div", { class: cls, text: line.replace(/\t/g, "  ") });
    if (id && changed.has(id)) el.title = `was: ${changed.get(id).trim()}`;
    return el;
  });
}

function diffSummary(detail) {
  if (!detail.diff) {
    return detail.parent_id === null ? "the real start page of the task" : "no page (the prediction failed)";
  }
  const d = detail.diff;
  const parts = [`+${d.added.length} added`, `~${d.changed.length} changed`, `−${d.removed.length} removed`];
  if (d.tabs_changed) parts.push("tabs changed");
  return `against node ${d.parent_id}'s page: ${parts.join(", ")}`;
}

function callsTable(calls) {
  if (!calls.length) return wsElement("p", { class: "muted", text: "no model calls recorded for this node" });
  const head = wsElement("tr", {}, ["role", "for", "outcome", "prompt", "completion", "latency"].map((h) => wsElement("th", { text: h })));
  const rows = calls.map((c) =>
    wsElement("tr", { class: c.outcome === "ok" ? "" : "bad", title: c.error || "" },
      wsElement("td", { text: c.role.replace("_", " ") }),
      wsElement("td", { text: c.purpose === "made" ? "this node" : "its children" }),
      wsElement("td", { text: c.outcome }),
      wsElement("td", { class: "num", text: wsNumber(c.prompt_tokens) }),
      wsElement("td", { class: "num", text: wsNumber(c.completion_tokens) }),
      wsElement("td", { class: "num", text: `${c.latency_s.toFixed(2)} s` })));
  const total = calls.reduce((s, c) => s + c.prompt_tokens + c.completion_tokens, 0);
  return wsElement("div", {},
    wsElement("table", { class: "calls" }, wsElement("thead", {}, head), wsElement("tbody", {}, rows)),
    wsElement("p", { class: "muted", text: `${wsNumber(total)} tokens in ${calls.length} calls` }));
}

function renderPanel(detail) {
  const panel = document.getElementById("panel");
  const kind = terminalKind(detail);
  const title = wsElement("div", { class: "panel-title" },
    wsElement("h2", { text: `node ${detail.id}` }),
    wsElement("span", { class: "muted", text: `depth ${detail.depth} · value ${detail.value.toFixed(3)} · visits ${detail.visits}` }),
    kind ? wsElement("span", { class: `badge t-${kind}`, text: `${GLYPHS[kind]} ${kind.replace("_", " ")}` }) : null);
  const parts = [title];
  parts.push(field("action", "action", wsElement("code", { class: "action", text: detail.action || "(the start page: no action)" })));
  if (detail.reasoning) parts.push(field("reasoning", "policy's reasoning", wsElement("p", { class: "prose", text: detail.reasoning })));
  if (detail.score !== null || detail.reason) {
    parts.push(field("reason", "reward",
      detail.score !== null ? wsElement("p", {}, wsElement("b", { text: `score ${detail.score} / 5` }), ` → value ${detail.reward_value.toFixed(2)}`) : null,
      wsElement("p", { class: `prose${kind === "failed" ? " bad" : ""}`, text: detail.reason })));
  }
  if (detail.unexpandable_reason) parts.push(field("unexpandable", "not expanded", wsElement("p", { class: "prose bad", text: detail.unexpandable_reason })));
  parts.push(field("url", "URL", wsElement("code", { class: "url", text: detail.url || "(none)" }),
    wsElement("p", { class: "muted", "data-field": "page-cache", text: detail.parent_id === null ? "the real start page" : CACHE_TEXT[detail.page_cache] || "not through the URL cache (same URL, a stop, or no URL)" })));
  parts.push(field("calls", "model calls", callsTable(detail.calls)));
  const onlyChanges = wsElement("input", { type: "checkbox" });
  const lines = wsElement("div", { class: "page-lines" }, pageLines(detail));
  onlyChanges.addEventListener("change", () => lines.classList.toggle("only-changes", onlyChanges.checked));
  const removed = detail.diff && detail.diff.removed.length
    ? wsElement("details", { class: "removed" }, wsElement("summary", { text: `${detail.diff.removed.length} elements of the parent's page are gone` }),
      detail.diff.removed.map((line) => wsElement("div", { class: "line removed", text: line })))
    : null;
  parts.push(field("page", "page (accessibility tree)",
    wsElement("p", { class: "muted", "data-field": "diff", text: diffSummary(detail) }),
    detail.diff ? wsElement("label", { class: "toggle" }, onlyChanges, " only changed lines") : null,
    removed, lines));
  panel.replaceChildren(...parts);
  panel.scrollTop = 0;
}

async function select(id) {
  state.selected = id;
  d3.select("#tree").selectAll("g.node").classed("selected", (d) => d.data.id === id);
  if (id === null) {
    document.getElementById("panel").replaceChildren(wsElement("p", { class: "hint", text: "Click a node to see its action, reasoning, reward, page and model calls." }));
    return;
  }
  const summary = state.byId.get(id);
  const key = `${id}:${summary ? `${summary.visits}:${summary.value}:${summary.expanded}` : ""}`;
  let detail = state.detailCache.get(key);
  if (!detail) {
    try {
      detail = await source.node(id);
    } catch (error) {
      wsShowError(`node ${id}: ${error.message}`);
      return;
    }
    state.detailCache.set(key, detail);
  }
  if (state.selected === id) renderPanel(detail);
}

// --- loading and live updates -------------------------------------------------------------------

function show(view) {
  state.view = view;
  renderHeader(view.job);
  renderStats(view.job);
  renderPhase(view.job);
  renderTimeline(view.timeline);
  renderHighlightSelect(view);
  drawTree(view);
  if (!state.drawn) {
    state.drawn = true;
    // after the frame that paints the tree: the time a person waits to see it
    requestAnimationFrame(() => requestAnimationFrame(() => (window.inspector.firstDrawMs = performance.now())));
  }
  window.inspector.drawn = view.nodes.length;
  window.inspector.iterations = view.job.progress.iterations;
  body.dataset.drawnNodes = String(view.nodes.length);
  body.dataset.iterations = String(view.job.progress.iterations);
  body.dataset.status = view.job.status;
  document.getElementById("updated").textContent = standalone
    ? `snapshot of ${new Date(view.job.updated_at).toLocaleString()}`
    : `updated ${new Date().toLocaleTimeString()}`;
  if (state.selected !== null && state.byId.has(state.selected)) select(state.selected);
}

function progressKey(job) {
  return [job.status, job.iterations, job.nodes, job.progress.trajectories, job.cost.model_calls].join(":");
}

// Polling, not server-sent events: an EventSource cannot send the Authorization header, and the
// progress lives in the database a worker writes, so a stream would poll it on the server anyway.
async function poll() {
  for (;;) {
    await new Promise((resolve) => setTimeout(resolve, POLL_MS));
    try {
      const job = await source.job();
      renderPhase(job);
      const key = progressKey(job);
      if (key !== state.lastProgress) {
        state.lastProgress = key;
        show(await source.view());
      }
      if (WS_FINISHED.has(job.status)) return;
    } catch (error) {
      wsShowError(`could not refresh the job: ${error.message}`);
    }
  }
}

async function start() {
  window.inspector = { firstDrawMs: null, drawn: 0, iterations: 0 };
  document.getElementById("fit").addEventListener("click", fit);
  try {
    const view = await source.view();
    state.lastProgress = progressKey(view.job);
    show(view);
    if (!standalone && !WS_FINISHED.has(view.job.status)) poll();
  } catch (error) {
    wsShowError(error.status === 404 ? `no job ${jobId}` : `could not load the job: ${error.message}`);
  }
}

start();
