import { marked } from 'marked';
import { install, load } from './data.js';
import { h, s, fmt, ms } from './ui.js';
import { histogram, seriesPlot } from './charts.js';
import { Viewer } from './viewer.js';

const STATE_COLORS = { done: '#2ca02c', failed: '#d62728', partial: '#ff9f1a', stale: '#8c8c8c' };
const PALETTE = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2', '#7f7f7f', '#bcbd22', '#17becf', '#393b79', '#637939'];

let RUN = null;
const sections = {};

install((run) => {
  RUN = window.MOGRAS_RUN = run;
  start();
});

function start() {
  const app = document.getElementById('app');
  app.textContent = '';
  const tabs = [['overview', 'Overview'], ['stages', 'Stages'], ['timeline', 'Timeline'], ['sequences', 'Sequences'], ['card', 'Dataset card']];
  if (RUN.compare) tabs.push(['compare', 'Compare']);
  const nav = h('nav', { class: 'tabs' }, tabs.map(([id, label]) => h('button', { 'data-tab': id, onclick: () => show(id) }, label)));
  app.appendChild(h('header', {}, h('h1', {}, 'mogras report'), h('div', { class: 'run-path' }, RUN.run, RUN.config ? ` · ${RUN.config.file}` : '', ` · ${fmt(RUN.wall_s, 1)} s last run · ${RUN.jobs} jobs`), nav));
  for (const [id] of tabs) {
    sections[id] = h('section', { id: 'tab-' + id, class: 'tab', hidden: true });
    app.appendChild(sections[id]);
  }
  for (const w of RUN.warnings || []) sections.overview.appendChild(h('p', { class: 'warning' }, 'warning: ' + w));
  overview(sections.overview);
  stages(sections.stages);
  if (RUN.card) sections.card.appendChild(h('article', { class: 'card' }, htmlOf(marked.parse(RUN.card))));
  else sections.card.appendChild(h('p', {}, 'This run has no dataset card (no export stage ran).'));
  if (RUN.compare) compare(sections.compare);
  const initial = (location.hash || '#overview').slice(1);
  show(sections[initial] ? initial : 'overview');
  window.addEventListener('hashchange', () => { const id = location.hash.slice(1); if (sections[id]) show(id); });
  document.body.dataset.ready = '1';
}

function htmlOf(html) {
  const t = document.createElement('template');
  t.innerHTML = html;
  return t.content;
}

const shown = new Set();
function show(id) {
  for (const [k, el] of Object.entries(sections)) el.hidden = k !== id;
  document.querySelectorAll('nav.tabs button').forEach((b) => b.classList.toggle('active', b.dataset.tab === id));
  if (!shown.has(id)) {
    shown.add(id);
    if (id === 'timeline') timeline(sections.timeline);
    if (id === 'sequences') sequences(sections.sequences);
  }
  if (location.hash !== '#' + id) history.replaceState(null, '', '#' + id);
}

// ---------------------------------------------------------------------------- overview

function layers() {
  const { nodes, edges } = RUN.dag;
  const depth = Object.fromEntries(nodes.map((n) => [n, 0]));
  for (let pass = 0; pass < nodes.length; pass++) {
    for (const e of edges) if (depth[e.from] !== undefined && depth[e.to] !== undefined) depth[e.to] = Math.max(depth[e.to], depth[e.from] + 1);
  }
  return depth;
}

function dag() {
  const depth = layers();
  const byStage = Object.fromEntries(RUN.stages.map((st) => [st.name, st]));
  const cols = {};
  for (const n of RUN.dag.nodes) (cols[depth[n]] = cols[depth[n]] || []).push(n);
  const W = 168, H = 62, GX = 42, GY = 16;
  const ncol = Math.max(...Object.keys(cols).map(Number)) + 1;
  const nrow = Math.max(...Object.values(cols).map((c) => c.length));
  const width = ncol * (W + GX) + 10, height = nrow * (H + GY) + 10;
  const pos = {};
  for (const [c, list] of Object.entries(cols)) list.forEach((n, r) => { pos[n] = { x: 5 + c * (W + GX), y: 5 + r * (H + GY) + ((nrow - list.length) * (H + GY)) / 2 }; });
  const svg = s('svg', { width, height, class: 'dag', viewBox: `0 0 ${width} ${height}`, style: `max-width:100%;height:auto` });
  for (const e of RUN.dag.edges) {
    const a = pos[e.from], b = pos[e.to];
    if (!a || !b) continue;
    const x1 = a.x + W, y1 = a.y + H / 2, x2 = b.x, y2 = b.y + H / 2, mx = (x1 + x2) / 2;
    svg.appendChild(s('path', { d: `M${x1} ${y1} C${mx} ${y1} ${mx} ${y2} ${x2 - 4} ${y2}`, class: 'edge' }, s('title', {}, `${e.from} → ${e.to}${e.slot ? ' (' + e.slot + ')' : ''}`)));
  }
  for (const n of RUN.dag.nodes) {
    const st = byStage[n], p = pos[n], c = st.status;
    const g = s('g', { class: 'dag-node', 'data-stage': n, 'data-state': st.state, transform: `translate(${p.x},${p.y})` });
    g.appendChild(s('rect', { width: W, height: H, rx: 6, fill: STATE_COLORS[st.state] || '#999', class: 'node-box' }));
    g.appendChild(s('text', { x: 8, y: 17, class: 'node-name' }, n));
    g.appendChild(s('text', { x: W - 8, y: 17, class: 'node-kind', 'text-anchor': 'end' }, st.kind));
    g.appendChild(s('text', { x: 8, y: 35, class: 'node-count' }, `${st.ok} ok / ${c.total} tasks`));
    g.appendChild(s('text', { x: 8, y: 51, class: 'node-count' }, `${c.rejected} rej · ${c.failed} failed · ${c.pending} pend`));
    g.appendChild(s('title', {}, `${n} (${st.kind}): ${st.state}${c.note ? ' — ' + c.note : ''}`));
    g.addEventListener('click', () => { show('stages'); document.getElementById('stage-' + n)?.scrollIntoView(); });
    svg.appendChild(g);
  }
  return svg;
}

function overview(el) {
  el.appendChild(h('h2', {}, 'Pipeline'));
  el.appendChild(h('div', { class: 'legend' }, Object.entries(STATE_COLORS).map(([k, c]) => h('span', { class: 'chip', style: `background:${c}` }, k))));
  el.appendChild(h('div', { class: 'scroll' }, dag()));
  if (!RUN.dag.edges.length) el.appendChild(h('p', { class: 'warning' }, 'The stage graph\'s edges come from the config recorded in the dataset card; this run has none (pass --config to mogras report).'));
  const head = ['stage', 'kind', 'state', 'total', 'done', 'ok', 'rejected', 'failed', 'skipped', 'pending', 'executed', 'cached', 'wall', 'code version', 'this binary', 'note'];
  const rows = RUN.stages.map((st) => {
    const c = st.status;
    return h('tr', { 'data-stage': st.name },
      h('td', {}, st.name), h('td', {}, st.kind), h('td', {}, h('span', { class: 'chip', style: `background:${STATE_COLORS[st.state]}` }, st.state)),
      ...[['total', c.total], ['done', c.done], ['ok', st.ok], ['rejected', c.rejected], ['failed', c.failed], ['skipped', c.skipped], ['pending', c.pending], ['executed', c.executed_last_run], ['cached', c.cached_last_run]]
        .map(([k, v]) => h('td', { class: 'num', 'data-count': k }, String(v))),
      h('td', { class: 'num' }, fmt(c.wall_s, 2) + ' s'), h('td', {}, st.code_version ?? '–'), h('td', {}, st.code_version_now ?? 'unknown kind'), h('td', {}, c.note || ''));
  });
  el.appendChild(h('h2', {}, 'Stages'));
  el.appendChild(h('div', { class: 'scroll' }, h('table', { class: 'counts' }, h('thead', {}, h('tr', {}, head.map((x) => h('th', {}, x)))), h('tbody', {}, rows))));
  if (RUN.failures.length) {
    el.appendChild(h('h2', {}, `Failures (${RUN.failures.length})`));
    el.appendChild(h('ul', { class: 'failures' }, RUN.failures.slice(0, 200).map((f) => h('li', {}, h('b', {}, f.stage), ' / ', f.item, ': ', f.error.join(': ')))));
  }
  if (RUN.repairs.length) el.appendChild(h('p', {}, `Repaired artifacts: ${RUN.repairs.length}`));
  el.appendChild(h('h2', {}, 'Config'));
  if (RUN.config) {
    el.appendChild(h('p', {}, `${RUN.config.file}${RUN.config.overrides ? ' · overrides: ' + RUN.config.overrides : ''} · mogras ${RUN.mogras_version}`));
    el.appendChild(h('pre', { class: 'config' }, RUN.config.source));
  } else el.appendChild(h('p', {}, 'No config recorded (no dataset card).'));
}

// ---------------------------------------------------------------------------- stages

function stages(el) {
  for (const st of RUN.stages) {
    const c = st.status;
    const card = h('div', { class: 'stage', id: 'stage-' + st.name, 'data-stage': st.name });
    card.appendChild(h('h2', {}, h('span', { class: 'chip', style: `background:${STATE_COLORS[st.state]}` }, st.state), ' ', st.name, h('small', {}, ` ${st.kind} v${st.code_version ?? '?'}`)));
    if (st.description) card.appendChild(h('p', { class: 'desc' }, st.description));
    card.appendChild(h('p', { class: 'io' }, `items in: ${c.total} · out (ok): ${st.ok} · rejected: ${c.rejected} · failed: ${c.failed} · skipped: ${c.skipped} · pending: ${c.pending} · executed last run: ${c.executed_last_run}, cached: ${c.cached_last_run}`, c.note ? ` · ${c.note}` : ''));
    if (st.audit_error) card.appendChild(h('p', { class: 'warning' }, st.audit_error));
    const grid = h('div', { class: 'grid' });
    if (st.reasons && st.reasons.length) {
      grid.appendChild(h('div', { class: 'panel wide' }, h('h3', {}, 'Rejections by reason'),
        h('table', { class: 'reasons' }, h('tbody', {}, st.reasons.map((r) => h('tr', {}, h('td', { class: 'num' }, String(r.count)), h('td', {}, r.outcome), h('td', { title: r.example }, r.reason)))))));
    }
    if (st.wall) {
      const w = st.wall;
      grid.appendChild(h('div', { class: 'panel' }, h('h3', {}, 'Wall time per task'),
        histogram({ edges: w.edges, ok: w.ok, rejected: w.rejected, unit: 'ms', log: w.edges[w.edges.length - 1] > 20 * Math.max(w.edges[0], 1e-3) }),
        h('p', { class: 'small' }, `n ${w.n} · total ${ms(w.sum_ms)} · p50 ${ms(w.p50)} · p95 ${ms(w.p95)} · max ${ms(w.max)}`)));
      grid.appendChild(h('div', { class: 'panel auto' }, h('h3', {}, 'Slowest items'),
        h('table', { class: 'slow' }, h('tbody', {}, w.slowest.map((x) => h('tr', {}, h('td', { class: 'num' }, ms(x.wall_ms)), h('td', {}, x.outcome), h('td', { class: 'key' }, x.item)))))));
    }
    for (const m of st.metrics || []) {
      if (!m.edges) { grid.appendChild(h('div', { class: 'panel' }, h('h3', {}, m.name), h('p', { class: 'small' }, `no values (${m.nulls} null)`))); continue; }
      const t = m.threshold;
      grid.appendChild(h('div', { class: 'panel metric', 'data-metric': m.name }, h('h3', { title: m.description }, m.name, m.unit ? h('small', {}, ` [${m.unit}]`) : ''),
        histogram({ edges: m.edges, ok: m.ok, rejected: m.rejected, threshold: t, unit: m.unit }),
        h('p', { class: 'small' }, `n ${m.n}${m.nulls ? ` (+${m.nulls} null)` : ''} · mean ${fmt(m.mean)} · p50 ${fmt(m.p50)} · min ${fmt(m.min)} · max ${fmt(m.max)}`),
        t ? h('p', { class: 'small threshold-text' }, `${t.param} = ${fmt(t.value)}: ${t.over} of ${m.n} ${t.upper ? 'above' : 'below'} (${fmt(100 * t.share, 1)} %)`) : null));
    }
    card.appendChild(grid);
    el.appendChild(card);
  }
}

// ---------------------------------------------------------------------------- timeline

async function timeline(el) {
  el.appendChild(h('p', { class: 'loading' }, 'Loading the timeline…'));
  const t = await load('timeline');
  el.textContent = '';
  el.appendChild(h('h2', {}, 'Task timeline of the last run'));
  el.appendChild(h('p', { class: 'small' }, 'One row per stage, one bar per task the last run executed (cached tasks are not shown). A task ends when its manifest was written and starts its wall time earlier.'));
  const rows = t.stages.map((name, i) => ({ name, tasks: t.tasks[i] })).filter((r) => r.tasks.length);
  if (!rows.length) { el.appendChild(h('p', {}, 'The last run executed no task (everything was cached).')); return; }
  const end = Math.max(...rows.flatMap((r) => r.tasks.map((x) => x[0] + x[1])), 1);
  const W = 1100, L = 120, RH = 22, H = rows.length * RH + 30;
  const canvas = h('canvas', { width: W, height: H, class: 'timeline' });
  el.appendChild(canvas);
  const g = canvas.getContext('2d');
  g.font = '12px sans-serif';
  const x = (v) => L + (v / end) * (W - L - 10);
  rows.forEach((r, i) => {
    const y = i * RH + 4;
    g.fillStyle = '#333'; g.fillText(r.name, 4, y + 14);
    g.fillStyle = PALETTE[i % PALETTE.length]; g.globalAlpha = 0.55;
    for (const [a, d] of r.tasks) g.fillRect(x(a), y + 2, Math.max(1, x(a + d) - x(a)), RH - 6);
    g.globalAlpha = 1;
  });
  g.strokeStyle = '#999'; g.beginPath(); g.moveTo(L, H - 24); g.lineTo(W - 10, H - 24); g.stroke();
  g.fillStyle = '#333';
  for (let k = 0; k <= 5; k++) { const v = (end * k) / 5; g.fillText(ms(v), x(v) - (k === 5 ? 50 : 0), H - 8); }
  const table = h('table', { class: 'counts' }, h('thead', {}, h('tr', {}, ['stage', 'tasks', 'first start', 'last end', 'busy (sum of wall)'].map((c) => h('th', {}, c)))),
    h('tbody', {}, rows.map((r) => h('tr', {}, h('td', {}, r.name), h('td', { class: 'num' }, String(r.tasks.length)),
      h('td', { class: 'num' }, ms(Math.min(...r.tasks.map((x) => x[0])))), h('td', { class: 'num' }, ms(Math.max(...r.tasks.map((x) => x[0] + x[1])))),
      h('td', { class: 'num' }, ms(r.tasks.reduce((a, x) => a + x[1], 0)))))));
  el.appendChild(table);
}

// ---------------------------------------------------------------------------- sequences

const PAGE = 50;
async function sequences(el) {
  el.appendChild(h('p', { class: 'loading' }, 'Loading the sequences…'));
  const items = await load('items');
  el.textContent = '';
  const cols = items.columns;
  const byName = Object.fromEntries(cols.map((c, i) => [c.name, i]));
  const n = items.rows;
  let order = Array.from({ length: n }, (_, i) => i), view = order, page = 0, sortCol = -1, sortDir = 1;
  const shownCols = cols.map((c, i) => i).filter((i) => !/\.executed$/.test(cols[i].name));
  const filter = h('input', { type: 'search', placeholder: 'filter: text in sequence, split, status, stage, reason', class: 'filter', oninput: apply });
  const status = h('select', { onchange: apply }, ['all', 'accepted', 'rejected', 'failed', 'pending', 'skipped'].map((x) => h('option', { value: x }, x)));
  const info = h('span', { class: 'small' });
  const pager = h('span', { class: 'pager' });
  const tbody = h('tbody', {});
  const thead = h('thead', {}, h('tr', {}, shownCols.map((i) => h('th', { 'data-col': cols[i].name, onclick: () => sortBy(i) }, cols[i].name))));
  el.appendChild(h('h2', {}, `Sequences (${n})`));
  if (!n) el.appendChild(h('p', {}, 'This run has no sequence stages (walk_align, grasp, infill, pen_filter), or they have no audit tables.'));
  el.appendChild(h('div', { class: 'controls' }, filter, ' status ', status, ' ', info, ' ', pager));
  el.appendChild(h('div', { class: 'scroll table-wrap' }, h('table', { class: 'items' }, thead, tbody)));
  const viewerBox = h('div', { class: 'viewer-box' });
  el.appendChild(viewerBox);
  const text = ['sequence', 'split', 'status', 'stage', 'reason'].map((c) => byName[c]).filter((i) => i !== undefined);
  function apply() {
    const q = filter.value.trim().toLowerCase(), st = status.value;
    view = order.filter((r) => (st === 'all' || cols[byName.status].values[r] === st) && (!q || text.some((c) => String(cols[c].values[r] ?? '').toLowerCase().includes(q))));
    page = 0; draw();
  }
  function sortBy(i) {
    sortDir = sortCol === i ? -sortDir : 1; sortCol = i;
    const v = cols[i].values;
    order = order.slice().sort((a, b) => {
      const x = v[a], y = v[b];
      if (x === y) return a - b;
      if (x === null || x === undefined) return 1;
      if (y === null || y === undefined) return -1;
      return (x < y ? -1 : 1) * sortDir;
    });
    thead.querySelectorAll('th').forEach((th) => th.classList.remove('asc', 'desc'));
    thead.querySelector(`th[data-col="${CSS.escape(cols[i].name)}"]`).classList.add(sortDir > 0 ? 'asc' : 'desc');
    apply();
  }
  function draw() {
    tbody.textContent = '';
    const pages = Math.max(1, Math.ceil(view.length / PAGE));
    for (const r of view.slice(page * PAGE, (page + 1) * PAGE)) {
      tbody.appendChild(h('tr', { 'data-row': r, 'data-status': cols[byName.status].values[r], onclick: () => openSequence(viewerBox, items, r) },
        shownCols.map((i) => { const v = cols[i].values[r]; return h('td', { class: cols[i].type === 'num' ? 'num' : '' }, cols[i].type === 'num' ? fmt(v) : v === null ? '–' : String(v)); })));
    }
    info.textContent = `${view.length} of ${n} shown`;
    pager.textContent = '';
    pager.appendChild(h('button', { onclick: () => { if (page > 0) { page--; draw(); } }, disabled: page === 0 }, '‹'));
    pager.appendChild(document.createTextNode(` page ${page + 1} / ${pages} `));
    pager.appendChild(h('button', { onclick: () => { if (page + 1 < pages) { page++; draw(); } }, disabled: page + 1 >= pages }, '›'));
  }
  draw();
  window.MOGRAS.items = items;
  window.MOGRAS.openSequence = (r) => openSequence(viewerBox, items, r);
}

let viewer = null;
async function openSequence(box, items, row) {
  box.textContent = '';
  box.dataset.state = 'loading';
  const seq = await load('seq/' + row);
  const sceneIdx = RUN.scene_files[seq.scene], objIdx = RUN.object_files[seq.object];
  box.appendChild(h('h2', {}, seq.key));
  const rejected = seq.status !== 'accepted';
  box.appendChild(h('p', { class: rejected ? 'why rejected' : 'why accepted' }, rejected ? `${seq.status} at stage ${seq.stage}: ${seq.reason}` : `accepted (through ${seq.stage})`));
  const canvas = h('canvas', { width: 900, height: 520, class: 'viewer', 'data-row': row });
  const slider = h('input', { type: 'range', min: 0, max: 0, value: 0, class: 'scrub' });
  const label = h('span', { class: 'frame-label' }, 'frame 0');
  const playBtn = h('button', { class: 'play' }, 'play');
  const zoom = h('button', { class: 'zoom', onclick: () => viewer.focusBody() }, 'close up');
  const overview = h('button', { class: 'overview', onclick: () => viewer.frameCamera(Boolean(viewer.skinner)) }, 'whole walk');
  const speed = h('select', { class: 'speed' }, ['0.25', '0.5', '1', '2', '4'].map((x) => h('option', { value: x, selected: x === '1' }, x + '×')));
  box.appendChild(canvas);
  box.appendChild(h('div', { class: 'controls' }, playBtn, ' ', slider, ' ', label, ' speed ', speed, ' ', zoom, overview,
    h('span', { class: 'small legend-colors' }, ' body: ', h('b', { style: 'color:#c9a88f' }, 'skin'), ' · ', h('b', { style: 'color:#e51a1a' }, 'in the scene'), ' · ', h('b', { style: 'color:#d91ad9' }, 'inside the object'), ' · object: ', h('b', { style: 'color:#ff9a1f' }, 'orange'))));
  const plotBox = h('div', { class: 'plot' });
  box.appendChild(plotBox);
  if (viewer) viewer.dispose();
  let plot = null;
  viewer = window.MOGRAS.viewer = new Viewer(canvas, { onFrame: (f) => { slider.value = f; label.textContent = `frame ${f} / ${Math.max(viewer.frames - 1, 0)}`; plot?.mark(f); } });
  const opened = await viewer.open(seq, sceneIdx !== undefined ? 'scene/' + sceneIdx : null, objIdx !== undefined ? 'object/' + objIdx : null);
  slider.max = Math.max(opened.frames - 1, 0);
  slider.disabled = !opened.frames;
  playBtn.disabled = !opened.frames;
  slider.addEventListener('input', () => { viewer.pause(); playBtn.textContent = 'play'; viewer.setFrame(Number(slider.value)); });
  playBtn.addEventListener('click', () => { if (viewer.playing) { viewer.pause(); playBtn.textContent = 'play'; } else { viewer.play(); playBtn.textContent = 'pause'; } });
  speed.addEventListener('change', () => { viewer.speed = Number(speed.value); });
  if (!seq.motion) box.insertBefore(h('p', { class: 'small' }, `No motion to show: the item was ${seq.status} at ${seq.stage} before any stage wrote its motion. The scene and the object are shown.`), canvas);
  else if (!opened.hasBody) box.insertBefore(h('p', { class: 'small' }, 'No body model in this report (see the warnings on the overview).'), canvas);
  if (opened.frames) {
    const marks = [];
    if (rejected) {
      const ff = viewer.failFrame(seq.reason);
      if (ff) {
        marks.push({ frame: ff.frame, label: ff.label });
        box.insertBefore(h('p', { class: 'why' }, `shown at frame ${ff.frame} (${ff.label}), close up `, h('button', { onclick: () => { viewer.setFrame(ff.frame); viewer.focusBody(); } }, 'go to frame')), canvas);
        viewer.setFrame(ff.frame);
        viewer.focusBody();
      }
    }
    plot = seriesPlot(opened.series, opened.frames, { marks });
    plotBox.appendChild(h('h3', {}, 'Per frame (computed in the page from the skinned body, the scene\'s occupancy grid and the object\'s signed distance)'));
    plotBox.appendChild(plot.el);
    plot.mark(viewer.frame);
  }
  box.dataset.state = 'ready';
}

// ---------------------------------------------------------------------------- compare

function compare(el) {
  const d = RUN.compare;
  el.appendChild(h('h2', {}, 'Compared with another run'));
  el.appendChild(h('p', {}, `A: ${d.a}`, h('br'), `B: ${d.b}`));
  if (d.config.lines) {
    el.appendChild(h('h3', {}, d.config.lines.length ? 'Config changes' : 'Config: same'));
    if (d.config.lines.length) el.appendChild(h('pre', { class: 'config diff' }, d.config.lines.map((l) => h('span', { class: l[0] === '+' ? 'add' : 'del' }, l + '\n'))));
  }
  const head = ['stage', 'kind', 'code version', 'params changed', 'added', 'removed', 'changed', 'same', 'outcome changes', 'same outcome, other values', 'ok A → B', 'rejected A → B'];
  const pairs = (o) => Object.entries(o || {}).map(([k, v]) => `${k} (${v})`).join(', ');
  el.appendChild(h('table', { class: 'counts' }, h('thead', {}, h('tr', {}, head.map((x) => h('th', {}, x)))),
    h('tbody', {}, d.stages.map((st) => {
      const [a, b] = st.outcomes;
      return h('tr', {}, h('td', {}, st.name + (st.in !== 'both' ? ` (only in ${st.in.toUpperCase()})` : '')), h('td', {}, st.kind[1] || st.kind[0] || ''),
        h('td', {}, st.code_version[0] === st.code_version[1] ? String(st.code_version[0]) : `${st.code_version[0]} → ${st.code_version[1]}`),
        h('td', {}, st.params_changed.join('; ')),
        ...['added', 'removed', 'changed', 'same'].map((k) => h('td', { class: 'num' }, String(st.items[k]))),
        h('td', {}, pairs(st.items.outcome_changes)), h('td', {}, [pairs(st.items.same_outcome_changed_metrics), pairs(st.items.same_outcome_changed_parts)].filter(Boolean).join('; ')),
        h('td', { class: 'num' }, `${a ? a.ok : '–'} → ${b ? b.ok : '–'}`), h('td', { class: 'num' }, `${a ? a.rejected : '–'} → ${b ? b.rejected : '–'}`));
    }))));
  el.appendChild(h('p', { class: 'small' }, 'Metric distributions of the stages with added, removed or changed items:'));
  for (const st of d.stages) {
    const ms_ = st.metrics.filter((m) => (m.a && m.a.n) || (m.b && m.b.n));
    if (!ms_.length || st.items.added + st.items.removed + st.items.changed === 0) continue;
    el.appendChild(h('h3', {}, st.name));
    el.appendChild(h('table', { class: 'counts' }, h('thead', {}, h('tr', {}, ['metric', 'n A', 'n B', 'mean A', 'mean B', 'p50 A', 'p50 B', 'p95 A', 'p95 B'].map((x) => h('th', {}, x)))),
      h('tbody', {}, ms_.map((m) => h('tr', {}, h('td', {}, m.name), ...['n', 'mean', 'p50', 'p95'].flatMap((k) => [h('td', { class: 'num' }, fmt(m.a?.[k])), h('td', { class: 'num' }, fmt(m.b?.[k]))]))))));
  }
}
