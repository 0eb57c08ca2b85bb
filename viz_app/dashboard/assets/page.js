/* Page-wide behaviour of the dashboard that needs no server round trip:

   - keys: left / right step, space play / pause, [ and ] previous / next recording; never while
     a text field (or a dropdown's search box) has focus;
   - key presses are coalesced: at most one step is being drawn; a held key moves a target and
     the newest target is asked for as soon as the previous step is drawn (step_view.js signals
     "mcrr-step-drawn"), so the page ends on the step the user asked for;
   - Play keeps time: every PLAY_MS (10 steps a second) it asks for the step the clock has reached
     since Play was pressed, once the previous one is drawn, so a slow machine skips frames
     instead of queueing them or falling behind the clock;
   - the URL follows the view (history.replaceState: no reload, no history entry per step);
   - SVG / PNG downloads of each figure at a fixed size (the .dl-btn buttons).

   The step shown is read from #step-label ("step 12 / 149"), which the step view (step_view.js)
   writes as it draws the role plot and the map in the browser; the step asked for last is the
   base of the next key press or Play tick. */
(function () {
  var state = { step: 0, max: 0, target: null, inFlight: null, sentAt: 0, asked: null, askedAt: 0,
                playing: false, timer: null, playFrom: 0, playT0: 0, every: 100 };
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

  function drawing() {   // the step view is still drawing a step (step_view.js)
    return window.mcrrStepIdle ? !window.mcrrStepIdle() : false;
  }

  function sendKey(step) {
    state.inFlight = step;
    state.sentAt = performance.now();
    send(step);
  }

  function requestStep(step) {
    step = Math.max(0, Math.min(state.max, step));
    var busy = state.inFlight !== null && performance.now() - state.sentAt < FLIGHT_TIMEOUT_MS;
    if (!busy && step === state.step) { state.target = null; return; }   // nothing to do (an end)
    state.target = step;
    if (!busy) sendKey(step);
  }

  function onDrawn() {
    var d = drawnStep();
    if (!d || drawing()) return;   // called again with "mcrr-step-drawn"
    state.step = d.step;
    state.max = d.max;
    if (state.inFlight !== null && performance.now() - state.sentAt > FLIGHT_TIMEOUT_MS) {
      state.inFlight = null;   // lost (e.g. the recording changed under it): the keys' run is over,
      state.target = null;     // and must not pull a step drawn later back to its old target
    }
    if (state.inFlight !== null && d.step === state.inFlight) state.inFlight = null;
    else if (state.inFlight === null) state.target = null;   // moved by other means (typed, slider,
    // Play, a click, a live trace followed): the keys' target is void and must not pull the step back
    if (state.inFlight === null && state.target !== null && state.target !== d.step) {
      sendKey(Math.min(state.target, state.max));
    } else if (state.target === d.step) {
      state.target = null;
    }
  }

  function playTick() {
    if (!state.playing || drawing()) return;
    var d = drawnStep();
    var answered = !d || state.asked === null || d.step === state.asked ||
                   performance.now() - state.askedAt > FLIGHT_TIMEOUT_MS;
    if (!answered) return;
    var due = (state.playFrom + Math.floor((performance.now() - state.playT0) / state.every)) % (state.max + 1);
    if (!d || due !== d.step) send(due);
  }

  function watchPlayButton() {
    var btn = document.getElementById("play");
    if (!btn || btn._mcrrWatched) return;
    btn._mcrrWatched = true;
    new MutationObserver(function () {
      var playing = btn.classList.contains("playing");
      if (playing && !state.timer) {
        var cfg = document.getElementById("play-config");
        state.every = cfg ? Number(cfg.getAttribute("data-play-ms")) || 100 : 100;
        var d = drawnStep();
        state.playFrom = d ? d.step : state.step;
        state.playT0 = performance.now();
        state.timer = setInterval(playTick, Math.max(10, state.every / 4));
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
    document.addEventListener("mcrr-step-drawn", onDrawn);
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

  // a dropdown's keys are its own while its list is open (dcc.Dropdown draws the list in a
  // popover outside the component, present only while open)
  function inDropdown(el) {
    if (document.querySelector(".dash-dropdown-content")) return true;
    return !!(el && el.closest && el.closest("[role=listbox], [role=option]"));
  }

  document.addEventListener("keydown", function (e) {
    if (e.ctrlKey || e.metaKey || e.altKey || isTextField(e.target) || inDropdown(e.target)) return;
    if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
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

  window.dash_clientside = Object.assign({}, window.dash_clientside);
  window.dash_clientside.mcrr = Object.assign({}, window.dash_clientside.mcrr,
                                              { syncUrl: syncUrl });
})();
