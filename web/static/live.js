// The live page: a trial being recorded, from the server's Server-Sent Events (web/live.py).
// Pitch and both PWM traces scroll on canvases; the newest camera frame, the link status and,
// with a mission, the path and the next waypoint. When the recording ends the page turns into
// the trial page. A file, not an inline script: the Content-Security-Policy allows no inline one.
"use strict";
(function () {
  const state = document.getElementById("live-state");
  if (!state) return;
  const WINDOW_S = 20; // seconds of history on the plots
  const KEEP_S = 40;
  const tel = []; // {t (s, host clock, ms resolution), pitch, left, right}
  const frames = []; // queued frame events, shown when the display clock reaches them
  const arrivals = []; // [arrival ms, wait ms] of recent batches
  let t0 = null; // log_time (ms) of the first sample: the plots' zero
  let delayMs = 800; // the display runs this far behind the wall clock (adapted)
  let path = [], plan = null, arena = null, target = null, ended = false;
  const img = document.getElementById("live-frame");
  let imgBusy = false;

  function ms(ns) { return ns / 1e6; }

  let prevNewest = null; // log_time (ms) of the newest sample before this batch
  function noteArrival(newestNs) {
    // The display must not pass the newest sample it has before the next batch comes: it runs
    // behind by the longest wait seen lately between a batch's newest sample and the next batch
    // (about the writer's chunk interval). A first batch (a file caught up) says nothing of it.
    const now = Date.now();
    const wait = prevNewest === null ? now - ms(newestNs) + 600 : now - prevNewest;
    prevNewest = ms(newestNs);
    arrivals.push([now, wait]);
    while (arrivals.length && arrivals[0][0] < now - 5000) arrivals.shift();
    delayMs = Math.max(...arrivals.map((a) => a[1])) + 100;
    document.getElementById("link-delay").textContent = ((now - ms(newestNs)) / 1000).toFixed(2);
  }

  function displayMs() { return Date.now() - delayMs; }

  const es = new EventSource(state.dataset.streamUrl);
  es.addEventListener("open", () => {
    if (!ended) state.textContent = state.dataset.stale || "Recording: receiving live data.";
  });
  es.addEventListener("error", () => {
    if (!ended) state.textContent = "Connection to the server lost; retrying…";
  });
  es.addEventListener("meta", (e) => {
    const m = JSON.parse(e.data);
    plan = m.plan && m.plan.waypoints_cm && m.plan.waypoints_cm.length ? m.plan : plan;
    arena = m.arena && m.arena.width_cm ? m.arena : arena;
    if (plan) document.getElementById("live-mission").hidden = false;
    else document.getElementById("live-target").textContent = "No mission in this trial: the path only.";
  });
  es.addEventListener("telemetry", (e) => {
    const batch = JSON.parse(e.data);
    if (!batch.length) return;
    for (const s of batch) {
      if (t0 === null) t0 = ms(s.log_time);
      tel.push({ t: ms(s.log_time), pitch: s.pitch_deg, left: s.pwm_left, right: s.pwm_right });
    }
    noteArrival(batch[batch.length - 1].log_time);
    const cut = ms(batch[batch.length - 1].log_time) - KEEP_S * 1000;
    while (tel.length && tel[0].t < cut) tel.shift();
    const c = document.getElementById("live-pitch");
    c.dataset.samples = String(Number(c.dataset.samples) + batch.length);
  });
  es.addEventListener("frame", (e) => { frames.push(JSON.parse(e.data)); });
  es.addEventListener("pose", (e) => {
    for (const p of JSON.parse(e.data)) if (p.x_cm !== null && p.y_cm !== null) path.push(p);
    if (path.length) document.getElementById("live-mission").hidden = false;
  });
  es.addEventListener("target", (e) => {
    target = JSON.parse(e.data);
    const d = target.e_d_cm;
    document.getElementById("live-target").textContent =
      "Next waypoint: number " + (target.waypoint_index + 1) + " at (" + target.x_cm.toFixed(0) +
      " cm, " + target.y_cm.toFixed(0) + " cm)" +
      (typeof d === "number" ? ", " + d.toFixed(1) + " cm away" : "") + "; planner: " + target.state + ".";
  });
  es.addEventListener("event", (e) => {
    const ul = document.getElementById("live-events");
    for (const ev of JSON.parse(e.data)) {
      const li = document.createElement("li");
      const t = t0 === null ? "" : ((ms(ev.log_time) - t0) / 1000).toFixed(1) + " s: ";
      li.textContent = t + ev.kind.replace(/_/g, " ") + " — " + ev.text + (ev.status ? " (" + ev.status + ")" : "");
      ul.appendChild(li);
    }
  });
  es.addEventListener("link", (e) => {
    const l = JSON.parse(e.data);
    for (const k of ["telemetry_hz", "camera_fps", "frames_ok", "lost_frames", "bad_checksum", "malformed", "reconnects"]) {
      const cell = document.getElementById("link-" + k);
      if (cell && l[k] !== undefined) cell.textContent = String(l[k]);
    }
    document.getElementById("link-connected").textContent = state.dataset.stale
      ? "no (not recording now)" : l.connected ? "yes" : "no (link down)";
  });
  es.addEventListener("warning", (e) => {
    for (const w of JSON.parse(e.data)) {
      const li = document.createElement("li");
      li.className = "warn";
      li.textContent = "file: " + w;
      document.getElementById("live-events").appendChild(li);
    }
  });
  es.addEventListener("finished", (e) => {
    const f = JSON.parse(e.data);
    ended = true;
    es.close();
    document.getElementById("live-badge").textContent = "ENDED";
    state.textContent = f.complete
      ? "The recording finished; opening the trial page…"
      : "The recording stopped: " + f.reason + ". Opening the trial page…";
    setTimeout(() => { window.location.replace(f.url); }, 1500);
  });

  img.addEventListener("load", () => { imgBusy = false; });
  img.addEventListener("error", () => { imgBusy = false; });

  function showFrame() {
    let pick = null;
    const now = ended ? Infinity : displayMs();
    while (frames.length && ms(frames[0].log_time) <= now) pick = frames.shift();
    if (pick === null || imgBusy) return;
    imgBusy = true;
    img.dataset.n = String(pick.n);
    img.src = pick.url;
    document.getElementById("live-frame-note").textContent =
      "Frame " + pick.n + (t0 === null ? "" : " at " + ((ms(pick.log_time) - t0) / 1000).toFixed(1) + " s");
  }

  function setup(c) {
    const w = c.clientWidth, h = c.clientHeight, r = window.devicePixelRatio || 1;
    if (c.width !== Math.round(w * r) || c.height !== Math.round(h * r)) {
      c.width = Math.round(w * r); c.height = Math.round(h * r);
    }
    const g = c.getContext("2d");
    g.setTransform(r, 0, 0, r, 0, 0);
    g.clearRect(0, 0, w, h);
    return [g, w, h];
  }

  function niceStep(raw) { // 1, 2 or 5 times a power of ten
    const p = Math.pow(10, Math.floor(Math.log10(raw)));
    const f = raw / p;
    return (f <= 1 ? 1 : f <= 2 ? 2 : f <= 5 ? 5 : 10) * p;
  }

  function plot(id, series, fixed) {
    const c = document.getElementById(id);
    const [g, w, h] = setup(c);
    const L = 48, R = 8, T = 8, B = 22; // room for the axes' numbers
    const right = displayMs(), left = right - WINDOW_S * 1000;
    const shown = tel.filter((s) => s.t >= left && s.t <= right);
    let lo = fixed ? fixed[0] : Infinity, hi = fixed ? fixed[1] : -Infinity;
    if (!fixed) {
      for (const s of shown) for (const k of series) { lo = Math.min(lo, s[k.key]); hi = Math.max(hi, s[k.key]); }
      if (!isFinite(lo)) { lo = -5; hi = 5; }
      const pad = Math.max(1, (hi - lo) * 0.1); lo -= pad; hi += pad;
    }
    const x = (t) => L + ((t - left) / (right - left)) * (w - L - R);
    const y = (v) => T + (1 - (v - lo) / (hi - lo)) * (h - T - B);
    g.strokeStyle = "#ccc"; g.fillStyle = "#555"; g.font = "11px system-ui,sans-serif"; g.lineWidth = 1;
    const step = niceStep((hi - lo) / 4);
    for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
      g.beginPath(); g.moveTo(L, y(v)); g.lineTo(w - R, y(v)); g.stroke();
      g.fillText(Number(v.toFixed(6)).toString(), 2, y(v) + 4);
    }
    if (t0 !== null) {
      const first = Math.ceil((left - t0) / 5000) * 5;
      for (let s = first; t0 + s * 1000 <= right; s += 5) {
        g.fillText(s + " s", x(t0 + s * 1000) - 8, h - 6);
      }
    }
    for (const k of series) {
      g.strokeStyle = k.color; g.lineWidth = k.width; g.setLineDash(k.dash);
      g.beginPath();
      shown.forEach((s, i) => { if (i) g.lineTo(x(s.t), y(s[k.key])); else g.moveTo(x(s.t), y(s[k.key])); });
      g.stroke();
    }
    g.setLineDash([]);
    c.dataset.tRight = t0 === null ? "" : ((right - t0) / 1000).toFixed(2);
    c.dataset.shown = String(shown.length);
  }

  function drawPath() {
    const box = document.getElementById("live-mission");
    if (box.hidden) return;
    const c = document.getElementById("live-path");
    const [g, w, h] = setup(c);
    const W = (arena && arena.width_cm) || 244, H = (arena && arena.height_cm) || 244;
    const sx = (v) => (v / W) * w, sy = (v) => (v / H) * h; // image orientation: y down
    g.strokeStyle = "#999"; g.strokeRect(0, 0, w, h);
    if (plan) {
      const pts = (plan.start_cm ? [plan.start_cm] : []).concat(plan.waypoints_cm);
      g.strokeStyle = "#2ca02c"; g.setLineDash([4, 4]); g.beginPath();
      pts.forEach((p, i) => { if (i) g.lineTo(sx(p[0]), sy(p[1])); else g.moveTo(sx(p[0]), sy(p[1])); });
      g.stroke(); g.setLineDash([]);
      g.fillStyle = "#2ca02c";
      plan.waypoints_cm.forEach((p, i) => { g.fillText(String(i + 1), sx(p[0]) + 5, sy(p[1]) - 5); g.fillRect(sx(p[0]) - 2, sy(p[1]) - 2, 4, 4); });
    }
    g.strokeStyle = "#1f77b4"; g.lineWidth = 2; g.beginPath();
    path.forEach((p, i) => { if (i) g.lineTo(sx(p.x_cm), sy(p.y_cm)); else g.moveTo(sx(p.x_cm), sy(p.y_cm)); });
    g.stroke(); g.lineWidth = 1;
    if (path.length) {
      const p = path[path.length - 1];
      g.fillStyle = "#1f77b4"; g.beginPath(); g.arc(sx(p.x_cm), sy(p.y_cm), 5, 0, 7); g.fill();
    }
    if (target) {
      g.strokeStyle = "#d62728"; g.lineWidth = 2; g.beginPath();
      g.arc(sx(target.x_cm), sy(target.y_cm), 9, 0, 7); g.stroke(); g.lineWidth = 1;
    }
  }

  let last = 0;
  function frame(ts) {
    if (ts - last >= 40) { // 25 redraws a second
      last = ts;
      plot("live-pitch", [{ key: "pitch", color: "#1f77b4", width: 1.5, dash: [] }], null);
      plot("live-pwm", [
        { key: "left", color: "#6baed6", width: 4, dash: [] },
        { key: "right", color: "#b30000", width: 1.5, dash: [7, 5] },
      ], [-255, 255]);
      drawPath();
      showFrame();
    }
    window.requestAnimationFrame(frame);
  }
  window.requestAnimationFrame(frame);
})();
