#!/usr/bin/env node
// Times the page in headless Chromium: embedding and per-view detection on sample scene 0
// (160×120 views), repeated, per backend; and the download size of each build's wasm + weights.
//   scripts/build-wasm && node scripts/bench-web.mjs [repeats]
// BACKENDS=cpu (a comma list of cpu, webgpu, auto) times only those: the shipped trunk network
// takes minutes per annotation on the software WebGPU adapter.
// With --photos N instead (CPU backend): N uploaded 4000×3000 JPEGs (sample scene 0's views
// upscaled, made by a separate browser first), one click, detections in all N; prints the time
// from adding the files to their decoding, from the click to the last detection, and the peak
// resident memory of the page's renderer process (page and worker) and of all of Chromium.
//   scripts/build-wasm && node scripts/bench-web.mjs --photos 12
// With --estimate DIR: the photos in DIR (PNG or JPEG, e.g. a rendered set from
// `tack eval-cameras --sets 1 --first 4 --out /tmp/set --photos`, 8 photos) upscaled to
// 4000×3000 JPEGs, uploaded, and "Estimate cameras" clicked; prints the time from the click to
// the drawn frusta, how many photos were placed, and the peak memory as above.
//   scripts/build-wasm && node scripts/bench-web.mjs --estimate /tmp/set/set4
// With --track DIR (a clip from `tack clip --out DIR`, played by Chromium's fake camera): 1 and
// then 3 keypoints clicked on its first frame, followed live for 15 s (CPU backend); prints the
// tracked frames per second, the frame-to-point latency and the frames dropped (KEYPOINTS=3 for
// only some of the counts).
//   scripts/build-wasm cpu && tack clip --out /tmp/clip --size 640x480 --fps 30 && node scripts/bench-web.mjs --track /tmp/clip
import { spawn } from 'node:child_process';
import { mkdtempSync, readdirSync, readFileSync, rmSync, statSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { gzipSync } from 'node:zlib';
import { chromium } from 'playwright-core';

const root = new URL('..', import.meta.url).pathname;
const photos = process.argv[2] === '--photos' ? Number(process.argv[3] ?? 1) : 0;
const estimate = process.argv[2] === '--estimate' ? process.argv[3] : null;
const track = process.argv[2] === '--track' ? process.argv[3] : null;
const repeats = photos || estimate || track ? 0 : Number(process.argv[2] ?? 10);
const FLAGS = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync'];
const median = (xs) => [...xs].sort((a, b) => a - b)[Math.floor(xs.length / 2)];

const size = (p) => statSync(join(root, p)).size;
const gz = (p) => gzipSync(readFileSync(join(root, p))).length;
const mb = (n) => (n / 1e6).toFixed(2);
for (const build of photos || estimate || track ? [] : ['pkg', 'pkg-webgpu']) {
  const wasm = `${build}/tack_bg.wasm`;
  console.log(`${build}: wasm ${mb(size(wasm))} MB (${mb(gz(wasm))} MB gzipped), glue ${mb(size(`${build}/tack.js`) + size('js/index.js'))} MB, weights ${mb(size('weights/tack.tack'))} MB; wasm + weights ${mb(size(wasm) + size('weights/tack.tack'))} MB`);
}

const port = 19000 + Math.floor(Math.random() * 500);
const server = spawn(process.execPath, [join(root, 'scripts/serve.mjs'), String(port)], { stdio: ['ignore', 'pipe', 'inherit'] });
await new Promise((r) => server.stdout.once('data', r));
/** The processes of the Chromium whose profile folder is `profile`: its browser and children. */
function chromiumProcesses(profile) {
  const procs = readdirSync('/proc').filter((p) => /^\d+$/.test(p)).map((pid) => {
    try {
      const stat = readFileSync(`/proc/${pid}/stat`, 'utf8');
      const ppid = Number(stat.slice(stat.lastIndexOf(')') + 2).split(' ')[1]);
      // Chromium rewrites its command line into one space-separated string.
      const cmd = readFileSync(`/proc/${pid}/cmdline`, 'utf8').replaceAll('\0', ' ');
      const status = readFileSync(`/proc/${pid}/status`, 'utf8');
      const kb = (key) => Number(status.match(new RegExp(`${key}:\\s+(\\d+)`))?.[1] ?? 0);
      return { pid: Number(pid), ppid, cmd, peakKb: kb('VmHWM'), rssKb: kb('VmRSS') };
    } catch {
      return null; // gone meanwhile
    }
  }).filter(Boolean);
  const mine = new Set(procs.filter((p) => p.cmd.includes(profile)).map((p) => p.pid));
  let grew = true;
  while (grew) {
    grew = false;
    for (const p of procs) if (!mine.has(p.pid) && mine.has(p.ppid)) { mine.add(p.pid); grew = true; }
  }
  return procs.filter((p) => mine.has(p.pid));
}

/**
 * `n` 4000×3000 JPEGs, encoded by a throwaway browser: of sample scene 0's views, or of the
 * image files `sources` (one each).
 */
async function bigPhotos(n, sources = null) {
  const profile = mkdtempSync(join(tmpdir(), 'tack-bench-'));
  const context = await chromium.launchPersistentContext(profile, { executablePath: '/usr/bin/chromium', headless: true, args: FLAGS });
  const page = await context.newPage();
  await page.goto(`http://127.0.0.1:${port}/www/`);
  const files = [];
  for (let i = 0; i < n; i++) {
    const source = sources ? readFileSync(sources[i]).toString('base64') : null;
    const base64 = await page.evaluate(async ([k, source]) => {
      const blob = source
        ? new Blob([Uint8Array.from(atob(source), (c) => c.charCodeAt(0))])
        : await (await fetch(`samples/scene0/view${k}.png`)).blob();
      const bitmap = await createImageBitmap(blob);
      const canvas = new OffscreenCanvas(4000, 3000);
      canvas.getContext('2d').drawImage(bitmap, 0, 0, 4000, 3000);
      const bytes = new Uint8Array(await (await canvas.convertToBlob({ type: 'image/jpeg', quality: 0.9 })).arrayBuffer());
      let s = '';
      for (let j = 0; j < bytes.length; j += 0x8000) s += String.fromCharCode(...bytes.subarray(j, j + 0x8000));
      return btoa(s);
    }, [i % 4, source]);
    files.push({ name: `photo${i}.jpg`, mimeType: 'image/jpeg', buffer: Buffer.from(base64, 'base64') });
  }
  await context.close();
  rmSync(profile, { recursive: true, force: true });
  return files;
}

/** A fresh Chromium on the page with the CPU backend, the model loaded: {context, page, profile}. */
async function cpuPage(flags = []) {
  const profile = mkdtempSync(join(tmpdir(), 'tack-bench-'));
  const context = await chromium.launchPersistentContext(profile, { executablePath: '/usr/bin/chromium', headless: true, args: [...FLAGS, ...flags] });
  const page = await context.newPage();
  page.setDefaultTimeout(600_000);
  await page.goto(`http://127.0.0.1:${port}/www/?backend=cpu`);
  await page.waitForSelector('body[data-ready="true"]', { timeout: 120_000 });
  return { context, page, profile };
}

/** Peak resident memory: of the page's renderer process, and summed over all of Chromium's. */
function peakMemory(profile) {
  const procs = chromiumProcesses(profile);
  const renderer = Math.max(...procs.filter((p) => p.cmd.includes('--type=renderer ')).map((p) => p.peakKb));
  const total = procs.reduce((sum, p) => sum + p.peakKb, 0);
  return `peak memory: renderer ${(renderer / 1024).toFixed(0)} MB, all Chromium processes ${(total / 1024).toFixed(0)} MB (sum of each one's peak)`;
}

async function benchPhotos(n) {
  const files = await bigPhotos(n);
  const { context, page, profile } = await cpuPage();
  const t0 = performance.now();
  await page.setInputFiles('#files', files);
  await page.waitForFunction((k) => window.tackState.images.length === k && window.tackState.busy === 0, n);
  const added = performance.now() - t0;
  const canvas = page.locator('[data-testid="image-card"] canvas').first();
  const t1 = performance.now();
  await canvas.click({ position: { x: 100, y: 100 } });
  await page.waitForFunction((k) => window.tackState.keypoints[0]?.detections.length === k && window.tackState.busy === 0, n);
  const detected = performance.now() - t1;
  const sizeMb = files.reduce((sum, f) => sum + f.buffer.length, 0) / 1e6;
  console.log(`${n} photo(s) of 4000×3000 (${sizeMb.toFixed(1)} MB of JPEG): added and decoded in ${(added / 1000).toFixed(1)} s; `
    + `one click to ${n} detections in ${(detected / 1000).toFixed(1)} s (${(detected / n / 1000).toFixed(2)} s per photo); ${peakMemory(profile)}`);
  await context.close();
  rmSync(profile, { recursive: true, force: true });
}

/** The photos of `dir` as 4000×3000 JPEGs, uploaded, then "Estimate cameras" timed. */
async function benchEstimate(dir) {
  const sources = readdirSync(dir).filter((f) => /\.(png|jpe?g)$/i.test(f)).sort().map((f) => join(dir, f));
  if (sources.length < 2) throw new Error(`${dir} holds ${sources.length} photos; give 2 or more`);
  const files = await bigPhotos(sources.length, sources);
  const { context, page, profile } = await cpuPage();
  await page.setInputFiles('#files', files);
  await page.waitForFunction((k) => window.tackState.images.length === k && window.tackState.busy === 0, files.length);
  const t0 = performance.now();
  await page.click('[data-testid="estimate"]');
  await page.waitForFunction(() => window.tackState.busy === 0 && (window.tackState.estimated || document.querySelector('[data-testid="error"]')));
  const seconds = (performance.now() - t0) / 1000;
  const result = await page.evaluate(() => ({
    placed: window.tackState.estimated?.placed.length ?? 0,
    error: document.querySelector('[data-testid="error"]')?.textContent ?? null,
  }));
  console.log(`${files.length} photos of 4000×3000: "Estimate cameras" to drawn frusta in ${seconds.toFixed(1)} s, `
    + `${result.placed} of ${files.length} placed${result.error ? ` (${result.error})` : ''}; ${peakMemory(profile)}`);
  await context.close();
  rmSync(profile, { recursive: true, force: true });
}

/** Live tracking of `keypoints` points of the clip in `dir` for 15 s. */
async function benchTrack(dir, keypoints) {
  const truth = JSON.parse(readFileSync(join(dir, 'truth.json'), 'utf8'));
  const { context, page, profile } = await cpuPage(['--use-fake-device-for-media-stream', '--use-fake-ui-for-media-stream',
    `--use-file-for-fake-video-capture=${join(dir, 'clip.y4m')}`]);
  page.on('pageerror', (e) => console.log(`page error: ${e.stack}`));
  page.on('crash', () => console.log('the page crashed'));
  await page.setInputFiles('#files', join(dir, 'frame0.png'));
  await page.waitForFunction(() => window.tackState.images.length === 1);
  const canvas = page.locator('[data-testid="image-card"] canvas').first();
  const box = await canvas.boundingBox();
  const [x, y] = truth.track[0].pixel;
  for (let k = 0; k < keypoints; k++) {
    if (k > 0) await page.click('#new-keypoint');
    // The toe, and points a tenth of the frame beside it.
    const [px, py] = [x + (k % 2 ? 1 : -1) * Math.ceil(k / 2) * 0.1 * truth.width, y];
    await canvas.click({ position: { x: ((px + 0.5) / truth.width) * box.width, y: ((py + 0.5) / truth.height) * box.height } });
    await page.waitForFunction((n) => window.tackState.keypoints.length === n && window.tackState.keypoints[n - 1].detections.length === 1 && window.tackState.busy === 0, k + 1);
  }
  await page.click('[data-testid="webcam"]');
  await page.waitForFunction(() => window.tackState.live.frames >= 3);
  const start = await page.evaluate(() => ({ at: performance.now(), frames: window.tackState.live.frames, dropped: window.tackState.live.dropped, seen: window.tackState.live.latencies.length }));
  await page.waitForTimeout(15_000);
  const end = await page.evaluate(() => ({ at: performance.now(), frames: window.tackState.live.frames, dropped: window.tackState.live.dropped, latencies: window.tackState.live.latencies, windowed: window.tackState.live.rows.filter((r) => !r.wholeFrame).length, rows: window.tackState.live.rows.length }));
  const seconds = (end.at - start.at) / 1000;
  const latency = median(end.latencies.slice(start.seen));
  console.log(`track ${keypoints} keypoint(s), ${truth.width}×${truth.height} at ${truth.fps} fps: ${((end.frames - start.frames) / seconds).toFixed(1)} frames tracked per second, `
    + `median frame-to-point latency ${latency.toFixed(0)} ms, ${end.dropped - start.dropped} camera frames dropped in ${seconds.toFixed(1)} s; `
    + `${end.windowed} of ${end.rows} points found in a window`);
  await context.close();
  rmSync(profile, { recursive: true, force: true });
}

try {
  if (track) for (const k of (process.env.KEYPOINTS ?? '1,3').split(',').map(Number)) await benchTrack(track, k);
  if (photos) await benchPhotos(photos);
  if (estimate) await benchEstimate(estimate);
  const wanted = (process.env.BACKENDS ?? 'cpu,webgpu,auto').split(',');
  for (const [name, query, extra] of photos || estimate || track ? [] : [
    ['cpu', '?backend=cpu', []],
    ['webgpu (software adapter)', '?backend=webgpu', ['--enable-unsafe-webgpu']],
    ['auto (WebGPU flag on)', '?backend=auto', ['--enable-unsafe-webgpu']],
  ].filter(([, query]) => wanted.includes(query.slice('?backend='.length)))) {
    const profile = mkdtempSync(join(tmpdir(), 'tack-bench-'));
    const context = await chromium.launchPersistentContext(profile, { executablePath: '/usr/bin/chromium', headless: true, args: [...FLAGS, ...extra] });
    const page = await context.newPage();
    page.setDefaultTimeout(300_000); // SwiftShader compiles each new WebGPU kernel slowly
    await page.goto(`http://127.0.0.1:${port}/www/${query}`);
    await page.waitForSelector('body[data-ready="true"]', { timeout: 120_000 });
    const backend = await page.evaluate(() => window.tackState.backend);
    await page.click('[data-testid="sample-scene0"]');
    await page.waitForFunction(() => window.tackState.images.length === 4);
    const embed = [], detect = [];
    for (let i = 0; i < repeats; i++) {
      const canvas = page.locator('[data-testid="image-card"] canvas').first();
      await canvas.click({ position: { x: 100 + i, y: 100 } });
      await page.waitForFunction((n) => window.tackState.keypoints[0].annotations.length === n && window.tackState.busy === 0 && window.tackState.timings.detectMs.length === 4, i + 1);
      const t = await page.evaluate(() => window.tackState.timings);
      embed.push(t.embedMs / (i + 1)); // the embedding averages all i + 1 annotations
      detect.push(...t.detectMs);
    }
    console.log(`${name} → ${backend}: embedding ${median(embed).toFixed(1)} ms per annotation, detection ${median(detect).toFixed(1)} ms per view (median of ${detect.length})`);
    await context.close();
    rmSync(profile, { recursive: true, force: true });
  }
} finally {
  server.kill();
}
