// Line plots on a <canvas>: axes with round ticks, several series, optional labelled
// spans (phones) and a vertical playhead. Small on purpose: the page plots residuals per
// frame and activation curves, nothing that needs a charting library.

export const PALETTE = [
  '#1f77b4', '#d62728', '#2ca02c', '#ff7f0e', '#9467bd',
  '#8c564b', '#e377c2', '#17becf', '#bcbd22', '#7f7f7f',
];

function niceStep(span, count) {
  const raw = span / Math.max(1, count);
  const power = 10 ** Math.floor(Math.log10(raw));
  const unit = raw / power;
  const nice = unit < 1.5 ? 1 : unit < 3 ? 2 : unit < 7 ? 5 : 10;
  return nice * power;
}

function ticks(lo, hi, count, integer = false) {
  const step = integer ? Math.max(1, niceStep(hi - lo || 1, count)) : niceStep(hi - lo || 1, count);
  const result = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) result.push(v);
  return result;
}

function format(value) {
  const magnitude = Math.abs(value);
  if (magnitude === 0) return '0';
  if (magnitude >= 1e5 || magnitude < 1e-3) return value.toExponential(1);
  return String(Number(value.toPrecision(3)));
}

// Fits the canvas's backing store to its CSS size and the device pixel ratio.
function prepare(canvas) {
  const ratio = window.devicePixelRatio || 1;
  const width = canvas.clientWidth || canvas.width;
  const height = canvas.clientHeight || canvas.height;
  if (canvas.width !== Math.round(width * ratio) || canvas.height !== Math.round(height * ratio)) {
    canvas.width = Math.round(width * ratio);
    canvas.height = Math.round(height * ratio);
  }
  const context = canvas.getContext('2d');
  context.setTransform(ratio, 0, 0, ratio, 0, 0);
  return { context, width, height };
}

// options: {series: [{x: number[], y: number[], label, color, dots}], xLabel, yLabel,
//           xRange: [lo, hi], yRange: [lo, hi], xInteger (whole-number x ticks),
//           spans: [{start, end, label}], playhead}
// Returns the number of points drawn (tests and the page's status line read it).
export function linePlot(canvas, options) {
  const { context: g, width, height } = prepare(canvas);
  const series = options.series || [];
  const margin = { left: 62, right: 12, top: 10, bottom: 34 };
  const plotW = Math.max(10, width - margin.left - margin.right);
  const plotH = Math.max(10, height - margin.top - margin.bottom);
  g.clearRect(0, 0, width, height);
  g.fillStyle = '#fff';
  g.fillRect(0, 0, width, height);

  let [x0, x1] = options.xRange || [Infinity, -Infinity];
  let [y0, y1] = options.yRange || [Infinity, -Infinity];
  if (!options.xRange || !options.yRange) {
    for (const s of series) {
      for (let i = 0; i < s.x.length; i += 1) {
        if (!Number.isFinite(s.y[i])) continue;
        if (!options.xRange) { x0 = Math.min(x0, s.x[i]); x1 = Math.max(x1, s.x[i]); }
        if (!options.yRange) { y0 = Math.min(y0, s.y[i]); y1 = Math.max(y1, s.y[i]); }
      }
    }
  }
  if (!Number.isFinite(x0)) { x0 = 0; x1 = 1; }
  if (!Number.isFinite(y0)) { y0 = 0; y1 = 1; }
  if (!options.yRange) { y0 = Math.min(0, y0); y1 = y1 > y0 ? y1 * 1.05 : y0 + 1; }
  if (x1 <= x0) x1 = x0 + 1;
  const px = (x) => margin.left + ((x - x0) / (x1 - x0)) * plotW;
  const py = (y) => margin.top + plotH - ((y - y0) / (y1 - y0)) * plotH;

  g.font = '11px system-ui, sans-serif';
  g.strokeStyle = '#e3e3e3';
  g.fillStyle = '#555';
  g.lineWidth = 1;
  g.textAlign = 'right';
  g.textBaseline = 'middle';
  for (const t of ticks(y0, y1, 4)) {
    g.beginPath(); g.moveTo(margin.left, py(t)); g.lineTo(margin.left + plotW, py(t)); g.stroke();
    g.fillText(format(t), margin.left - 4, py(t));
  }
  g.textAlign = 'center';
  g.textBaseline = 'top';
  for (const t of ticks(x0, x1, 6, options.xInteger)) {
    g.beginPath(); g.moveTo(px(t), margin.top); g.lineTo(px(t), margin.top + plotH); g.stroke();
    g.fillText(format(t), px(t), margin.top + plotH + 3);
  }
  for (const span of options.spans || []) {
    const a = Math.max(px(span.start), margin.left);
    const b = Math.min(px(span.end), margin.left + plotW);
    if (b <= a) continue;
    g.fillStyle = 'rgba(0, 0, 0, 0.035)';
    g.fillRect(a, margin.top, b - a, plotH);
    g.strokeStyle = '#ccc';
    g.beginPath(); g.moveTo(a, margin.top); g.lineTo(a, margin.top + plotH); g.stroke();
    g.fillStyle = '#666';
    g.textBaseline = 'top';
    g.fillText(span.label, (a + b) / 2, margin.top + 1);
  }
  g.strokeStyle = '#888';
  g.strokeRect(margin.left, margin.top, plotW, plotH);
  if (options.xLabel) {
    g.fillStyle = '#333';
    g.fillText(options.xLabel, margin.left + plotW / 2, height - 14);
  }
  if (options.yLabel) {
    g.save();
    g.translate(12, margin.top + plotH / 2);
    g.rotate(-Math.PI / 2);
    g.textBaseline = 'middle';
    g.fillText(options.yLabel, 0, 0);
    g.restore();
  }

  let drawn = 0;
  g.save();
  g.beginPath();
  g.rect(margin.left, margin.top, plotW, plotH);
  g.clip();
  series.forEach((s, index) => {
    g.strokeStyle = s.color || PALETTE[index % PALETTE.length];
    g.fillStyle = g.strokeStyle;
    g.lineWidth = 1.5;
    g.beginPath();
    let pen = false;
    for (let i = 0; i < s.x.length; i += 1) {
      if (!Number.isFinite(s.y[i])) { pen = false; continue; }
      const X = px(s.x[i]);
      const Y = py(s.y[i]);
      if (pen) g.lineTo(X, Y); else g.moveTo(X, Y);
      pen = true;
      drawn += 1;
    }
    g.stroke();
    if (s.dots) {
      for (let i = 0; i < s.x.length; i += 1) {
        if (Number.isFinite(s.y[i])) g.fillRect(px(s.x[i]) - 1.5, py(s.y[i]) - 1.5, 3, 3);
      }
    }
  });
  if (options.playhead !== undefined && options.playhead !== null) {
    g.strokeStyle = '#000';
    g.lineWidth = 1.5;
    g.beginPath();
    g.moveTo(px(options.playhead), margin.top);
    g.lineTo(px(options.playhead), margin.top + plotH);
    g.stroke();
  }
  g.restore();

  const labelled = series.filter((s) => s.label);
  if (labelled.length && labelled.length <= 12) {
    g.textAlign = 'left';
    g.textBaseline = 'middle';
    let x = margin.left + 6;
    const y = margin.top + plotH - 8;
    labelled.forEach((s) => {
      const index = series.indexOf(s);
      const w = g.measureText(s.label).width;
      g.fillStyle = 'rgba(255,255,255,0.8)';
      g.fillRect(x - 2, y - 7, w + 18, 14);
      g.fillStyle = s.color || PALETTE[index % PALETTE.length];
      g.fillRect(x, y - 1, 10, 3);
      g.fillStyle = '#333';
      g.fillText(s.label, x + 13, y);
      x += w + 24;
    });
  }
  return drawn;
}
