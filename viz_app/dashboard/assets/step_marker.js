/* The current-step marker of the three time plots (cluster timeline, entity and mixer attention
   heatmaps), drawn as a thin HTML line over each plot and moved in the browser.

   Moving a Plotly shape instead (a dash Patch, or Plotly.relayout) re-renders the heatmap:
   ~30 ms per plot in headless Chromium, 3 plots per step. This costs well under 1 ms. The line
   is placed from the plot's own x axis (_fullLayout.xaxis) and re-placed after every redraw
   (zoom, resize, new figure) through the plotly_afterplot event. */
(function () {
  var GRAPHS = ["timeline-graph", "attn-heat", "mixer-heat"];
  var current = 0;

  function place(gd) {
    var fl = gd._fullLayout;
    if (!fl || !fl.xaxis || !fl.xaxis.l2p || !gd.data || !gd.data.length) {
      var old = gd.querySelector(":scope > .step-marker");
      if (old) old.style.display = "none";
      return;
    }
    var xa = fl.xaxis, m = gd.querySelector(":scope > .step-marker");
    if (!m) {
      m = document.createElement("div");
      m.className = "step-marker";
      gd.appendChild(m);
    }
    var x = xa._offset + xa.l2p(current);
    var inside = x >= xa._offset - 1 && x <= xa._offset + xa._length + 1;
    m.style.display = inside ? "block" : "none";
    m.style.left = x + "px";
    m.style.top = fl.margin.t + "px";
    m.style.height = Math.max(0, fl.height - fl.margin.t - fl.margin.b) + "px";
    m.dataset.step = String(current);
  }

  function markAll() {
    GRAPHS.forEach(function (id) {
      var gd = document.querySelector("#" + id + " .js-plotly-plot");
      if (!gd) return;
      if (!gd._mcrrHooked && gd.on) {
        gd.on("plotly_afterplot", function () { place(gd); });
        gd._mcrrHooked = true;
      }
      place(gd);
    });
  }

  // called by step_view.js with every step drawn
  window.mcrrMarkStep = function (step) {
    current = Number(step) || 0;
    markAll();
  };

  /* A time plot drawn anew (the page's first load, a tab shown again: dcc.Tabs mounts a tab's
     plots afresh) gets its marker at once, at the step on screen, not at the next step change. */
  function shownStep() {
    var el = document.getElementById("step-label");
    var m = el && /step (\d+) \//.exec(el.textContent || "");
    return m ? Number(m[1]) : current;
  }
  function hookNew() {
    var fresh = GRAPHS.some(function (id) {
      var gd = document.querySelector("#" + id + " .js-plotly-plot");
      return gd && !gd._mcrrHooked;
    });
    if (fresh) { current = shownStep(); markAll(); }
  }
  function watch() {
    new MutationObserver(hookNew).observe(document.body, { childList: true, subtree: true });
    hookNew();
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", watch);
  else watch();
})();
