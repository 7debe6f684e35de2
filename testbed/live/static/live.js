// The testbed's live view: camera with detections, formation errors, delays, links; one stop button.
// Everything here is drawn by hand on canvases; nothing is fetched but this server's own files.
(function () {
  "use strict";
  var COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                 "#bcbd22", "#17becf"];
  var view = {setup: null, errors: {t: [], worst: [], robot: []}, delays: {t: [], delay: []},
              state: null, ended: null, framesDrawn: 0, lastFrame: -1, markersDrawn: 0, lostDrawn: 0,
              loading: false, pending: null};
  window.liveView = view;  // read by the browser tests (view.draw draws a frame message's overlay)
  var $ = function (id) { return document.getElementById(id); };
  var camera = $("camera"), overlay = $("overlay");

  function colour(i) { return COLOURS[i % COLOURS.length]; }
  function fmt(v, digits) { return (v === null || v === undefined || !isFinite(v)) ? "-" : v.toFixed(digits); }
  function setStatus(text, kind) { $("status").textContent = text; document.body.dataset.status = kind || text; }

  // -- messages -------------------------------------------------------------------------------------
  var source = new EventSource("/events");
  source.onopen = function () { if (!view.ended) setStatus("connected, waiting for the run", "connected"); };
  source.onerror = function () {
    if (view.ended) { source.close(); setStatus("run ended; server closed", "ended"); }
    else setStatus("connection lost, retrying", "lost");
  };
  source.addEventListener("setup", function (e) {
    var s = JSON.parse(e.data);
    view.setup = s;
    $("title").textContent = s.title;
    $("mode").textContent = s.mode ? "(" + s.mode + ")" : "";
    $("description").textContent = s.description || "";
    $("bound").textContent = s.bound === null ? "none claimed" : s.bound.toFixed(2) + " s";
    $("grid-step").textContent = Math.round(s.grid_step * 100);
    $("camera-title").textContent = s.image.camera ? "camera" : "top view (no camera image: ideal vision)";
    camera.width = overlay.width = s.image.width;
    camera.height = overlay.height = s.image.height;
    paintBackground();
    view.errors = {t: [], worst: [], robot: []};
    view.delays = {t: [], delay: []};
    for (var i = 0; i < s.robots; i++) { view.errors.robot.push([]); view.delays.t.push([]); view.delays.delay.push([]); }
    buildTable(s);
    setStatus("running", "running");
  });
  source.addEventListener("history", function (e) {
    var h = JSON.parse(e.data);
    view.errors = h.errors;
    view.delays = h.delays;
    drawCharts();
  });
  source.addEventListener("state", function (e) {
    var st = JSON.parse(e.data);
    view.state = st;
    append(st.errors, st.delays);
    showState(st);
    drawCharts();
  });
  source.addEventListener("frame", function (e) {
    var f = JSON.parse(e.data);
    if (!f.jpeg) { paintBackground(); drawOverlay(f); return; }
    view.pending = f;
    if (!view.loading) loadNext();
  });
  source.addEventListener("ended", function (e) {
    var end = JSON.parse(e.data);
    view.ended = end;
    document.body.dataset.ending = end.ending;
    setStatus("run " + end.ending, "ended");
    $("verdict").textContent = end.verdict || "";
    $("stop").disabled = true;
  });

  function append(errors, delays) {
    if (!view.setup) return;
    var E = view.errors, D = view.delays, i;
    Array.prototype.push.apply(E.t, errors.t);
    Array.prototype.push.apply(E.worst, errors.worst);
    for (i = 0; i < errors.robot.length; i++) Array.prototype.push.apply(E.robot[i], errors.robot[i]);
    for (i = 0; i < delays.t.length; i++) {
      Array.prototype.push.apply(D.t[i], delays.t[i]);
      Array.prototype.push.apply(D.delay[i], delays.delay[i]);
    }
  }

  // -- camera ---------------------------------------------------------------------------------------
  function loadNext() {
    var f = view.pending;
    if (!f) { view.loading = false; return; }
    view.pending = null;
    view.loading = true;
    var img = new Image();
    img.onload = function () {
      camera.getContext("2d").drawImage(img, 0, 0, camera.width, camera.height);
      drawOverlay(f);
      loadNext();
    };
    img.onerror = function () { loadNext(); };
    img.src = "/frame.jpg?i=" + f.index;
  }

  function paintBackground() {
    var g = camera.getContext("2d");
    g.fillStyle = "#37474f";
    g.fillRect(0, 0, camera.width, camera.height);
  }

  function polyline(g, pts, close) {
    if (!pts.length) return;
    g.beginPath();
    g.moveTo(pts[0][0], pts[0][1]);
    for (var k = 1; k < pts.length; k++) g.lineTo(pts[k][0], pts[k][1]);
    if (close) g.closePath();
    g.stroke();
  }

  function arrow(g, a, b, size) {
    polyline(g, [a, b]);
    var ang = Math.atan2(b[1] - a[1], b[0] - a[0]);
    g.beginPath();
    g.moveTo(b[0], b[1]);
    g.lineTo(b[0] - size * Math.cos(ang - 0.45), b[1] - size * Math.sin(ang - 0.45));
    g.lineTo(b[0] - size * Math.cos(ang + 0.45), b[1] - size * Math.sin(ang + 0.45));
    g.closePath();
    g.fill();
  }

  function label(g, text, x, y, fg, bg) {
    g.font = "600 " + Math.round(13 * unit()) + "px system-ui, sans-serif";
    var w = g.measureText(text).width, h = 16 * unit();
    g.fillStyle = bg; g.fillRect(x - 2, y - h + 3, w + 4, h);
    g.fillStyle = fg; g.fillText(text, x, y);
  }

  function unit() { return Math.max(1, overlay.width / 800); }

  function drawOverlay(f, probe) {
    var s = view.setup;
    if (!s) return;
    var g = overlay.getContext("2d"), u = unit(), i;
    g.clearRect(0, 0, overlay.width, overlay.height);
    // the calibration's floor grid and axes: off the printed floor when the calibration is wrong
    g.lineWidth = u; g.strokeStyle = "rgba(255,255,255,0.45)"; g.setLineDash([]);
    for (i = 0; i < s.grid.length; i++) polyline(g, s.grid[i]);
    g.lineWidth = 2 * u;
    g.strokeStyle = g.fillStyle = "#ff5252"; arrow(g, s.axes.x[0], s.axes.x[1], 8 * u);
    g.strokeStyle = g.fillStyle = "#69f0ae"; arrow(g, s.axes.y[0], s.axes.y[1], 8 * u);
    // landmarks where the calibration puts them
    g.strokeStyle = "#40c4ff"; g.lineWidth = 2 * u;
    for (i = 0; i < s.landmarks.length; i++) {
      var p = s.landmarks[i].px, r = 9 * u;
      g.strokeRect(p[0] - r, p[1] - r, 2 * r, 2 * r);
      label(g, "L" + s.landmarks[i].id, p[0] + r + 2, p[1] - r, "#40c4ff", "rgba(0,0,0,0.55)");
    }
    var seen = 0, lost = 0, m, c;
    function colourOf(m) { return m.lost ? "#ff1744" : (m.seen ? "#00e676" : "#ffab00"); }
    for (i = 0; i < f.markers.length; i++) {  // outlines and arrows first, the labels over them all
      m = f.markers[i];
      if (m.lost) lost++;
      if (!m.known) continue;
      c = colourOf(m);
      g.strokeStyle = g.fillStyle = c;
      g.lineWidth = 3 * u;
      g.setLineDash(m.seen || m.lost ? [] : [6 * u, 4 * u]);  // dashed: not seen this frame; lost: solid and filled
      polyline(g, m.outline, true);
      if (m.lost) { g.fillStyle = "rgba(255,23,68,0.25)"; g.fill(); g.fillStyle = c; }
      g.setLineDash([]);
      g.lineWidth = 2.5 * u;
      arrow(g, m.arrow[0], m.arrow[1], 9 * u);
      if (m.seen) seen++;
    }
    for (i = 0; i < f.markers.length; i++) {
      m = f.markers[i];
      if (!m.known) continue;
      var top = m.outline[4], tag = "ID " + m.marker + (m.lost ? " LOST" : (m.seen ? "" : " not seen"));
      label(g, tag, top[0] + 6 * u, top[1] - 4 * u, colourOf(m), "rgba(0,0,0,0.6)");
      label(g, "(" + m.xy[0].toFixed(3) + ", " + m.xy[1].toFixed(3) + ") m " + Math.round(m.heading_deg) + "\u00b0",
            top[0] + 6 * u, top[1] + 12 * u, "#fff", "rgba(0,0,0,0.6)");
    }
    if (probe) return {seen: seen, lost: lost};
    view.framesDrawn++;
    view.lastFrame = f.index;
    view.lastMarkers = f.markers;
    view.markersDrawn = seen;
    view.lostDrawn = lost;
    document.body.dataset.framesDrawn = view.framesDrawn;
    return {seen: seen, lost: lost};
  }

  view.draw = function (f) { return drawOverlay(f, true); };  // a probe: the counters stay the live frames

  // -- robots table ----------------------------------------------------------------------------------
  function buildTable(s) {
    var body = $("robots").tBodies[0];
    body.innerHTML = "";
    for (var i = 0; i < s.robots; i++) {
      var tr = document.createElement("tr");
      tr.innerHTML = "<td><span class='swatch' style='background:" + colour(i) + "'></span>" + (i + 1) + "</td>" +
        "<td>" + s.marker_ids[i] + "</td>" + "<td></td><td></td><td></td><td></td><td></td><td></td><td></td><td></td><td></td>";
      body.appendChild(tr);
    }
  }

  function showState(st) {
    $("t-run").textContent = fmt(st.t, 2);
    $("frames").textContent = st.frames;
    $("fps").textContent = fmt(st.fps_run, 1) + " /s run, " + fmt(st.fps_wall, 1) + " /s wall";
    $("dropped").textContent = st.dropped + " by the camera, " + st.skipped + " skipped";
    $("delay-head").textContent = st.delay_kind === "send" ? "delay to send (s)" : "loop delay (s)";
    var E = view.errors, n = E.worst.length;
    $("worst-now").textContent = n ? fmt(1000 * E.worst[n - 1], 1) : "-";
    if (st.stopping && !view.ended) setStatus("stopping every robot", "stopping");
    var rows = $("robots").tBodies[0].rows;
    for (var i = 0; i < st.robots.length && i < rows.length; i++) {
      var r = st.robots[i], cells = rows[i].cells;
      cells[2].textContent = r.lost ? "LOST" : (r.seen ? "yes" : "no");
      cells[2].className = r.lost ? "bad" : (r.seen ? "" : "warn");
      cells[3].textContent = fmt(r.pose[0], 3);
      cells[4].textContent = fmt(r.pose[1], 3);
      cells[5].textContent = r.pose[2] === null ? "-" : Math.round(r.pose[2] * 180 / Math.PI) + "\u00b0";
      var er = E.robot[i] && E.robot[i].length ? E.robot[i][E.robot[i].length - 1] : null;
      cells[6].textContent = er === null ? "-" : fmt(1000 * er, 1);
      cells[7].textContent = fmt(r.delay, 3);
      cells[8].textContent = r.link;
      cells[8].className = r.link === "lost" ? "bad" : "";
      cells[9].textContent = r.resyncs;
      cells[10].textContent = r.saturated_recent !== null && isFinite(r.saturated_recent)
        ? Math.round(100 * r.saturated_recent) + " / " + Math.round(100 * r.saturated) + " %" : "-";
    }
  }

  // -- charts (hand drawn) ------------------------------------------------------------------------------
  function chart(canvas, opts) {
    var g = canvas.getContext("2d"), W = canvas.width, H = canvas.height;
    var L = 56, R = 12, T = 10, B = 30, pw = W - L - R, ph = H - T - B;
    g.clearRect(0, 0, W, H);
    g.fillStyle = "#fff"; g.fillRect(0, 0, W, H);
    var xmax = opts.xmax > 0 ? opts.xmax : 1;
    var ylo = opts.ymin, yhi = opts.ymax;
    var logy = !!opts.log;
    function X(t) { return L + pw * t / xmax; }
    function Y(v) {
      if (logy) v = Math.log10(Math.max(v, ylo));
      var lo = logy ? Math.log10(ylo) : ylo, hi = logy ? Math.log10(yhi) : yhi;
      return T + ph * (1 - (v - lo) / (hi - lo));
    }
    g.strokeStyle = "#e0e0e0"; g.fillStyle = "#555"; g.lineWidth = 1; g.font = "11px system-ui, sans-serif";
    var k, ticks = opts.yticks;
    for (k = 0; k < ticks.length; k++) {
      var y = Y(ticks[k][0]);
      g.beginPath(); g.moveTo(L, y); g.lineTo(L + pw, y); g.stroke();
      g.fillText(ticks[k][1], 4, y + 4);
    }
    var step = Math.pow(10, Math.floor(Math.log10(xmax / 2)));
    if (xmax / step > 10) step *= 2;
    if (xmax / step > 10) step *= 2.5;
    for (var t = 0; t <= xmax + 1e-9; t += step) {
      g.beginPath(); g.moveTo(X(t), T); g.lineTo(X(t), T + ph); g.stroke();
      g.fillText(+t.toFixed(2) + "", X(t) - 6, H - 14);
    }
    g.fillText("run time (s)", L + pw - 60, H - 2);
    g.strokeStyle = "#999"; g.strokeRect(L, T, pw, ph);
    (opts.marks || []).forEach(function (m) {
      g.strokeStyle = g.fillStyle = m.colour; g.lineWidth = 1.5; g.setLineDash([6, 4]);
      g.beginPath();
      if (m.x !== undefined) { g.moveTo(X(m.x), T); g.lineTo(X(m.x), T + ph); }
      else { g.moveTo(L, Y(m.y)); g.lineTo(L + pw, Y(m.y)); }
      g.stroke(); g.setLineDash([]);
      g.fillText(m.text, m.x !== undefined ? Math.min(X(m.x) + 4, W - 130) : L + 4,
                 m.x !== undefined ? T + 12 : Y(m.y) - 4);
    });
    g.save(); g.beginPath(); g.rect(L, T, pw, ph); g.clip();
    opts.series.forEach(function (s) {
      g.strokeStyle = s.colour; g.lineWidth = s.width || 1.2;
      g.beginPath();
      var pen = false;
      for (var i = 0; i < s.t.length; i++) {
        var v = s.v[i];
        if (v === null || !isFinite(v)) { pen = false; continue; }
        if (opts.gap && i > 0 && s.t[i] - s.t[i - 1] > opts.gap) pen = false;  // no line across a silence
        if (pen) g.lineTo(X(s.t[i]), Y(v)); else g.moveTo(X(s.t[i]), Y(v));
        pen = true;
      }
      g.stroke();
    });
    g.restore();
    var lx = L + 8;
    opts.series.forEach(function (s) {
      if (!s.name) return;
      g.fillStyle = s.colour; g.fillRect(lx, T + ph - 14, 10, 3);
      g.fillStyle = "#333"; g.fillText(s.name, lx + 13, T + ph - 9);
      lx += g.measureText(s.name).width + 28;
    });
  }

  function drawCharts() {
    var s = view.setup;
    if (!s) return;
    var E = view.errors, D = view.delays, i;
    var tLast = E.t.length ? E.t[E.t.length - 1] : 0;
    // the whole run, and the bound's line even when the bound lies beyond the run's end
    var xmax = Math.max(s.duration > 0 ? s.duration : tLast, tLast, s.bound !== null ? 1.05 * s.bound : 0, 1);
    var series = [];
    for (i = 0; i < E.robot.length; i++) series.push({t: E.t, v: E.robot[i], colour: colour(i), name: "robot " + (i + 1)});
    series.push({t: E.t, v: E.worst, colour: "#000", width: 2.5, name: "worst pair"});
    var marks = [{y: s.tolerance, colour: "#2e7d32", text: "tolerance " + (100 * s.tolerance) + " cm"}];
    if (s.bound !== null) marks.push({x: s.bound, colour: "#c62828", text: "eq. 10 bound " + s.bound.toFixed(2) + " s"});
    chart($("errors"), {xmax: xmax, log: true, ymin: 1e-3, ymax: 2,
                        yticks: [[1e-3, "1 mm"], [1e-2, "1 cm"], [1e-1, "10 cm"], [1, "1 m"]],
                        series: series, marks: marks});
    // the axis follows the bulk of the delays (98th percentile), not a start-up outlier
    var all = [], dseries = [];
    for (i = 0; i < D.t.length; i++) {
      for (var k = 0; k < D.delay[i].length; k++) if (D.delay[i][k] !== null) all.push(D.delay[i][k]);
      dseries.push({t: D.t[i], v: D.delay[i], colour: colour(i), name: "robot " + (i + 1)});
    }
    all.sort(function (a, b) { return a - b; });
    var top = Math.max(all.length ? all[Math.floor(0.98 * (all.length - 1))] : 0, s.h || 0, 0.05);
    top = Math.ceil(top * 13) / 10;
    var yt = [];
    for (var q = 0; q <= 4; q++) yt.push([top * q / 4, (top * q / 4).toFixed(2) + " s"]);
    var dm = s.h > 0 ? [{y: s.h, colour: "#6a1b9a", text: "h = " + s.h + " s"}] : [];
    chart($("delays"), {xmax: xmax, ymin: 0, ymax: top, yticks: yt, series: dseries, marks: dm, gap: 0.5});
    document.body.dataset.errorPoints = E.t.length;
  }

  // -- the stop button: the only thing this page can do to the robots -----------------------------------
  $("stop").addEventListener("click", function () {
    var button = $("stop");
    button.disabled = true;
    setStatus("stopping every robot", "stopping");
    fetch("/stop", {method: "POST", headers: {"X-Live-Stop": "1"}}).then(function (r) {
      if (!r.ok) throw new Error("HTTP " + r.status);
      document.body.dataset.stopSent = "1";
    }).catch(function (err) {
      button.disabled = false;
      setStatus("stop NOT sent (" + err.message + "): press Ctrl-C in the run's terminal", "stop-failed");
    });
  });
})();
