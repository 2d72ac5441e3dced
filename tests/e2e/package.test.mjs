// The npm package as a Node user gets it: packed (`npm pack`, without the prepack release build:
// the pkg/ that scripts/build-wasm --dev made goes in), installed into an empty folder, imported
// by name, and used with its defaults: `Tack.load()` must find the package's own wasm and weights
// on disk, where Node's fetch has no file: URLs.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { execFileSync } from 'node:child_process';
import { mkdtempSync, readFileSync, readdirSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';

const root = new URL('../../', import.meta.url).pathname;
const samples = join(root, 'www/samples/scene0');

const consumer = `
import { readFileSync } from 'node:fs';
import { CameraEstimator, Tack, camerasToColmap, parseCameras, triangulate } from 'tack-keypoints';
const samples = process.argv[2];
const photos = process.argv[3];
const views = [0, 1, 2, 3].map((i) => new Uint8Array(readFileSync(\`\${samples}/view\${i}.png\`)));
const truth = JSON.parse(readFileSync(\`\${samples}/truth.json\`, 'utf8'));
const tack = await Tack.load();
const [x, y] = truth.pixels[0];
const embedding = await tack.embed([{ image: views[0], x, y }]);
const detections = [];
for (const view of views) detections.push(await tack.detect(embedding, view));
const cameras = await parseCameras(readFileSync(\`\${samples}/cameras.json\`, 'utf8'));
const found = await triangulate(detections, cameras);
// The toe of the photo sample, clicked in its first photo and looked for in a second one and
// in a photo of the room alone (no shoe): "not found" there, and triangulated without it.
const photo = (name) => new Uint8Array(readFileSync(\`\${photos}/\${name}\`));
const shoe = JSON.parse(readFileSync(\`\${photos}/shoe.json\`, 'utf8'));
const [tx, ty] = shoe.pixels['view0.jpg'].toe;
const toe = await tack.embed([{ image: photo('view0.jpg'), x: tx, y: ty }]);
const names = ['view0.jpg', 'view1.jpg', 'view4.jpg'];
const toeSeen = [];
for (const name of names) toeSeen.push(await tack.detect(toe, photo(name)));
const photoCameras = await parseCameras(readFileSync(\`\${photos}/cameras.json\`, 'utf8'));
const byName = Object.fromEntries(photoCameras.cameras.map((c) => [c.name, c]));
const toeAt = await triangulate(toeSeen, names.map((name) => byName[name]));
const outside = await tack.detect(embedding, { width: 0, height: 0, data: new Uint8Array() })
  .then(() => 'accepted', (e) => e.message);
const grey = { width: 64, height: 48, data: new Uint8Array(64 * 48 * 4).fill(128) };
const shoesBefore = await tack.findShoes(grey).then(() => 'accepted', (e) => e.message);
const badFootwear = await tack.useFootwear({ weights: new Uint8Array([1, 2, 3]) })
  .then(() => 'accepted', (e) => e.message);
const footwearFrom = await tack.useFootwear();
const greyShoes = await tack.findShoes(grey);
const cropped = await tack.detect(embedding, views[0], { x, y });
const estimator = await CameraEstimator.load();
for (const i of [0, 1, 2, 3]) {
  await estimator.addPhoto(\`view\${i}.jpg\`, new Uint8Array(readFileSync(\`\${photos}/view\${i}.jpg\`)));
}
const estimate = await estimator.estimate();
const colmap = await camerasToColmap(estimate.calibration);
const again = await estimator.addPhoto('view0.jpg', new Uint8Array(readFileSync(\`\${photos}/view0.jpg\`)))
  .then(() => 'accepted', (e) => e.message);
console.log(JSON.stringify({
  placed: estimate.placed,
  units: estimate.units,
  colmapImages: colmap.images.split('\\n').filter((l) => l.includes('.jpg')).length,
  again,
  backend: tack.backend,
  embeddingSize: tack.info().embeddingSize,
  latentSize: tack.info().latentSize,
  costVolume: tack.info().costVolume,
  embedding: [...embedding],
  detections: detections.map((d) => [d.x, d.y]),
  annotated: [x, y],
  point: found.point,
  outside,
  shoesBefore,
  badFootwear,
  footwearFrom,
  greyShoes,
  cropped: [cropped.x, cropped.y],
  toeFound: toeSeen.map((d) => d.found),
  toePresence: toeSeen.map((d) => d.presence),
  toeHidden: toeSeen.map((d) => d.hidden),
  toeUsed: toeAt.camerasUsed,
}));
`;

test('the packed package runs embed, detect, triangulate and camera estimation in Node with its defaults', () => {
  const dir = mkdtempSync(join(tmpdir(), 'tack-npm-'));
  try {
    execFileSync('npm', ['pack', '--ignore-scripts', '--silent', '--pack-destination', dir], { cwd: root });
    const tarball = readdirSync(dir).find((f) => f.endsWith('.tgz'));
    assert.ok(tarball, 'npm pack wrote no tarball');
    const app = join(dir, 'app');
    execFileSync('mkdir', ['-p', app]);
    writeFileSync(join(app, 'package.json'), '{"name": "consumer", "private": true, "type": "module"}');
    execFileSync('npm', ['install', '--offline', '--no-audit', '--no-fund', '--silent', join(dir, tarball)], { cwd: app });
    writeFileSync(join(app, 'main.mjs'), consumer);
    const out = JSON.parse(execFileSync(process.execPath, ['main.mjs', samples, join(root, 'www/samples/photos0')], { cwd: app, encoding: 'utf8' }));
    assert.equal(out.backend, 'cpu');
    // K numbers, and with a cost volume the annotation's query after them.
    assert.equal(out.embeddingSize, out.latentSize + 3 * out.costVolume);
    assert.ok(out.latentSize >= 4, `latentSize ${out.latentSize}`);
    assert.equal(out.embedding.length, out.embeddingSize);
    assert.ok(out.embedding.every(Number.isFinite));
    assert.equal(out.detections.length, 4);
    assert.ok(out.detections.flat().every(Number.isFinite));
    // The annotated view's own detection is near the click (the autoencoder setting).
    const [dx, dy] = [out.detections[0][0] - out.annotated[0], out.detections[0][1] - out.annotated[1]];
    assert.ok(Math.hypot(dx, dy) < 20, `annotated view detected ${Math.hypot(dx, dy)} px away`);
    assert.equal(out.point.length, 3);
    assert.ok(out.point.every(Number.isFinite));
    assert.match(out.outside, /empty/);
    // The footwear detector: refused before it is loaded and from bytes that are not its
    // weights, read from the package's own file, no shoe in flat grey; detection with the crop
    // it switches on still finds the click in its own (small, uncropped) view.
    assert.match(out.shoesBefore, /useFootwear first/);
    assert.match(out.badFootwear, /footwear detector's weights/);
    assert.equal(out.footwearFrom, 'disk');
    assert.deepEqual(out.greyShoes, []);
    assert.ok(Math.hypot(out.cropped[0] - out.annotated[0], out.cropped[1] - out.annotated[1]) < 20);
    // The shipped weights say "not found" in the photo without the shoe (and nothing of the
    // hidden probability, which they were not measured to tell), and triangulate without it.
    assert.deepEqual(out.toeFound, [true, true, false], `presence ${out.toePresence}`);
    assert.ok(out.toePresence.every((p) => p >= 0 && p <= 1), `${out.toePresence}`);
    assert.deepEqual(out.toeHidden, [null, null, null]);
    assert.deepEqual(out.toeUsed, [0, 1]);
    // Cameras from the photo sample's JPEGs with the package's own XFeat weights.
    assert.ok(out.placed.length >= 3, `${out.placed} placed`);
    assert.equal(out.units, 'arbitrary');
    assert.equal(out.colmapImages, out.placed.length);
    assert.match(out.again, /two photos are named view0.jpg/);
  } finally {
    rmSync(dir, { recursive: true, force: true });
  }
});

test("the browser cache's key is the package's version", async () => {
  const { VERSION } = await import('../../js/index.js');
  assert.equal(VERSION, JSON.parse(readFileSync(join(root, 'package.json'), 'utf8')).version);
});
