// tack in the browser: load the weights once, embed annotated points, detect them in any image,
// triangulate detections from calibrated cameras. Everything runs client-side in WebAssembly.
//
// Every function returns a promise; every failure rejects it with an Error whose message says
// what was wrong (bad image, point outside the image, malformed calibration, …).

// Two builds of the same crate: pkg/ runs on the CPU (flex, wasm SIMD; small), pkg-webgpu/ adds
// Burn's WebGPU backend (several times larger), so it is only fetched when WebGPU is wanted.
const builds = {
  cpu: {
    glue: () => import('../pkg/tack.js'),
    wasm: () => new URL('../pkg/tack_bg.wasm', import.meta.url),
  },
  webgpu: {
    glue: () => import('../pkg-webgpu/tack.js'),
    wasm: () => new URL('../pkg-webgpu/tack_bg.wasm', import.meta.url),
  },
};
const started = {};
// Where each started build's wasm came from: "cache", "network" or "disk" (Node).
const startedFrom = {};

/** The package's version (package.json's; a test checks they agree): the cache's key. */
export const VERSION = '0.1.0';
const CACHE = `tack-${VERSION}`;

/**
 * `url` from the browser's Cache API when an earlier visit stored it under this version, else
 * fetched (and stored when it came back whole): `{response, source}`, source "cache" or
 * "network". Where there is no Cache API (Node, an insecure origin) or it fails, a plain
 * fetch. A new version starts a new cache and drops the old ones, so a second visit downloads
 * nothing and an upgrade downloads everything once.
 */
async function cachedFetch(url) {
  const key = String(url);
  const store = globalThis.caches && /^https?:/.test(key)
    ? await globalThis.caches.open(CACHE).catch(() => null)
    : null;
  const hit = await store?.match(key).catch(() => undefined);
  if (hit) return { response: hit, source: 'cache' };
  const response = await fetch(url);
  if (store && response.ok) {
    await store.put(key, response.clone()).catch(() => {});
    for (const name of await globalThis.caches.keys().catch(() => [])) {
      if (name.startsWith('tack-') && name !== CACHE) await globalThis.caches.delete(name).catch(() => {});
    }
  }
  return { response, source: 'network' };
}

/**
 * Whether `url` names a local file: Node's fetch has no `file:` URLs, so there the package reads
 * its own wasm and weights from disk (a browser never fetches `file:` URLs from a page either).
 */
function isFile(url) {
  return (url instanceof URL || typeof url === 'string') && String(url).startsWith('file:');
}

/** The bytes of a `file:` URL, read with Node's file system. */
async function readFile(url) {
  const { readFile } = await import('node:fs/promises');
  return new Uint8Array(await readFile(new URL(url)));
}

/**
 * Starts one build of the WebAssembly module once: "cpu" (default) or "webgpu", optionally from
 * another URL of its `tack_bg.wasm`. Resolves to the module's exports.
 */
export function start(build = 'cpu', wasmUrl) {
  const b = builds[build];
  if (!b) return Promise.reject(new Error(`build must be "cpu" or "webgpu", not ${JSON.stringify(build)}`));
  started[build] ??= (async () => {
    if (build === 'webgpu') patchWebGpu();
    const module = await b.glue();
    const wasm = wasmUrl ?? b.wasm();
    let source = 'disk';
    let moduleOrPath = wasm;
    if (isFile(wasm)) {
      moduleOrPath = await readFile(wasm);
    } else if (wasm instanceof URL || typeof wasm === 'string') {
      const fetched = await cachedFetch(wasm);
      if (!fetched.response.ok) throw new Error(`cannot fetch ${wasm}: HTTP ${fetched.response.status}`);
      ({ response: moduleOrPath, source } = fetched);
    } else {
      source = 'given';
    }
    await module.default({ module_or_path: moduleOrPath });
    startedFrom[build] = source;
    return module;
  })().catch((e) => {
    delete started[build]; // a failed start (say, a missing pkg-webgpu/) may be retried
    throw e;
  });
  return started[build];
}

/**
 * Whether a build's module is there to be fetched (scripts/demo serves the page before the
 * WebGPU build exists and builds it afterwards). Resolves to false where it cannot be fetched.
 */
export async function built(build = 'cpu') {
  const b = builds[build];
  if (!b) throw new Error(`build must be "cpu" or "webgpu", not ${JSON.stringify(build)}`);
  try {
    if (isFile(b.wasm())) {
      const { access } = await import('node:fs/promises');
      await access(b.wasm());
      return true;
    }
    return (await fetch(b.wasm(), { method: 'HEAD', cache: 'no-store' })).ok;
  } catch {
    return false;
  }
}

/** Whichever build already runs (the calibration and triangulation code is in both). */
function anyStarted() {
  return started.webgpu ?? start('cpu');
}

/**
 * Two fixes that make Burn 0.22's WebGPU kernels (cubecl 0.11, wgpu 30) valid in Chromium, applied
 * once, before the WebGPU build starts:
 * - its matmul shaders start with `enable subgroups;`, but wgpu's browser backend never asks for
 *   the "subgroups" feature, so they fail validation and the device is lost: the device request
 *   gets the feature where the adapter has it;
 * - one of them calls subgroupShuffle where WGSL's uniformity analysis cannot prove subgroup-
 *   uniform control flow (native Vulkan accepts it): such shaders get
 *   `diagnostic(off, subgroup_uniformity);`.
 * The page tests check the WebGPU detections against the CPU build's.
 */
function patchWebGpu() {
  const adapter = globalThis.GPUAdapter?.prototype;
  const device = globalThis.GPUDevice?.prototype;
  if (!adapter || !device || adapter.requestDevice.tack) return;
  const requestDevice = adapter.requestDevice;
  adapter.requestDevice = function (descriptor = {}) {
    const features = new Set(descriptor.requiredFeatures ?? []);
    if (this.features.has('subgroups')) features.add('subgroups');
    return requestDevice.call(this, { ...descriptor, requiredFeatures: [...features] });
  };
  adapter.requestDevice.tack = true;
  const createShaderModule = device.createShaderModule;
  device.createShaderModule = function (descriptor) {
    const code = descriptor.code;
    return createShaderModule.call(this, /\benable subgroups;/.test(code)
      ? { ...descriptor, code: `diagnostic(off, subgroup_uniformity);\n${code}` }
      : descriptor);
  };
}

/**
 * The browser's WebGPU adapter as `{description, fallback, usable}`, or null where there is none.
 * `usable`: it has the "subgroups" feature the WebGPU build's kernels need (see patchWebGpu).
 * `fallback` marks a software adapter (headless Chromium's SwiftShader), slower than the CPU build.
 */
async function gpuAdapter() {
  try {
    const adapter = await globalThis.navigator?.gpu?.requestAdapter();
    if (!adapter) return null;
    const info = adapter.info ?? {};
    const description = [info.vendor, info.architecture, info.description].filter(Boolean).join(' ');
    return {
      description,
      fallback: !!(info.isFallbackAdapter ?? adapter.isFallbackAdapter),
      usable: adapter.features.has('subgroups'),
    };
  } catch {
    return null;
  }
}

/**
 * The build, the backend to ask it for and the adapter, for a requested backend; `wasmUrl` (if
 * given) is the chosen build's wasm, so "auto" then means the CPU build.
 */
async function choose(backend, wasmUrl) {
  if (backend === 'webgpu') {
    const gpu = await gpuAdapter();
    if (!gpu) throw new Error('WebGPU is not available in this browser');
    if (!gpu.usable) {
      throw new Error('this WebGPU adapter lacks the "subgroups" feature that the WebGPU build needs; use the CPU backend');
    }
    try {
      return { module: await start('webgpu', wasmUrl), backend, gpu };
    } catch (e) {
      if (!wasmUrl && !(await built('webgpu'))) {
        throw new Error('the WebGPU build of tack (pkg-webgpu/) is not there (yet): scripts/build-wasm webgpu builds it; scripts/demo does so after the page is up');
      }
      throw new Error(`cannot start the WebGPU build of tack (pkg-webgpu/): ${e.message ?? e}`);
    }
  }
  if (backend === 'auto' && !wasmUrl) {
    const gpu = await gpuAdapter();
    if (gpu && gpu.usable && !gpu.fallback) {
      try {
        return { module: await start('webgpu'), backend, gpu };
      } catch {
        // No WebGPU build next to this one: the CPU build is the fallback "auto" promises.
      }
    }
  }
  return { module: await start('cpu', wasmUrl), backend: backend === 'auto' ? 'cpu' : backend, gpu: null };
}

// Models load one after another: the WebGPU runtime starts once, on the first.
let loading = Promise.resolve();

/** The weights shipped with the package. */
export const DEFAULT_WEIGHTS_URL = new URL('../weights/tack.tack', import.meta.url);

/**
 * The bytes of weights given as bytes or a URL (through the cache, [`cachedFetch`]), reporting
 * `onProgress({loaded, total})` (total 0 when unknown): `{bytes, source}`, source "cache",
 * "network", "disk" (Node) or "given".
 */
async function weightBytes(weights, onProgress) {
  if (weights instanceof Uint8Array) return { bytes: weights, source: 'given' };
  if (weights instanceof ArrayBuffer) return { bytes: new Uint8Array(weights), source: 'given' };
  if (isFile(weights)) {
    const bytes = await readFile(weights);
    onProgress?.({ loaded: bytes.length, total: bytes.length });
    return { bytes, source: 'disk' };
  }
  const { response, source } = await cachedFetch(weights);
  if (!response.ok) throw new Error(`cannot fetch the weights from ${weights}: HTTP ${response.status}`);
  return { bytes: await readBody(response, onProgress), source };
}

/** A response's body as bytes, reporting progress as it arrives. */
async function readBody(response, onProgress) {
  const total = Number(response.headers.get('content-length')) || 0;
  if (!response.body) {
    const bytes = new Uint8Array(await response.arrayBuffer());
    onProgress?.({ loaded: bytes.length, total: bytes.length });
    return bytes;
  }
  const reader = response.body.getReader();
  const chunks = [];
  let loaded = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    chunks.push(value);
    loaded += value.length;
    onProgress?.({ loaded, total });
  }
  const bytes = new Uint8Array(loaded);
  let at = 0;
  for (const c of chunks) { bytes.set(c, at); at += c.length; }
  onProgress?.({ loaded, total: loaded });
  return bytes;
}

/** A loaded model. */
export class Tack {
  /**
   * Loads the weights (a URL, or the bytes of a `.tack` file; default: the shipped weights).
   * `backend`: "cpu" (the CPU build), "webgpu" (the WebGPU build; rejects where the browser has
   * no WebGPU) or "auto" (WebGPU on a hardware adapter, else the CPU). `onProgress({loaded,
   * total})` follows the download. `wasmUrl`: the chosen build's `tack_bg.wasm`, as a URL or
   * its bytes (a Uint8Array, ArrayBuffer or Node Buffer), if not the one beside its glue (then
   * "auto" means the CPU build). In Node (18 or later) the defaults work as in a browser: the
   * package's own wasm and weights are read from disk.
   */
  static async load({ weights = DEFAULT_WEIGHTS_URL, backend = 'auto', onProgress, wasmUrl } = {}) {
    const { bytes, source } = await weightBytes(weights, onProgress);
    const load = loading.then(async () => {
      const { module, backend: asked, gpu } = await choose(backend, wasmUrl);
      const model = await module.Model.load(bytes, asked);
      const build = model.backend === 'webgpu' ? 'webgpu' : 'cpu';
      return new Tack(model, model.backend === 'webgpu' ? gpu : null, { wasm: startedFrom[build] ?? 'given', weights: source });
    });
    loading = load.catch(() => {});
    return load;
  }

  constructor(model, gpu = null, source = null) {
    this.model = model;
    /** On WebGPU, the adapter: `{description, fallback, usable}` (fallback: a software one); else null. */
    this.gpu = gpu;
    /**
     * Where the module and the weights came from: `{wasm, weights}`, each "cache" (the
     * browser's Cache API, stored by an earlier visit of this version), "network", "disk"
     * (Node) or "given" (bytes passed in).
     */
    this.source = source;
  }

  /** "webgpu" or "cpu": the backend that runs this model. */
  get backend() { return this.model.backend; }

  /** The network and its training. */
  info() { return this.model.info(); }

  /**
   * The task embedding (Float32Array of K values) of one or more annotations of one keypoint:
   * `[{image, x, y}]`, `image` an ImageData (or `{width, height, data}` RGBA) or the bytes of a
   * PNG/JPEG/WebP file, `x, y` its pixel.
   */
  embed(annotations) { return this.model.embed(annotations); }

  /**
   * Finds the embedded keypoint in `image`: `{x, y, score, heatmap, width, height, imageWidth,
   * imageHeight, presence?, hidden?, found?}`; `x, y` in the image's pixels, `heatmap` (peak 1, width ×
   * height) covering it; `found: false` is "not found" (show no point there). `click` (`{x, y}`,
   * optional): where this image was annotated, so that the crop (`useFootwear`) keeps it in view.
   */
  detect(embedding, image, click) { return this.model.detect(embedding, image, click); }

  /**
   * Starts following keypoints through video frames: `embeddings`, one Float32Array (from
   * `embed`) per keypoint. `clicks` (optional): for each keypoint null or where it was clicked,
   * `{image, x, y}`; where that image is a frame of the video (the same size), the track starts
   * from the click itself and optical flow follows it. Replaces earlier tracking.
   */
  startTracking(embeddings, clicks) { this.model.startTracking(embeddings, clicks ?? undefined); }

  /**
   * Finds the tracked keypoints in the next video frame (an ImageData or `{width, height,
   * data}` RGBA), seen at `timeMs`: one `{t, x, y, rawX, rawY, score, presence, hidden, found,
   * wholeFrame, heatmap, width, height}` per keypoint, `x, y` smoothed (One-Euro). One frame at
   * a time: a frame sent while another is tracked is refused, so drop it instead.
   */
  trackFrame(image, timeMs) { return this.model.trackFrame(image, timeMs); }

  /**
   * Crops each image around its shoe before detecting in it, from now on: around the footwear
   * detector's best box, else the network's segmentation of the shoe (for whole photos where the
   * shoe is small). Fetches the detector (`weights`, default the package's
   * `weights/footwear-ssd.safetensors`, 9.9 MB, stored by the Cache API for later visits) with
   * `onProgress({loaded, total})`. Resolves to where it came from: "cache", "network", "disk"
   * or "given".
   */
  async useFootwear({ weights = DEFAULT_FOOTWEAR_URL, onProgress } = {}) {
    const { bytes, source } = await weightBytes(weights, onProgress);
    this.model.useFootwear(bytes);
    return source;
  }

  /**
   * The shoes in `image` (as for `embed`) by the footwear detector, after `useFootwear`:
   * `[{box: [x0, y0, x1, y1], score}]`, edges in the image's pixels, best first; empty where
   * it sees no shoe.
   */
  findShoes(image) { return this.model.findShoes(image); }

  /** Frees the model's memory. */
  free() { this.model.free(); }
}

/** The footwear detector's weights, shipped with the package (`Tack.useFootwear`). */
export const DEFAULT_FOOTWEAR_URL = new URL('../weights/footwear-ssd.safetensors', import.meta.url);

/**
 * Parses a calibration: format "auto", "tack", "transforms" or "colmap" (then `text` is
 * cameras.txt and `imagesText` images.txt). Resolves to `{cameras, warnings}`.
 */
export async function parseCameras(text, format = 'auto', imagesText) {
  return (await anyStarted()).parseCameras(text, format, imagesText);
}

/**
 * Pairs images `[{name, width, height}]` with the cameras of a `parseCameras` result, by the rule
 * `tack detect` uses: an exact file name, then its stem, else in order when no name agrees and the
 * counts do. Resolves to `{cameras: [camera index or null per image], byOrder}`; rejects when a
 * camera fits two images or another image size.
 */
export async function matchCameras(images, cameras) {
  return (await anyStarted()).matchCameras(images, cameras);
}

/**
 * Triangulates one keypoint: `detections[i]` from `detect` on camera i's image (or null),
 * `cameras` from `parseCameras`. Resolves to `{point, camerasUsed, score, reprojected,
 * reprojectionPx}`.
 */
export async function triangulate(detections, cameras) {
  return (await anyStarted()).triangulate(detections, cameras);
}

/** XFeat's weights, shipped with the package: the local features `CameraEstimator` matches. */
export const DEFAULT_FEATURES_URL = new URL('../weights/xfeat.safetensors', import.meta.url);

/**
 * Cameras from a person's own photos, with no calibration file: XFeat keypoints on each photo,
 * matches between every pair, relative poses, registration and bundle adjustment (all in the
 * CPU build). Add the photos one by one (each is reduced to its keypoints at once), then
 * `estimate()`.
 */
export class CameraEstimator {
  /**
   * Loads XFeat (`weights`: a URL or the bytes of `xfeat.safetensors`; default: the package's).
   * `onProgress({loaded, total})` follows the download; `wasmUrl` as for `Tack.load`.
   */
  static async load({ weights = DEFAULT_FEATURES_URL, onProgress, wasmUrl } = {}) {
    const { bytes } = await weightBytes(weights, onProgress);
    const module = wasmUrl ? await start('cpu', wasmUrl) : await anyStarted();
    return new CameraEstimator(module.CameraEstimator.load(bytes));
  }

  constructor(estimator) { this.estimator = estimator; }

  /**
   * Adds a photo under `name` (names must differ; the cameras are named by them). `image`: an
   * ImageData (or `{width, height, data}` RGBA) or the bytes of a PNG/JPEG/WebP file.
   * `options.file`: the file's bytes where `image` is pixels (for its EXIF focal length);
   * `options.width, options.height`: the photo's own size where `image` is a reduced copy (the
   * cameras are then for the photo's pixels). Resolves to `{name, width, height, keypoints,
   * focalPx}`.
   */
  async addPhoto(name, image, options) {
    const file = options?.file instanceof ArrayBuffer ? new Uint8Array(options.file) : options?.file;
    return this.estimator.addPhoto(name, image, options ? { ...options, file } : undefined);
  }

  /** Photos added so far. */
  get count() { return this.estimator.count; }

  /** Forgets every photo. */
  clear() { this.estimator.clear(); }

  /**
   * The cameras of the photos added: `{calibration, placed, unplaced, units: "arbitrary",
   * rmsPx, points}` (`calibration` is what `matchCameras` and `triangulate` take).
   * `options.fovDeg`: the field of view assumed where a file gives no focal length (60).
   * Rejects, naming the photos, where they share too little or were taken from one place.
   */
  async estimate(options) { return this.estimator.estimate(options); }

  /** Frees the estimator's memory. */
  free() { this.estimator.free(); }
}

/**
 * `cameras` (known up to scale) in metres: scaled so that points `a` and `b` ([x, y, z], say the
 * toe and heel triangulated in them) lie `length` apart: "27 cm", "270 mm", "10.6 in", or a
 * shoe size ("EU 42", "UK 8", "US men 9", "US women 10": its last plus 1.5 cm of sole).
 * Resolves to `{calibration, metresPerUnit, lengthM}`.
 */
export async function scaleCameras(cameras, a, b, length) {
  return (await anyStarted()).scaleCameras(cameras, Float64Array.from(a), Float64Array.from(b), length);
}

/** `cameras` as tack's JSON text (what `parseCameras` and `tack detect --cameras` read). */
export async function camerasToTackJson(cameras) {
  return (await anyStarted()).camerasToTackJson(cameras);
}

/** `cameras` as a COLMAP text model: `{cameras, images}`, the texts of cameras.txt and images.txt. */
export async function camerasToColmap(cameras) {
  return (await anyStarted()).camerasToColmap(cameras);
}
