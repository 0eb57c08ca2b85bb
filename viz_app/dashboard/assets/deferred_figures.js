/* The first load's plots below the role plot and the map (timeline, attention heatmaps and
   bars). The layout carries their figures in the store "deferred-figures" and a placeholder in
   each graph (layout.meta "mcrr-deferred"); they are handed to their graphs after the page's
   first frame, so the role plot and the map are on screen without waiting for ~250 ms of
   Plotly drawing. A graph that a callback has already given a figure keeps it. */
(function () {
  var META = "mcrr-deferred";   // app.DEFERRED_META

  var WAIT_MS = 10000;   // the role plot not drawn by then (an error): hand them over anyway

  function handOver(figs) {
    Object.keys(figs).forEach(function (id) {
      var gd = document.querySelector("#" + id + " .js-plotly-plot");
      var shown = gd && gd.layout ? gd.layout.meta : META;   // not drawn yet: the placeholder
      if (shown === META) window.dash_clientside.set_props(id, { figure: figs[id] });
    });
  }

  function drawDeferred(figs) {
    var nu = window.dash_clientside.no_update;
    if (!figs) return nu;
    var t0 = performance.now();
    // dcc.Graph is loaded on demand: wait for the role plot and the map to be drawn, let the
    // browser paint that frame, then hand the other figures to their graphs
    (function waitFirstPlot() {
      var drawn = ["role-graph", "map-graph"].every(function (id) {
        var gd = document.querySelector("#" + id + " .js-plotly-plot");
        return gd && gd._fullLayout;
      });
      if (!drawn && performance.now() - t0 < WAIT_MS) { requestAnimationFrame(waitFirstPlot); return; }
      requestAnimationFrame(function () { setTimeout(function () { handOver(figs); }, 0); });
    })();
    return nu;
  }

  window.dash_clientside = Object.assign({}, window.dash_clientside);
  window.dash_clientside.mcrr = Object.assign({}, window.dash_clientside.mcrr, { drawDeferred: drawDeferred });
})();
