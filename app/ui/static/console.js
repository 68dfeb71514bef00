// qstore's console: every page reads the REST API with fetch, as any client would.
"use strict";

const TOKEN_KEY = "qstore-read-token";
const SVG = "http://www.w3.org/2000/svg";
const NO_MODEL = "No ready model on this env yet: qstore record or qstore train makes one.";

// ---- small helpers ------------------------------------------------------------------------

function h(tag, attrs, ...kids) {
  const el = tag.startsWith("svg:") ? document.createElementNS(SVG, tag.slice(4))
    : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on")) el.addEventListener(k.slice(2), v);
    else if (k === "text") el.textContent = v;
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  for (const kid of kids.flat()) {
    if (kid === null || kid === undefined || kid === false) continue;
    el.append(kid instanceof Node ? kid : document.createTextNode(String(kid)));
  }
  return el;
}

function fmt(x) {
  // a return or a weight as a person writes it (the CLI's %.6g)
  if (x === null || x === undefined) return "—";
  if (typeof x !== "number") return String(x);
  if (Number.isInteger(x) && Math.abs(x) < 1e9) return String(x);
  const t = x.toPrecision(6);
  return t.includes("e") ? t : String(Number(t));
}

function obsText(o) {
  return o === null || o === undefined ? "" : JSON.stringify(o);
}

function enc(name) { return encodeURIComponent(name); }

function table(headers, rows, attrs) {
  const numeric = (c) => typeof c === "number";
  return h("table", attrs || {},
    h("thead", {}, h("tr", {}, headers.map((t) => h("th", {}, t)))),
    h("tbody", {}, rows.map((r) => {
      if (r instanceof Node) return r;
      const cells = Array.isArray(r) ? r : r.cells;
      const tr = h("tr", Array.isArray(r) ? {} : r.attrs,
        cells.map((c) => h("td", numeric(c) ? { class: "num" } : {},
          numeric(c) ? fmt(c) : c)));
      return tr;
    })));
}

function facts(pairs) {
  return h("div", { class: "facts" },
    pairs.filter((p) => p[1] !== undefined).map(([k, v, id]) =>
      h("span", {}, h("b", {}, k + ": "), h("span", id ? { id } : {}, v))));
}

function crumbs(...parts) {
  const nav = document.getElementById("crumbs");
  nav.replaceChildren(...parts.map(([text, href]) =>
    href ? h("a", { href }, text) : h("span", {}, text)));
}

function main() { return document.getElementById("main"); }

function fill(el, ...kids) {
  // replaceChildren, leaving out the parts a page does not have (null)
  el.replaceChildren(...kids.flat().filter((k) => k !== null && k !== undefined && k !== false));
}

function query() { return new URLSearchParams(location.search); }

// ---- the API --------------------------------------------------------------------------------

class Problem extends Error {
  constructor(body, status) {
    super((body && body.title) || `HTTP ${status}`);
    this.body = body || { title: `HTTP ${status}`, status };
  }
}

async function api(path, body) {
  const headers = { Accept: "application/json" };
  const token = localStorage.getItem(TOKEN_KEY);
  if (token) headers.Authorization = `Bearer ${token}`;
  const init = { headers };
  if (body !== undefined) {
    init.method = "POST";
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const response = await fetch(path, init);
  const data = await response.json().catch(() => null);
  if (response.status === 401) askToken(data);
  if (!response.ok) throw new Problem(data, response.status);
  return data;
}

async function allModels(env) {
  // every page of GET /models, by its cursors
  const found = [];
  let cursor = null;
  do {
    const q = new URLSearchParams({ limit: "100" });
    if (env) q.set("env", env);
    if (cursor) q.set("cursor", cursor);
    const page = await api(`/models?${q}`);
    found.push(...page.items);
    cursor = page.next_cursor;
  } while (cursor);
  return found;
}

async function answer(into, note, path, body, show) {
  // a request the user sent: what it answers shown, or why it was refused
  fill(into, h("p", { class: "muted" }, note));
  try {
    fill(into, show(await api(path, body)));
  } catch (err) {
    fill(into, problemBox(err));
  }
}

function problemBox(err) {
  const p = err instanceof Problem ? err.body : { title: "Error", detail: String(err) };
  const named = Object.entries(p).filter(([k]) =>
    !["type", "title", "status", "detail", "instance"].includes(k));
  return h("div", { class: "problem", role: "alert" },
    h("b", {}, `${p.title}${p.status ? ` (${p.status})` : ""}`), " ",
    p.detail || "",
    named.length ? h("div", { class: "muted" },
      named.map(([k, v]) => `${k}: ${typeof v === "string" ? v : JSON.stringify(v)}`)
        .join("; ")) : null);
}

function askToken(problem) {
  const form = document.getElementById("token-form");
  form.hidden = false;
  document.getElementById("token-note").textContent =
    localStorage.getItem(TOKEN_KEY) ? `(the one given was refused: ${problem && problem.detail})`
      : "";
}

function setUpToken() {
  const form = document.getElementById("token-form");
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    localStorage.setItem(TOKEN_KEY, document.getElementById("token-input").value.trim());
    location.reload();
  });
  document.getElementById("token-button").addEventListener("click", () => {
    form.hidden = !form.hidden;
  });
}

// ---- terms: a model and, for a vector-reward model, one of its components -------------------

function termsOf(models) {
  const terms = [];
  for (const m of models) {
    for (const c of m.components || [null]) {
      terms.push({ model: m, component: c,
        label: `${m.task} v${m.version} (model ${m.id})${c ? ` / ${c}` : ""}` });
    }
  }
  return terms;
}

function termBody(t) {
  const body = { model: t.model.id };
  if (t.component) body.component = t.component;
  return body;
}

function termName(t) {
  // a response's term: its model (by the request's ref if any) and component
  return `${t.ref || t.task} (model ${t.model})${t.component ? ` / ${t.component}` : ""}`;
}

// ---- the grid picture -----------------------------------------------------------------------

function gridSize(env) {
  const size = env.kind === "grid" && env.params ? env.params.size : null;
  return Number.isInteger(size) ? size : null;
}

function gridPicture(env, states) {
  // Grid World (paper §5.1.1): start (0,0), target (W-1,W-1), golds on the diagonal; a state's
  // cell is its id modulo W² (the gold grid carries what it collected in the higher digits)
  const size = gridSize(env);
  if (size === null) return null;
  const cell = 34, pad = 4, side = size * cell + 2 * pad;
  const svg = h("svg:svg", { width: side, height: side, viewBox: `0 0 ${side} ${side}`,
    id: "grid-picture", role: "img", "aria-label": `the ${size}×${size} grid` });
  for (let r = 0; r < size; r++) {
    for (let c = 0; c < size; c++) {
      let cls = "cell";
      if (r === 0 && c === 0) cls += " start";
      else if (r === size - 1 && c === size - 1) cls += " goal";
      else if (r === c) cls += " gold";
      svg.append(h("svg:rect", { class: cls, x: pad + c * cell, y: pad + r * cell,
        width: cell, height: cell }));
    }
  }
  if (states && states.length > 1) {
    const at = (s) => {
      const k = s % (size * size);
      return [pad + (k % size) * cell + cell / 2, pad + Math.floor(k / size) * cell + cell / 2];
    };
    svg.append(h("svg:polyline", { class: "path", id: "grid-path",
      points: states.map((s) => at(s).join(",")).join(" ") }));
  }
  const label = (r, c, t) => svg.append(h("svg:text", { x: pad + c * cell + 3,
    y: pad + r * cell + 12, text: t }));
  label(0, 0, "S");
  label(size - 1, size - 1, "T");
  for (let i = 1; i < size - 1; i++) label(i, i, "G");
  return svg;
}

function pathStates(path) {
  return path.length ? [path[0].state, ...path.map((s) => s.next_state)] : [];
}

// ---- /ui: every env -------------------------------------------------------------------------

async function envsPage() {
  crumbs(["envs"]);
  const [envs, models] = await Promise.all([api("/envs"), allModels()]);
  const count = {};
  for (const m of models) count[m.env] = (count[m.env] || 0) + 1;
  fill(main(),
    h("h1", {}, `${envs.length} envs`),
    envs.length ? table(
      ["name", "kind", "states", "actions", "dynamics", "reward components", "models"],
      envs.map((e) => ({ attrs: { "data-env": e.name }, cells: [
        h("a", { href: `/ui/envs/${enc(e.name)}` }, e.name), e.kind || "by hand", e.n_states,
        e.n_actions, e.dynamics, (e.reward_names || []).join(", ") || h("span",
          { class: "muted" }, "one a model"), count[e.name] || 0] })),
      { id: "env-table" }) : h("p", { class: "muted" },
      "No envs yet: qstore env add NAME KIND[:ID] registers one."));
}

// ---- /ui/envs/{name}: its models -------------------------------------------------------------

function envName() {
  return decodeURIComponent(location.pathname.split("/")[3]);
}

function envFacts(env) {
  const goals = env.goals.length > 8 ? `${env.goals.slice(0, 8).join(", ")}, … (${env.goals.length})`
    : env.goals.join(", ") || "none";
  return facts([
    ["kind", env.kind || "registered by hand"],
    ["id", env.params && env.params.id ? env.params.id : undefined],
    ["states", env.n_states], ["actions", (env.action_names || []).join(", ") || env.n_actions],
    ["start", env.start], ["goals", goals], ["horizon", env.horizon],
    ["dynamics", env.dynamics],
    ["reward components", env.reward_names ? env.reward_names.join(", ") : undefined],
  ]);
}

async function envPage() {
  const name = envName();
  crumbs(["envs", "/ui"], [name]);
  const [env, models] = await Promise.all([api(`/envs/${enc(name)}`), allModels(name)]);
  const base = `/ui/envs/${enc(name)}`;
  const picture = gridPicture(env, []);
  fill(main(),
    h("h1", {}, name), envFacts(env),
    h("div", { class: "controls" }, h("a", { href: `${base}/compose`, id: "compose-link" },
      "compose"), h("a", { href: `${base}/front`, id: "front-link" }, "front")),
    h("div", { class: "row" },
      h("div", {}, h("h2", {}, `${models.length} models`), table(
        ["id", "task", "version", "status", "aliases", "edges", "components", ""],
        models.map((m) => ({ attrs: { "data-model": m.id }, cells: [
          m.id, m.task, m.version, m.status, m.aliases.join(", "), m.n_edges,
          (m.components || []).join(", ") || h("span", { class: "muted" }, "one reward"),
          m.status === "ready" ? h("a", { href: `${base}/compose?model=${m.id}`,
            class: "compose-model" }, "compose") : ""] })),
        { id: "model-table" })),
      picture ? h("div", {}, h("h2", {}, "the grid"), picture) : null));
}

function objectiveInputs() {
  // what a compose and a front take of the objective besides its terms
  return {
    gamma: h("input", { type: "number", id: "gamma", min: 0, max: 1, step: "any", value: 1 }),
    dynamics: h("select", { id: "dynamics" }, h("option", { value: "recorded" }, "recorded"),
      h("option", { value: "true" }, "true (the env's own)")),
  };
}

// ---- the compose view -----------------------------------------------------------------------

async function solverNames() {
  try {
    const spec = await api("/openapi.json");
    return spec.components.schemas.ComposeRequest.properties.solver.enum || ["exact"];
  } catch (err) {
    return ["exact"];
  }
}

function defaultTerms(terms, models) {
  // the model the env's page linked, else every model its task's "latest" names
  const wanted = Number(query().get("model"));
  if (wanted) return terms.filter((t) => t.model.id === wanted);
  const latest = terms.filter((t) => t.model.aliases.includes("latest"));
  return latest.length ? latest : terms.slice(0, 2);
}

function weightRow(term, checked) {
  const box = h("input", { type: "checkbox", class: "use" });
  box.checked = checked;
  const slider = h("input", { type: "range", min: -2, max: 2, step: 0.05, value: 1,
    "aria-label": `weight of ${term.label}` });
  const number = h("input", { type: "number", step: "any", value: 1, class: "weight",
    "aria-label": `weight of ${term.label}` });
  slider.addEventListener("input", () => { number.value = slider.value; });
  number.addEventListener("input", () => { slider.value = number.value; });
  const row = h("tr", {}, h("td", {}, box), h("td", {}, term.label), h("td", {}, slider),
    h("td", {}, number));
  return { row, term, box, number };
}

function policyView(policy) {
  // the stationary policy (steps left "any") first, one row a state; the rows that differ with
  // few steps left summarised, listed on demand
  const stationary = policy.filter((r) => r.steps_left === null);
  const timed = policy.filter((r) => r.steps_left !== null);
  const observed = policy.some((r) => r.observation !== null && r.observation !== r.state);
  const rows = (rs, withSteps) => rs.map((r) => [r.state, ...(withSteps ? [r.steps_left] : []),
    r.action_name || String(r.action), ...(observed ? [obsText(r.observation)] : [])]);
  const head = (withSteps) => ["state", ...(withSteps ? ["steps left"] : []), "action",
    ...(observed ? ["observation"] : [])];
  const states = [...new Set(timed.map((r) => r.state))].sort((a, b) => a - b);
  const most = timed.reduce((m, r) => Math.max(m, r.steps_left), 0);
  return h("div", {},
    h("h2", {}, `policy: ${stationary.length} states`),
    h("div", { class: "scroll" }, table(head(false), rows(stationary, false),
      { id: "policy-table" })),
    timed.length ? h("details", {}, h("summary", {},
      `${states.length} states act differently in the last ${most} steps`),
    table(head(true), rows(timed, true))) : null);
}

function pathTable(path, id, rewardLabel) {
  const observed = path.some((s) => s.observation !== null && s.observation !== undefined
    && s.observation !== s.state);
  return table(["t", "state", "action", "next", rewardLabel,
    ...(observed ? ["observation"] : [])],
    path.map((s, t) => [t, s.state, s.action_name || String(s.action), s.next_state, s.reward,
      ...(observed ? [obsText(s.observation)] : [])]), { id });
}

function composeResult(env, r) {
  const stochastic = r.policy !== null && r.policy !== undefined;
  const out = [];
  if (stochastic) {
    out.push(facts([
      ["expected return", fmt(r.expected_return), "expected-return"],
      ["goal within the horizon", `${fmt(100 * r.goal_probability)} %`, "goal-probability"],
      ["solver", r.solver]]));
  } else {
    out.push(facts([
      ["return", fmt(r.return), "return"],
      ["reached goal", r.reached_goal ? "yes" : "no", "reached"],
      ["steps", r.path.length], ["solver", r.solver]]));
  }
  out.push(h("p", { class: "guarantee", id: "guarantee" }, r.guarantee));
  out.push(table(["term", "weight", stochastic ? "expected" : "return",
    ...(stochastic ? ["rollout"] : [])],
  r.term_returns.map((t, i) => [termName(t), t.weight,
    ...(stochastic ? [r.expected_returns[i], t.return] : [t.return])]), { id: "term-table" }));
  if (stochastic) out.push(policyView(r.policy));
  const picture = gridPicture(env, pathStates(r.path));
  out.push(h("h2", {}, stochastic ? `one rollout: ${r.path.length} steps, rewards expected `
    + "under the recorded model" : `the path: ${r.path.length} steps`));
  out.push(h("div", { class: "row" }, h("div", { class: "scroll" }, pathTable(r.path,
    "path-table", stochastic ? "expected reward" : "reward")), picture));
  const s = r.stats;
  out.push(h("p", { class: "muted" }, `graph: ${s.states} states, ${s.edges} edges; `
    + `${fmt(s.total_ms)} ms (${s.cache_hit ? "cached graph" : "graph loaded"})`));
  return out;
}

async function composePage() {
  const name = envName();
  const base = `/ui/envs/${enc(name)}`;
  crumbs(["envs", "/ui"], [name, base], ["compose"]);
  const [env, models, solvers] = await Promise.all([api(`/envs/${enc(name)}`),
    allModels(name), solverNames()]);
  const ready = models.filter((m) => m.status === "ready");
  const terms = termsOf(ready);
  const chosen = new Set(defaultTerms(terms, ready));
  const rows = terms.map((t) => weightRow(t, chosen.has(t)));
  const solver = h("select", { id: "solver" }, solvers.map((s) => h("option", { value: s }, s)));
  const { gamma, dynamics } = objectiveInputs();
  const result = h("div", { id: "compose-result" });
  const run = async () => {
    const used = rows.filter((r) => r.box.checked);
    const body = { env: name, terms: used.map((r) => ({ ...termBody(r.term),
      weight: Number(r.number.value) })), solver: solver.value, gamma: Number(gamma.value),
    dynamics: dynamics.value };
    await answer(result, "composing…", "/compose", body, (r) => composeResult(env, r));
  };
  fill(main(),
    h("h1", {}, `${name}: compose`),
    h("p", { class: "muted" }, "Pick the terms and their weights: the policy maximises "
      + "Σ wᵢ·rᵢ over what the models stored."),
    ready.length ? table(["", "term", "weight", ""], rows.map((r) => r.row),
      { class: "terms", id: "terms" })
      : h("p", {}, NO_MODEL),
    h("div", { class: "controls" }, h("label", {}, "solver ", solver),
      h("label", {}, "γ ", gamma), h("label", {}, "dynamics ", dynamics),
      h("button", { class: "primary", id: "compose-button", type: "button", onclick: run },
        "Compose"), h("a", { href: `${base}/front`, id: "front-link" }, "front")),
    result);
}

// ---- the front view -------------------------------------------------------------------------

function defaultFrontTerms(terms, ready) {
  // the newest ready model's first two components; a model of one reward: the newest two
  const newest = ready.reduce((a, m) => (a && a.id > m.id ? a : m), null);
  if (!newest) return [];
  if (newest.components && newest.components.length >= 2) {
    return terms.filter((t) => t.model === newest).slice(0, 2);
  }
  return terms.filter((t) => !t.model.components).sort((a, b) => b.model.id - a.model.id)
    .slice(0, 2);
}

function scale(lo, hi, a, b) {
  const span = hi - lo || 1;
  return (v) => a + ((v - lo) / span) * (b - a);
}

function ticks(lo, hi, n) {
  const step = (hi - lo) / n || 1;
  return Array.from({ length: n + 1 }, (_, i) => lo + i * step);
}

function upperHull(points) {
  // the convex hull's upper-right chain: the points some non-negative weight makes optimal
  const ps = points.map((p, i) => [p[0], p[1], i]).sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  const hull = [];
  for (const p of ps) {
    while (hull.length >= 2) {
      const [o, a] = [hull[hull.length - 2], hull[hull.length - 1]];
      if ((a[0] - o[0]) * (p[1] - o[1]) - (a[1] - o[1]) * (p[0] - o[0]) >= 0) hull.pop();
      else break;
    }
    hull.push(p);
  }
  let top = 0;
  hull.forEach((p, i) => { if (p[1] > hull[top][1]) top = i; });
  return hull.slice(top);
}

function scatter(points, names, pick) {
  const W = 560, H = 400, L = 62, R = 18, T = 16, B = 46;
  const xs = points.map((p) => p.returns[0]), ys = points.map((p) => p.returns[1]);
  const pad = (lo, hi) => { const d = (hi - lo) * 0.06 || 1; return [lo - d, hi + d]; };
  const [x0, x1] = pad(Math.min(...xs), Math.max(...xs));
  const [y0, y1] = pad(Math.min(...ys), Math.max(...ys));
  const X = scale(x0, x1, L, W - R), Y = scale(y0, y1, H - B, T);
  const svg = h("svg:svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}`, id: "front-plot",
    role: "img", "aria-label": "the front" });
  for (const v of ticks(x0, x1, 5)) {
    svg.append(h("svg:line", { class: "gridline", x1: X(v), x2: X(v), y1: T, y2: H - B }),
      h("svg:text", { x: X(v) - 12, y: H - B + 16, text: fmt(Number(v.toPrecision(3))) }));
  }
  for (const v of ticks(y0, y1, 5)) {
    svg.append(h("svg:line", { class: "gridline", x1: L, x2: W - R, y1: Y(v), y2: Y(v) }),
      h("svg:text", { x: 6, y: Y(v) + 4, text: fmt(Number(v.toPrecision(3))) }));
  }
  svg.append(h("svg:line", { class: "axis", x1: L, x2: W - R, y1: H - B, y2: H - B }),
    h("svg:line", { class: "axis", x1: L, x2: L, y1: T, y2: H - B }),
    h("svg:text", { x: (L + W) / 2 - 30, y: H - 8, text: names[0] }),
    h("svg:text", { x: L + 6, y: T + 10, text: names[1] }));
  const hull = upperHull(points.map((p) => p.returns));
  svg.append(h("svg:polyline", { class: "hull", id: "hull",
    points: hull.map((p) => `${X(p[0])},${Y(p[1])}`).join(" ") }),
  h("svg:line", { class: "hull", x1: W - R - 150, x2: W - R - 126, y1: T + 8, y2: T + 8 }),
  h("svg:text", { x: W - R - 120, y: T + 12, text: "convex hull (CCS)" }));
  const dots = points.map((p, i) => {
    const dot = h("svg:circle", { class: "point", cx: X(p.returns[0]), cy: Y(p.returns[1]),
      r: 6, "data-point": i, onclick: () => pick(i) });
    dot.append(h("svg:title", { text: `#${i}: ${p.returns.map(fmt).join(", ")}` }));
    return dot;
  });
  svg.append(...dots);
  return { svg, mark: (i) => dots.forEach((d, k) => d.classList.toggle("picked", k === i)) };
}

function parallel(points, names, pick) {
  const k = names.length, W = Math.max(560, 130 * k), H = 400, T = 24, B = 40, L = 50, R = 90;
  const X = scale(0, k - 1, L, W - R);
  const svg = h("svg:svg", { width: W, height: H, viewBox: `0 0 ${W} ${H}`, id: "front-plot",
    role: "img", "aria-label": "the front in parallel coordinates" });
  const axes = names.map((n, j) => {
    const vs = points.map((p) => p.returns[j]);
    const lo = Math.min(...vs), hi = Math.max(...vs);
    svg.append(h("svg:line", { class: "axis", x1: X(j), x2: X(j), y1: T, y2: H - B }),
      // the component (or the task) names an axis; the table beside names it whole
      h("svg:text", { x: X(j) - 20, y: H - B + 18, text: n.split(" / ").pop() }),
      h("svg:text", { x: X(j) + 4, y: T - 6, text: fmt(hi) }),
      h("svg:text", { x: X(j) + 4, y: H - B - 4, text: fmt(lo) }));
    return scale(lo, hi, H - B, T);
  });
  const lines = points.map((p, i) => {
    const line = h("svg:polyline", { class: "line", "data-point": i, onclick: () => pick(i),
      points: p.returns.map((v, j) => `${X(j)},${axes[j](v)}`).join(" ") });
    line.append(h("svg:title", { text: `#${i}: ${p.returns.map(fmt).join(", ")}` }));
    return line;
  });
  svg.append(...lines);
  return { svg, mark: (i) => lines.forEach((d, k) => d.classList.toggle("picked", k === i)) };
}

function frontResult(env, r) {
  const names = r.terms.map(termName);
  const convex = r.kind === "convex";
  const m = r.metrics;
  const detail = h("div", { id: "point-detail" }, h("p", { class: "muted" },
    "Pick a point (in the plot or the table) to see its path."));
  let plot = null;
  const tableRows = r.points.map((p, i) => ({ attrs: { class: "clickable", "data-point": i },
    cells: [i, ...p.returns, p.path.length,
      ...(convex ? [p.weight.map(fmt).join(" ")] : [])] }));
  const points = table(["#", ...names, "steps", ...(convex ? ["weight"] : [])], tableRows,
    { id: "points-table" });
  const pick = (i) => {
    plot.mark(i);
    points.querySelectorAll("tbody tr").forEach((tr, k) => tr.classList.toggle("picked", k === i));
    const p = r.points[i];
    const steps = table(["t", "state", "action", "next", ...names],
      p.path.map((s, t) => [t, s.state, s.action_name || String(s.action), s.next_state,
        ...s.rewards]), { id: "point-path" });
    fill(detail, h("h2", {}, `point #${i}: ${p.returns.map(fmt).join(", ")}`),
      steps, gridPicture(env, pathStates(p.path)),
      p.policy ? policyView(p.policy) : null);
  };
  points.querySelectorAll("tbody tr").forEach((tr, i) => tr.addEventListener("click",
    () => pick(i)));
  if (r.points.length && names.length === 2) plot = scatter(r.points, names, pick);
  else if (r.points.length) plot = parallel(r.points, names, pick);
  const hv = m.hypervolume === null ? "n/a (needs the extra 'fronts')" : fmt(m.hypervolume);
  return [
    facts([["points", `${r.points.length} points`, "point-count"],
      ["hypervolume", h("span", { "data-value": m.hypervolume }, hv), "hypervolume"],
      ["from", `(${m.ref_point.map(fmt).join(", ")})`],
      ["EUM", fmt(m.eum)], ["solved in", `${fmt(r.stats.solve_ms)} ms`]]),
    h("p", { class: "guarantee", id: "guarantee" }, r.guarantee),
    m.note ? h("p", { class: "muted" }, m.note) : null,
    h("div", { class: "row" }, plot ? plot.svg : null, h("div", { class: "scroll" }, points)),
    detail,
  ];
}

async function frontPage() {
  const name = envName();
  const base = `/ui/envs/${enc(name)}`;
  crumbs(["envs", "/ui"], [name, base], ["front"]);
  const [env, models] = await Promise.all([api(`/envs/${enc(name)}`), allModels(name)]);
  const ready = models.filter((m) => m.status === "ready");
  const terms = termsOf(ready);
  const chosen = new Set(defaultFrontTerms(terms, ready));
  const boxes = terms.map((t) => {
    const box = h("input", { type: "checkbox", class: "use" });
    box.checked = chosen.has(t);
    return { t, box, row: h("tr", {}, h("td", {}, box), h("td", {}, t.label)) };
  });
  const kind = h("select", { id: "kind" }, h("option", { value: "pareto" }, "pareto"),
    h("option", { value: "convex" }, "convex (CCS)"));
  const { gamma, dynamics } = objectiveInputs();
  const result = h("div", { id: "front-result" });
  const run = async () => {
    const body = { env: name, terms: boxes.filter((b) => b.box.checked).map((b) =>
      termBody(b.t)), kind: kind.value, gamma: Number(gamma.value), dynamics: dynamics.value };
    await answer(result, "solving…", "/front", body, (r) => frontResult(env, r));
  };
  fill(main(),
    h("h1", {}, `${name}: front`),
    ready.length ? table(["", "objective"], boxes.map((b) => b.row),
      { class: "terms", id: "terms" }) : h("p", {}, NO_MODEL),
    h("div", { class: "controls" }, h("label", {}, "kind ", kind), h("label", {}, "γ ", gamma),
      h("label", {}, "dynamics ", dynamics),
      h("button", { class: "primary", id: "front-button", type: "button", onclick: run },
        "Solve"), h("a", { href: `${base}/compose`, id: "compose-link" }, "compose")),
    result);
  if (chosen.size >= 2) await run();
}

// ---- start ----------------------------------------------------------------------------------

const PAGES = { envs: envsPage, env: envPage, compose: composePage, front: frontPage };

document.addEventListener("DOMContentLoaded", async () => {
  setUpToken();
  const page = PAGES[document.body.dataset.page];
  try {
    await page();
  } catch (err) {
    fill(main(), problemBox(err));
  }
  document.body.dataset.ready = "true";
});
