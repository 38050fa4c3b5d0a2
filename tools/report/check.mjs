// The report in a real browser: opens DIR/index.html from file:// in headless Chromium and
// checks it (no console errors, no request outside DIR, the DAG and the counts against
// status.json, a non-blank viewer for an accepted and a rejected sequence, scrubbing).
//
//   node check.mjs REPORT_DIR STATUS_JSON [--screenshot PNG] [--chromium PATH]
// Prints one JSON line of measurements; exits 1 with the failed checks listed.
import { chromium } from 'playwright-core';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { pathToFileURL } from 'node:url';

const args = process.argv.slice(2);
const opt = (name) => { const i = args.indexOf(name); return i >= 0 ? args.splice(i, 2)[1] : undefined; };
const screenshot = opt('--screenshot');
const executablePath = opt('--chromium') || process.env.MOGRAS_CHROMIUM || '/usr/bin/chromium';
const [dirArg, statusArg] = args;
if (!dirArg || !statusArg) { console.error('usage: node check.mjs REPORT_DIR STATUS_JSON [--screenshot PNG] [--chromium PATH]'); process.exit(2); }
const dir = path.resolve(dirArg);
const status = JSON.parse(fs.readFileSync(statusArg, 'utf8'));
const base = pathToFileURL(dir).href + '/';

const failures = [];
const check = (ok, what) => { if (!ok) failures.push(what); return ok; };
const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'mogras-chromium-'));
// A fresh profile (playwright passes it as --user-data-dir); WebGL through SwiftShader.
const browser = await chromium.launchPersistentContext(profile, {
  executablePath,
  headless: true,
  viewport: { width: 1400, height: 1000 },
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
    '--disable-component-update', '--disable-sync', '--use-gl=angle', '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
});
const out = {};
try {
  const page = browser.pages()[0] || (await browser.newPage());
  const errors = [];
  const outside = [];
  page.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
  page.on('pageerror', (e) => errors.push(String(e)));
  page.on('request', (r) => {
    const u = r.url();
    if (!(u.startsWith(base) || u.startsWith('data:') || u.startsWith('blob:'))) outside.push(u);
  });
  page.on('requestfailed', (r) => errors.push(`request failed: ${r.url()} ${r.failure()?.errorText}`));

  // Page load: navigation to the summary drawn.
  const t0 = Date.now();
  await page.goto(base + 'index.html', { waitUntil: 'load' });
  await page.waitForSelector('body[data-ready="1"]', { timeout: 30000 });
  out.load_ms = Date.now() - t0;

  // The DAG lists every stage; the counts shown equal status.json.
  const nodes = await page.$$eval('svg.dag g.dag-node', (gs) => gs.map((g) => g.dataset.stage));
  for (const st of status.stages) check(nodes.includes(st.name), `the DAG has no node for stage ${st.name}`);
  check(nodes.length === status.stages.length, `the DAG has ${nodes.length} nodes, status.json ${status.stages.length} stages`);
  const shown = await page.$$eval('table.counts tr[data-stage]', (trs) => trs.map((tr) => ({
    stage: tr.dataset.stage, counts: Object.fromEntries([...tr.querySelectorAll('td[data-count]')].map((td) => [td.dataset.count, Number(td.textContent)])),
  })));
  const keys = { total: 'total', done: 'done', rejected: 'rejected', failed: 'failed', skipped: 'skipped', pending: 'pending', executed: 'executed_last_run', cached: 'cached_last_run' };
  for (const st of status.stages) {
    const row = shown.find((r) => r.stage === st.name);
    if (!check(row, `no counts row for stage ${st.name}`)) continue;
    for (const [k, sk] of Object.entries(keys)) check(row.counts[k] === st[sk], `stage ${st.name}: ${k} shown ${row.counts[k]}, status.json ${st[sk]}`);
    const dagText = await page.$eval(`svg.dag g.dag-node[data-stage="${st.name}"]`, (g) => g.textContent);
    check(dagText.includes(`/ ${st.total} tasks`) && dagText.includes(`${st.rejected} rej`), `the DAG node of ${st.name} does not show its counts (${dagText})`);
  }

  // Every tab renders.
  for (const tab of ['stages', 'timeline', 'card']) {
    await page.click(`nav.tabs button[data-tab="${tab}"]`);
    await page.waitForFunction((t) => !document.getElementById('tab-' + t).hidden && !document.querySelector(`#tab-${t} .loading`), tab, { timeout: 20000 });
  }
  check(await page.$('canvas.timeline') !== null || (await page.textContent('#tab-timeline')).includes('executed no task'), 'no timeline drawn');

  // The item browser.
  const t1 = Date.now();
  await page.click('nav.tabs button[data-tab="sequences"]');
  await page.waitForSelector('table.items', { timeout: 30000 });
  out.items_ms = Date.now() - t1;
  const pick = await page.evaluate(() => {
    const it = window.MOGRAS.items, col = (n) => it.columns.find((c) => c.name === n).values;
    const stt = col('status'), stage = col('stage'), first = window.MOGRAS_RUN.sequence_stages[0];
    const rows = [...Array(it.rows).keys()];
    return {
      accepted: rows.find((r) => stt[r] === 'accepted'),
      // A rejected item with a motion (rejected after the first sequence stage), else any.
      rejected: rows.find((r) => stt[r] === 'rejected' && stage[r] !== first) ?? rows.find((r) => stt[r] === 'rejected'),
      rows: it.rows,
    };
  });
  out.sequences = pick.rows;
  // Filtering by status and sorting by a column.
  if (pick.rows) {
    const lastStage = await page.evaluate(() => window.MOGRAS_RUN.sequence_stages.at(-1));
    const okFilter = status.stages.find((s) => s.name === lastStage);
    await page.selectOption('#tab-sequences select', 'accepted');
    const info = await page.textContent('#tab-sequences .controls .small');
    const accepted = okFilter ? okFilter.done - okFilter.rejected : null;
    check(info.startsWith(`${accepted} of ${pick.rows} shown`), `filtering by accepted shows "${info}", status.json has ${accepted} accepted`);
    const statuses = await page.$$eval('table.items tbody tr', (trs) => trs.map((tr) => tr.dataset.status));
    check(statuses.length > 0 && statuses.every((x) => x === 'accepted'), `the accepted filter shows rows of status ${[...new Set(statuses)].join(', ')}`);
    await page.selectOption('#tab-sequences select', 'all');
    await page.click('table.items th[data-col="sequence"]');
    await page.click('table.items th[data-col="sequence"]');
    const keys = await page.$$eval('table.items tbody tr td:first-child', (tds) => tds.map((td) => td.textContent));
    check(keys.every((k, i) => i === 0 || keys[i - 1] >= k), 'sorting by sequence (twice: descending) does not order the rows');
  }

  // Pixel variance of a screenshot of the viewer's canvas, decoded in the page.
  const variance = async (png) => page.evaluate(async (b64) => {
    const img = new Image();
    img.src = 'data:image/png;base64,' + b64;
    await img.decode();
    const c = document.createElement('canvas');
    c.width = img.width; c.height = img.height;
    const g = c.getContext('2d');
    g.drawImage(img, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    let s = 0, s2 = 0, n = 0;
    for (let i = 0; i < d.length; i += 4) { const l = 0.299 * d[i] + 0.587 * d[i + 1] + 0.114 * d[i + 2]; s += l; s2 += l * l; n++; }
    return s2 / n - (s / n) ** 2;
  }, png.toString('base64'));
  const open = async (row, label) => {
    const t = Date.now();
    await page.evaluate((r) => window.MOGRAS.openSequence(r), row);
    await page.waitForSelector('.viewer-box[data-state="ready"]', { timeout: 60000 });
    out[`${label}_open_ms`] = Date.now() - t;
    const shot = await page.locator('canvas.viewer').screenshot();
    const v = await variance(shot);
    out[`${label}_variance`] = Math.round(v * 10) / 10;
    check(v > 20, `the viewer is blank for the ${label} sequence (row ${row}, luminance variance ${v.toFixed(2)})`);
    return shot;
  };
  if (check(pick.accepted !== undefined, 'no accepted sequence to view')) {
    await open(pick.accepted, 'accepted');
    // Scrubbing changes the frame, and the picture.
    const before = await page.$eval('canvas.viewer', (c) => Number(c.dataset.frame));
    const max = await page.$eval('input.scrub', (s) => Number(s.max));
    check(max > 0, 'the accepted sequence has no frames to scrub');
    const shotA = await page.locator('canvas.viewer').screenshot();
    const target = before === max ? 0 : max;
    await page.$eval('input.scrub', (s, v) => { s.value = String(v); s.dispatchEvent(new Event('input')); }, target);
    const after = await page.$eval('canvas.viewer', (c) => Number(c.dataset.frame));
    check(after === target && after !== before, `scrubbing did not change the frame (${before} -> ${after}, wanted ${target})`);
    const shotB = await page.locator('canvas.viewer').screenshot();
    check(!shotA.equals(shotB), 'scrubbing changed the frame number but not the picture');
    const label = await page.textContent('.frame-label');
    check(label.includes(`frame ${target}`), `the frame label says "${label}" after scrubbing to ${target}`);
    out.frames = max + 1;
    // Play advances frames.
    await page.$eval('input.scrub', (s) => { s.value = '0'; s.dispatchEvent(new Event('input')); });
    // Played frames follow the page's animation frames, which a loaded machine with software
    // rendering draws slowly: wait up to 15 s for the first advance, not a fixed time.
    await page.click('button.play');
    await page
      .waitForFunction(() => Number(document.querySelector('canvas.viewer').dataset.frame) > 0, null, { timeout: 15000 })
      .catch(() => {});
    await page.click('button.play');
    const played = await page.$eval('canvas.viewer', (c) => Number(c.dataset.frame));
    check(played > 0, 'play did not advance the frame within 15 s');
    if (screenshot) {
      await page.$eval('input.scrub', (s) => { s.value = String(Math.floor(Number(s.max) * 0.8)); s.dispatchEvent(new Event('input')); });
      await page.click('button.zoom');
      await page.locator('.viewer-box').scrollIntoViewIfNeeded();
      await page.screenshot({ path: screenshot, fullPage: false });
    }
  }
  if (check(pick.rejected !== undefined, 'no rejected sequence to view')) {
    await open(pick.rejected, 'rejected');
    const why = await page.textContent('.viewer-box .why.rejected');
    check(why && why.includes('rejected at stage'), `the rejected sequence does not say why (${why})`);
  }
  check(errors.length === 0, `console errors: ${errors.slice(0, 5).join(' | ')}`);
  check(outside.length === 0, `requests outside the report folder: ${outside.slice(0, 5).join(' ')}`);
} finally {
  await browser.close();
  fs.rmSync(profile, { recursive: true, force: true });
}
console.log(JSON.stringify(out));
if (failures.length) {
  console.error('report checks failed:\n  ' + failures.join('\n  '));
  process.exit(1);
}
