// adfq-train dashboard: draws the server's snapshot and live updates (server-sent events).
// The server's layout groups the series into panels by question; the raw charts (one per
// metric name) are folded away and drawn only when opened. The episode view shows the
// evaluator's pictures, the newest unless the slider holds an older one.
// window.adfq holds the page's state, for people poking at it and for the browser test.
"use strict";

// matplotlib's default cycle, so the page's colours match `adfq-train plot`.
const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
                "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];
const LAG_KEEP = 2000;

const view = {
  run: null, charts: {}, order: [], series: {}, plots: {}, dirty: new Set(), rawDirty: new Set(),
  services: [], runs: [], shown: {}, lastEval: {}, envSteps: 0, connected: false,
  snapshots: 0, updates: 0, pointsReceived: 0, lags: [],
  layout: null, layoutKey: "", panels: {}, frames: [], framesRejected: 0, frameShown: null,
};
window.adfq = view;
let source = null;

function connect(run) {
  if (source) source.close();
  const query = run ? "?run=" + encodeURIComponent(run) : "";
  source = new EventSource("events" + query);
  source.onopen = () => setConnection(true);
  source.onerror = () => setConnection(false);
  source.addEventListener("snapshot", (e) => reset(JSON.parse(e.data)));
  source.addEventListener("update", (e) => update(JSON.parse(e.data)));
}

function setConnection(up) {
  view.connected = up;
  const pill = document.getElementById("connection");
  pill.textContent = up ? "live" : "reconnecting";
  pill.className = "pill " + (up ? "live" : "lost");
}

function reset(body) {
  for (const id in view.plots) view.plots[id].plot.destroy();
  for (const id in view.panels) if (view.panels[id].plot) view.panels[id].plot.destroy();
  view.plots = {}; view.series = {}; view.charts = {}; view.order = [];
  view.panels = {}; view.layoutKey = ""; view.frames = []; view.frameShown = null;
  document.getElementById("charts").innerHTML = "";
  for (const box of document.querySelectorAll(".group .panels")) box.innerHTML = "";
  view.run = body.run;
  view.snapshots += 1;
  apply(body, false);
}

function update(body) {
  view.updates += 1;
  apply(body, true);
}

function apply(body, live) {
  setRuns(body.runs || [], body.run);
  if (body.shown) view.shown = body.shown;
  setCharts(body.charts || []);
  addPoints(body.points || [], live);
  if (body.layout && body.layout.panels) setLayout(body.layout);
  if (Array.isArray(body.frames)) setFrames(body.frames);
  if (body.frames_rejected !== undefined) view.framesRejected = body.frames_rejected;
  if (body.services) setServices(body.services);
  view.lastEval = body.last_eval || {};
  view.envSteps = body.env_steps || 0;
  setSummary();
  setTiles();
}

// ---- panels: the series a question needs, with ± SD bands and reference lines -----------

function setLayout(layout) {
  const key = JSON.stringify(layout.panels);
  if (key === view.layoutKey) return;
  view.layoutKey = key;
  view.layout = layout;
  for (const id in view.panels) if (view.panels[id].plot) view.panels[id].plot.destroy();
  view.panels = {};
  for (const box of document.querySelectorAll(".group .panels")) box.innerHTML = "";
  for (const group of layout.groups || []) {
    const h2 = document.querySelector(`.group[data-group="${group.id}"] h2`);
    if (h2) h2.textContent = group.title;
  }
  for (const panel of layout.panels) {
    const box = document.querySelector(`.group[data-group="${panel.group}"] .panels`);
    if (!box) continue;
    const div = document.createElement("div");
    div.className = "panel";
    div.dataset.panel = panel.id;
    div.dataset.points = "0";
    div.dataset.references = "0";
    div.dataset.bands = "0";
    div.innerHTML = `<div class="empty">${escapeHtml(panel.title)}: no data yet</div>`;
    box.appendChild(div);
    view.panels[panel.id] = { panel, plot: null, key: "" };
  }
  for (const id in view.series) view.dirty.add(id);
}

// The drawn series of a panel: each line, its +SD and -SD rows and its reference value.
function panelSeries(panel) {
  const out = [];
  let colour = 0;
  for (const line of panel.lines) {
    const bySeries = view.series[line.chart];
    const names = line.series === null ? (bySeries ? [...bySeries.keys()].sort() : []) : [line.series];
    for (const name of names) {
      const color = COLORS[colour++ % COLORS.length];
      const rows = ((bySeries && bySeries.get(name)) || []).map(([x, y]) => [x, y * line.scale]);
      const label = line.label || name;
      out.push({ kind: "line", label, rows, color });
      const spread = line.spread && view.series[line.spread] && view.series[line.spread].get(name);
      if (spread && spread.length) {
        const sd = new Map(spread.map(([x, y]) => [x, y * line.scale]));
        const [lo, hi] = panel.y_range || [-Infinity, Infinity];  // a rate stays in 0-100 %
        const upper = [], lower = [];
        for (const [x, y] of rows) {
          if (!sd.has(x)) continue;
          upper.push([x, Math.min(y + sd.get(x), hi)]);
          lower.push([x, Math.max(y - sd.get(x), lo)]);
        }
        out.push({ kind: "upper", label: `${label} +SD`, rows: upper, color });
        out.push({ kind: "lower", label: `${label} −SD`, rows: lower, color });
      }
      if (line.reference !== null) {
        out.push({ kind: "ref", label: line.reference_label || `reference ${line.reference}`,
                   value: line.reference, color });
      }
    }
  }
  return out;
}

function panelOptions(panel, series, width) {
  const time = panel.x === "time";
  const scales = { x: { time } };
  if (panel.y_range) {
    const [lo, hi] = panel.y_range;
    scales.y = { range: (u, min, max) => [Math.min(lo, min ?? lo), Math.max(hi, max ?? hi)] };
  }
  const bands = [];
  const uSeries = [{}];
  series.forEach((s, i) => {
    if (s.kind === "line") {
      uSeries.push({ label: s.label, stroke: s.color, width: 2, spanGaps: true,
                     points: { show: !time } });
    } else if (s.kind === "ref") {
      uSeries.push({ label: s.label, stroke: s.color, width: 1.5, dash: [6, 4],
                     points: { show: false } });
    } else {
      uSeries.push({ label: s.label, stroke: s.color + "55", width: 0.5, spanGaps: true,
                     points: { show: false } });
      if (s.kind === "upper") bands.push({ series: [i + 1, i + 2], fill: s.color + "22" });
    }
  });
  return {
    title: panel.title, width, height: 210, legend: { live: false }, scales, bands,
    series: uSeries,
    axes: [{ label: time ? "" : "environment steps" }, { label: panel.unit, size: 60 }],
  };
}

function drawPanel(entry) {
  const { panel } = entry;
  const box = document.querySelector(`[data-panel="${panel.id}"]`);
  if (!box) return;
  const series = panelSeries(panel);
  const points = series.filter((s) => s.kind === "line").reduce((n, s) => n + s.rows.length, 0);
  box.dataset.points = String(points);
  box.dataset.references = String(series.filter((s) => s.kind === "ref").length);
  box.dataset.bands = String(series.filter((s) => s.kind === "upper").length);
  if (!points) return;
  const withRows = series.map((s) => (s.kind === "ref" ? [] : s.rows));
  const xs = [...new Set(withRows.flatMap((rows) => rows.map((r) => r[0])))];
  if (panel.x !== "time" && series.some((s) => s.kind === "ref")) xs.push(0);
  const data = alignTo([...new Set(xs)].sort((a, b) => a - b), series);
  const key = series.map((s) => s.kind + ":" + s.label).join("\n");
  if (!entry.plot || entry.key !== key) {
    if (entry.plot) entry.plot.destroy();
    box.innerHTML = "";
    const width = Math.max(box.clientWidth - 8, 300);
    entry.plot = new uPlot(panelOptions(panel, series, width), data, box);
    entry.key = key;
    const rows = box.querySelectorAll(".u-legend .u-series");
    const skip = rows.length - series.length;  // 1 where the legend has a row for x
    series.forEach((s, i) => {
      const row = rows[i + skip];
      if ((s.kind === "upper" || s.kind === "lower") && row) row.style.display = "none";
    });
  } else {
    entry.plot.setData(data);
  }
}

function alignTo(xs, series) {
  const index = new Map(xs.map((x, i) => [x, i]));
  const columns = series.map((s) => {
    if (s.kind === "ref") return xs.map(() => s.value);
    const col = new Array(xs.length).fill(null);
    for (const [x, y] of s.rows) col[index.get(x)] = y;
    return col;
  });
  return [xs, ...columns];
}

// ---- the episode view --------------------------------------------------------------------

function setFrames(frames) {
  const slider = document.getElementById("episode-slider");
  const following = view.frameShown === null || +slider.value >= view.frames.length - 1;
  view.frames = frames;
  slider.max = String(Math.max(frames.length - 1, 0));
  slider.disabled = frames.length < 2;
  if (!frames.length) return;
  const shown = frames.findIndex((f) => f.seq === view.frameShown);
  showFrame(following || shown < 0 ? frames.length - 1 : shown);
}

function showFrame(index) {
  const frame = view.frames[index];
  if (!frame) return;
  const slider = document.getElementById("episode-slider");
  const img = document.getElementById("episode-img");
  slider.value = String(index);
  view.frameShown = frame.seq;
  img.hidden = false;
  img.dataset.seq = String(frame.seq);
  img.dataset.version = String(frame.version);
  img.src = `frames/${encodeURIComponent(view.run)}/${frame.seq}.png`;
  document.getElementById("episode-caption").textContent =
    `weights v${frame.version} at env step ${frame.env_steps} (${index + 1} of ${view.frames.length}` +
    ` kept): ${frame.caption}`;
}

function setTiles() {
  const restarts = view.services.reduce((n, s) => n + s.restarts, 0);
  const alive = view.services.filter((s) => s.alive === true).length;
  const learner = view.services.find((s) => s.role === "learner");
  const tiles = [
    ["env steps", fmt(view.envSteps), false],
    ["services alive", `${alive} / ${view.services.length}`, alive < view.services.length],
    ["restarts", String(restarts), restarts > 0],
    ["learner updates/s", fmt(learner && learner.stats.updates_per_s), false],
    ["bad pictures dropped", String(view.framesRejected), view.framesRejected > 0],
  ];
  document.getElementById("health-tiles").innerHTML = tiles.map(([name, value, bad]) =>
    `<div class="tile${bad ? " bad" : ""}" data-tile="${escapeHtml(name)}"><div class="value">` +
    `${escapeHtml(value)}</div><div class="name">${escapeHtml(name)}</div></div>`).join("");
}

function setRuns(runs, current) {
  view.runs = runs;
  const select = document.getElementById("run-select");
  const names = [...select.options].map((o) => o.value);
  if (names.join("\n") !== runs.join("\n")) {
    select.innerHTML = "";
    for (const name of runs) select.add(new Option(name, name));
  }
  if (current) select.value = current;
}

function setCharts(charts) {
  const box = document.getElementById("charts");
  charts.forEach((chart, index) => {
    if (view.charts[chart.id]) return;
    view.charts[chart.id] = chart;
    const div = document.createElement("div");
    div.className = "chart";
    div.dataset.chart = chart.id;
    div.dataset.points = "0";
    div.innerHTML = `<div class="empty">${escapeHtml(chart.title)}: no data yet</div>`;
    const next = charts.slice(index + 1).map((c) => box.querySelector(`[data-chart="${c.id}"]`))
      .find((el) => el);
    box.insertBefore(div, next || null);
  });
}

function addPoints(points, live) {
  const now = Date.now();
  for (const [, chart, series, x, y, tNs] of points) {
    const bySeries = view.series[chart] || (view.series[chart] = new Map());
    let rows = bySeries.get(series);
    if (!rows) { rows = []; bySeries.set(series, rows); }
    rows.push([x, y]);
    view.dirty.add(chart);
    view.rawDirty.add(chart);
    if (live) view.lags.push(now - tNs / 1e6);
  }
  if (view.lags.length > LAG_KEEP) view.lags.splice(0, view.lags.length - LAG_KEEP);
  view.pointsReceived += points.length;
}

// uPlot wants one shared, sorted x array; series without a value at some x get null there.
function align(rowsPerSeries) {
  const xs = [...new Set(rowsPerSeries.flatMap((rows) => rows.map((r) => r[0])))];
  xs.sort((a, b) => a - b);
  const index = new Map(xs.map((x, i) => [x, i]));
  const columns = rowsPerSeries.map((rows) => {
    const col = new Array(xs.length).fill(null);
    for (const [x, y] of rows) col[index.get(x)] = y;
    return col;
  });
  return [xs, ...columns];
}

function options(chart, labels, width) {
  const time = chart.x === "time";
  return {
    title: chart.title, width, height: 200, legend: { live: false },
    scales: { x: { time } },
    series: [{}, ...labels.map((label, i) => ({
      label, stroke: COLORS[i % COLORS.length], width: 1.5, spanGaps: true,
      points: { show: !time },
    }))],
    axes: [{ label: time ? "" : "environment steps" }, { label: chart.y, size: 60 }],
  };
}

function draw() {
  const rawOpen = document.getElementById("raw").open;
  for (const id in view.panels) {
    const entry = view.panels[id];
    const charts = entry.panel.lines.flatMap((l) => [l.chart, l.spread]);
    if (charts.some((c) => c && view.dirty.has(c))) drawPanel(entry);
  }
  view.dirty.clear();
  for (const id of [...view.rawDirty]) {
    const chart = view.charts[id];
    const bySeries = view.series[id];
    const box = document.querySelector(`[data-chart="${id}"]`);
    if (!chart || !bySeries || !box) continue;
    box.dataset.points = String([...bySeries.values()].reduce((n, rows) => n + rows.length, 0));
    if (!rawOpen) continue;  // drawn when the raw section is opened
    view.rawDirty.delete(id);
    const labels = [...bySeries.keys()].sort();
    const data = align(labels.map((label) => bySeries.get(label)));
    let entry = view.plots[id];
    if (!entry || entry.labels.join("\n") !== labels.join("\n")) {
      if (entry) entry.plot.destroy();
      box.innerHTML = "";
      const width = Math.max(box.clientWidth - 8, 300);
      entry = { labels, plot: new uPlot(options(chart, labels, width), data, box) };
      view.plots[id] = entry;
    } else {
      entry.plot.setData(data);
    }
  }
  for (const id of [...view.rawDirty]) if (!view.charts[id]) view.rawDirty.delete(id);
}

function fmt(value) {
  if (value === null || value === undefined) return "-";
  if (typeof value === "number") return Number.isInteger(value) ? String(value) : value.toPrecision(4);
  return String(value);
}

function escapeHtml(text) {
  return String(text).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);
}

function setServices(services) {
  view.services = services;
  const body = document.querySelector("#services tbody");
  body.innerHTML = "";
  for (const s of services) {
    const state = s.alive === true ? "alive" : s.alive === false ? "dead" : "unknown";
    const row = document.createElement("tr");
    row.className = state;
    row.dataset.service = s.name;
    row.dataset.alive = String(s.alive);
    row.dataset.restarts = String(s.restarts);
    const numbers = (view.shown[s.role] || Object.keys(s.stats).slice(0, 5))
      .map((k) => `${k} ${fmt(s.stats[k])}`).join(" · ");
    const age = s.age_s === null ? "-" : `${s.age_s.toFixed(1)} s ago`;
    row.innerHTML = `<td>${escapeHtml(s.name)}</td><td class="state">${state}</td>` +
      `<td>${s.restarts}</td><td>${age}</td><td>${escapeHtml(numbers)}</td>`;
    body.appendChild(row);
  }
}

function setSummary() {
  const ev = view.lastEval;
  const metrics = Object.keys(ev).filter((k) => !["env_steps", "version", "time_ns"].includes(k));
  const shown = metrics.slice(0, 4).map((k) => `${k} ${fmt(ev[k])}`).join(", ");
  const sorted = view.lags.slice(-100).sort((a, b) => a - b);
  const lag = sorted.length ? ` · stats\u2192page lag ${Math.round(sorted[Math.floor(sorted.length / 2)])} ms` : "";
  document.getElementById("summary").textContent =
    `env steps ${view.envSteps}` + (shown ? ` · last eval (v${fmt(ev.version)}): ${shown}` : "") + lag;
}

document.getElementById("run-select").addEventListener("change", (e) => connect(e.target.value));
document.getElementById("episode-slider").addEventListener("input", (e) => showFrame(+e.target.value));
document.getElementById("raw").addEventListener("toggle", () => {
  for (const id in view.charts) view.rawDirty.add(id);
  draw();
});
setInterval(draw, 500);
connect(new URLSearchParams(location.search).get("run"));
