// Draws every chart of the page with uPlot from the JSON next to it (see src/ui/chart.rs).
// No inline script: the pages' Content-Security-Policy allows scripts from this server only.
"use strict";
(function () {
  // Time axes (x_kind "time", Unix seconds) in the browser's time zone, 24-hour clock and
  // ISO-ordered dates: the date under the first tick and wherever it changes.
  var dayOf = uPlot.fmtDate("{YYYY}-{MM}-{DD}");
  var stamp = uPlot.fmtDate("{YYYY}-{MM}-{DD} {HH}:{mm}:{ss}");
  function timeTicks(u, splits) {
    var span = u.scales.x.max - u.scales.x.min;
    var clock = uPlot.fmtDate(span < 60 ? "{HH}:{mm}:{ss}.{fff}" : span < 600 ? "{HH}:{mm}:{ss}" : "{HH}:{mm}");
    var previous = null;
    return splits.map(function (s) {
      var d = new Date(s * 1000);
      var day = dayOf(d);
      var label = span > 3 * 86400 ? day : day !== previous ? clock(d) + "\n" + day : clock(d);
      previous = day;
      return label;
    });
  }
  function timeValue(u, v) {
    return v == null ? "—" : stamp(new Date(v * 1000));
  }
  // Values under the cursor to 7 significant digits: uPlot's default (3 decimals) shows a
  // scale factor of 1.000123 as "1" and a stage-2 error of 2e-5 deg/s as "0".
  // Y ticks with as many decimals as their step needs: uPlot's default (3 decimals) labels
  // every tick of a scale factor 1.022201..1.022206 "1.022".
  function numberTicks(u, splits, axis, space, step) {
    var d = 0;
    while (d < 12 && Math.abs(Math.round(step * Math.pow(10, d)) - step * Math.pow(10, d)) > 1e-6 * step * Math.pow(10, d)) d++;
    return splits.map(function (v) { return v == null ? "" : v.toFixed(d); });
  }
  function seriesValue(u, v) {
    return v == null ? "—" : String(Number(v.toPrecision(7)));
  }
  function draw(el) {
    var data = document.querySelector('script[data-for="' + el.id + '"]');
    if (!data) return;
    var c = JSON.parse(data.textContent);
    var time = c.x_kind === "time";
    var series = [time ? { label: c.x_label, value: timeValue } : { label: c.x_label }];
    var columns = [c.x];
    c.series.forEach(function (s) {
      var opt = { label: s.label, stroke: s.color, width: s.points ? 0 : 1.5, spanGaps: false,
        scale: s.right ? "y2" : "y", value: seriesValue };
      if (s.dashed) opt.dash = [6, 4];
      if (s.points) {
        opt.paths = function () { return null; };
        opt.points = { show: true, size: 7, fill: s.color, stroke: s.color };
      } else {
        opt.points = { show: c.x.length <= 200, size: 4 };
      }
      series.push(opt);
      columns.push(s.values);
    });
    var scales = { x: { time: time }, y: { auto: true } };
    var xAxis = { label: c.x_label, stroke: "#222" };
    if (time) { xAxis.values = timeTicks; xAxis.size = 56; xAxis.space = 100; }
    var axes = [
      xAxis,
      { label: c.y_label, stroke: "#222", size: 80, scale: "y", values: numberTicks }
    ];
    if (c.y2_label) {
      scales.y2 = { auto: true };
      axes.push({ label: c.y2_label, stroke: "#222", size: 80, scale: "y2", side: 1,
        grid: { show: false }, values: numberTicks });
    }
    var markers = c.markers || [];
    var bands = c.bands || [];
    var opts = {
      width: Math.max(300, el.clientWidth),
      height: 300,
      scales: scales,
      series: series,
      axes: axes,
      legend: { live: true },
      hooks: {
        // Shaded spans (a control chart's baseline) under the grid and the series.
        drawClear: [function (u) {
          var ctx = u.ctx;
          ctx.save();
          ctx.fillStyle = "rgba(11, 79, 138, 0.09)";
          bands.forEach(function (b) {
            var left = Math.max(u.bbox.left, u.valToPos(b.from, "x", true));
            var right = Math.min(u.bbox.left + u.bbox.width, u.valToPos(b.to, "x", true));
            if (right > left) ctx.fillRect(left, u.bbox.top, right - left, u.bbox.height);
          });
          ctx.restore();
        }],
        draw: [function (u) {
          var ctx = u.ctx;
          ctx.save();
          ctx.strokeStyle = "#6b4e00";
          ctx.setLineDash([3, 3]);
          ctx.lineWidth = 1;
          markers.forEach(function (m) {
            var x = u.valToPos(m.at, "x", true);
            if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) return;
            ctx.beginPath();
            ctx.moveTo(x, u.bbox.top);
            ctx.lineTo(x, u.bbox.top + u.bbox.height);
            ctx.stroke();
          });
          ctx.restore();
        }]
      }
    };
    el.uplot = new uPlot(opts, columns, el);
  }
  // Exposed for the browser test that draws a 50,000-point chart.
  window.gyrocalDraw = draw;
  function drawAll() {
    document.querySelectorAll("[data-chart]").forEach(draw);
  }
  var resizing;
  window.addEventListener("resize", function () {
    clearTimeout(resizing);
    resizing = setTimeout(function () {
      document.querySelectorAll("[data-chart]").forEach(function (el) {
        if (el.uplot) el.uplot.setSize({ width: Math.max(300, el.clientWidth), height: 300 });
      });
    }, 150);
  });
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", drawAll);
  else drawAll();
})();
