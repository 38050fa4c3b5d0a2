import { s, fmt } from './ui.js';

/** A histogram of ok and rejected counts per bin, with an optional threshold line. */
export function histogram({ edges, ok, rejected, threshold, unit, width = 300, height = 120, log = false }) {
  const pad = { l: 34, r: 8, t: 8, b: 22 };
  const w = width - pad.l - pad.r, hgt = height - pad.t - pad.b;
  const n = ok.length;
  const max = Math.max(1, ...ok.map((v, i) => v + rejected[i]));
  const lo = edges[0], hi = edges[n];
  const tx = log ? (v) => Math.log(Math.max(v, 1e-3)) : (v) => v;
  const x = (v) => pad.l + (hi > lo ? ((tx(v) - tx(lo)) / (tx(hi) - tx(lo))) * w : w / 2);
  const y = (c) => pad.t + hgt - (c / max) * hgt;
  const g = s('svg', { width, height, class: 'hist', viewBox: `0 0 ${width} ${height}` });
  for (let i = 0; i < n; i++) {
    const x0 = x(edges[i]), x1 = Math.max(x(edges[i + 1]) - 1, x0 + 1);
    if (ok[i]) g.appendChild(s('rect', { x: x0, y: y(ok[i]), width: x1 - x0, height: y(0) - y(ok[i]), class: 'bar-ok' }, s('title', {}, `${fmt(edges[i])}–${fmt(edges[i + 1])}: ${ok[i]} ok`)));
    if (rejected[i]) g.appendChild(s('rect', { x: x0, y: y(ok[i] + rejected[i]), width: x1 - x0, height: y(0) - y(rejected[i]), class: 'bar-rej' }, s('title', {}, `${fmt(edges[i])}–${fmt(edges[i + 1])}: ${rejected[i]} rejected`)));
  }
  g.appendChild(s('line', { x1: pad.l, x2: pad.l + w, y1: y(0), y2: y(0), class: 'axis' }));
  g.appendChild(s('text', { x: pad.l, y: height - 6, class: 'tick' }, fmt(lo)));
  g.appendChild(s('text', { x: pad.l + w, y: height - 6, class: 'tick', 'text-anchor': 'end' }, fmt(hi) + (unit ? ' ' + unit : '')));
  g.appendChild(s('text', { x: pad.l - 4, y: pad.t + 8, class: 'tick', 'text-anchor': 'end' }, String(max)));
  if (threshold && threshold.value !== null) {
    const tx0 = x(threshold.value);
    g.appendChild(s('line', { x1: tx0, x2: tx0, y1: pad.t - 4, y2: y(0), class: 'threshold' }));
    g.appendChild(s('text', { x: Math.min(tx0 + 3, width - 60), y: pad.t + 8, class: 'threshold-label' }, (threshold.upper ? '≤ ' : '≥ ') + fmt(threshold.value)));
  }
  return g;
}

/** Per-frame series with the current frame marked; returns {el, mark(frame)}. */
export function seriesPlot(series, frames, { width = 820, height = 150, marks = [] } = {}) {
  const pad = { l: 40, r: 190, t: 10, b: 20 };
  const w = width - pad.l - pad.r, hgt = height - pad.t - pad.b;
  const g = s('svg', { width, height, class: 'series', viewBox: `0 0 ${width} ${height}` });
  const x = (f) => pad.l + (frames > 1 ? (f / (frames - 1)) * w : 0);
  g.appendChild(s('line', { x1: pad.l, x2: pad.l + w, y1: pad.t + hgt, y2: pad.t + hgt, class: 'axis' }));
  g.appendChild(s('text', { x: pad.l, y: height - 5, class: 'tick' }, '0'));
  g.appendChild(s('text', { x: pad.l + w, y: height - 5, class: 'tick', 'text-anchor': 'end' }, String(frames - 1)));
  series.forEach((se, k) => {
    const top = Math.max(...se.values);
    const max = Math.max(1e-9, top);
    const y = (v) => pad.t + hgt - (v / max) * hgt;
    let d = '';
    se.values.forEach((v, f) => { d += (f ? 'L' : 'M') + x(f).toFixed(1) + ' ' + y(v).toFixed(1); });
    g.appendChild(s('path', { d, class: 'line', stroke: se.color, fill: 'none' }));
    g.appendChild(s('text', { x: pad.l + w + 6, y: pad.t + 12 + 14 * k, class: 'legend', fill: se.color }, `${se.name} (max ${fmt(top)})`));
  });
  for (const m of marks) {
    g.appendChild(s('line', { x1: x(m.frame), x2: x(m.frame), y1: pad.t, y2: pad.t + hgt, class: 'fail-mark' }, s('title', {}, m.label)));
  }
  const cursor = s('line', { x1: x(0), x2: x(0), y1: pad.t, y2: pad.t + hgt, class: 'cursor' });
  g.appendChild(cursor);
  return {
    el: g,
    mark(f) { cursor.setAttribute('x1', x(f)); cursor.setAttribute('x2', x(f)); },
  };
}
