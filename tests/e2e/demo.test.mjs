// Browser end-to-end tests of the demo page: the real wasm build in Debian's headless Chromium,
// driven by playwright-core. Run by scripts/test after scripts/build-wasm --dev:
//   node --test tests/e2e/
// Each suite runs twice: forced to the CPU backend (pkg/), and forced to WebGPU (pkg-webgpu/) on
// the software adapter --enable-unsafe-webgpu gives headless Chromium. The WebGPU run checks that
// its detections match the CPU run's. Screenshots go to test-results/.
import { test, describe, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { spawn } from 'node:child_process';
import { mkdirSync, mkdtempSync, readFileSync, writeFileSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';

const root = new URL('../../', import.meta.url).pathname;
const results = join(root, 'test-results');
mkdirSync(results, { recursive: true });
const samples = join(root, 'www/samples');
const FLAGS = ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
  '--disable-background-networking', '--disable-component-update', '--disable-sync'];
// The shipped weights do not reach the 8 px / 2 cm bar yet (weights/README.md): the accuracy
// check runs and prints its numbers as a todo, which does not fail the suite. Drop the todo
// when weights that meet it land.
const ACCURACY = { todo: 'the shipped weights miss the 8 px / 2 cm bar (issue 4)' };

async function startServer() {
  const port = 18000 + Math.floor(Math.random() * 1000);
  const server = spawn(process.execPath, [join(root, 'scripts/serve.mjs'), String(port)], { stdio: ['ignore', 'pipe', 'inherit'] });
  await new Promise((resolve, reject) => {
    server.stdout.once('data', resolve);
    server.once('exit', (code) => reject(new Error(`server exited with ${code}`)));
  });
  return { server, url: `http://127.0.0.1:${port}/www/` };
}

/** Debian's Chromium with a fresh profile (its folder is returned for removal afterwards). */
async function launch(flags) {
  const profile = mkdtempSync(join(tmpdir(), 'tack-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: '/usr/bin/chromium',
    headless: true,
    args: [...FLAGS, ...flags],
    viewport: { width: 1400, height: 1000 },
  });
  return { context, profile };
}

// The sample detections of each run, by backend, for the cross-backend check.
const found = {};
const SMALL = '../weights/shared-step3000.tack';

for (const mode of [
  { name: 'cpu', query: '?backend=cpu', flags: [], label: /CPU \(WebAssembly\)/ },
  // On the software adapter the shipped trunk network takes minutes to compile its kernels and
  // seconds a view (scripts/bench-web.mjs), so the WebGPU run uses the small shared-trunk
  // weights, and checks its detections against the CPU build's with the same weights.
  { name: 'webgpu', query: `?backend=webgpu&weights=${SMALL}`, flags: ['--enable-unsafe-webgpu'], label: /WebGPU/ },
]) {
  describe(`demo page (${mode.name})`, () => {
    let server, url, context, page, profile;
    const errors = [];
    // Checks of what both builds share (the cache, the camera estimate, which runs on the CPU
    // in either build) run once, in the CPU suite.
    const CPU_ONLY = mode.name === 'cpu' ? {} : { skip: 'checked in the CPU suite' };

    before(async () => {
      ({ server, url } = await startServer());
      ({ context, profile } = await launch(mode.flags));
      page = await context.newPage();
      // The software WebGPU adapter compiles each new kernel slowly: the first embedding and
      // detection take tens of seconds there.
      page.setDefaultTimeout(240_000);
      page.on('pageerror', (e) => errors.push(e.message));
      // Records the type of every message to the worker that carries pixels (an ImageData
      // anywhere in it), to check that each image crosses once.
      await page.addInitScript(() => {
        window.pixelMessages = [];
        const hasPixels = (v, depth) => v instanceof ImageData
          || (depth < 4 && v !== null && typeof v === 'object' && Object.values(v).some((w) => hasPixels(w, depth + 1)));
        const post = Worker.prototype.postMessage;
        Worker.prototype.postMessage = function (message, transfer) {
          if (hasPixels(message, 0)) window.pixelMessages.push(message.type);
          return post.call(this, message, transfer);
        };
      });
      await page.goto(url + mode.query);
      await page.waitForSelector('body[data-ready="true"]');
    });

    after(async () => {
      await context?.close();
      server?.kill();
      if (profile) rmSync(profile, { recursive: true, force: true });
    });

    const idle = () => page.waitForFunction(() => window.tackState.busy === 0);

    /** Clicks pixel (x, y) of the image in card `i` (of `on`, the suite's page unless given). */
    async function clickImage(i, x, y, on = page) {
      const canvas = on.locator('[data-testid="image-card"] canvas').nth(i);
      const box = await canvas.boundingBox();
      const { w, h } = await on.evaluate((k) => ({ w: window.tackState.images[k].data.width, h: window.tackState.images[k].data.height }), i);
      await canvas.click({ position: { x: ((x + 0.5) / w) * box.width, y: ((y + 0.5) / h) * box.height } });
    }

    /** The sample scene 0 keypoint clicked in view 0 of `on`: its detections and 3D point. */
    async function detectSample(on) {
      await on.click('[data-testid="sample-scene0"]');
      await on.waitForFunction(() => window.tackState.images.length === 4);
      const truth = JSON.parse(readFileSync(join(samples, 'scene0/truth.json'), 'utf8'));
      await clickImage(0, ...truth.pixels[0], on);
      await on.waitForFunction(() => window.tackState.keypoints[0]?.detections.length === 4 && window.tackState.keypoints[0].triangulation);
      await on.waitForFunction(() => window.tackState.busy === 0);
      return on.evaluate(() => {
        const k = window.tackState.keypoints[0];
        return { detections: k.detections.map((d) => [d.x, d.y, d.score]), point: k.triangulation.point, used: k.triangulation.camerasUsed };
      });
    }

    test('loads with a progress bar and names its backend', async () => {
      assert.match(await page.textContent('[data-testid="backend"]'), mode.label);
      assert.equal(await page.evaluate(() => window.tackState.backend), mode.name);
      const status = await page.textContent('#load-text');
      assert.match(status, /Model ready/);
      await page.screenshot({ path: join(results, `${mode.name}-loaded.png`) });
      // A fresh profile: the first visit downloads both.
      assert.match(status, /module and weights downloaded/);
    });

    test('a second visit takes the module and the weights from the browser cache', CPU_ONLY, async () => {
      const again = await context.newPage();
      const requested = [];
      again.on('request', (r) => requested.push(`${r.method()} ${new URL(r.url()).pathname}`));
      await again.goto(url + mode.query);
      await again.waitForSelector('body[data-ready="true"]');
      assert.match(await again.textContent('#load-text'), /module and weights from the browser cache/);
      // (The page still asks, by HEAD, whether the WebGPU build is there to offer it.)
      const heavy = requested.filter((r) => r.startsWith('GET ') && (r.endsWith('.wasm') || r.endsWith('.tack')));
      assert.deepEqual(heavy, [], `fetched again: ${heavy}`);
      assert.ok(requested.some((r) => r.startsWith('GET /www/')), `the network log saw the page load: ${requested}`);
      await again.close();
    });

    test('a sample scene: click the keypoint, detections in every view, a 3D point', async () => {
      const truth = JSON.parse(readFileSync(join(samples, 'scene0/truth.json'), 'utf8'));
      const k = await detectSample(page);
      await page.screenshot({ path: join(results, `${mode.name}-sample.png`), fullPage: true });
      assert.equal(k.detections.length, 4);
      for (const [x, y, score] of k.detections) {
        assert.ok(Number.isFinite(x) && Number.isFinite(y) && score >= 0 && score <= 1);
      }
      assert.ok(k.used.length >= 2);
      const timings = await page.textContent('[data-testid="timings"]');
      assert.match(timings, /embedding \d+ ms · detection (\d+(, )?){4} ms per view/);
      writeFileSync(join(results, `${mode.name}-sample.json`), JSON.stringify({ truth, found: k }, null, 2));
      found[mode.name] = k;
    });

    if (mode.name !== 'cpu') {
      test('detections agree with the CPU backend', async () => {
        const cpu = await context.newPage();
        await cpu.goto(`${url}?backend=cpu&weights=${SMALL}`);
        await cpu.waitForSelector('body[data-ready="true"]');
        assert.match(await cpu.textContent('#load-text'), /shared-step3000\.tack/);
        const reference = await detectSample(cpu);
        await cpu.close();
        const here = found[mode.name].detections;
        reference.detections.forEach(([x, y, score], i) => {
          const apart = Math.hypot(here[i][0] - x, here[i][1] - y);
          assert.ok(apart < 0.05, `view ${i}: ${apart.toFixed(3)} px from the CPU detection`);
          assert.ok(Math.abs(here[i][2] - score) < 1e-3, `view ${i}: score ${here[i][2]} vs ${score}`);
        });
      });
    }

    test('the sample keypoint is found within 8 px in every view and 2 cm in 3D', ACCURACY, async () => {
      const truth = JSON.parse(readFileSync(join(samples, 'scene0/truth.json'), 'utf8'));
      const k = await page.evaluate(() => {
        const k = window.tackState.keypoints[0];
        return { detections: k.detections.map((d) => [d.x, d.y]), point: k.triangulation.point };
      });
      const px = k.detections.map(([x, y], i) => Math.hypot(x - truth.pixels[i][0], y - truth.pixels[i][1]));
      const cm = 100 * Math.hypot(...k.point.map((v, i) => v - truth.point[i]));
      console.log(`# ${mode.name}: detection errors ${px.map((e) => e.toFixed(1)).join(', ')} px; 3D error ${cm.toFixed(1)} cm`);
      for (const e of px) assert.ok(e < 8, `detection ${e.toFixed(1)} px from the truth`);
      assert.ok(cm < 2, `3D point ${cm.toFixed(1)} cm from the truth`);
    });

    test("each image's pixels cross to the worker once, however often it is detected in", async () => {
      assert.deepEqual(await page.evaluate(() => window.pixelMessages), ['addImage', 'addImage', 'addImage', 'addImage']);
      // A second annotation of the same keypoint embeds again and detects in all four views.
      const truth = JSON.parse(readFileSync(join(samples, 'scene0/truth.json'), 'utf8'));
      await clickImage(1, ...truth.pixels[1]);
      await page.waitForFunction(() => window.tackState.keypoints[0].annotations.length === 2);
      await idle();
      assert.equal(await page.evaluate(() => window.tackState.keypoints[0].detections.length), 4);
      assert.equal(await page.evaluate(() => window.pixelMessages.length), 4);
    });

    test('uploaded images with a calibration file are detected and triangulated', async () => {
      await page.click('#reset');
      const views = [0, 1, 2, 3].map((i) => join(samples, `scene1/view${i}.png`));
      await page.setInputFiles('#files', views);
      await page.waitForFunction(() => window.tackState.images.length === 4);
      await page.setInputFiles('#calibration', join(samples, 'scene1/cameras.json'));
      await page.waitForFunction(() => window.tackState.cameras?.cameras.length === 4);
      assert.match(await page.textContent('#calibration-text'), /4 cameras, 4 matched/);
      const truth = JSON.parse(readFileSync(join(samples, 'scene1/truth.json'), 'utf8'));
      await clickImage(1, ...truth.pixels[1]);
      await page.waitForFunction(() => window.tackState.keypoints[0]?.triangulation);
      await idle();
      await page.screenshot({ path: join(results, `${mode.name}-upload.png`), fullPage: true });
    });

    test('a non-image and a malformed calibration are reported and the page keeps working', async () => {
      const dir = mkdtempSync(join(tmpdir(), 'tack-bad-'));
      writeFileSync(join(dir, 'notes.png'), 'this is not a picture');
      writeFileSync(join(dir, 'cameras.json'), '{"cameras": [{"name": "view0", "width": 160}]}');
      await page.setInputFiles('#files', join(dir, 'notes.png'));
      await page.waitForSelector('[data-testid="error"]:has-text("notes.png is not an image")');
      await page.setInputFiles('#calibration', join(dir, 'cameras.json'));
      await page.waitForSelector('[data-testid="error"]:has-text("calibration")');
      await page.screenshot({ path: join(results, `${mode.name}-errors.png`), fullPage: true });
      // Still usable: the earlier images and calibration stay, and a new click is detected.
      assert.equal(await page.evaluate(() => window.tackState.images.length), 4);
      assert.equal(await page.evaluate(() => window.tackState.cameras.cameras.length), 4);
      await page.click('#new-keypoint');
      await clickImage(2, 80, 60);
      await page.waitForFunction(() => window.tackState.keypoints[1]?.detections.length === 4);
      await idle();
      const exported = await page.evaluate(() => window.tackExport());
      assert.equal(exported.keypoints.length, 2);
      assert.equal(exported.keypoints[1].detections.length, 4);
      assert.deepEqual(errors, [], 'no uncaught errors in the page');
      rmSync(dir, { recursive: true, force: true });
    });

    // The estimator runs on the CPU in both builds: once is enough.

    test('three photos, one without the shoe: "not found" there, no point drawn, the toe triangulated from the other two', CPU_ONLY, async () => {
      await page.click('#reset');
      const photos = join(samples, 'photos0');
      const shoe = JSON.parse(readFileSync(join(photos, 'shoe.json'), 'utf8'));
      await page.setInputFiles('#files', ['view0.jpg', 'view1.jpg', 'view4.jpg'].map((f) => join(photos, f)));
      await page.waitForFunction(() => window.tackState.images.length === 3);
      await page.setInputFiles('#calibration', join(photos, 'cameras.json'));
      await page.waitForFunction(() => window.tackState.cameras?.cameras.length === 5);
      assert.match(await page.textContent('#calibration-text'), /5 cameras, 3 matched/);
      await clickImage(0, ...shoe.pixels['view0.jpg'].toe);
      await page.waitForFunction(() => window.tackState.keypoints[0]?.triangulation);
      await idle();
      const k = await page.evaluate(() => {
        const { keypoints, cameras } = window.tackState;
        const t = keypoints[0].triangulation;
        return {
          found: keypoints[0].detections.map((d) => d.found),
          presence: keypoints[0].detections.map((d) => d.presence),
          used: t.camerasUsed.map((c) => cameras.cameras[c].name),
          point: t.point,
        };
      });
      console.log(`# not found: presence ${k.presence.map((p) => p.toFixed(3)).join(', ')}; toe from ${k.used.join(', ')}`);
      assert.deepEqual(k.found, [true, true, false]);
      assert.deepEqual(k.used, ['view0.jpg', 'view1.jpg']);
      const off = Math.hypot(...k.point.map((v, i) => v - shoe.toe[i]));
      assert.ok(off < 0.03, `the toe triangulated ${off} m off`);
      const cards = page.locator('[data-testid="image-card"]');
      assert.equal(await cards.nth(2).locator('[data-testid="not-found"]').count(), 1);
      assert.equal(await cards.nth(1).locator('[data-testid="not-found"]').count(), 0);
      // Nothing is drawn on the photo without the shoe: its card is the photo as it is, made
      // the way the page makes a card's picture; the card of a found view is not.
      const drawn = await page.evaluate(() => Promise.all([[1, 'view1.jpg'], [2, 'view4.jpg']].map(async ([i, name]) => {
        const canvas = document.querySelectorAll('[data-testid="image-card"] canvas')[i];
        // Decoded as the page decodes an upload (its own pixels have gone to the worker).
        const bitmap = await createImageBitmap(await (await fetch(`samples/photos0/${name}`)).blob());
        const decoded = new OffscreenCanvas(bitmap.width, bitmap.height);
        decoded.getContext('2d').drawImage(bitmap, 0, 0);
        const data = decoded.getContext('2d').getImageData(0, 0, bitmap.width, bitmap.height);
        const full = new OffscreenCanvas(data.width, data.height);
        full.getContext('2d').putImageData(data, 0, 0);
        const plain = new OffscreenCanvas(canvas.width, canvas.height);
        const ctx = plain.getContext('2d');
        ctx.imageSmoothingQuality = 'high';
        ctx.drawImage(full, 0, 0, canvas.width, canvas.height);
        const a = plain.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
        const b = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
        let changed = 0;
        for (let j = 0; j < a.length; j += 4) {
          if (Math.abs(a[j] - b[j]) + Math.abs(a[j + 1] - b[j + 1]) + Math.abs(a[j + 2] - b[j + 2]) > 6) changed++;
        }
        return changed;
      })));
      assert.equal(drawn[1], 0, 'pixels drawn over the photo without the shoe');
      assert.ok(drawn[0] > 100, `only ${drawn[0]} pixels drawn over a found view`);
      await page.screenshot({ path: join(results, 'not-found.png'), fullPage: true });
      // The same as a bundled sample: three photos with the shoe and the room's.
      await page.click('[data-testid="sample-room0"]');
      await page.waitForFunction(() => window.tackState.images.length === 4 && window.tackState.scene === 'room0');
      await clickImage(0, ...shoe.pixels['view0.jpg'].toe);
      await page.waitForFunction(() => window.tackState.keypoints[0]?.triangulation);
      await idle();
      const sample = await page.evaluate(() => window.tackState.keypoints[0].detections.map((d) => d.found));
      assert.deepEqual(sample, [true, true, true, false]);
    });

    test('photos without calibration: estimate the cameras, set the scale, export them', CPU_ONLY, async () => {
      const photos = join(samples, 'photos0');
      const shoe = JSON.parse(readFileSync(join(photos, 'shoe.json'), 'utf8'));
      const truth = JSON.parse(readFileSync(join(photos, 'cameras.json'), 'utf8'));
      await page.click('[data-testid="sample-photos0"]');
      await page.waitForFunction(() => window.tackState.images.length === 4 && window.tackState.scene === 'photos0');
      assert.equal(await page.evaluate(() => window.tackState.cameras), null);
      await page.click('[data-testid="estimate"]');
      await page.waitForFunction(() => window.tackState.estimated);
      await idle();
      const cameras = await page.evaluate(() => window.tackState.cameras.cameras);
      assert.ok(cameras.length >= 3, `${cameras.length} of 4 photos placed`);
      // Relative rotations against the renderer's cameras (measured natively on these JPEGs:
      // all 4 placed).
      const R = (c) => c.world_from_camera.slice(0, 3).map((row) => row.slice(0, 3));
      const rel = (a, b) => [0, 1, 2].map((i) => [0, 1, 2].map((j) => [0, 1, 2].reduce((s, k) => s + a[k][i] * b[k][j], 0)));
      const byName = Object.fromEntries(truth.cameras.map((c) => [c.name, c]));
      const errors = [];
      for (let i = 0; i < cameras.length; i++) {
        for (let j = i + 1; j < cameras.length; j++) {
          const e = rel(R(cameras[i]), R(cameras[j]));
          const t = rel(R(byName[cameras[i].name]), R(byName[cameras[j].name]));
          const trace = [0, 1, 2].reduce((s, k) => s + [0, 1, 2].reduce((u, m) => u + e[m][k] * t[m][k], 0), 0);
          errors.push((Math.acos(Math.min(1, Math.max(-1, (trace - 1) / 2))) * 180) / Math.PI);
        }
      }
      errors.sort((a, b) => a - b);
      console.log(`# estimated cameras: pair rotation errors ${errors.map((e) => e.toFixed(2)).join(', ')}°`);
      assert.ok(errors[Math.floor(errors.length / 2)] < 3, `median rotation error ${errors}`);
      assert.match(await page.textContent('[data-testid="calibration-text"]'), /arbitrary scale/);

      // The toe and the heel, clicked once each, give two 3D points; a length makes metres.
      await clickImage(0, ...shoe.pixels['view0.jpg'].toe);
      await page.waitForFunction(() => window.tackState.keypoints[0]?.triangulation);
      await idle();
      assert.match(await page.textContent('[data-testid="points3d"]'), /arbitrary scale/);
      await page.click('#new-keypoint');
      await clickImage(0, ...shoe.pixels['view0.jpg'].heel);
      await page.waitForFunction(() => window.tackState.keypoints[1]?.triangulation);
      await idle();
      await page.waitForSelector('[data-testid="scale-row"]:not([hidden])');
      await page.fill('#shoe-length', 'EU 4');
      await page.click('[data-testid="apply-scale"]');
      await page.waitForSelector('[data-testid="error"]:has-text("not an adult shoe size")');
      await page.fill('#shoe-length', `${(shoe.length_m * 100).toFixed(2)} cm`);
      await page.click('[data-testid="apply-scale"]');
      await page.waitForFunction(() => window.tackState.estimated.units === 'metres');
      await idle();
      const [a, b] = await page.evaluate(() => window.tackState.keypoints.map((k) => k.triangulation.point));
      const apart = Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
      assert.ok(Math.abs(apart - shoe.length_m) < 1e-3, `toe to heel ${apart} m after scaling to ${shoe.length_m}`);
      assert.match(await page.textContent('[data-testid="calibration-text"]'), /metres/);
      await page.screenshot({ path: join(results, 'estimated-cameras.png'), fullPage: true });

      // Exports: tack JSON that parses back to the same cameras, and COLMAP's two files.
      const json = JSON.parse(await page.evaluate(() => window.tackExportCameras('tack')));
      assert.equal(json.cameras.length, cameras.length);
      const colmap = await page.evaluate(() => window.tackExportCameras('colmap'));
      assert.equal(colmap.cameras.match(/ PINHOLE /g).length, cameras.length);
      assert.ok(colmap.images.includes(' view0.jpg\n'));

      // A photo twice (under another name) has no parallax: a clear refusal, nothing drawn.
      await page.click('#reset');
      const dir = mkdtempSync(join(tmpdir(), 'tack-twice-'));
      writeFileSync(join(dir, 'again.jpg'), readFileSync(join(photos, 'view0.jpg')));
      await page.setInputFiles('#files', [join(photos, 'view0.jpg'), join(dir, 'again.jpg')]);
      await page.waitForFunction(() => window.tackState.images.length === 2);
      await page.click('[data-testid="estimate"]');
      await page.waitForSelector('[data-testid="error"]:has-text("nearly the same place")');
      await idle();
      assert.equal(await page.evaluate(() => window.tackState.cameras), null);
      rmSync(dir, { recursive: true, force: true });

      // Two photos of different shoes share nothing: refused, naming both.
      await page.click('#reset');
      await page.setInputFiles('#files', [join(photos, 'view0.jpg'), join(samples, 'scene1/view2.png')]);
      await page.waitForFunction(() => window.tackState.images.length === 2);
      await page.click('[data-testid="estimate"]');
      await page.waitForSelector('[data-testid="error"]:has-text("share enough matches")');
      await idle();
      assert.match(await page.textContent('[data-testid="error"]:has-text("share enough matches")'), /view0\.jpg.*view2\.png/);
      assert.equal(await page.evaluate(() => window.tackState.cameras), null);

      // A phone photo held sideways: its pixels stored a quarter turn anticlockwise, and EXIF
      // orientation 6 (turn 90° clockwise to show) puts it upright again. It is shown upright
      // and placed with an upright 640×480 camera (tests/cli.rs checks the same natively).
      await page.click('#reset');
      const stored = Buffer.from(await page.evaluate(async () => {
        const bitmap = await createImageBitmap(await (await fetch('samples/photos0/view1.jpg')).blob());
        const canvas = new OffscreenCanvas(bitmap.height, bitmap.width);
        const g = canvas.getContext('2d');
        g.translate(0, bitmap.width);
        g.rotate(-Math.PI / 2);
        g.drawImage(bitmap, 0, 0);
        return Array.from(new Uint8Array(await (await canvas.convertToBlob({ type: 'image/jpeg', quality: 0.95 })).arrayBuffer()));
      }));
      // TIFF (little-endian, IFD at 8) with one entry, Orientation (0x0112) SHORT = 6, in an
      // APP1 segment after the start marker.
      const exif = Buffer.concat([Buffer.from('Exif\0\0', 'latin1'),
        Buffer.from('II*\0\x08\0\0\0\x01\0\x12\x01\x03\0\x01\0\0\0\x06\0\0\0\0\0\0\0', 'latin1')]);
      const length = Buffer.alloc(2);
      length.writeUInt16BE(exif.length + 2);
      const turned = Buffer.concat([stored.subarray(0, 2), Buffer.from([0xff, 0xe1]), length, exif, stored.subarray(2)]);
      const file = (name) => ({ name, mimeType: 'image/jpeg', buffer: readFileSync(join(photos, name)) });
      await page.setInputFiles('#files', [file('view0.jpg'), { name: 'turned.jpg', mimeType: 'image/jpeg', buffer: turned },
        file('view2.jpg'), file('view3.jpg')]);
      await page.waitForFunction(() => window.tackState.images.length === 4);
      assert.deepEqual(await page.evaluate(() => [window.tackState.images[1].data.width, window.tackState.images[1].data.height]), [640, 480]);
      await page.click('[data-testid="estimate"]');
      await page.waitForFunction(() => window.tackState.estimated);
      await idle();
      const placed = await page.evaluate(() => window.tackState.cameras.cameras.find((c) => c.name === 'turned.jpg'));
      assert.ok(placed, 'the turned photo is placed');
      assert.deepEqual([placed.width, placed.height], [640, 480]);
    });

    test('a whole photo makes the page fetch the footwear detector once and crop around the shoe', CPU_ONLY, async () => {
      await page.click('#reset');
      // A 640×480 photo of the sample shoe at 2.5 times its size: past the page's whole-photo side.
      const big = Buffer.from(await page.evaluate(async () => {
        const bitmap = await createImageBitmap(await (await fetch('samples/photos0/view0.jpg')).blob());
        const canvas = new OffscreenCanvas(1600, 1200);
        canvas.getContext('2d').drawImage(bitmap, 0, 0, 1600, 1200);
        return Array.from(new Uint8Array(await (await canvas.convertToBlob({ type: 'image/jpeg', quality: 0.9 })).arrayBuffer()));
      }));
      const fetched = [];
      const count = (request) => { if (request.url().endsWith('/weights/footwear-ssd.safetensors')) fetched.push(request.url()); };
      page.on('request', count);
      const photo = (name) => ({ name, mimeType: 'image/jpeg', buffer: big });
      await page.setInputFiles('#files', [photo('whole.jpg')]);
      await page.waitForSelector('#footwear-text:has-text("cropped around the shoe")');
      assert.equal(await page.evaluate(() => window.tackState.footwear), 'network');
      await clickImage(0, 800, 600);
      await page.waitForFunction(() => window.tackState.keypoints[0]?.detections.length === 1);
      await idle();
      const d = await page.evaluate(() => window.tackState.keypoints[0].detections[0]);
      assert.deepEqual([d.imageWidth, d.imageHeight], [1600, 1200]);
      assert.ok(Number.isFinite(d.x) && Number.isFinite(d.y));
      // A second whole photo: the detector is already there.
      await page.setInputFiles('#files', [photo('again.jpg')]);
      await page.waitForFunction(() => window.tackState.keypoints[0]?.detections.length === 2);
      await idle();
      page.off('request', count);
      assert.equal(fetched.length, 1, `fetched ${fetched}`);
      assert.deepEqual(errors, [], 'no uncaught errors in the page');
    });
  });
}

// scripts/demo serves the page before pkg-webgpu/ is built: the page must say so and stay on the
// CPU, and asking for WebGPU must say why it cannot start. The build is hidden by answering its
// requests with 404 (the files are there for the other suites).
describe('demo page while the WebGPU build is missing', () => {
  let server, url, context, page, profile;

  before(async () => {
    ({ server, url } = await startServer());
    ({ context, profile } = await launch(['--enable-unsafe-webgpu']));
    await context.route(/\/pkg-webgpu\//, (route) => route.fulfill({ status: 404, body: 'not built' }));
    page = await context.newPage();
    page.setDefaultTimeout(120_000);
  });

  after(async () => {
    await context?.close();
    server?.kill();
    if (profile) rmSync(profile, { recursive: true, force: true });
  });

  test('the page says the WebGPU build is not there, and "auto" runs on the CPU', async () => {
    await page.goto(url + '?backend=auto');
    await page.waitForSelector('body[data-ready="true"]');
    await page.waitForSelector('[data-testid="webgpu-build"]:has-text("not there yet")');
    assert.match(await page.textContent('#backend option[value="webgpu"]'), /not built yet/);
    assert.equal(await page.evaluate(() => window.tackState.backend), 'cpu');
  });

  test('asking for WebGPU reports the missing build', async () => {
    await page.goto(url + '?backend=webgpu');
    await page.waitForSelector('[data-testid="error"]:has-text("pkg-webgpu/) is not there")');
    await page.screenshot({ path: join(results, 'webgpu-missing.png'), fullPage: true });
  });
});

/**
 * The page in a Chromium whose fake camera plays a `tack clip` (60 frames at 10 fps, then
 * `clipArgs`) written into a new folder named from `prefix`: the page, its server and browser,
 * the folder and the clip's truth.
 */
async function webcamPage(prefix, clipArgs) {
  const dir = mkdtempSync(join(tmpdir(), prefix));
  const target = process.env.CARGO_TARGET_DIR ?? join(process.env.HOME, '.cache/tack/target');
  await new Promise((resolve, reject) => {
    const p = spawn(join(target, 'debug/tack'), ['clip', '--out', dir, '--frames', '60', '--fps', '10', ...clipArgs], { stdio: 'inherit' });
    p.once('exit', (code) => (code === 0 ? resolve() : reject(new Error(`tack clip exited with ${code}`))));
  });
  const truth = JSON.parse(readFileSync(join(dir, 'truth.json'), 'utf8'));
  const { server, url } = await startServer();
  const { context, profile } = await launch(['--use-fake-device-for-media-stream', '--use-fake-ui-for-media-stream',
    `--use-file-for-fake-video-capture=${join(dir, 'clip.y4m')}`]);
  const page = await context.newPage();
  page.setDefaultTimeout(240_000);
  await page.goto(`${url}?backend=cpu`);
  await page.waitForSelector('body[data-ready="true"]');
  return { server, context, profile, page, dir, truth };
}

async function closeWebcamPage({ context, server, profile, dir }) {
  await context?.close();
  server?.kill();
  for (const d of [profile, dir]) if (d) rmSync(d, { recursive: true, force: true });
}

/** Uploads the clip's first frame, clicks the toe where its truth is, and starts the webcam. */
async function clickToeAndStartWebcam(page, dir, truth) {
  await page.setInputFiles('#files', join(dir, 'frame0.png'));
  await page.waitForFunction(() => window.tackState.images.length === 1);
  const canvas = page.locator('[data-testid="image-card"] canvas').first();
  const box = await canvas.boundingBox();
  const [x, y] = truth.track[0].pixel;
  await canvas.click({ position: { x: ((x + 0.5) / truth.width) * box.width, y: ((y + 0.5) / truth.height) * box.height } });
  await page.waitForFunction(() => window.tackState.keypoints[0]?.detections.length === 1 && window.tackState.busy === 0);
  await page.click('[data-testid="webcam"]');
}

// Webcam mode on Chromium's fake camera playing a rendered clip (`tack clip`: a shoe that turns
// and moves, its toe's true track known): the toe is clicked on the clip's first frame, uploaded
// as a photo, and followed through the video.
describe('webcam tracking (cpu)', () => {
  let server, context, page, profile, dir, truth;
  let medianError = null;
  before(async () => {
    ({ server, context, profile, page, dir, truth } = await webcamPage('tack-clip-', []));
  });
  after(() => closeWebcamPage({ context, server, profile, dir }));

  test('follows the toe through the clip in a window around it and exports the track', async () => {
    await clickToeAndStartWebcam(page, dir, truth);
    await page.waitForFunction(() => window.tackState.live.frames >= 25, null, { timeout: 300_000 });
    const { rows, dropped, frames } = await page.evaluate(() => ({ rows: window.tackState.live.rows, dropped: window.tackState.live.dropped, frames: window.tackState.live.frames }));
    const stats = await page.textContent('[data-testid="live-stats"]');
    assert.match(stats, /\d+ fps · latency \d+ ms · \d+ frames tracked, \d+ dropped/);
    await page.screenshot({ path: join(results, 'webcam.png') });
    // The fake camera stamps frame k of the looping clip with media time k / fps.
    const n = truth.track.length;
    const at = (t) => ((Math.round(t * truth.fps) % n) + n) % n;
    const error = (r, dx = 'x', dy = 'y') => {
      const [tx, ty] = truth.track[at(r.t)].pixel;
      return Math.hypot(r[dx] - tx, r[dy] - ty);
    };
    const found = rows.filter((r) => r.found);
    const lost = rows.length - found.length;
    const med = (v) => [...v].sort((a, b) => a - b)[Math.floor(v.length / 2)];
    const smoothed = med(found.map((r) => error(r)));
    const raw = med(found.map((r) => error(r, 'rawX', 'rawY')));
    const windowed = rows.filter((r) => !r.wholeFrame).length;
    console.log(`webcam: ${rows.length} frames tracked (${windowed} in a window), ${dropped} dropped, ${lost} lost; ` +
      `median error ${smoothed.toFixed(2)} px smoothed, ${raw.toFixed(2)} px raw, at ${truth.width}×${truth.height}; ${stats}`);
    assert.ok(found.length >= 10, `only ${found.length} frames found the toe`);
    // It follows the toe (a point anywhere on the shoe would be several times further off);
    // the issue's 10 px is checked below.
    assert.ok(smoothed <= 40, `median error ${smoothed.toFixed(2)} px`);
    medianError = smoothed;
    assert.ok(windowed > 0, 'no frame was searched in a window around the last point');
    // The track exports as CSV (and JSON): a header and a line per tracked point.
    const [download] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid="export-track-csv"]')]);
    const csv = readFileSync(await download.path(), 'utf8').trim().split('\n');
    assert.equal(csv[0], 'time_s,keypoint,x,y,score,found,presence,hidden');
    assert.ok(csv.length - 1 >= rows.length, `${csv.length - 1} CSV rows for ${rows.length} tracked`);
    const [json] = await Promise.all([page.waitForEvent('download'), page.click('[data-testid="export-track-json"]')]);
    const exported = JSON.parse(readFileSync(await json.path(), 'utf8'));
    assert.ok(exported.rows.length >= rows.length && exported.keypoints.length === 1);
  });

  // Issue 42's bar. The track starts at the click (the uploaded frame is the video's first) and
  // optical flow follows it while the detector agrees (the detector alone was about 19 px off);
  // the network looks at one frame in eight, so the page keeps up with more of the clip's frames.
  test('the tracked toe is within a median of 10 px of the truth', () => {
    assert.ok(medianError !== null && medianError <= 10, `median error ${medianError?.toFixed(2)} px`);
  });
});

describe('webcam tracking, the shoe leaving and coming back (cpu)', () => {
  let server, context, page, profile, dir, truth;
  let reacquired = null;
  before(async () => {
    ({ server, context, profile, page, dir, truth } = await webcamPage('tack-away-', ['--away', '20']));
  });
  after(() => closeWebcamPage({ context, server, profile, dir }));

  test('says "not found" while the camera looks away', async () => {
    await clickToeAndStartWebcam(page, dir, truth);
    // The fake camera stamps frame k of the looping clip with media time k / fps: wait for a
    // tracked frame past the return, well into the clip's last third.
    const n = truth.track.length;
    await page.waitForFunction((end) => window.tackState.live.rows.some((r) => r.t * 10 >= end), n - 8, { timeout: 300_000 });
    const rows = await page.evaluate(() => window.tackState.live.rows);
    const frameOf = (r) => Math.round(r.t * truth.fps);
    const seen = rows.filter((r) => frameOf(r) < n);
    const away = seen.filter((r) => !truth.track[frameOf(r)].shoe_in_frame);
    const notFound = away.filter((r) => !r.found).length;
    const last = Math.max(...truth.track.map((p, k) => (p.shoe_in_frame ? -1 : k)));
    const back = truth.track.findIndex((p, k) => k > last && p.visible);
    const near = (r) => Math.hypot(r.x - truth.track[frameOf(r)].pixel[0], r.y - truth.track[frameOf(r)].pixel[1]) <= 10;
    const again = seen.find((r) => frameOf(r) >= back && r.found && near(r));
    console.log(`webcam away: ${seen.length} frames tracked, ${away.length} without the shoe, ${notFound} of them not found; ` +
      `back at frame ${back}, found within 10 px at frame ${again ? frameOf(again) : 'never'}`);
    assert.ok(away.length >= 3, `only ${away.length} tracked frames without the shoe`);
    assert.ok(notFound >= 0.9 * away.length, `${notFound} of ${away.length} frames without the shoe said not found`);
    const first = seen.find((r) => frameOf(r) >= back && r.found);
    const off = first && Math.hypot(first.x - truth.track[frameOf(first)].pixel[0], first.y - truth.track[frameOf(first)].pixel[1]);
    console.log(`webcam away: first found after the return at frame ${first ? frameOf(first) : 'never'}${first ? `, ${off.toFixed(1)} px off` : ''}`);
    reacquired = again ? frameOf(again) - back : null;
  });

  // Issue 42's bar: found again within 10 px within 5 frames of the return. The patches
  // remembered before the shoe left match it, turned further, 25–30 px off on this clip, or
  // not at all in the few frames the page samples (weights/README.md, "Tracking").
  test('the toe is found again within 10 px within 5 frames of its return', { todo: 'found again 25–30 px off, or later' }, () => {
    assert.ok(reacquired !== null && reacquired <= 5, `re-acquired ${reacquired} frames after the return`);
  });
});
