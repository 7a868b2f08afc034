// adfq-train dashboard: draws the server's snapshot and live updates (server-sent events).
// window.adfq holds the page's state, for people poking at it and for the browser test.
"use strict";

// matplotlib's default cycle, so the page's colours match `adfq-train plot`.
const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
                "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];
const LAG_KEEP = 2000;

const view = {
  run: null, charts: {}, order: [], series: {}, plots: {}, dirty: new Set(),
  services: [], runs: [], shown: {}, lastEval: {}, envSteps: 0, connected: false,
  snapshots: 0, updates: 0, pointsReceived: 0, lags: [],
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
  view.plots = {}; view.series = {}; view.charts = {}; view.order = [];
  document.getElementById("charts").innerHTML = "";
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
  if (body.services) setServices(body.services);
  view.lastEval = body.last_eval || {};
  view.envSteps = body.env_steps || 0;
  setSummary();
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
  for (const id of view.dirty) {
    const chart = view.charts[id];
    const bySeries = view.series[id];
    const box = document.querySelector(`[data-chart="${id}"]`);
    if (!chart || !bySeries || !box) continue;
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
    box.dataset.points = String(labels.reduce((n, l) => n + bySeries.get(l).length, 0));
  }
  view.dirty.clear();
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
setInterval(draw, 500);
connect(new URLSearchParams(location.search).get("run"));
