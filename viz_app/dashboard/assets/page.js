/* Page-wide behaviour of the dashboard that needs no server round trip:

   - keys: left / right step, space play / pause, [ and ] previous / next recording; never while
     a text field (or a dropdown's search box) has focus;
   - key presses are coalesced: at most one step request is in flight; a held key moves a target
     and the newest target is asked for as soon as the previous answer is drawn, so answers
     always arrive in order and the page ends on the step the user asked for;
   - Play asks for the next step every PLAY_MS (8 a second) without waiting for the draws, so a
     slow machine skips frames instead of queueing them;
   - the URL follows the view (history.replaceState: no reload, no history entry per step);
   - SVG / PNG downloads of each figure at a fixed size (the .dl-btn buttons).

   The step shown is read from #step-label ("step 12 / 149"), which the server's step callback
   writes together with the role plot and the map; the step asked for last is the base of the
   next key press or Play tick. */
(function () {
  var state = { step: 0, max: 0, target: null, inFlight: null, sentAt: 0, asked: null, askedAt: 0,
                playing: false, timer: null };
  var SETTLE_MS = 1500;          // Play: after this, the step shown (not the one asked for) is the base again
  var FLIGHT_TIMEOUT_MS = 3000;  // a lost answer (e.g. a server error) must not block the keys forever

  function setProps(id, props) {
    if (window.dash_clientside && window.dash_clientside.set_props) window.dash_clientside.set_props(id, props);
  }

  function isTextField(el) {
    if (!el || el === document.body) return false;
    if (el.isContentEditable) return true;
    var tag = (el.tagName || "").toUpperCase();
    if (tag === "TEXTAREA" || tag === "SELECT") return true;
    if (tag === "INPUT") {
      var t = (el.getAttribute("type") || "text").toLowerCase();
      return ["checkbox", "radio", "button", "submit", "reset", "range", "color", "file", "image"].indexOf(t) < 0;
    }
    return false;
  }

  function drawnStep() {
    var el = document.getElementById("step-label");
    var m = el && /step (\d+) \/ (\d+)/.exec(el.textContent || "");
    return m ? { step: Number(m[1]), max: Number(m[2]) } : null;
  }

  function send(step) {
    state.asked = step;
    state.askedAt = performance.now();
    setProps("step", { value: step });
  }

  function base() {   // Play: the step asked for last while it is fresh, else the step shown
    var fresh = state.asked !== null && performance.now() - state.askedAt < SETTLE_MS;
    return fresh ? state.asked : state.step;
  }

  function sendKey(step) {
    state.inFlight = step;
    state.sentAt = performance.now();
    send(step);
  }

  function requestStep(step) {
    step = Math.max(0, Math.min(state.max, step));
    state.target = step;
    var busy = state.inFlight !== null && performance.now() - state.sentAt < FLIGHT_TIMEOUT_MS;
    if (!busy && step !== state.step) sendKey(step);
  }

  function onDrawn() {
    var d = drawnStep();
    if (!d) return;
    state.step = d.step;
    state.max = d.max;
    if (state.inFlight !== null && d.step === state.inFlight) state.inFlight = null;
    if (state.inFlight === null && state.target !== null && state.target !== d.step) {
      sendKey(Math.min(state.target, state.max));
    } else if (state.target === d.step) {
      state.target = null;
    }
  }

  function playTick() {
    if (!state.playing) return;
    var b = base();
    send(b >= state.max ? 0 : b + 1);
  }

  function watchPlayButton() {
    var btn = document.getElementById("play");
    if (!btn || btn._mcrrWatched) return;
    btn._mcrrWatched = true;
    new MutationObserver(function () {
      var playing = btn.classList.contains("playing");
      if (playing && !state.timer) {
        var cfg = document.getElementById("play-config");
        var every = cfg ? Number(cfg.getAttribute("data-play-ms")) || 100 : 100;
        state.timer = setInterval(playTick, every);
      } else if (!playing && state.timer) {
        clearInterval(state.timer);
        state.timer = null;
      }
      state.playing = playing;
    }).observe(btn, { attributes: true, attributeFilter: ["class"] });
  }

  function watchLabel() {
    var el = document.getElementById("step-label");
    if (!el || el._mcrrWatched) return;
    el._mcrrWatched = true;
    new MutationObserver(onDrawn).observe(el, { childList: true, characterData: true, subtree: true });
    onDrawn();
  }

  function switchRecording(delta) {
    var rows = Array.prototype.slice.call(document.querySelectorAll("#rec-list .rec-btn:not([disabled])"));
    if (!rows.length) return;
    var ids = rows.map(function (r) { return r.getAttribute("title"); });
    var sel = rows.map(function (r, k) { return r.classList.contains("selected") ? k : -1; })
      .filter(function (k) { return k >= 0; });
    var cur = sel.length ? (delta > 0 ? sel[sel.length - 1] : sel[0]) : -1;
    var next = cur < 0 ? 0 : (cur + delta + ids.length) % ids.length;
    setProps("selected", { data: [ids[next]] });
  }

  document.addEventListener("keydown", function (e) {
    if (e.ctrlKey || e.metaKey || e.altKey || isTextField(e.target)) return;
    if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
      if (e.target && e.target.closest && e.target.closest(".dropdown")) return;   // an open dropdown's list
      e.preventDefault();
      e.stopPropagation();   // the slider's own handler would step again, uncoalesced
      var from = state.target !== null ? state.target : state.step;
      requestStep(from + (e.key === "ArrowRight" ? 1 : -1));
    } else if (e.key === " " || e.code === "Space") {
      e.preventDefault();
      e.stopPropagation();
      if (!e.repeat) {
        var play = document.getElementById("play");
        if (play) play.click();
      }
    } else if (e.key === "[" || e.key === "]") {
      e.preventDefault();
      switchRecording(e.key === "]" ? 1 : -1);
    }
  }, true);
  // a focused button would also "click" on the space bar's keyup
  document.addEventListener("keyup", function (e) {
    if ((e.key === " " || e.code === "Space") && !isTextField(e.target)) { e.preventDefault(); e.stopPropagation(); }
  }, true);

  document.addEventListener("click", function (e) {
    var b = e.target && e.target.closest && e.target.closest(".dl-btn");
    if (!b) return;
    var gd = document.querySelector("#" + b.getAttribute("data-graph") + " .js-plotly-plot");
    if (!gd || !window.Plotly) return;
    var fmt = b.getAttribute("data-format");
    var fig = { data: gd.data, layout: Object.assign({}, gd.layout) };
    if (b.getAttribute("data-theme") === "light") {
      fig.layout = lightLayout(fig.layout);
      var shownH = (gd._fullLayout && gd._fullLayout.height) || gd.layout.height || 430;
      fig.data = scaledData(gd.data, Number(b.getAttribute("data-height")) / shownH);
    }
    fig.layout.width = Number(b.getAttribute("data-width"));
    fig.layout.height = Number(b.getAttribute("data-height"));
    window.Plotly.downloadImage(fig, {
      format: fmt, width: fig.layout.width, height: fig.layout.height,
      scale: fmt === "png" ? Number(b.getAttribute("data-scale")) || 2 : 1, filename: b.getAttribute("data-graph")
    });
  });

  // a publication figure drawn smaller than on screen: its markers and point labels shrink with
  // the height (never below 3 px markers and 8 px text), so they keep their share of a panel
  function scaledData(data, ratio) {
    var r = Math.min(1, ratio || 1);
    return (data || []).map(function (d) {
      var out = Object.assign({}, d);
      if (d.marker && typeof d.marker.size === "number") {
        out.marker = Object.assign({}, d.marker, { size: Math.max(3, d.marker.size * r) });
      }
      if (d.textfont && typeof d.textfont.size === "number") {
        out.textfont = Object.assign({}, d.textfont, { size: Math.max(8, d.textfont.size * r) });
      }
      return out;
    });
  }

  // a publication figure: white background, dark text, light grid (the same data and axes)
  function lightLayout(layout) {
    var out = JSON.parse(JSON.stringify(layout));
    out.paper_bgcolor = "#ffffff";
    out.plot_bgcolor = "#ffffff";
    out.font = Object.assign({}, out.font, { color: "#222222", size: 10 });
    if (out.title) out.title = Object.assign({}, out.title, { font: { color: "#222222", size: 12 } });
    Object.keys(out).forEach(function (k) {
      if (/^[xy]axis\d*$/.test(k)) {
        out[k] = Object.assign({}, out[k], { gridcolor: "#e3e3e3", zerolinecolor: "#e3e3e3", linecolor: "#bbbbbb",
          tickfont: { color: "#444444" }, title: Object.assign({}, out[k].title, { font: { color: "#444444" } }) });
      }
    });
    (out.annotations || []).forEach(function (a) { a.font = Object.assign({}, a.font, { color: "#333333", size: 10 }); });
    out.legend = Object.assign({}, out.legend, { font: { color: "#333333", size: 10 } });
    return out;
  }

  setInterval(function () { watchLabel(); watchPlayButton(); }, 250);

  function syncUrl(selected, focus, step, method, colour, agent, head, tab, trail, compare) {
    var q = new URLSearchParams();
    (selected || []).forEach(function (r) { q.append("rec", r); });
    if (focus && (selected || []).length > 1) q.set("focus", focus);
    if (step !== null && step !== undefined) q.set("step", String(step));
    if (method) q.set("projection", method);
    if (colour) q.set("colour", colour);
    if (agent !== null && agent !== undefined) q.set("agent", String(agent));
    if (head) q.set("heads", head);
    if (tab) q.set("tab", tab);
    if (trail !== null && trail !== undefined) q.set("window", String(trail));
    if (compare) q.set("compare", compare);
    var url = window.location.pathname + "?" + q.toString();
    if (url !== window.location.pathname + window.location.search) window.history.replaceState(null, "", url);
    return window.dash_clientside.no_update;
  }

  /* Figures below the fold (the attention bars) change with every step, but drawing them costs
     as much as the role plot and the map together. They are drawn while on screen; off screen the
     newest figure waits and is drawn when the plot scrolls into view. */
  var pending = {}, visible = {}, observer = null;

  function observe(id) {
    var el = document.getElementById(id);
    if (!el || el._mcrrObserved || !window.IntersectionObserver) return !!el;
    if (!observer) {
      observer = new IntersectionObserver(function (entries) {
        entries.forEach(function (en) {
          var gid = en.target.id;
          visible[gid] = en.isIntersecting;
          if (en.isIntersecting && pending[gid]) {
            var fig = pending[gid];
            delete pending[gid];
            setProps(gid, { figure: fig });
          }
        });
      });
    }
    el._mcrrObserved = true;
    observer.observe(el);
    return true;
  }

  function deferFigure(fig, id) {
    var nu = window.dash_clientside.no_update;
    if (!fig) return nu;
    var known = observe(id);
    if (!known || visible[id] === undefined || visible[id]) { delete pending[id]; return fig; }
    pending[id] = fig;
    return nu;
  }

  window.dash_clientside = Object.assign({}, window.dash_clientside);
  window.dash_clientside.mcrr = Object.assign({}, window.dash_clientside.mcrr,
                                              { syncUrl: syncUrl, deferFigure: deferFigure });
})();
