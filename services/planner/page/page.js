// The API's page: lists runs and experiments, follows them over their event streams, starts
// them from forms built from the OpenAPI document, shows their tables and figures. It uses
// the API's own endpoints only; the token, where one is asked for, lives in `token` alone.
"use strict";

let token = null; // never written to storage, a cookie or the URL
let schemas = {};
const following = new Map(); // job id -> AbortController of its event stream
const opening = new Set(); // jobs started here: their results open once they end
const TERMINAL = new Set(["finished", "failed", "cancelled", "interrupted"]);
const LIST_EVERY_MS = 5000;
const KINDS = {
  run: { path: "/runs", list: "runs", element: "runs" },
  experiment: { path: "/experiments", list: "experiments", element: "experiments" },
};
const FIGURES = {
  run: ["paths.png", "cost.png"],
  experiment: ["fig3_paths.png", "fig4_accumulated_cost.png"],
};
const EXPERIMENT_FILES = ["table1.csv", "table1.md"];

// ------------------------------------------------------------------ helpers

function el(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attributes)) {
    if (value === null || value === undefined || value === false) continue;
    if (name === "class") node.className = value;
    else if (name.startsWith("on")) node.addEventListener(name.slice(2), value);
    else node.setAttribute(name, value === true ? "" : String(value));
  }
  for (const child of children.flat()) {
    if (child !== null && child !== undefined) {
      node.append(child instanceof Node ? child : document.createTextNode(String(child)));
    }
  }
  return node;
}

class Unauthorized extends Error {}

/** fetch() on the API, with the token when there is one; a 401 asks for the token. */
async function api(path, options = {}) {
  const headers = { ...(options.headers || {}) };
  if (token !== null) headers.Authorization = `Bearer ${token}`;
  const response = await fetch(path, { ...options, headers, credentials: "omit" });
  if (response.status === 401) {
    askForToken(token === null ? "" : "That token was refused.");
    throw new Unauthorized();
  }
  return response;
}

function setStatus(text) {
  document.getElementById("status").textContent = text;
}

function askForToken(message) {
  token = null;
  for (const controller of following.values()) controller.abort();
  following.clear();
  document.getElementById("main").hidden = true;
  document.getElementById("token-form").hidden = false;
  document.getElementById("token-error").textContent = message;
  document.getElementById("token").focus();
}

// ------------------------------------------------------------------ forms from the schema

function resolve(schema) {
  while (schema && schema.$ref) schema = schemas[schema.$ref.split("/").pop()];
  return schema || {};
}

/** The schema without its null alternative, and whether null was one. */
function nonNull(schema) {
  const options = schema.anyOf;
  if (!options) return resolve(schema);
  const rest = options.filter((s) => s.type !== "null");
  return rest.length === 1 ? resolve(rest[0]) : { anyOf: rest.map(resolve) };
}

function limits(schema) {
  const parts = [];
  const alternatives = schema.anyOf || [schema];
  for (const s of alternatives) {
    if (s.type === "integer" || s.type === "number") {
      const low = s.minimum ?? (s.exclusiveMinimum !== undefined ? `>${s.exclusiveMinimum}` : null);
      const high = s.maximum ?? (s.exclusiveMaximum !== undefined ? `<${s.exclusiveMaximum}` : null);
      parts.push(`${s.type}${low !== null || high !== null ? ` ${low ?? ""} … ${high ?? ""}` : ""}`);
    } else if (s.type === "array") {
      const item = resolve(s.items);
      const count = s.minItems === s.maxItems && s.minItems !== undefined
        ? `${s.minItems}` : `${s.minItems ?? 0}–${s.maxItems ?? "…"}`;
      parts.push(item.enum ? `${count} of ${item.enum.join(", ")}` : `list of ${count} (JSON)`);
    } else if (s.enum) {
      parts.push(`one of ${s.enum.join(", ")}`);
    } else if (s.type === "object") {
      parts.push("settings (JSON)");
    }
  }
  return parts.join(" or ");
}

/** One input for a field: returns [element, read()], read() giving undefined for "left out". */
function widget(name, schema, fallback) {
  const s = nonNull(schema);
  const id = `f-${name.replaceAll(".", "-")}`;
  const placeholder = fallback === undefined || fallback === null ? "" : `default ${JSON.stringify(fallback)}`;
  if (s.enum) {
    const select = el("select", { id, name },
      el("option", { value: "" }, placeholder || "default"),
      s.enum.map((v) => el("option", { value: v }, v)));
    return [select, () => (select.value === "" ? undefined : select.value)];
  }
  if (s.type === "boolean") {
    const box = el("input", { id, name, type: "checkbox", checked: fallback === true });
    return [box, () => (box.checked === (fallback === true) ? undefined : box.checked)];
  }
  if (s.type === "integer" || s.type === "number") {
    const input = el("input", {
      id, name, type: "number", placeholder, step: s.type === "integer" ? 1 : "any",
      min: s.minimum ?? s.exclusiveMinimum, max: s.maximum ?? s.exclusiveMaximum,
    });
    return [input, () => (input.value.trim() === "" ? undefined : Number(input.value))];
  }
  if (s.type === "array" && resolve(s.items).enum) {
    const boxes = resolve(s.items).enum.map((v) => el("input", { type: "checkbox", value: v, name }));
    const group = el("span", { id, class: "choices" },
      boxes.map((box) => el("label", {}, box, box.value)));
    return [group, () => {
      const chosen = boxes.filter((b) => b.checked).map((b) => b.value);
      return chosen.length ? chosen : undefined;
    }];
  }
  // anything else (a number or a matrix, a path, settings): JSON, or else the text itself,
  // for the API to accept or to explain
  const input = el("input", { id, name, type: "text", placeholder, spellcheck: "false" });
  return [input, () => {
    const text = input.value.trim();
    if (text === "") return undefined;
    try { return JSON.parse(text); } catch { return text; }
  }];
}

/** Fields of an object schema into `container`; returns read() of the whole object. */
function buildFields(container, objectSchema, prefix, showDefaults) {
  const readers = [];
  for (const [key, property] of Object.entries(objectSchema.properties || {})) {
    const name = prefix ? `${prefix}.${key}` : key;
    const target = resolve(property);
    if (target.type === "object" && target.properties && !property.anyOf) {
      const fieldset = el("fieldset", { "data-field": name },
        el("legend", {}, key), el("p", { class: "note" }, property.description || ""),
        el("div", { class: "error", "data-error": name }));
      const inner = el("div", { class: "fields" });
      fieldset.append(inner);
      container.append(fieldset);
      const read = buildFields(inner, target, name, false);
      readers.push([key, read]);
      continue;
    }
    const fallback = showDefaults ? property.default : undefined;
    const [input, read] = widget(name, property, fallback);
    const hint = [limits(nonNull(property)), fallback !== undefined ? `default ${JSON.stringify(fallback)}` : ""]
      .filter(Boolean).join("; ");
    container.append(el("div", { class: "field", "data-field": name },
      el("label", { for: input.id, title: property.description || "" }, key), // the API's name
      input,
      el("span", { class: "hint", title: property.description || "" }, hint),
      el("span", { class: "error", "data-error": name })));
    readers.push([key, read]);
  }
  return () => {
    const value = {};
    for (const [key, read] of readers) {
      const v = read();
      if (v !== undefined && !(typeof v === "object" && v !== null && !Array.isArray(v) && !Object.keys(v).length)) {
        value[key] = v;
      }
    }
    return value;
  };
}

function clearErrors(form) {
  for (const node of form.querySelectorAll("[data-error]")) node.textContent = "";
  for (const node of form.querySelectorAll(".invalid")) node.classList.remove("invalid");
}

/** The API's 422 answer, each message next to the field its `loc` names. */
function showErrors(form, detail) {
  const messages = new Map();
  for (const error of Array.isArray(detail) ? detail : [{ loc: [], msg: String(detail) }]) {
    const path = (error.loc || []).slice(1).map(String); // after "body"
    let name = "";
    for (let n = path.length; n > 0; n--) {
      const candidate = path.slice(0, n).join(".");
      if (form.querySelector(`[data-error="${CSS.escape(candidate)}"]`)) { name = candidate; break; }
    }
    messages.set(name, [...(messages.get(name) || []), error.msg]);
  }
  for (const [name, list] of messages) {
    form.querySelector(`[data-error="${CSS.escape(name)}"]`).textContent = list.join("; ");
    form.querySelector(`[data-field="${CSS.escape(name)}"]`)?.classList.add("invalid");
  }
}

function buildForm(form) {
  const schema = resolve({ $ref: `#/components/schemas/${form.dataset.schema}` });
  const container = form.querySelector(".fields");
  container.replaceChildren();
  const read = buildFields(container, schema, "", true);
  form.onsubmit = async (event) => {
    event.preventDefault();
    clearErrors(form);
    const button = form.querySelector("button[type=submit]");
    button.disabled = true;
    try {
      const response = await api(form.dataset.path, {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(read()),
      });
      const body = await response.json();
      if (response.status === 202) {
        form.dataset.started = body.id;
        form.querySelector(".started").textContent = `started ${body.id}`;
        opening.add(body.id);
        await refresh();
      } else {
        showErrors(form, body.detail);
      }
    } catch (error) {
      if (!(error instanceof Unauthorized)) showErrors(form, String(error));
    } finally {
      button.disabled = false;
    }
  };
}

// ------------------------------------------------------------------ jobs

function percent(progress) {
  if (!progress.steps_total) return 0;
  return Math.floor((100 * progress.steps_done) / progress.steps_total);
}

function jobItem(kind, job) {
  let item = document.getElementById(`job-${job.id}`);
  if (!item) {
    const bar = el("progress", { max: 100, value: 0 });
    const cancel = el("button", { type: "button", class: "cancel", onclick: () => cancelJob(kind, job.id) }, "Cancel");
    item = el("li", { id: `job-${job.id}`, class: "job", "data-kind": kind },
      el("div", { class: "line" },
        el("span", { class: "id" }, job.id),
        el("span", { class: "state" }),
        bar, el("span", { class: "percent" }),
        el("span", { class: "what" }),
        el("time", { class: "created" }),
        cancel,
        el("button", { type: "button", class: "toggle", onclick: () => toggle(kind, job.id) }, "Results")),
      el("div", { class: "detail", hidden: true }));
  }
  return item;
}

function describe(kind, job) {
  if (kind === "run") {
    const c = job.config;
    return `${c.trajectory} · ${c.reference} · ${c.algorithms.join(", ")} × ${c.trials} · ${c.clock}`;
  }
  const grid = job.config.grid === "table1" ? "Table I" : "grid";
  return `${grid} · ${job.units.done}/${job.units.total} units`;
}

/** The item as `job` (a listing or an end event) or `progress` (an event) has it; the list
 * and the event stream answer in either order, so an older answer moves nothing back. */
function update(item, kind, job, progress) {
  const state = progress.state || job.state;
  if (TERMINAL.has(item.dataset.state) && !TERMINAL.has(state)) return;
  const stateNode = item.querySelector(".state");
  stateNode.textContent = state;
  stateNode.className = `state ${state}`;
  item.dataset.state = state;
  const bar = item.querySelector("progress");
  const value = Math.max(percent(progress), bar.value);
  bar.value = value;
  item.querySelector(".percent").textContent = `${value} %`;
  item.querySelector(".cancel").hidden = TERMINAL.has(state);
  item.querySelector(".toggle").hidden = !TERMINAL.has(state);
  if (job) {
    item.querySelector(".what").textContent = describe(kind, job);
    const created = item.querySelector(".created");
    created.dateTime = job.created_at;
    created.textContent = new Date(job.created_at).toLocaleString();
  }
}

async function refresh() {
  try {
    for (const [kind, spec] of Object.entries(KINDS)) {
      const response = await api(`${spec.path}?limit=50`);
      if (!response.ok) { setStatus(`${spec.path}: HTTP ${response.status}`); continue; }
      const jobs = (await response.json())[spec.list];
      const list = document.getElementById(spec.element);
      const items = jobs.map((job) => {
        const item = jobItem(kind, job);
        // a listing sent before the job's end event came is older than what the item shows
        if (!TERMINAL.has(item.dataset.state) || TERMINAL.has(job.state)) item.job = job;
        update(item, kind, job, job.progress);
        if (opening.delete(job.id)) item.dataset.open = "true";
        if (!TERMINAL.has(item.dataset.state)) follow(kind, job.id);
        else if (item.dataset.open === "true" && !item.dataset.shown) showDetail(kind, item);
        return item;
      });
      list.replaceChildren(...items); // newest first, as the API lists them
    }
    setStatus(`updated ${new Date().toLocaleTimeString()}`);
  } catch (error) {
    if (!(error instanceof Unauthorized)) setStatus(`cannot reach the API: ${error}`);
  }
}

/** The job's event stream (fetch, so that the token goes with it): progress, then end. */
async function follow(kind, id) {
  if (following.has(id)) return;
  const controller = new AbortController();
  following.set(id, controller);
  try {
    const response = await api(`${KINDS[kind].path}/${encodeURIComponent(id)}/events`, {
      signal: controller.signal,
    });
    if (!response.ok) return;
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer += value;
      let end;
      while ((end = buffer.indexOf("\n\n")) >= 0) {
        const block = buffer.slice(0, end);
        buffer = buffer.slice(end + 2);
        let event = "message";
        let data = "";
        for (const line of block.split("\n")) {
          if (line.startsWith("event: ")) event = line.slice(7);
          else if (line.startsWith("data: ")) data += line.slice(6);
        }
        if (data) onEvent(kind, id, event, JSON.parse(data));
      }
    }
  } catch (error) {
    if (!(error instanceof Unauthorized) && error.name !== "AbortError") setStatus(`events of ${id}: ${error}`);
  } finally {
    if (following.get(id) === controller) following.delete(id);
  }
}

function onEvent(kind, id, event, data) {
  const item = document.getElementById(`job-${id}`);
  if (!item) return;
  if (event === "progress") {
    update(item, kind, null, data);
  } else if (event === "end") {
    item.job = data;
    update(item, kind, data, { ...data.progress, state: data.state });
    if (item.dataset.open === "true") showDetail(kind, item);
  }
}

async function cancelJob(kind, id) {
  try {
    const response = await api(`${KINDS[kind].path}/${encodeURIComponent(id)}/cancel`, {
      method: "POST",
    });
    if (response.status !== 202) setStatus(`cancel ${id}: ${(await response.json()).detail}`);
  } catch (error) {
    if (!(error instanceof Unauthorized)) setStatus(`cancel ${id}: ${error}`);
  }
}

function toggle(kind, id) {
  const item = document.getElementById(`job-${id}`);
  const detail = item.querySelector(".detail");
  if (!detail.hidden) { detail.hidden = true; item.dataset.open = "false"; return; }
  item.dataset.open = "true";
  showDetail(kind, item);
}

function table(columns, rows) {
  return el("table", {},
    el("thead", {}, el("tr", {}, columns.map(([, title]) => el("th", {}, title)))),
    el("tbody", {}, rows.map((row) => el("tr", {}, columns.map(([key]) => {
      const v = row[key];
      return el("td", {}, typeof v === "number" && !Number.isInteger(v) ? v.toFixed(3) : v ?? "–");
    })))));
}

/** A blob of the API as an object URL (an <img> or a link cannot send the token). */
async function blobUrl(path) {
  const response = await api(path);
  if (!response.ok) return null;
  return URL.createObjectURL(await response.blob());
}

async function download(event, path, name) {
  event.preventDefault();
  const url = await blobUrl(path);
  if (url === null) return;
  const link = el("a", { href: url, download: name });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 60000);
}

async function showDetail(kind, item) {
  const job = item.job;
  const detail = item.querySelector(".detail");
  detail.hidden = false;
  item.dataset.shown = "true";
  const base = `${KINDS[kind].path}/${encodeURIComponent(job.id)}`;
  const parts = [];
  if (job.error) parts.push(el("p", { class: "error" }, job.error));
  let files;
  if (kind === "run") {
    parts.push(table([["algorithm", "algorithm"], ["n", "n"], ["mean", "mean C_total"], ["std", "std"],
      ["ci95", "95 % CI ±"], ["deadline_misses", "deadline misses"]], job.results));
    const listed = await api(`${base}/artifacts`);
    files = listed.ok ? (await listed.json()).artifacts.map((a) => a.name) : [];
  } else {
    if (job.table.length) {
      parts.push(table([["traj", "traj"], ["Q", "Q"], ["q", "q"], ["algorithm", "algorithm"],
        ["accounting", "accounting"], ["mean", "mean C_total"], ["std", "std"], ["ci95", "95 % CI ±"], ["n", "n"]], job.table));
    }
    files = job.state === "finished" ? [...EXPERIMENT_FILES, ...FIGURES.experiment] : [];
  }
  const links = el("p", { class: "links" }, files.map((name) => {
    const path = `${base}/artifacts/${encodeURIComponent(name)}`;
    return el("a", { href: path, download: `${job.id}-${name}`, onclick: (e) => download(e, path, `${job.id}-${name}`) }, name);
  }));
  const figures = el("div", { class: "figures" });
  parts.push(links, figures);
  detail.replaceChildren(...parts);
  for (const name of FIGURES[kind].filter((n) => files.includes(n))) {
    const url = await blobUrl(`${base}/artifacts/${encodeURIComponent(name)}`);
    if (url !== null) figures.append(el("img", { src: url, alt: name, "data-name": name }));
  }
}

// ------------------------------------------------------------------ start

async function start() {
  try {
    const response = await api("/openapi.json");
    if (!response.ok) { setStatus(`/openapi.json: HTTP ${response.status}`); return; }
    schemas = (await response.json()).components.schemas;
  } catch (error) {
    if (!(error instanceof Unauthorized)) setStatus(`cannot reach the API: ${error}`);
    return;
  }
  document.getElementById("token-form").hidden = true;
  document.getElementById("main").hidden = false;
  for (const form of document.querySelectorAll("form[data-schema]")) buildForm(form);
  await refresh();
}

document.getElementById("token-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const input = document.getElementById("token");
  token = input.value.trim();
  input.value = "";
  start();
});
start();
setInterval(() => { if (!document.getElementById("main").hidden) refresh(); }, LIST_EVERY_MS);
