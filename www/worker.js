// Runs the model off the main thread so the page stays responsive. Messages are
// {id, type, ...args}; replies are {id, ok: true, result} or {id, ok: false, error}, plus
// {type: 'progress', loaded, total} while the weights download.
import { Tack, matchCameras, parseCameras, triangulate } from '../js/index.js';

let model = null;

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
  async embed({ annotations }) {
    const t0 = performance.now();
    const embedding = await needModel().embed(annotations);
    return { embedding, ms: performance.now() - t0 };
  },
  async detect({ embedding, image }) {
    const t0 = performance.now();
    const detection = await needModel().detect(embedding, image);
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
