// tack in the browser: load the weights once, embed annotated points, detect them in any image,
// triangulate detections from calibrated cameras. Everything runs client-side in WebAssembly.
//
// Every function returns a promise; every failure rejects it with an Error whose message says
// what was wrong (bad image, point outside the image, malformed calibration, …).

import init, { Model, parseCameras as wasmParseCameras, triangulate as wasmTriangulate } from '../pkg/tack.js';

let started = null;

/** Starts the WebAssembly module once (optionally from another URL of `tack_bg.wasm`). */
export function start(wasmUrl) {
  started ??= init({ module_or_path: wasmUrl ?? new URL('../pkg/tack_bg.wasm', import.meta.url) });
  return started;
}

/** The weights shipped with the package. */
export const DEFAULT_WEIGHTS_URL = new URL('../weights/tack.tack', import.meta.url);

/** Fetches `url` as bytes, reporting `onProgress({loaded, total})` (total 0 when unknown). */
async function fetchBytes(url, onProgress) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`cannot fetch the weights from ${url}: HTTP ${response.status}`);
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
   * `backend`: "auto" (WebGPU where this build and the browser have it, else CPU), "webgpu" or
   * "cpu". `onProgress({loaded, total})` follows the download.
   */
  static async load({ weights = DEFAULT_WEIGHTS_URL, backend = 'auto', onProgress, wasmUrl } = {}) {
    await start(wasmUrl);
    const bytes = weights instanceof Uint8Array ? weights
      : weights instanceof ArrayBuffer ? new Uint8Array(weights)
      : await fetchBytes(weights, onProgress);
    return new Tack(await Model.load(bytes, backend));
  }

  constructor(model) { this.model = model; }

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
   * imageHeight}`; `x, y` in the image's pixels, `heatmap` (peak 1, width × height) covering it.
   */
  detect(embedding, image) { return this.model.detect(embedding, image); }

  /** Frees the model's memory. */
  free() { this.model.free(); }
}

/**
 * Parses a calibration: format "auto", "tack", "transforms" or "colmap" (then `text` is
 * cameras.txt and `imagesText` images.txt). Resolves to `{cameras, warnings}`.
 */
export async function parseCameras(text, format = 'auto', imagesText) {
  await start();
  return wasmParseCameras(text, format, imagesText);
}

/**
 * Triangulates one keypoint: `detections[i]` from `detect` on camera i's image (or null),
 * `cameras` from `parseCameras`. Resolves to `{point, camerasUsed, score, reprojected,
 * reprojectionPx}`.
 */
export async function triangulate(detections, cameras) {
  await start();
  return wasmTriangulate(detections, cameras);
}
