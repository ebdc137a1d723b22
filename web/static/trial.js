// The trial page's camera slider: show the frame nearest the chosen robot time.
// A file, not an inline script, so the Content-Security-Policy allows no inline script.
"use strict";
(function () {
  const s = document.getElementById("frame-t");
  if (!s) return;
  const url = s.dataset.frameUrl;
  s.addEventListener("change", () => {
    document.getElementById("frame-label").textContent = s.value + " s";
    document.getElementById("frame").src = url + "?t=" + encodeURIComponent(s.value);
  });
})();
