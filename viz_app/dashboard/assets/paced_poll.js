/* Paced polls. A dcc.Interval fires on time whether or not the server answered its last tick;
   Dash drops an unanswered request when the same callback is asked again, so on a busy server
   a poll faster than its answers is never answered at all (the listing stops refreshing, a
   finished projection is never picked up). paceTick lets an interval's tick through only once
   the previous one is answered: the server callback echoes the tick it answered into a
   "<interval>-answered" store, read here as State. A tick lost on the way (a server error) is
   given up after LOST_MS. */
(function () {
  var LOST_MS = 15000;
  var asked = {};   // interval id -> {tick, at}

  function paceTick(tick, answered, id) {
    var nu = window.dash_clientside.no_update;
    var last = asked[id];
    var now = performance.now();
    if (last && answered !== last.tick && now - last.at < LOST_MS) return nu;
    asked[id] = { tick: tick, at: now };
    return tick;
  }

  window.dash_clientside = Object.assign({}, window.dash_clientside);
  window.dash_clientside.mcrr = Object.assign({}, window.dash_clientside.mcrr, { paceTick: paceTick });
})();
