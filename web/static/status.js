// The trials page's indexing progress: "analysed M of N", from /api/status every second.
// When every trial is analysed, the page reloads once to show the metrics that came in.
// A file, not an inline script, so the Content-Security-Policy allows no inline script.
"use strict";
(function () {
  const el = document.getElementById("index-status");
  if (!el) return;
  const shown = Number(el.dataset.analysed);
  const total = Number(el.dataset.trials);
  if (shown >= total) return; // nothing to wait for
  const fmt = (n) => n.toLocaleString("en");
  async function poll() {
    let s;
    try {
      const r = await fetch("/api/status", { credentials: "same-origin" });
      if (!r.ok) throw new Error(String(r.status));
      s = await r.json();
    } catch (e) {
      setTimeout(poll, 3000); // the server restarting: try again later
      return;
    }
    el.dataset.analysed = String(s.analysed);
    el.dataset.trials = String(s.trials);
    if (s.analysed >= s.trials) {
      el.textContent = "all " + fmt(s.trials) + " analysed";
      location.reload();
      return;
    }
    el.textContent = "analysed " + fmt(s.analysed) + " of " + fmt(s.trials) +
      "; metrics fill in as the trials are analysed";
    setTimeout(poll, 1000);
  }
  setTimeout(poll, 1000);
})();
