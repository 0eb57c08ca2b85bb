/* The step-dependent views drawn in the browser: the role plot, the map, the attention / mixer
   bars and the step readout, for the step the slider shows, without a server round trip.

   The server sends the focus recording's per-step tables once per recording / projection /
   colouring (store "episode-data") and per inspected agent (store "agent-data"); see
   viz_app/dashboard/step_data.py. Layouts, trace styles, colours and hover texts come from
   there (figures.py: ROLE_TRACES, MAP_TRACES, the palette), so this file holds no look of its
   own: it picks the step's rows and fills each trace's arrays, in the same order and with the
   same rules as figures.role_figure and figures.map_figure. The axes' ranges are those of the
   episode's layout, so a step change never re-computes the layout's extent. */
(function () {
  // a copy of a template with `extra` laid over it, nested objects merged (figures.merged)
  function merged(base, extra) {
    var out = {}, k;
    for (k in base) if (Object.prototype.hasOwnProperty.call(base, k)) out[k] = base[k];
    for (k in extra) {
      if (!Object.prototype.hasOwnProperty.call(extra, k)) continue;
      var v = extra[k];
      out[k] = (v && typeof v === "object" && !Array.isArray(v) && out[k] && typeof out[k] === "object" &&
                !Array.isArray(out[k])) ? merged(out[k], v) : v;
    }
    return out;
  }

  function titled(layout, text) {
    return merged(layout, { title: { text: text } });
  }

  /* Each figure keeps the same traces at every step of an episode (for one inspected agent): a
     trace with nothing to show at a step is drawn empty, so the legend and the trace order do not
     change from step to step. */
  function roleFigure(r, s, agent) {
    s = Math.max(0, Math.min(s, r.covered - 1));
    var xy = r.xy, N = r.size.length, data = [], i, t, k;
    var tr = r.traces, trail = r.trail;
    if (trail > 0) {
      var t0 = Math.max(0, s - trail), lx = [], ly = [];
      if (s > 0) {
        for (i = 0; i < N; i++) {
          for (t = t0; t <= s; t++) { lx.push(xy[t][i][0]); ly.push(xy[t][i][1]); }
          lx.push(null); ly.push(null);
        }
      }
      data.push(merged(tr.trail_lines, { x: lx, y: ly }));
      var px = [], py = [], pc = [], po = [], cd = [], ht = [], hi = r.trail_opacity[0], slope = r.trail_opacity[1];
      var span = Math.max(1, s - t0);
      for (t = t0; t < s; t++) {
        for (i = 0; i < N; i++) {
          px.push(xy[t][i][0]); py.push(xy[t][i][1]);
          pc.push(r.cats[r.cat[t][i]][1]);
          po.push(hi - slope * (s - t) / span);
          cd.push([t, i]); ht.push(r.hover[t][i]);
        }
      }
      data.push(merged(tr.trail_points, { x: px, y: py, marker: { color: pc, opacity: po }, customdata: cd, hovertext: ht }));
    }
    for (k = 0; k < r.cats.length; k++) {
      var x = [], y = [], text = [], cdat = [], size = [], op = [], hov = [];
      for (i = 0; i < N; i++) {
        if (r.cat[s][i] !== k) continue;
        x.push(xy[s][i][0]); y.push(xy[s][i][1]); text.push(String(i)); cdat.push([s, i]);
        size.push(r.size[i]); op.push(r.dead[s][i] ? r.dead_opacity : 1.0); hov.push(r.hover[s][i]);
      }
      data.push(merged(tr.current, {
        name: r.cats[k][0], x: x, y: y, text: text, customdata: cdat,
        marker: { size: size, color: r.cats[k][1], opacity: op }, hovertext: hov
      }));
    }
    if (agent !== null && agent !== undefined && agent >= 0 && agent < N) {
      data.push(merged(tr.selected, { x: [xy[s][agent][0]], y: [xy[s][agent][1]], marker: { size: r.size[agent] + r.grow } }));
    }
    return { data: data, layout: titled(r.layout, r.title.replace("{step}", String(s))) };
  }

  function mapFigure(m, s, agent, attention, agentName) {
    var pos = m.pos[s], alive = m.alive[s], tgt = m.target[s], U = alive.length, N = m.N, tr = m.traces;
    var data = [], u, v, k;
    var segs = { ally: [[], []], enemy: [[], []], heal: [[], []] };
    for (u = 0; u < U; u++) {
      v = tgt[u];
      if (!alive[u] || v < 0 || v >= U) continue;
      var kind = ((u < N) === (v < N)) ? "heal" : (u < N ? "ally" : "enemy");
      segs[kind][0].push(pos[u][0], pos[v][0], null);
      segs[kind][1].push(pos[u][1], pos[v][1], null);
    }
    ["ally", "enemy", "heal"].forEach(function (kind) {
      data.push(merged(tr[kind], { x: segs[kind][0], y: segs[kind][1] }));
    });
    if (attention) {
      var lines = (agent !== null && agent >= 0 && agent < N && alive[agent]) ? (attention[s] || []) : [];
      var mx = [], my = [], mt = [], w0 = m.attention_width[0], w1 = m.attention_width[1];
      for (k = 0; k < m.attention_top_k; k++) {
        var a = lines[k];
        if (!a || !pos[a[0]]) { data.push(merged(tr.attention, { x: [], y: [] })); continue; }
        v = a[0];
        data.push(merged(tr.attention, {
          x: [pos[agent][0], pos[v][0]], y: [pos[agent][1], pos[v][1]], line: { width: w0 + w1 * a[1] }
        }));
        mx.push((pos[agent][0] + pos[v][0]) / 2); my.push((pos[agent][1] + pos[v][1]) / 2); mt.push(a[2]);
      }
      data.push(merged(tr.attention_marks, { x: mx, y: my, hovertext: mt, name: "attention of " + agentName }));
    }
    var bx = [], by = [], fx = [], fy = [], above = m.hp_bar[0], len = m.hp_bar[1], shown = [];
    for (u = 0; u < U; u++) if (alive[u] || m.show_dead) shown.push(u);
    shown.forEach(function (u) {
      if (!alive[u]) return;
      var x = pos[u][0], y = pos[u][1] + above;
      bx.push(x - len / 2, x + len / 2, null); by.push(y, y, null);
      fx.push(x - len / 2, x - len / 2 + len * m.hp[s][u], null); fy.push(y, y, null);
    });
    data.push(merged(tr.hp_bg, { x: bx, y: by }));
    data.push(merged(tr.hp, { x: fx, y: fy }));
    function units(list, kind) {
      var op = m.opacity[kind], out = { x: [], y: [], hovertext: [], customdata: [], size: [], symbol: [], opacity: [],
        text: [], color: [], lw: [], lc: [] };
      list.forEach(function (u) {
        out.x.push(pos[u][0]); out.y.push(pos[u][1]); out.hovertext.push(m.hover[s][u]); out.customdata.push(u);
        out.size.push(m.size[u]); out.symbol.push(m.symbol[u]); out.opacity.push(alive[u] ? op[0] : op[1]);
        if (kind === "agent") {
          var line = m.agent_line[u === agent ? "inspected" : "other"];
          out.text.push(String(u)); out.color.push(alive[u] ? m.colour[s][u] : m.dead_colour);
          out.lw.push(line[0]); out.lc.push(line[1]);
        }
      });
      return out;
    }
    var ally = units(shown.filter(function (u) { return u < N; }), "agent");
    data.push(merged(tr.agents, {
      x: ally.x, y: ally.y, text: ally.text, customdata: ally.customdata, hovertext: ally.hovertext,
      marker: { size: ally.size, symbol: ally.symbol, color: ally.color, opacity: ally.opacity,
                line: { width: ally.lw, color: ally.lc } }
    }));
    var enemy = units(shown.filter(function (u) { return u >= N; }), "enemy");
    data.push(merged(tr.enemies, {
      x: enemy.x, y: enemy.y, hovertext: enemy.hovertext, customdata: enemy.customdata,
      marker: { size: enemy.size, symbol: enemy.symbol, opacity: enemy.opacity }
    }));
    var numbers = m.enemy_numbers ? m.enemy_numbers[s] : null;
    if (numbers) data.push(merged(tr.enemy_numbers, numbers));
    var nA = 0, nE = 0;
    for (u = 0; u < U; u++) if (alive[u]) { if (u < N) nA++; else nE++; }
    var title = m.title.replace("{step}", String(s)).replace("{allies}", String(nA)).replace("{enemies}", String(nE));
    return { data: data, layout: titled(m.layout, title) };
  }

  // one step of the bars (step_data._bar_tables): the agent's figure with the step's weights
  function barsFigure(b, s) {
    s = Math.min(s, b.title.length - 1);
    if (b.dead[String(s)]) return b.dead[String(s)];
    var data = b.template.data.map(function (tr, k) {
      return merged(tr, { x: b.x[s][k], marker: { opacity: b.opacity[s] } });
    });
    var layout = titled(b.template.layout, b.title[s]);
    if (b.xmax) layout = merged(layout, { xaxis: { range: [0, b.xmax[s]] } });
    return { data: data, layout: layout };
  }

  /* The role plot and the map are drawn here with Plotly.react on the graphs' own elements, not
     through the graphs' `figure` props: a prop change costs the Dash renderer and React about as
     much again as Plotly's drawing. Draws are coalesced per graph: while one is drawing, only the
     newest figure waits, so a held key or Play never queues stale steps. Until a graph is on the
     page (the first load), its figure goes through Dash. */
  var drawing = {}, waiting = {};

  // nothing drawing or waiting: page.js asks for the next step (held keys, Play) only then
  function idle() {
    for (var k in drawing) if (drawing[k]) return false;
    for (var w in waiting) if (waiting[w]) return false;
    return true;
  }
  window.mcrrStepIdle = idle;

  function graphDiv(id) {
    return document.querySelector("#" + id + " .js-plotly-plot");
  }

  function draw(id, fig) {
    if (drawing[id]) { waiting[id] = fig; return; }
    var gd = graphDiv(id);
    drawing[id] = true;
    Promise.resolve(window.Plotly.react(gd, fig.data, fig.layout)).catch(function (e) {
      if (window.console) console.error(e);
    }).then(function () {
      drawing[id] = false;
      var next = waiting[id];
      delete waiting[id];
      if (next) draw(id, next);
      else if (idle()) document.dispatchEvent(new Event("mcrr-step-drawn"));
    });
  }

  function show(id, fig) {
    if (!fig || fig === window.dash_clientside.no_update) return fig;
    if (!window.Plotly || !graphDiv(id)) return fig;   // not drawn yet: let dcc.Graph draw it
    draw(id, fig);
    return window.dash_clientside.no_update;
  }

  /* The bars below the fold change with every step, but drawing them costs as much as the role
     plot: they are drawn while on screen; off screen the newest figure waits and is drawn when
     the plot scrolls into view. */
  var pending = {}, visible = {}, observer = null;

  function showDeferred(id, fig) {
    var el = document.getElementById(id);
    if (!fig || !el || !window.Plotly || !graphDiv(id)) return;
    if (!observer && window.IntersectionObserver) {
      observer = new IntersectionObserver(function (entries) {
        entries.forEach(function (en) {
          var gid = en.target.id;
          visible[gid] = en.isIntersecting;
          if (en.isIntersecting && pending[gid]) {
            var f = pending[gid];
            delete pending[gid];
            draw(gid, f);
          }
        });
      });
    }
    if (observer && !el._mcrrObserved) { el._mcrrObserved = true; observer.observe(el); }
    if (!observer || visible[id] === undefined || visible[id]) { delete pending[id]; draw(id, fig); }
    else pending[id] = fig;
  }

  /* One step of the focus recording: draws the role plot, the map and the bars, moves the time
     plots' step markers (step_marker.js), and returns the step readout and, while the Roles tab
     shows a window around the step, the step for that tab (roles_tab.py). */
  /* A per-step table arrived (episode-data or agent-data): bump the revision that triggers
     drawStep, which reads the tables as State (see app.py). */
  var tablesRev = 0;
  function tablesArrived() {
    tablesRev += 1;
    window.dash_clientside.set_props("tables-rev", { data: tablesRev });
    return tablesRev;
  }

  // what the step view last did, for a test or a console: its calls, the step asked for, the
  // step drawn and the episode's length (null: no tables yet)
  var seen = window.mcrrStepView = { calls: 0, asked: null, drawn: null, T: null };

  function drawStep(step, rev, ep, ag, tab, rolesWindow) {
    var nu = window.dash_clientside.no_update;
    seen.calls += 1;
    seen.asked = step;
    seen.T = ep && ep.T ? ep.T : null;
    var rolesStep = tab === "roles" && rolesWindow === "step" ? step : nu;
    if (window.mcrrMarkStep) window.mcrrMarkStep(step, ag ? ag.agent : null);
    if (ep && ep.T === 0 && ep.message) {   // a live recording between episodes: no step to draw
      return [show("role-graph", ep.message), show("map-graph", ep.message), "step —", "", rolesStep];
    }
    if (!ep || !ep.T) return [nu, nu, nu, nu, rolesStep];
    // the two tables arrive apart: the agent's are drawn only with the episode of the same
    // recording file (their "recording", app._focus_view), never with another's
    if (ag && ag.recording !== ep.recording) ag = null;
    var s = Math.max(0, Math.min(Number(step) || 0, ep.T - 1));
    seen.drawn = s;
    var agent = ag ? ag.agent : null;
    var role = ep.role ? roleFigure(ep.role, s, agent) : (ep.role_message || nu);
    var mapFig = ep.map ? mapFigure(ep.map, s, agent, ag ? ag.attention : null, ag ? ag.agent_name : "") : nu;
    if (ag && ag.bars) showDeferred("attn-bars", barsFigure(ag.bars, s));
    if (ag && ag.mbars) showDeferred("mixer-bars", barsFigure(ag.mbars, s));
    var info = [ep.info[s]];
    if (ep.live) info.push({ type: "Span", namespace: "dash_html_components", props: { children: " · live", className: "live-inline" } });
    return [show("role-graph", role), show("map-graph", mapFig),
            "step " + s + " / " + (ep.T - 1), info, rolesStep];
  }

  window.dash_clientside = Object.assign({}, window.dash_clientside);
  window.dash_clientside.mcrr = Object.assign({}, window.dash_clientside.mcrr, { drawStep: drawStep, tablesArrived: tablesArrived });
})();
