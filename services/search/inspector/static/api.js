// The search API from the browser: every request carries the bearer token in its Authorization
// header. The token is typed once into the page's form and kept in this tab's sessionStorage, so
// it never appears in a URL (which would land in access logs and the browser history).
"use strict";

const WS_TOKEN_KEY = "websynth.search.token";

const wsApi = (() => {
  const root = document.body.dataset.apiRoot || "/";
  let waiting = null; // one pending token prompt shared by every request refused meanwhile

  function token() {
    return sessionStorage.getItem(WS_TOKEN_KEY) || "";
  }

  function askForToken(message) {
    if (waiting) return waiting;
    const form = document.getElementById("auth");
    const input = form.querySelector("input");
    form.querySelector(".auth-message").textContent = message;
    form.hidden = false;
    input.focus();
    waiting = new Promise((resolve) => {
      form.onsubmit = (event) => {
        event.preventDefault();
        sessionStorage.setItem(WS_TOKEN_KEY, input.value.trim());
        input.value = "";
        form.hidden = true;
        waiting = null;
        resolve();
      };
    });
    return waiting;
  }

  class ApiError extends Error {
    constructor(status, detail) {
      super(detail);
      this.status = status;
    }
  }

  // GET root + path as JSON; a 401 asks for the token and tries again with it.
  async function get(path) {
    for (;;) {
      const headers = { Accept: "application/json" };
      if (token()) headers.Authorization = `Bearer ${token()}`;
      const response = await fetch(root + path, { headers, cache: "no-store" });
      if (response.status === 401) {
        const body = await response.json().catch(() => ({}));
        const why = token() ? "The API refused this token" : "This search API needs its bearer token";
        await askForToken(`${why} (${body.detail || "401"}). It is WEBSYNTH_SEARCH__AUTH_TOKEN of the server.`);
        continue;
      }
      if (!response.ok) {
        const body = await response.json().catch(() => ({}));
        throw new ApiError(response.status, body.detail || `${response.status} ${response.statusText}`);
      }
      return response.json();
    }
  }

  return { get, ApiError };
})();

function wsElement(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") el.className = value;
    else if (key === "text") el.textContent = value;
    else if (key.startsWith("on")) el.addEventListener(key.slice(2), value);
    else el.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    el.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return el;
}

const WS_FINISHED = new Set(["succeeded", "failed", "cancelled"]);

function wsNumber(n) {
  return Number(n).toLocaleString("en-US");
}

// What a running job is doing now, as `websynth status` words it (services.search.phases.describe_phase):
// "proposing for 12 s; last call policy ok in 41.2 s (1,234 tokens)".
function wsPhaseText(phase) {
  if (!phase) return "";
  let text = `${phase.name.replace(/_/g, " ")} ${phase.detail || ""}`.trim();
  if (phase.for_s !== null && phase.for_s !== undefined) text += ` for ${Math.round(phase.for_s)} s`;
  const call = phase.last_call;
  if (call) {
    text += `; last call ${call.role} ${call.outcome} in ${call.latency_s.toFixed(1)} s (${wsNumber(call.tokens)} tokens)`;
    if (call.error) text += `: ${call.error.slice(0, 120)}`;
  }
  return text;
}

function wsShowError(message) {
  const box = document.getElementById("error");
  box.textContent = message;
  box.hidden = false;
}
