// The wetwell dashboard page: polls the JSON endpoints and draws with plotly.js (served locally).
"use strict";
const CFG = JSON.parse(document.body.dataset.config);
const LV = CFG.levels;
const $ = (id) => document.getElementById(id);
const fmt = (x, d) => (x === null || x === undefined || !isFinite(x) ? "–" : Number(x).toFixed(d));
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);
// plotly.js (4.8 MB) loads in parallel: the numbers are on the page before it is parsed.
const plotlyLoaded = new Promise((resolve, reject) => {
  const s = document.createElement("script");
  s.src = "/static/plotly.min.js";
  s.onload = resolve;
  s.onerror = () => reject(new Error("plotly.min.js did not load"));
  document.head.appendChild(s);
});
let lastStep = null;
let fetchedAt = 0;
let lastAge = null;
let lastNow = null;

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (r.status === 401) { window.location = "/login"; throw new Error("login required"); }
  if (!r.ok) throw new Error(url + ": HTTP " + r.status);
  return r.json();
}

// Level lines and the band, as shapes across the whole x range.
function levelShapes(yref) {
  const line = (y, color, dash) => ({ type: "line", xref: "paper", x0: 0, x1: 1, yref, y0: y, y1: y, line: { color, width: 1.5, dash } });
  return [
    { type: "rect", xref: "paper", x0: 0, x1: 1, yref, y0: LV.band_low_m, y1: LV.band_high_m, fillcolor: "rgba(29,122,58,0.08)", line: { width: 0 }, layer: "below" },
    line(LV.setpoint_m, "#7d8896", "dot"),
    line(LV.alarm_m, "#b26a00", "dash"),
    line(LV.overflow_m, "#b3261e", "solid"),
  ];
}
const levelNotes = (yref) => [
  ["band", LV.band_low_m], ["set-point", LV.setpoint_m], ["alarm", LV.alarm_m], ["overflow", LV.overflow_m],
].map(([t, y]) => ({ xref: "paper", x: 1, xanchor: "right", yref, y, yanchor: "bottom", text: t, showarrow: false, font: { size: 10, color: "#5b6675" } }));

const baseLayout = (title) => ({
  title: { text: title, font: { size: 14 } }, margin: { l: 50, r: 15, t: 32, b: 30 },
  showlegend: true, legend: { orientation: "h", y: -0.15, font: { size: 11 } }, xaxis: { type: "date" },
});

function fallbackMarkers(w, yKey, yref) {
  const x = [], y = [];
  for (let i = 0; i < w.step.length; i++) if (w.fallback[i]) { x.push(w.time_utc[i]); y.push(w[yKey][i]); }
  return { x, y, mode: "markers", type: "scatter", name: "fallback (rules)", marker: { color: "#b3261e", size: 6, symbol: "x" }, yaxis: yref };
}

function drawLevel(w) {
  const traces = [
    { x: w.time_utc, y: w.level_m, type: "scatter", mode: "lines", name: "level [m]", line: { color: "#1f5fa8", width: 2 } },
    fallbackMarkers(w, "level_m", "y"),
  ];
  const layout = baseLayout(`Tank level, last ${CFG.window_h} h`);
  layout.yaxis = { title: "m", range: [LV.bottom_m, LV.overflow_m + 0.3] };
  layout.shapes = levelShapes("y");
  layout.annotations = levelNotes("y");
  Plotly.react("chart-level", traces, layout, { displaylogo: false, responsive: true });
  if (!performance.getEntriesByName("charts-drawn").length) performance.mark("charts-drawn");
}

// The forecast fan: the logged quantile rows, paired outside-in (lowest with highest, ...).
function fanTraces(now) {
  const fc = now.forecast_m3h;
  if (!fc || !fc.length) return [];
  const n = fc.length, H = fc[0].length;
  const t0 = Date.parse(now.time_utc), dt = now.forecast_step_s * 1000;
  const x = Array.from({ length: H }, (_, k) => new Date(t0 + (k + 1) * dt).toISOString());
  const q = CFG.quantiles && CFG.quantiles.length === n ? CFG.quantiles : null;
  const label = (i) => (q ? "q" + Math.round(q[i] * 100) : `row ${i + 1}/${n}`);
  const out = [];
  for (let i = 0; i < Math.floor(n / 2); i++) {
    const alpha = 0.15 + 0.25 * (i / Math.max(1, Math.floor(n / 2) - 1 || 1));
    out.push({ x, y: fc[i], type: "scatter", mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "y", meta: "fan", name: label(i) });
    out.push({ x, y: fc[n - 1 - i], type: "scatter", mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: `rgba(178,106,0,${alpha})`, meta: "fan", name: `forecast ${label(i)}–${label(n - 1 - i)}` });
  }
  if (n % 2 === 1) out.push({ x, y: fc[(n - 1) / 2], type: "scatter", mode: "lines", line: { color: "#b26a00", width: 2 }, meta: "fan", name: `forecast ${label((n - 1) / 2)}` });
  return out;
}

function drawIntake(w, now) {
  const traces = [{ x: w.time_utc, y: w.inflow_m3h, type: "scatter", mode: "lines", name: "intake [m³/h]", line: { color: "#1f5fa8", width: 1.5 } }, ...fanTraces(now)];
  const layout = baseLayout(now.forecast_m3h ? "Intake and the forecast issued at this step" : "Intake (no forecast logged at this step)");
  layout.yaxis = { title: "m³/h", rangemode: "tozero" };
  Plotly.react("chart-intake", traces, layout, { displaylogo: false, responsive: true });
}

function setBadge(el, text, cls) { el.textContent = text; el.className = "badge " + cls; }

function renderNow(data) {
  const now = data.now;
  if (!now) { $("reason-now").textContent = "the log has no steps yet"; return; }
  document.body.dataset.step = now.step;
  const lvl = $("level-now");
  lvl.textContent = fmt(now.level_m, 2);
  lvl.dataset.value = now.level_m === null ? "" : String(now.level_m);
  if (!performance.getEntriesByName("level-shown").length) performance.mark("level-shown");
  $("inflow-now").textContent = fmt(now.inflow_m3h, 0);
  $("power-now").textContent = fmt(now.total_power_kw, 1);
  $("step-now").textContent = now.step;
  $("time-now").textContent = now.time_utc.replace("T", " ").replace("Z", " UTC");
  $("reason-now").textContent = now.reason || "no override: the policy's set-points, within limits";
  const who = now.shadow ? `${now.in_charge} (shadow: nothing written)` : now.in_charge;
  setBadge($("in-charge"), "in charge: " + who, now.fallback ? "bad" : "ok");
  $("in-charge").dataset.fallback = now.fallback ? "1" : "0";
  const stale = now.age_s > Math.max(3 * CFG.step_s / now.speedup, 10);
  if (!now.connected) setBadge($("connection"), "SCADA: connection lost", "bad");
  else if (stale) setBadge($("connection"), "no new step: is the service running?", "warn");
  else setBadge($("connection"), "SCADA: connected", "ok");
  lastAge = now.age_s; fetchedAt = Date.now(); lastNow = now;
  renderAge();

  const rows = [];
  for (let i = 0; i < CFG.pumps.length; i++) {
    const on = now.online ? now.online[i] : null, p = now.power_kw ? now.power_kw[i] : null, f = now.freq_hz ? now.freq_hz[i] : null;
    rows.push(`<tr data-pump="${i}"><td>${esc(CFG.pumps[i])}</td><td>${on === null ? "–" : on ? "yes" : "NO"}</td><td>${p === null ? "–" : p > 0 ? "running" : "stopped"}</td><td>${fmt(f, 1)}</td><td>${fmt(p, 1)}</td><td class="starts-today">–</td><td class="run-today">–</td><td class="run-week">–</td></tr>`);
  }
  $("pumps").tBodies[0].innerHTML = rows.join("");
  $("overrides").tBodies[0].innerHTML = now.overrides.map((o) =>
    `<tr class="${o.fallback ? "fallback" : ""}"><td>${o.step}</td><td>${esc(o.time_utc.slice(0, 19).replace("T", " "))}</td><td>${o.fallback ? "fallback (rules)" : esc(now.policy)}</td><td>${esc(o.reason)}</td></tr>`).join("")
    || `<tr><td colspan="4">none in the last 7 days</td></tr>`;
  if (data.recent) plotlyLoaded.then(() => { drawLevel(data.recent); drawIntake(data.recent, now); });
}

function renderAge() {
  const now = lastNow;
  if (lastAge === null) return;
  const age = lastAge + (Date.now() - fetchedAt) / 1000;
  const oldest = now && now.oldest_reading_age_s !== null ? `, oldest reading ${fmt(now.oldest_reading_age_s, 0)} s` : "";
  $("age").textContent = `last step ${fmt(age, 0)} s ago${oldest}`;
}

function renderSummary(s) {
  const [d, w] = s.periods;
  if (!d) return;
  const r = s.rules;
  $("rules-head").hidden = !r;
  const row = (name, dv, wv, rv, digits) => `<tr><td>${name}</td><td>${fmt(dv, digits)}</td><td>${fmt(wv, digits)}</td>${r ? `<td>${fmt(rv, digits)}</td>` : ""}</tr>`;
  $("summary").tBodies[0].innerHTML = [
    row("hours logged", d.hours, w.hours, null, 1),
    row("energy [kWh]", d.energy_kwh, w.energy_kwh, r && r.energy_kwh_per_day, 0),
    row("kWh/m³", d.kwh_per_m3, w.kwh_per_m3, r && r.kwh_per_m3, 4),
    row("alarm records", d.alarm_records, w.alarm_records, r && r.alarm_records_per_day, 0),
    row("overflow records", d.overflow_records, w.overflow_records, null, 0),
    row("pump starts", d.starts, w.starts, null, 0),
    row("starts per day", d.starts_per_day, w.starts_per_day, r && r.starts_per_day, 1),
    row("takeovers by the rules", d.takeovers, w.takeovers, null, 0),
    row("steps under fallback", d.fallback_steps, w.fallback_steps, null, 0),
  ].join("");
  $("summary-note").textContent = (r ? `Rules: ${r.source}. ` : "") + "No tariff in the station file: energy only, no cost.";
  for (const tr of $("pumps").tBodies[0].rows) {
    const i = Number(tr.dataset.pump);
    tr.querySelector(".starts-today").textContent = d.pump_starts[i];
    tr.querySelector(".run-today").textContent = fmt(d.pump_run_h[i], 1);
    tr.querySelector(".run-week").textContent = fmt(w.pump_run_h[i], 1);
  }
}

function renderEvents(e) {
  $("events").tBodies[0].innerHTML = e.events.slice(0, 12).map((v) =>
    `<tr><td>${esc(v.time_utc.slice(0, 19).replace("T", " "))}</td><td>${v.step ?? "–"}</td><td>${esc(v.kind)}</td><td>${esc(v.detail)}</td></tr>`).join("");
}

// History: any window; zooming or panning the chart asks the server for that window again.
let histBusy = false;
async function loadHistory(start, end) {
  if (histBusy) return;
  histBusy = true;
  try {
    await plotlyLoaded;
    const w = await getJSON(`/api/history?start=${encodeURIComponent(start)}&end=${encodeURIComponent(end)}`);
    const traces = [
      { x: w.time_utc, y: w.level_m, type: "scatter", mode: "lines", name: "level [m]", line: { color: "#1f5fa8" }, yaxis: "y" },
      fallbackMarkers(w, "level_m", "y"),
      { x: w.time_utc, y: w.inflow_m3h, type: "scatter", mode: "lines", name: "intake [m³/h]", line: { color: "#4a8d3c" }, yaxis: "y2" },
      { x: w.time_utc, y: w.total_power_kw, type: "scatter", mode: "lines", name: "power [kW]", line: { color: "#7a3f9d" }, yaxis: "y3" },
    ];
    const layout = baseLayout("Log window");
    layout.grid = { rows: 3, columns: 1, roworder: "top to bottom" };
    layout.xaxis = { type: "date", range: [start, end] };
    layout.yaxis = { title: "m", domain: [0.68, 1] };
    layout.yaxis2 = { title: "m³/h", domain: [0.35, 0.63] };
    layout.yaxis3 = { title: "kW", domain: [0, 0.3] };
    layout.shapes = levelShapes("y");
    layout.annotations = levelNotes("y");
    await Plotly.react("chart-history", traces, layout, { displaylogo: false, responsive: true });
    $("hist-note").textContent = `${w.step.length} points` + (w.bucket_steps > 1 ? `, every ${w.bucket_steps}th step (zoom in for every step)` : ", every step") + ` · query ${fmt(w.query_ms, 1)} ms`;
  } finally { histBusy = false; }
}

const toLocalInput = (iso) => iso.slice(0, 16);
const fromInput = (v) => v + ":00Z";
$("hist-form").addEventListener("submit", (ev) => { ev.preventDefault(); loadHistory(fromInput($("hist-start").value), fromInput($("hist-end").value)); });

async function tick() {
  try {
    const data = await getJSON(`/api/now?hours=${CFG.window_h}`);
    renderNow(data);
    if (data.now && data.now.step !== lastStep) {
      const first = lastStep === null;
      lastStep = data.now.step;
      renderSummary(await getJSON("/api/summary"));
      renderEvents(await getJSON("/api/events?limit=12"));
      if (first) {
        const end = new Date(Date.parse(data.now.time_utc) + 60000).toISOString();
        // The last 24 h, or the whole log when it is shorter.
        const start = new Date(Math.max(Date.parse(end) - 24 * 3600 * 1000, Date.parse(data.now.first_time_utc) - 60000)).toISOString();
        $("hist-start").value = toLocalInput(start); $("hist-end").value = toLocalInput(end);
        await loadHistory(start, end);
        await plotlyLoaded;
        const gd = $("chart-history");
        gd.on("plotly_relayout", (ev) => {
          const a = ev["xaxis.range[0]"], b = ev["xaxis.range[1]"];
          if (a && b) {
            const s = new Date(a.replace(" ", "T") + "Z").toISOString(), e = new Date(b.replace(" ", "T") + "Z").toISOString();
            $("hist-start").value = toLocalInput(s); $("hist-end").value = toLocalInput(e);
            loadHistory(s, e);
          }
        });
      }
    }
  } catch (err) {
    setBadge($("connection"), "dashboard: " + err.message, "bad");
  }
  setTimeout(tick, CFG.poll_ms);
}

$("station").textContent = CFG.station;
$("report-link").hidden = !CFG.report;
$("logout-link").hidden = !CFG.login;
setInterval(renderAge, 1000);
tick();
