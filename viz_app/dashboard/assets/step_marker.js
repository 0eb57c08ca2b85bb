/* The current-step marker of the three time plots (cluster timeline, entity and mixer attention
   heatmaps), drawn as a thin HTML line over each plot and moved in the browser.

   Moving a Plotly shape instead (a dash Patch, or Plotly.relayout) re-renders the heatmap:
   ~30 ms per plot in headless Chromium, 3 plots per step. This costs well under 1 ms. The line
   is placed from the plot's own x axis (_fullLayout.xaxis) and re-placed after every redraw
   (zoom, resize, new figure) through the plotly_afterplot event. */
(function () {
  var GRAPHS = ["timeline-graph", "attn-heat", "mixer-heat"];
  var current = 0;
  var agent = null;   // the inspected agent, whose timeline row name is marked "▶ "

  /* The timeline's row names mark the inspected agent (figures.timeline_row_names). An agent
     change relabels the rows here instead of the server re-sending the timeline, whose redraw
     costs ~50 ms: the tick texts are rewritten in place, in the figure's layout (for Plotly's
     later redraws: zoom, resize) and in the drawn labels. Not Plotly.relayout: dcc.Graph answers
     its relayout event by drawing its own, unmarked, figure again. */
  function markRow(gd) {
    var ya = gd.layout && gd.layout.yaxis;
    if (agent === null || !ya || !Array.isArray(ya.ticktext)) return;
    var plain = function (t) { return String(t).replace(/^\u25b6 /, ""); };
    var names = ya.ticktext.map(function (t, i) { return i === agent ? "\u25b6 " + plain(t) : plain(t); });
    if (names.join("\n") === ya.ticktext.join("\n")) return;
    ya.ticktext = names;
    var full = gd._fullLayout && gd._fullLayout.yaxis;
    if (full) full.ticktext = names;
    var byName = {};
    names.forEach(function (n) { byName[plain(n)] = n; });
    gd.querySelectorAll(".yaxislayer-above .ytick text").forEach(function (el) {
      var n = byName[plain(el.getAttribute("data-unformatted") || el.textContent)];
      if (n !== undefined) { el.textContent = n; el.setAttribute("data-unformatted", n); }
    });
  }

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
        gd.on("plotly_afterplot", function () { place(gd); if (id === "timeline-graph") markRow(gd); });
        gd._mcrrHooked = true;
      }
      place(gd);
      if (id === "timeline-graph") markRow(gd);
    });
  }

  // called by step_view.js with every step drawn, with the inspected agent
  window.mcrrMarkStep = function (step, inspected) {
    current = Number(step) || 0;
    if (typeof inspected === "number") agent = inspected;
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
