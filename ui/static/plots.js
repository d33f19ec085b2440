// Small line plots on a canvas (no plotting library: the pages load nothing from outside).
"use strict";

const COLOURS = ["#d9480f", "#2f9e44", "#1971c2", "#862e9c"];

// series: [{label, values}], flagged: indices to mark; cursor: the current index; onSeek(index).
function linePlot(canvas, title, unit, series, flagged, cursor, onSeek) {
  const width = (canvas.width = canvas.clientWidth || 600);
  const height = canvas.height;
  const g = canvas.getContext("2d");
  const pad = { left: 48, right: 8, top: 18, bottom: 16 };
  const n = Math.max(1, ...series.map((s) => s.values.length));
  const all = series.flatMap((s) => s.values).filter(Number.isFinite);
  let low = Math.min(...all), high = Math.max(...all);
  if (!all.length) { low = 0; high = 1; }
  if (high - low < 1e-9) { low -= 1; high += 1; }
  const x = (i) => pad.left + ((width - pad.left - pad.right) * i) / Math.max(1, n - 1);
  const y = (v) => pad.top + ((height - pad.top - pad.bottom) * (high - v)) / (high - low);
  g.clearRect(0, 0, width, height);
  g.fillStyle = "#333";
  g.font = "12px sans-serif";
  g.fillText(`${title} (${unit})`, pad.left, 12);
  g.fillText(high.toFixed(1), 2, pad.top + 8);
  g.fillText(low.toFixed(1), 2, height - pad.bottom);
  g.fillStyle = "rgba(224, 49, 49, 0.25)";
  for (const i of flagged) g.fillRect(x(i) - 2, pad.top, 4, height - pad.top - pad.bottom);
  series.forEach((s, k) => {
    g.strokeStyle = COLOURS[k % COLOURS.length];
    g.beginPath();
    s.values.forEach((v, i) => (i ? g.lineTo(x(i), y(v)) : g.moveTo(x(i), y(v))));
    g.stroke();
    g.fillStyle = g.strokeStyle;
    g.fillText(s.label, width - pad.right - 40 * (series.length - k), 12);
  });
  g.strokeStyle = "#000";
  g.beginPath();
  g.moveTo(x(cursor), pad.top);
  g.lineTo(x(cursor), height - pad.bottom);
  g.stroke();
  canvas.onclick = (event) => {
    const box = canvas.getBoundingClientRect();
    const i = Math.round(((event.clientX - box.left - pad.left) / (width - pad.left - pad.right)) * (n - 1));
    onSeek(Math.min(n - 1, Math.max(0, i)));
  };
}
