// Runs the model off the main thread so the page stays responsive. Messages are
// {id, type, ...args}; replies are {id, ok: true, result} or {id, ok: false, error}, plus
// {type: 'progress', loaded, total} while the weights download.
import { Tack, matchCameras, parseCameras, triangulate } from '../js/index.js';

let model = null;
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
    return { backend: model.backend, gpu: model.gpu, info: model.info() };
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
  async detect({ embedding, imageId }) {
    const t0 = performance.now();
    const detection = await needModel().detect(embedding, image(imageId));
    return { detection, ms: performance.now() - t0 };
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
