#!/usr/bin/env node
// Times the page in headless Chromium: embedding and per-view detection on sample scene 0
// (160×120 views), repeated, per backend; and the download size of each build's wasm + weights.
//   scripts/build-wasm && node scripts/bench-web.mjs [repeats]
import { spawn } from 'node:child_process';
import { mkdtempSync, readFileSync, rmSync, statSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { gzipSync } from 'node:zlib';
import { chromium } from 'playwright-core';

const root = new URL('..', import.meta.url).pathname;
const repeats = Number(process.argv[2] ?? 10);
const FLAGS = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync'];
const median = (xs) => [...xs].sort((a, b) => a - b)[Math.floor(xs.length / 2)];

const size = (p) => statSync(join(root, p)).size;
const gz = (p) => gzipSync(readFileSync(join(root, p))).length;
const mb = (n) => (n / 1e6).toFixed(2);
for (const build of ['pkg', 'pkg-webgpu']) {
  const wasm = `${build}/tack_bg.wasm`;
  console.log(`${build}: wasm ${mb(size(wasm))} MB (${mb(gz(wasm))} MB gzipped), glue ${mb(size(`${build}/tack.js`) + size('js/index.js'))} MB, weights ${mb(size('weights/tack.tack'))} MB; wasm + weights ${mb(size(wasm) + size('weights/tack.tack'))} MB`);
}

const port = 19000 + Math.floor(Math.random() * 500);
const server = spawn(process.execPath, [join(root, 'scripts/serve.mjs'), String(port)], { stdio: ['ignore', 'pipe', 'inherit'] });
await new Promise((r) => server.stdout.once('data', r));
try {
  for (const [name, query, extra] of [
    ['cpu', '?backend=cpu', []],
    ['webgpu (software adapter)', '?backend=webgpu', ['--enable-unsafe-webgpu']],
    ['auto (WebGPU flag on)', '?backend=auto', ['--enable-unsafe-webgpu']],
  ]) {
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
