// Runs the model off the main thread so the page stays responsive. Messages are
// {id, type, ...args}; replies are {id, ok: true, result} or {id, ok: false, error}, plus
// {type: 'progress', loaded, total} while the weights download.
import {
  CameraEstimator, Tack, camerasToColmap, camerasToTackJson, matchCameras, parseCameras,
  scaleCameras, triangulate,
} from '../js/index.js';

let model = null;
// XFeat, loaded on the first "Estimate cameras".
let estimator = null;
// The longest side a photo is reduced to before its keypoints are found (the estimator's own
// working size, sfm::photos::FeatureConfig): a 12-megapixel photo then crosses into wasm as
// 3 MB instead of 48.
const FEATURE_SIDE = 1024;

/** `data` (ImageData) reduced to FEATURE_SIDE on its longest side, or itself when smaller. */
async function reduced(data) {
  const s = FEATURE_SIDE / Math.max(data.width, data.height);
  if (s >= 1) return data;
  const [w, h] = [Math.max(1, Math.round(data.width * s)), Math.max(1, Math.round(data.height * s))];
  const bitmap = await createImageBitmap(data, { resizeWidth: w, resizeHeight: h, resizeQuality: 'high' });
  const ctx = new OffscreenCanvas(w, h).getContext('2d');
  ctx.drawImage(bitmap, 0, 0);
  bitmap.close();
  return ctx.getImageData(0, 0, w, h);
}
// Whether images are cropped around the shoe (the footwear detector fetched, app.js
// cropWholePhotos): a model loaded again on another backend gets the detector again, from the
// cache.
let footwear = false;
// The page's images by id, each sent once (app.js shareImages).
const images = new Map();

function image(id) {
  const found = images.get(id);
  if (!found) throw new Error(`image ${id} was not given to the worker`);
  return found;
}

const handlers = {
  async load({ backend, weights }) {
    model?.free();
    model = null;
    model = await Tack.load({
      backend,
      weights: weights ?? undefined,
      onProgress: ({ loaded, total }) => postMessage({ type: 'progress', loaded, total }),
    });
    if (footwear) await model.useFootwear();
    return { backend: model.backend, gpu: model.gpu, info: model.info(), source: model.source };
  },
  async useFootwear() {
    const source = await needModel().useFootwear({
      onProgress: ({ loaded, total }) => postMessage({ type: 'footwear', loaded, total }),
    });
    footwear = true;
    return { source };
  },
  addImage({ imageId, image }) {
    images.set(imageId, image);
    return null;
  },
  keepImages({ ids }) {
    const keep = new Set(ids);
    for (const id of [...images.keys()]) if (!keep.has(id)) images.delete(id);
    return null;
  },
  async embed({ annotations }) {
    const t0 = performance.now();
    const embedding = await needModel().embed(
      annotations.map(({ imageId, x, y }) => ({ image: image(imageId), x, y })));
    return { embedding, ms: performance.now() - t0 };
  },
  async detect({ embedding, imageId, click }) {
    const t0 = performance.now();
    const detection = await needModel().detect(embedding, image(imageId), click ?? undefined);
    return { detection, ms: performance.now() - t0 };
  },
  // clicks: per keypoint null, {imageId, x, y} (an image given before) or {image, x, y}.
  startTracking({ embeddings, clicks }) {
    needModel().startTracking(embeddings, clicks?.map((c) => c && { image: c.image ?? image(c.imageId), x: c.x, y: c.y }));
    return null;
  },
  async trackFrame({ frame, t }) {
    const t0 = performance.now();
    const points = await needModel().trackFrame(frame, t);
    return { points, ms: performance.now() - t0 };
  },
  async estimateCameras({ photos }) {
    const t0 = performance.now();
    estimator ??= await CameraEstimator.load({
      onProgress: ({ loaded, total }) => postMessage({ type: 'estimate', stage: 'weights', done: loaded, total }),
    });
    estimator.clear();
    for (const [i, { imageId, name, file }] of photos.entries()) {
      postMessage({ type: 'estimate', stage: 'keypoints', done: i, total: photos.length });
      const full = image(imageId);
      await estimator.addPhoto(name, await reduced(full), { file: file ?? undefined, width: full.width, height: full.height });
    }
    postMessage({ type: 'estimate', stage: 'cameras', done: photos.length, total: photos.length });
    const estimate = await estimator.estimate();
    estimator.clear();
    return { ...estimate, ms: performance.now() - t0 };
  },
  async scaleCameras({ cameras, a, b, length }) {
    return scaleCameras(cameras, a, b, length);
  },
  async camerasToTackJson({ cameras }) {
    return camerasToTackJson(cameras);
  },
  async camerasToColmap({ cameras }) {
    return camerasToColmap(cameras);
  },
  async triangulate({ detections, cameras }) {
    return triangulate(detections, cameras);
  },
  async parseCameras({ text, format, imagesText }) {
    return parseCameras(text, format, imagesText);
  },
  async matchCameras({ images, cameras }) {
    return matchCameras(images, cameras);
  },
};

function needModel() {
  if (!model) throw new Error('the model is not loaded yet');
  return model;
}

onmessage = async ({ data }) => {
  const { id, type, ...args } = data;
  try {
    const handler = handlers[type];
    if (!handler) throw new Error(`unknown request ${type}`);
    postMessage({ id, ok: true, result: await handler(args) });
  } catch (e) {
    postMessage({ id, ok: false, error: e instanceof Error ? e.message : String(e) });
  }
};
