// skydrift live fleet page: renders /events (Server-Sent Events) into the vehicle table.
// Every value from the monitor goes in through textContent, never innerHTML.
"use strict";

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined && text !== null) e.textContent = String(text);
  return e;
}

function fmt(x, digits) {
  return (typeof x === "number" && isFinite(x)) ? x.toFixed(digits) : "\u2013";
}

function clock(tUnix) {
  return (typeof tUnix === "number") ? new Date(tUnix * 1000).toLocaleTimeString() : "";
}

function driftCell(v) {
  const td = el("td", "num");
  const bar = el("span", "bar");
  const fill = el("span");
  const r = (typeof v.ratio === "number") ? v.ratio : null;
  if (r !== null) {
    fill.style.width = Math.min(100, 50 * r).toFixed(1) + "%";
    if (r > 1) fill.className = "over"; else if (r > 0.8) fill.className = "high";
  } else {
    fill.style.width = "0";
  }
  const tick = el("i");
  tick.style.left = "50%";
  bar.append(fill, tick);
  // the test nearest to firing, its value and level: CUSUM S / h or the excess / its limit (default
  // rule), SD / T (paper rule): the bar is their ratio
  const names = {cusum: "S", limit: "excess", threshold: "SD"};
  const own = typeof v.statistic === "number" && typeof v.limit === "number";
  const label = own ? (names[v.test] || "") : "SD";
  const pair = own ? [v.statistic, v.limit] : [v.sd, v.threshold];
  td.append(bar, document.createTextNode(" " + (label ? label + " " : "") + fmt(pair[0], 3) + " / " + fmt(pair[1], 3)));
  td.dataset.ratio = r === null ? "" : r.toFixed(4);
  return td;
}

function warningCell(w) {
  const td = el("td");
  if (!w) { td.append(el("span", "muted", "none")); return td; }
  td.append(el("div", "alert", w.text || "warning"));
  const parts = [];
  if (typeof w.t_s === "number") parts.push("t = " + w.t_s.toFixed(1) + " s");
  if (typeof w.decision === "string" && w.decision) parts.push(w.decision);
  else if (typeof w.sd === "number" && typeof w.threshold === "number") parts.push("SD " + w.sd.toFixed(3) + " > T " + w.threshold.toFixed(3));
  if (w.group) parts.push(w.group);
  td.append(el("div", "muted", parts.join(" \u00b7 ")));
  return td;
}

function linkText(link) {
  if (link === null || link === undefined) return "";
  if (typeof link === "object") return Object.entries(link).map(([k, v]) => k + " " + (typeof v === "number" ? fmt(v, 1) : v)).join(", ");
  return String(link);
}

function notesText(v) {
  const out = [];
  if (v.not_scored_reason) out.push("not scored: " + v.not_scored_reason);
  if (Array.isArray(v.notes)) out.push(...v.notes.map(String)); else if (v.notes) out.push(String(v.notes));
  return out.join("; ");
}

function render(s) {
  const body = document.getElementById("vehicles");
  const rows = [];
  for (const v of s.vehicles) {
    const tr = el("tr");
    tr.id = "vehicle-" + v.sysid;
    tr.dataset.sysid = v.sysid;
    tr.dataset.state = v.state || "unknown";
    tr.append(el("td", "num", "#" + v.sysid));
    const st = el("td");
    st.append(el("span", "state " + String(v.state || "unknown").replace(/[^a-z_]/gi, "_").toLowerCase(), v.state || "unknown"));
    tr.append(st, driftCell(v), el("td", "num samples", v.samples), el("td", "num warnings", v.warnings),
              el("td", "muted", linkText(v.link)), warningCell(v.last_warning), el("td", "muted", notesText(v)));
    rows.push(tr);
  }
  if (!rows.length) {
    const tr = el("tr"); tr.id = "empty";
    const td = el("td", "muted", "no vehicle yet"); td.colSpan = 8; tr.append(td); rows.push(tr);
  }
  body.replaceChildren(...rows);
  const ev = document.getElementById("events");
  ev.replaceChildren(...s.events.map(e => el("li", e.kind === "warning" ? "warning" : "",
    clock(e.t_unix_s) + "  " + (e.sysid === null || e.sysid === undefined ? "" : "#" + e.sysid + "  ") + e.kind + ": " + e.text)));
  document.getElementById("updated").textContent = "updated " + (clock(s.t_unix_s) || new Date().toLocaleTimeString());
  document.getElementById("latency").textContent = (typeof s.latency_p99_ms === "number") ? " \u00b7 latency p99 " + s.latency_p99_ms.toFixed(1) + " ms" : "";
  document.body.dataset.version = s.version;
}

function connect() {
  const conn = document.getElementById("conn");
  const src = new EventSource("events");
  src.onopen = () => { conn.textContent = "live"; conn.className = "live"; };
  src.onmessage = (m) => render(JSON.parse(m.data));
  src.onerror = () => { conn.textContent = "connection lost, retrying"; conn.className = "lost"; };
}

connect();
