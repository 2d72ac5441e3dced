// The demo page: images (samples or uploads), clicked annotations, detections from the model
// in a Web Worker, and the triangulated 3D points. The state lives in `state` (also
// `window.tackState`, which the browser tests read).
import { View3d } from './view3d.js';
import { built } from '../js/index.js';

const COLOURS = ['#ff8a3d', '#3ddc84', '#d36bff', '#ffd23d', '#3dd6ff', '#ff5ca8'];
const ANNOTATION = '#4d8dff';
const DETECTION = '#ff4040';
// A heatmap's opacity where it peaks, as tack's own figures blend it (src/figure.rs OVERLAY_ALPHA).
const OVERLAY_ALPHA = 0.6;

const state = {
  images: [], // {name, data: ImageData (its pixels moved to the worker), id: the worker's, picture: card-sized copy, camera: index into cameras or -1}
  footwear: null, // where the footwear detector came from once whole photos made the page fetch it
  cameras: null, // parseCameras result
  keypoints: [], // {colour, annotations: [{image, x, y}], embedding, detections: [], triangulation}
  active: -1,
  backend: null,
  ready: false,
  busy: 0,
  timings: { embedMs: null, detectMs: [] },
  scene: null, // sample scene name, or null for uploads
  // Cameras estimated from the photos: {units: 'arbitrary' | 'metres', placed, unplaced, rmsPx,
  // seconds, metresPerUnit}; null when the calibration came from a file or a sample.
  estimated: null,
  scalePick: null, // [keypoint index, keypoint index] chosen for the scale, or null: the first two
};
window.tackState = state;

// Webcam mode: the keypoints followed through the live video, one frame in the worker at a time.
const live = {
  stream: null,
  keypoints: [], // clicked on the video: {colour, embedding}
  tracked: [], // colours of the keypoints being tracked: the photos' first, then the video's
  tracking: false,
  busy: false, // a frame is in the worker; new frames are dropped until it answers
  paused: null, // the frozen frame (ImageData) while paused
  t0: 0,
  points: [], // the last frame's TrackPoints
  overlays: [], // each point's heatmap drawn, from the last frame the network looked at
  rows: [], // the recorded track: {t, keypoint, x, y, score, found, presence, hidden, rawX, rawY, wholeFrame}
  frames: 0, // frames tracked
  dropped: 0, // camera frames that arrived while the worker was busy
  answered: [], // when each tracked frame's answer came (ms), for the fps
  latencies: [], // frame-to-point latency of each tracked frame (ms)
};
state.live = live;

const $ = (id) => document.getElementById(id);
const view3d = new View3d($('view3d'));

// ---- worker ---------------------------------------------------------------------------------

const worker = new Worker(new URL('worker.js', import.meta.url), { type: 'module' });
const pending = new Map();
let nextId = 1;
worker.onmessage = ({ data }) => {
  if (data.type === 'progress') return showProgress(data.loaded, data.total);
  if (data.type === 'estimate') return showEstimateProgress(data);
  if (data.type === 'footwear') return showFootwearProgress(data);
  const p = pending.get(data.id);
  if (!p) return;
  pending.delete(data.id);
  data.ok ? p.resolve(data.result) : p.reject(new Error(data.error));
};
worker.onerror = (e) => showError(`the model worker failed: ${e.message ?? e}`);

function call(type, args = {}, transfer = []) {
  if ('id' in args || 'type' in args) throw new Error(`${type}: "id" and "type" name the message itself`);
  const id = nextId++;
  return new Promise((resolve, reject) => {
    pending.set(id, { resolve, reject });
    worker.postMessage({ id, type, ...args }, transfer);
  });
}

// The worker holds each image's full-size pixels, handed over once when the image arrives (its
// buffer moves, it is not copied); embedding and detection name the image by id. The page keeps
// the image's size and a card-sized copy to draw, so a 12-megapixel photo is held once, in the
// worker, not twice.
let nextImageId = 1;

/** Hands `images`' pixels to the worker under new ids, forgetting every image not in `keep`. */
async function shareImages(images, keep = []) {
  await call('keepImages', { ids: keep.map((img) => img.id) });
  for (const img of images) {
    img.id = nextImageId++;
    cardPicture(img);
    await call('addImage', { imageId: img.id, image: img.data }, [img.data.data.buffer]);
  }
}

// ---- status and errors ----------------------------------------------------------------------

function showProgress(loaded, total) {
  const bar = $('load-progress');
  bar.max = total || 1;
  bar.value = total ? loaded : 0;
  const mb = (n) => (n / 1e6).toFixed(1);
  $('load-text').textContent = total
    ? `Loading the model… ${mb(loaded)} / ${mb(total)} MB`
    : `Loading the model… ${mb(loaded)} MB`;
}

function showFootwearProgress({ loaded, total }) {
  const mb = (n) => (n / 1e6).toFixed(1);
  $('footwear-text').hidden = false;
  $('footwear-text').textContent = `Whole photos: fetching the footwear detector… ${mb(loaded)}${total ? ` / ${mb(total)}` : ''} MB`;
}

function showEstimateProgress({ stage, done, total }) {
  const bar = $('estimate-progress');
  bar.hidden = false;
  bar.max = total || 1;
  bar.value = done;
  const mb = (n) => (n / 1e6).toFixed(1);
  $('estimate-text').textContent = stage === 'weights' ? `Loading the feature network… ${mb(done)} MB`
    : stage === 'keypoints' ? `Keypoints of photo ${done + 1} of ${total}…`
    : `Matching ${total} photos and solving for the cameras…`;
}

function showError(message) {
  const div = document.createElement('div');
  div.className = 'error';
  div.dataset.testid = 'error';
  const text = document.createElement('span');
  text.textContent = message;
  const close = document.createElement('button');
  close.textContent = '✕';
  close.title = 'dismiss';
  close.onclick = () => div.remove();
  div.append(text, close);
  $('errors').append(div);
}

async function guarded(what, f) {
  state.busy++;
  document.body.dataset.busy = String(state.busy);
  try {
    return await f();
  } catch (e) {
    showError(`${what}: ${e.message ?? e}`);
    return undefined;
  } finally {
    state.busy--;
    document.body.dataset.busy = String(state.busy);
  }
}

/** "module and weights from the browser cache", "… downloaded", or each said apart. */
function loadedFrom({ wasm, weights }) {
  const say = (s) => (s === 'cache' ? 'from the browser cache' : s === 'network' ? 'downloaded' : `from ${s}`);
  return wasm === weights ? `module and weights ${say(wasm)}` : `module ${say(wasm)}, weights ${say(weights)}`;
}

async function loadModel() {
  const params = new URLSearchParams(location.search);
  const requested = params.get('backend') ?? $('backend').value;
  // ?weights=URL (relative to the page) loads another .tack file than the shipped one.
  const weights = params.get('weights') ? new URL(params.get('weights'), location.href).href : undefined;
  $('backend').value = requested;
  state.ready = false;
  $('load-progress').hidden = false;
  const t0 = performance.now();
  await guarded('loading the model', async () => {
    const { backend, gpu, info, source } = await call('load', { backend: requested, weights });
    state.backend = backend;
    state.ready = true;
    $('load-progress').hidden = true;
    $('load-text').textContent = `Model ready (${info.inputWidth}×${info.inputHeight}, K = ${info.latentSize}${info.costVolume ? ` + a cost volume` : ''}${weights ? `, ${weights.split('/').pop()}` : ''}) in ${((performance.now() - t0) / 1000).toFixed(1)} s; ${loadedFrom(source)}`;
    $('backend-used').textContent = backend !== 'webgpu' ? 'CPU (WebAssembly)'
      : gpu?.fallback ? 'WebGPU (software adapter: slower than the CPU)' : `WebGPU${gpu?.description ? ` (${gpu.description})` : ''}`;
    document.body.dataset.ready = 'true';
    await cropWholePhotos(state.images);
    await redetectAll();
  });
}

// ---- images ---------------------------------------------------------------------------------

async function decodeImage(blob, name) {
  let bitmap;
  try {
    bitmap = await createImageBitmap(blob);
  } catch {
    throw new Error(`${name} is not an image this browser can read (PNG, JPEG or WebP)`);
  }
  const canvas = new OffscreenCanvas(bitmap.width, bitmap.height);
  const ctx = canvas.getContext('2d');
  ctx.drawImage(bitmap, 0, 0);
  bitmap.close();
  return ctx.getImageData(0, 0, canvas.width, canvas.height);
}

function resetAll() {
  state.images = [];
  shareImages([]).catch((e) => showError(e.message));
  state.cameras = null;
  state.estimated = null;
  state.scalePick = null;
  state.keypoints = [];
  state.active = -1;
  state.scene = null;
  state.timings = { embedMs: null, detectMs: [] };
  $('calibration-text').textContent = 'none — our JSON, COLMAP cameras.txt + images.txt, or transforms.json';
  render();
}

// A photo whose longer side passes this is a whole photo, the shoe perhaps small in it
// (tack::detect::crop::WHOLE_PHOTO_SIDE, tack detect's rule): the page then fetches the footwear
// detector (9.9 MB, once; the Cache API keeps it for later visits) and from then on looks at
// every image again in a window around its shoe.
const WHOLE_PHOTO_SIDE = 1000;

/** Fetches the footwear detector the first time one of `images` is a whole photo. */
async function cropWholePhotos(images) {
  const whole = images.some((img) => Math.max(img.data.width, img.data.height) > WHOLE_PHOTO_SIDE);
  if (state.footwear || !state.ready || !whole) return;
  await guarded('the footwear detector', async () => {
    const { source } = await call('useFootwear');
    state.footwear = source;
    const from = source === 'cache' ? 'from the browser cache' : source === 'network' ? 'downloaded' : `from ${source}`;
    $('footwear-text').hidden = false;
    $('footwear-text').textContent = `Whole photos are cropped around the shoe (footwear detector ${from})`;
  });
}

async function addImages(files) {
  const added = [];
  for (const file of files) {
    await guarded(file.name, async () => {
      const data = await decodeImage(file, file.name);
      added.push({ name: file.name, data, camera: -1, file });
    });
  }
  if (!added.length) return;
  if (state.scene) resetAll();
  await cropWholePhotos(added);
  await shareImages(added, state.images);
  state.images.push(...added);
  await useCameras(state.cameras);
  render();
  await redetectAll();
}

async function loadSample(scene) {
  await guarded(`sample ${scene.name}`, async () => {
    const images = [];
    for (const path of scene.views) {
      const response = await fetch(`samples/${path}`);
      if (!response.ok) throw new Error(`cannot fetch ${path}: HTTP ${response.status}`);
      const file = await response.blob();
      images.push({ name: path.split('/').pop(), data: await decodeImage(file, path), camera: -1, file });
    }
    // A sample without cameras is photos as a phone takes them: "Estimate cameras" is the way.
    const cameras = scene.cameras
      ? await call('parseCameras', { text: await (await fetch(`samples/${scene.cameras}`)).text(), format: 'tack' })
      : null;
    resetAll();
    await shareImages(images);
    state.scene = scene.name;
    state.images = images;
    await useCameras(cameras);
    $('calibration-text').textContent = cameras
      ? `${scene.name}: ${cameras.cameras.length} cameras (built in)`
      : `${scene.name}: no calibration — estimate the cameras from the photos`;
    render();
  });
}

async function loadCalibration(files) {
  await guarded('calibration', async () => {
    const texts = await Promise.all([...files].map(async (f) => ({ name: f.name, text: await f.text() })));
    let cameras;
    if (texts.length === 2) {
      const cams = texts.find((t) => /cameras/i.test(t.name)) ?? texts[0];
      const imgs = texts.find((t) => t !== cams);
      cameras = await call('parseCameras', { text: cams.text, format: 'colmap', imagesText: imgs.text });
    } else if (texts.length === 1) {
      cameras = await call('parseCameras', { text: texts[0].text, format: 'auto' });
    } else {
      throw new Error('choose one calibration file (or COLMAP\'s cameras.txt and images.txt together)');
    }
    const matched = await useCameras(cameras);
    state.estimated = null;
    const names = texts.map((t) => t.name).join(' + ');
    $('calibration-text').textContent = `${names}: ${cameras.cameras.length} cameras, ${matched} matched to images`;
    for (const w of cameras.warnings) showError(`calibration warning: ${w}`);
    render();
    for (const k of state.keypoints) await triangulateKeypoint(k);
    render();
  });
}

/**
 * Pairs the images with `cameras` (a parseCameras result) through the wasm API's matchCameras —
 * the rule `tack detect` uses: exact file name, then stem, else in order when no name agrees and
 * the counts do — and only then makes them the page's calibration, so the page never shows
 * cameras without their matches. Resolves to the number of images matched; a calibration that
 * does not fit the images is shown as an error and matches none.
 */
async function useCameras(cameras) {
  let found = state.images.map(() => null);
  if (cameras && state.images.length) {
    const images = state.images.map((img) => ({ name: img.name, width: img.data.width, height: img.data.height }));
    await guarded('calibration', async () => {
      const m = await call('matchCameras', { images, cameras });
      if (m.cameras.every((c) => c === null)) {
        throw new Error(`none of its ${cameras.cameras.length} cameras matches the ${state.images.length} images (name them like the image files, or load as many images as cameras)`);
      }
      found = m.cameras;
    });
  }
  state.cameras = cameras;
  found.forEach((c, i) => { state.images[i].camera = c ?? -1; });
  return found.filter((c) => c !== null).length;
}

/**
 * Cameras from the photos themselves (the worker's CameraEstimator): each photo reduced to its
 * keypoints, every pair matched, then structure from motion. The result, named by image, is
 * the page's calibration, in arbitrary units until a length sets the scale.
 */
async function estimateCameras() {
  $('estimate').disabled = true;
  await guarded('estimating cameras', async () => {
    const photos = [];
    for (const img of state.images) {
      photos.push({ imageId: img.id, name: img.name, file: img.file ? await img.file.arrayBuffer() : null });
    }
    const result = await call('estimateCameras', { photos });
    await useCameras(result.calibration);
    state.estimated = {
      units: 'arbitrary',
      placed: result.placed,
      unplaced: result.unplaced,
      rmsPx: result.rmsPx,
      seconds: result.ms / 1000,
      metresPerUnit: null,
    };
    describeEstimate();
    for (const name of result.unplaced) showError(`${name} shares too little with the other photos to be placed`);
    render();
    for (const k of state.keypoints) await triangulateKeypoint(k);
    render();
  });
  $('estimate').disabled = false;
  $('estimate-progress').hidden = true;
}

function describeEstimate() {
  const e = state.estimated;
  const scale = e.units === 'metres'
    ? `metres (1 unit was ${e.metresPerUnit.toPrecision(3)} m)` : 'arbitrary scale';
  const text = `estimated from the photos: ${e.placed.length} of ${e.placed.length + e.unplaced.length} placed, RMS ${e.rmsPx.toFixed(2)} px, ${scale}, in ${e.seconds.toFixed(1)} s`;
  $('calibration-text').textContent = text;
  $('estimate-text').textContent = `done in ${e.seconds.toFixed(1)} s; estimate again after adding photos`;
}

/** Makes estimated cameras metric: the two chosen keypoints' 3D points lie the given length apart. */
async function applyScale() {
  await guarded('scale', async () => {
    const [a, b] = [+$('scale-a').value, +$('scale-b').value];
    const [ka, kb] = [state.keypoints[a], state.keypoints[b]];
    if (!ka?.triangulation || !kb?.triangulation || a === b) {
      throw new Error('choose two different keypoints that both have a 3D point');
    }
    const length = $('shoe-length').value;
    const result = await call('scaleCameras', {
      cameras: state.cameras, a: ka.triangulation.point, b: kb.triangulation.point, length,
    });
    await useCameras(result.calibration);
    const e = state.estimated;
    e.metresPerUnit = (e.metresPerUnit ?? 1) * result.metresPerUnit;
    e.units = 'metres';
    describeEstimate();
    for (const k of state.keypoints) await triangulateKeypoint(k);
    render();
  });
}

function download(name, text, type = 'text/plain') {
  const url = URL.createObjectURL(new Blob([text], { type }));
  const a = document.createElement('a');
  a.href = url;
  a.download = name;
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

/** Writes the page's cameras as tack JSON (cameras.json) or COLMAP text (cameras.txt, images.txt); returns the texts. */
async function exportCameras(format) {
  return guarded('exporting the cameras', async () => {
    if (!state.cameras) throw new Error('there are no cameras to export');
    if (format === 'colmap') {
      const text = await call('camerasToColmap', { cameras: state.cameras });
      download('cameras.txt', text.cameras);
      download('images.txt', text.images);
      return text;
    }
    const text = await call('camerasToTackJson', { cameras: state.cameras });
    download('cameras.json', text, 'application/json');
    return text;
  });
}
window.tackExportCameras = exportCameras;

// ---- keypoints ------------------------------------------------------------------------------

function newKeypoint() {
  state.keypoints.push({
    colour: COLOURS[state.keypoints.length % COLOURS.length],
    annotations: [],
    embedding: null,
    detections: [],
    triangulation: null,
  });
  state.active = state.keypoints.length - 1;
  render();
}

async function annotate(imageIndex, x, y) {
  if (state.active < 0) newKeypoint();
  const k = state.keypoints[state.active];
  k.annotations.push({ image: imageIndex, x, y });
  render();
  await refresh(k);
}

/** Re-embeds a keypoint from its annotations and detects it in every image. */
async function refresh(k) {
  if (!state.ready || !k.annotations.length) return;
  await guarded('detection', async () => {
    const annotations = k.annotations.map((a) => ({ imageId: state.images[a.image].id, x: a.x, y: a.y }));
    const { embedding, ms } = await call('embed', { annotations });
    k.embedding = embedding;
    state.timings.embedMs = ms;
    state.timings.detectMs = [];
    k.detections = [];
    for (const [i, img] of state.images.entries()) {
      // An annotated image keeps its (first) click in view when the crop is on.
      const a = k.annotations.find((a) => a.image === i);
      const click = a ? { x: a.x, y: a.y } : null;
      const { detection, ms: dms } = await call('detect', { embedding, imageId: img.id, click });
      k.detections.push(detection);
      state.timings.detectMs.push(dms);
      render();
    }
    await triangulateKeypoint(k);
    render();
    if (live.stream) await restartTracking();
  });
}

async function triangulateKeypoint(k) {
  k.triangulation = null;
  if (!state.cameras || k.detections.length !== state.images.length) return;
  const cams = state.cameras.cameras;
  const detections = cams.map((_, ci) => {
    const i = state.images.findIndex((img) => img.camera === ci);
    return i >= 0 ? k.detections[i] : null;
  });
  if (detections.filter(Boolean).length < 2) return;
  await guarded('triangulation', async () => {
    k.triangulation = await call('triangulate', { detections, cameras: state.cameras });
  });
}

async function redetectAll() {
  for (const k of state.keypoints) await refresh(k);
}

// ---- drawing --------------------------------------------------------------------------------

function cross(ctx, x, y, size, colour, width = 2) {
  ctx.strokeStyle = '#000';
  ctx.lineWidth = width + 2;
  for (const c of ['#000', colour]) {
    ctx.strokeStyle = c;
    ctx.beginPath();
    ctx.moveTo(x - size, y); ctx.lineTo(x + size, y);
    ctx.moveTo(x, y - size); ctx.lineTo(x, y + size);
    ctx.stroke();
    ctx.lineWidth = width;
  }
}

// A point the detector says is hidden behind the shoe: located all the same, drawn hollow.
function ring(ctx, x, y, size, colour, width = 2) {
  for (const [c, w] of [['#000', width + 2], [colour, width]]) {
    ctx.strokeStyle = c;
    ctx.lineWidth = w;
    ctx.beginPath();
    ctx.arc(x, y, size, 0, 2 * Math.PI);
    ctx.stroke();
  }
}

// Weights with a presence head say how likely the point is hidden; at even odds or more it is.
const isHidden = (d) => d.hidden != null && d.hidden >= 0.5;

function overlayCanvas(detection, colour) {
  const { width, height, heatmap } = detection;
  const c = new OffscreenCanvas(width, height);
  const ctx = c.getContext('2d');
  const img = ctx.createImageData(width, height);
  const [r, g, b] = [1, 3, 5].map((i) => parseInt(colour.slice(i, i + 2), 16));
  for (let i = 0; i < width * height; i++) {
    img.data[4 * i] = r; img.data[4 * i + 1] = g; img.data[4 * i + 2] = b;
    img.data[4 * i + 3] = Math.round(Math.min(1, heatmap[i]) * OVERLAY_ALPHA * 255);
  }
  ctx.putImageData(img, 0, 0);
  return c;
}

// Width of a card's drawing, whatever the image's size: markers stay crisp on small images, and
// a 12-megapixel photo is drawn from a copy of this size instead of at full resolution.
const CARD_WIDTH = 640;

/** The image at the card's size, made once per image (the full-size pixels stay in `data`). */
function cardPicture(img) {
  if (!img.picture) {
    const full = new OffscreenCanvas(img.data.width, img.data.height);
    full.getContext('2d').putImageData(img.data, 0, 0);
    const w = CARD_WIDTH, h = Math.max(1, Math.round((img.data.height * CARD_WIDTH) / img.data.width));
    img.picture = new OffscreenCanvas(w, h);
    const ctx = img.picture.getContext('2d');
    ctx.imageSmoothingQuality = 'high';
    ctx.drawImage(full, 0, 0, w, h);
  }
  return img.picture;
}

function drawCard(card, index) {
  const img = state.images[index];
  const canvas = card.querySelector('canvas');
  const picture = cardPicture(img);
  const scale = picture.width / img.data.width;
  canvas.width = picture.width;
  canvas.height = picture.height;
  const ctx = canvas.getContext('2d');
  ctx.imageSmoothingEnabled = true;
  ctx.drawImage(picture, 0, 0);
  const px = (v) => (v + 0.5) * scale;
  const lines = [];
  state.keypoints.forEach((k, ki) => {
    const d = k.detections[index];
    if (d && d.found === false) {
      // Below the weights' presence threshold: no point is drawn for the user to trust.
      lines.push(`<span style="color:${k.colour}">●</span> <span data-testid="not-found">not found</span> (presence ${d.presence.toFixed(2)}, score ${d.score.toFixed(2)})`);
    } else if (d) {
      ctx.drawImage(overlayCanvas(d, k.colour), 0, 0, canvas.width, canvas.height);
      if (isHidden(d)) ring(ctx, px(d.x), px(d.y), 6, DETECTION);
      else cross(ctx, px(d.x), px(d.y), 7, DETECTION);
      // Weights whose hidden probability was not measured to tell give presence alone.
      const hidden = d.hidden == null ? ''
        : `, ${isHidden(d) ? '<span data-testid="hidden">hidden</span>' : 'hidden'} ${d.hidden.toFixed(2)}`;
      const seen = d.presence == null ? '' : ` presence ${d.presence.toFixed(2)}${hidden}`;
      lines.push(`<span style="color:${k.colour}">●</span> (${d.x.toFixed(1)}, ${d.y.toFixed(1)}) score ${d.score.toFixed(2)}${seen}`);
    }
    const r = k.triangulation?.reprojected?.[img.camera];
    if (r) {
      ctx.strokeStyle = k.colour;
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.arc(px(r[0]), px(r[1]), 9, 0, 2 * Math.PI);
      ctx.stroke();
    }
    for (const a of k.annotations.filter((a) => a.image === index)) {
      ctx.fillStyle = ANNOTATION;
      ctx.strokeStyle = '#fff';
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.arc(px(a.x), px(a.y), ki === state.active ? 5 : 4, 0, 2 * Math.PI);
      ctx.fill();
      ctx.stroke();
    }
  });
  const cam = state.cameras?.cameras[img.camera];
  const used = state.keypoints.some((k) => k.triangulation?.camerasUsed.includes(img.camera));
  card.querySelector('.caption').innerHTML =
    `<span>${escapeHtml(img.name)} · ${img.data.width}×${img.data.height}</span>` +
    (cam ? `<span class="cam">${escapeHtml(cam.name)}${used ? ' · used' : ''}</span>` : '<span>no camera</span>');
  card.querySelector('.detections').innerHTML = lines.join('<br>');
}

function escapeHtml(s) {
  return s.replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' })[c]);
}

function render() {
  const grid = $('images');
  while (grid.children.length > state.images.length) grid.lastChild.remove();
  state.images.forEach((img, i) => {
    let card = grid.children[i];
    if (!card) {
      card = document.createElement('div');
      card.className = 'card';
      card.dataset.testid = 'image-card';
      card.innerHTML = '<canvas></canvas><div class="caption"></div><div class="detections hint"></div>';
      const canvas = card.querySelector('canvas');
      canvas.addEventListener('click', (e) => {
        const rect = canvas.getBoundingClientRect();
        const index = [...grid.children].indexOf(card);
        const data = state.images[index].data;
        const x = ((e.clientX - rect.left) / rect.width) * data.width - 0.5;
        const y = ((e.clientY - rect.top) / rect.height) * data.height - 0.5;
        annotate(index, x, y);
      });
      grid.append(card);
    }
    drawCard(card, i);
  });
  const list = $('keypoints');
  list.innerHTML = '';
  state.keypoints.forEach((k, i) => {
    const row = document.createElement('div');
    row.className = `kp${i === state.active ? ' active' : ''}`;
    row.innerHTML = `<span class="swatch" style="background:${k.colour}"></span>keypoint ${i + 1} · ${k.annotations.length} annotation${k.annotations.length === 1 ? '' : 's'}`;
    row.onclick = () => { state.active = i; render(); };
    list.append(row);
  });
  const t = state.timings;
  $('timings').textContent = t.embedMs == null ? '' :
    `embedding ${t.embedMs.toFixed(0)} ms · detection ${t.detectMs.map((m) => m.toFixed(0)).join(', ')} ms per view`;
  const units = state.estimated?.units === 'arbitrary' ? 'units (arbitrary scale)' : 'm';
  $('points3d').innerHTML = state.keypoints.map((k, i) => k.triangulation
    ? `<div><span style="color:${k.colour}">●</span> keypoint ${i + 1}: (${k.triangulation.point.map((v) => v.toFixed(3)).join(', ')}) ${units} from cameras ${k.triangulation.camerasUsed.map((c) => escapeHtml(state.cameras.cameras[c].name)).join(', ')}</div>`
    : '').join('');
  renderCameraTools();
  view3d.update(state);
}

/** Estimate, scale and export: shown where they apply. */
function renderCameraTools() {
  $('estimate-row').hidden = state.images.length < 2 || !!(state.cameras && !state.estimated);
  $('export-cameras').hidden = $('export-colmap').hidden = !state.cameras;
  const triangulated = state.keypoints.map((k, i) => [k, i]).filter(([k]) => k.triangulation);
  $('scale-row').hidden = !state.estimated || triangulated.length < 2;
  // The user's choice where it still has a 3D point, else the first two keypoints that do.
  ['scale-a', 'scale-b'].forEach((id, n) => {
    const select = $(id);
    select.innerHTML = triangulated.map(([, i]) => `<option value="${i}">keypoint ${i + 1}</option>`).join('');
    const chosen = state.scalePick?.[n];
    const want = triangulated.some(([, i]) => i === chosen) ? chosen : triangulated[n]?.[1];
    if (want !== undefined) select.value = String(want);
    select.onchange = () => { state.scalePick = [+$('scale-a').value, +$('scale-b').value]; };
  });
}

// ---- webcam ---------------------------------------------------------------------------------

async function toggleWebcam() {
  if (live.stream) return stopWebcam();
  await guarded('webcam', async () => {
    if (!navigator.mediaDevices?.getUserMedia) throw new Error('this browser gives no camera access (getUserMedia)');
    live.stream = await navigator.mediaDevices.getUserMedia({ video: { width: 640, height: 480 }, audio: false });
    const video = $('video');
    video.srcObject = live.stream;
    await video.play();
    Object.assign(live, { t0: performance.now(), rows: [], frames: 0, dropped: 0, answered: [], latencies: [], points: [] });
    $('live').hidden = false;
    $('webcam').textContent = 'Stop webcam';
    $('webcam-pause').hidden = $('export-track-json').hidden = $('export-track-csv').hidden = false;
    await restartTracking();
    nextVideoFrame(video);
  });
}

function stopWebcam() {
  for (const track of live.stream?.getTracks() ?? []) track.stop();
  live.stream = null;
  live.tracking = false;
  live.paused = null;
  $('video').srcObject = null;
  $('live').hidden = true;
  $('webcam').textContent = 'Start webcam';
  $('webcam-pause').hidden = true;
  $('webcam-pause').textContent = 'Pause';
}

/** Tracks every keypoint with an embedding: the photos' and the video's. */
async function restartTracking() {
  const photos = state.keypoints.filter((k) => k.embedding);
  const all = [...photos, ...live.keypoints];
  live.tracked = all.map((k) => k.colour);
  live.points = [];
  live.overlays = [];
  live.tracking = false;
  if (!all.length || !state.ready) return renderLive();
  // Where each was clicked: a photo's first annotation, or the live frame (a photo of the
  // video's size, e.g. a saved frame, starts the track at the click itself).
  const clicks = all.map((k) => {
    if (k.click) return k.click;
    const a = k.annotations?.[0];
    return a ? { imageId: state.images[a.image].id, x: a.x, y: a.y } : null;
  });
  await call('startTracking', { embeddings: all.map((k) => k.embedding), clicks });
  live.tracking = true;
  renderLive();
}

/** Calls `f` on each new video frame (requestVideoFrameCallback where there is one). */
function nextVideoFrame(video) {
  if (!live.stream) return;
  const go = (now, meta) => { onVideoFrame(video, meta); nextVideoFrame(video); };
  if (video.requestVideoFrameCallback) video.requestVideoFrameCallback(go);
  else requestAnimationFrame(go);
}

function grab(video) {
  const { videoWidth: w, videoHeight: h } = video;
  const ctx = new OffscreenCanvas(w, h).getContext('2d', { willReadFrequently: true });
  ctx.drawImage(video, 0, 0);
  return ctx.getImageData(0, 0, w, h);
}

function onVideoFrame(video, meta) {
  if (!video.videoWidth) return;
  if (!live.paused && live.tracking) {
    if (live.busy) live.dropped++;
    else trackFrame(grab(video), meta);
  }
  renderLive();
}

async function trackFrame(frame, meta) {
  live.busy = true;
  const sent = performance.now();
  // The frame's own time where the browser gives it (the capture's media time), else when it
  // was taken here.
  const t = meta?.mediaTime !== undefined ? meta.mediaTime * 1e3 : sent - live.t0;
  try {
    const { points } = await call('trackFrame', { frame, t }, [frame.data.buffer]);
    const now = performance.now();
    live.latencies.push(now - sent);
    live.answered.push(now);
    live.frames++;
    live.points = points;
    // The heatmap comes with the frames the network looked at (one in eight while optical flow
    // follows every point); the last one stays drawn in between.
    points.forEach((p, i) => { if (p.heatmap) live.overlays[i] = overlayCanvas(p, live.tracked[i] ?? COLOURS[0]); });
    points.forEach((p, keypoint) => live.rows.push({
      t: p.t, keypoint, x: p.x, y: p.y, score: p.score, found: p.found, presence: p.presence ?? null, hidden: p.hidden ?? null,
      rawX: p.rawX, rawY: p.rawY, wholeFrame: p.wholeFrame, followed: p.followed,
    }));
  } catch (e) {
    live.tracking = false;
    showError(`tracking: ${e.message}`);
  } finally {
    live.busy = false;
  }
}

function togglePause() {
  const video = $('video');
  live.paused = live.paused ? null : grab(video);
  $('webcam-pause').textContent = live.paused ? 'Resume' : 'Pause';
  renderLive();
}

/** A click on the video: a new keypoint, annotated on this frame (the frozen one if paused). */
async function annotateLive(e) {
  const video = $('video');
  if (!video.videoWidth || !state.ready) return;
  const canvas = $('live-view');
  const rect = canvas.getBoundingClientRect();
  const frame = live.paused ?? grab(video);
  const x = ((e.clientX - rect.left) / rect.width) * frame.width - 0.5;
  const y = ((e.clientY - rect.top) / rect.height) * frame.height - 0.5;
  await guarded('annotation', async () => {
    const copy = new ImageData(new Uint8ClampedArray(frame.data), frame.width, frame.height);
    const imageId = nextImageId++;
    await call('addImage', { imageId, image: copy }, [copy.data.buffer]);
    const { embedding } = await call('embed', { annotations: [{ imageId, x, y }] });
    await call('keepImages', { ids: [...state.images.map((img) => img.id)] });
    const colour = COLOURS[(state.keypoints.length + live.keypoints.length) % COLOURS.length];
    live.keypoints.push({ colour, embedding, click: { image: frame, x, y } });
    await restartTracking();
  });
}

function median(values) {
  if (!values.length) return null;
  const s = [...values].sort((a, b) => a - b);
  return s[Math.floor(s.length / 2)];
}

function renderLive() {
  const video = $('video');
  const canvas = $('live-view');
  if (!live.stream || !video.videoWidth) return;
  canvas.width = video.videoWidth;
  canvas.height = video.videoHeight;
  const ctx = canvas.getContext('2d');
  if (live.paused) ctx.putImageData(live.paused, 0, 0);
  else ctx.drawImage(video, 0, 0);
  const lost = [];
  live.points.forEach((p, i) => {
    const colour = live.tracked[i] ?? COLOURS[0];
    if (!p.found) return lost.push(i + 1);
    if (live.overlays[i]) ctx.drawImage(live.overlays[i], 0, 0, canvas.width, canvas.height);
    if (isHidden(p)) ring(ctx, p.x + 0.5, p.y + 0.5, 7, colour);
    else cross(ctx, p.x + 0.5, p.y + 0.5, 8, colour);
  });
  const now = performance.now();
  const fps = live.answered.filter((t) => now - t < 1000).length;
  const latency = median(live.latencies.slice(-30));
  $('live-stats').textContent = !live.tracking
    ? (live.tracked.length ? 'starting…' : 'click a point on the video, or annotate photos first')
    : `${fps} fps · latency ${latency === null ? '–' : latency.toFixed(0)} ms · ${live.frames} frames tracked, ${live.dropped} dropped` +
      (lost.length ? ` · not found: keypoint ${lost.join(', ')}` : '');
}

function exportTrack(format) {
  const name = `tack-track.${format}`;
  if (format === 'json') {
    download(name, JSON.stringify({ keypoints: live.tracked, rows: live.rows }, null, 2), 'application/json');
  } else {
    const lines = ['time_s,keypoint,x,y,score,found,presence,hidden'];
    for (const r of live.rows) {
      lines.push([r.t, r.keypoint + 1, r.x.toFixed(2), r.y.toFixed(2), r.score.toFixed(4), r.found, r.presence ?? '', r.hidden ?? ''].join(','));
    }
    download(name, `${lines.join('\n')}\n`, 'text/csv');
  }
}

// ---- export ---------------------------------------------------------------------------------

function exportJson() {
  const out = {
    // Cameras estimated from photos stay in arbitrary units until a length sets the scale.
    units: state.estimated?.units ?? 'metres',
    images: state.images.map((img) => ({ name: img.name, width: img.data.width, height: img.data.height, camera: state.cameras?.cameras[img.camera]?.name ?? null })),
    keypoints: state.keypoints.map((k, i) => ({
      name: `keypoint ${i + 1}`,
      annotations: k.annotations.map((a) => ({ image: state.images[a.image].name, x: a.x, y: a.y })),
      detections: k.detections.map((d, j) => ({
        image: state.images[j].name, x: d.x, y: d.y, score: d.score, presence: d.presence, hidden: d.hidden, found: d.found,
      })),
      point3d: k.triangulation?.point ?? null,
      camerasUsed: k.triangulation?.camerasUsed.map((c) => state.cameras.cameras[c].name) ?? [],
    })),
  };
  const url = URL.createObjectURL(new Blob([JSON.stringify(out, null, 2)], { type: 'application/json' }));
  const a = document.createElement('a');
  a.href = url;
  a.download = 'tack-keypoints.json';
  a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
  return out;
}
window.tackExport = exportJson;

// ---- wiring ---------------------------------------------------------------------------------

$('files').addEventListener('change', (e) => { addImages([...e.target.files]); e.target.value = ''; });
$('calibration').addEventListener('change', (e) => { loadCalibration([...e.target.files]); e.target.value = ''; });
const drop = $('drop');
drop.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
drop.addEventListener('dragleave', () => drop.classList.remove('over'));
drop.addEventListener('drop', (e) => {
  e.preventDefault();
  drop.classList.remove('over');
  addImages([...e.dataTransfer.files]);
});
$('new-keypoint').onclick = newKeypoint;
$('webcam').onclick = toggleWebcam;
$('webcam-pause').onclick = togglePause;
$('live-view').addEventListener('click', annotateLive);
$('export-track-json').onclick = () => exportTrack('json');
$('export-track-csv').onclick = () => exportTrack('csv');
$('reset').onclick = resetAll;
$('export').onclick = exportJson;
$('estimate').onclick = estimateCameras;
$('apply-scale').onclick = applyScale;
$('export-cameras').onclick = () => exportCameras('tack');
$('export-colmap').onclick = () => exportCameras('colmap');
$('backend').onchange = () => {
  const url = new URL(location.href);
  url.searchParams.set('backend', $('backend').value);
  history.replaceState(null, '', url);
  loadModel();
};

async function listSamples() {
  await guarded('sample scenes', async () => {
    const response = await fetch('samples/index.json');
    if (!response.ok) throw new Error(`samples/index.json: HTTP ${response.status}`);
    const { scenes } = await response.json();
    for (const scene of scenes) {
      const b = document.createElement('button');
      b.textContent = scene.name;
      b.title = scene.shoe;
      b.dataset.testid = `sample-${scene.name}`;
      b.onclick = () => loadSample(scene);
      $('samples').append(b);
    }
  });
}

/**
 * scripts/demo serves the page as soon as the CPU build is there and builds the WebGPU one
 * afterwards: until it exists, the WebGPU choice says so, and the page looks again every 15 s.
 */
async function watchWebGpuBuild(wasMissing = false) {
  const option = $('backend').querySelector('option[value="webgpu"]');
  const hint = $('webgpu-build');
  if (await built('webgpu')) {
    option.textContent = 'WebGPU';
    hint.hidden = !wasMissing;
    hint.textContent = 'The WebGPU build is ready: choose WebGPU to use it.';
    return;
  }
  option.textContent = 'WebGPU (not built yet)';
  hint.hidden = false;
  hint.textContent = 'The WebGPU build (pkg-webgpu/) is not there yet: CPU only until it is (scripts/demo builds it after the page is up).';
  setTimeout(() => watchWebGpuBuild(true), 15_000);
}

listSamples();
watchWebGpuBuild();
loadModel();
render();
