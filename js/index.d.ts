/** An image: ImageData-like RGBA pixels, or the bytes of a PNG, JPEG or WebP file. */
export type ImageInput =
  | ImageData
  | { width: number; height: number; data: Uint8ClampedArray | Uint8Array }
  | Uint8Array
  | ArrayBuffer;

/** One annotated point: pixel (x, y) of `image` (centre of the top-left pixel at 0, 0). */
export interface Annotation { image: ImageInput; x: number; y: number; }

/** The keypoint found in one image. */
export interface Detection {
  /** Soft-argmax in the image's pixels. */
  x: number;
  y: number;
  /** Probability mass within 2σ of the point: near 1 for a sharp, single detection. */
  score: number;
  /** Probabilities scaled to peak 1, row-major, `width × height`, covering the whole image. */
  heatmap: Float32Array;
  width: number;
  height: number;
  imageWidth: number;
  imageHeight: number;
  /** Probability that the point is here at all: in the frame, on the shoe (weights with a presence head; else null). */
  presence?: number | null;
  /**
   * Probability that the point, if here, is hidden behind the shoe (drawn hollow). Null for
   * weights without a presence head, and for those whose hidden output was not measured to
   * tell (the shipped ones: they give `presence` and `found` only).
   */
  hidden?: number | null;
  /**
   * `false` is "not found": the presence is below the threshold chosen for the weights, so
   * show no point (`x, y` and `score` are the detector's guess all the same). Absent when the
   * weights cannot tell (null).
   */
  found?: boolean | null;
}

/** One tracked keypoint in one video frame. */
export interface TrackPoint {
  /** The frame's time, seconds. */
  t: number;
  /** Smoothed position (One-Euro filter), pixels of the frame. */
  x: number;
  y: number;
  /** The position before smoothing. */
  rawX: number;
  rawY: number;
  score: number;
  presence: number | null;
  hidden: number | null;
  /** `false`: not in sight (draw no point); the next frame is then searched whole. */
  found: boolean;
  /** Whether the point was followed by optical flow (from the last frame or the click), not the detector's. */
  followed: boolean;
  /** Whether the whole frame was searched (else a window around the last points). */
  wholeFrame: boolean;
  /**
   * Probabilities scaled to peak 1, `width × height`, covering the whole frame; only in the
   * frames the network looked at (while optical flow follows every point, one in eight; `score`,
   * `presence` and `hidden` are then its last look's).
   */
  heatmap?: Float32Array;
  width?: number;
  height?: number;
}

/** A calibrated pinhole camera (OpenCV axes; world_from_camera row-major 4×4). */
export interface CameraEntry {
  name: string;
  width: number;
  height: number;
  fx: number;
  fy: number;
  cx: number;
  cy: number;
  world_from_camera: number[][];
}

export interface Calibration { cameras: CameraEntry[]; warnings: string[]; }

export interface Triangulation {
  point: [number, number, number];
  /** Indices of the cameras whose rays made the point. */
  camerasUsed: number[];
  /** The paper's detection score S of the chosen subset. */
  score: number;
  /** Per camera: the point reprojected into its image, null where unknown or behind. */
  reprojected: ([number, number] | null)[];
  reprojectionPx: (number | null)[];
}

export interface ModelInfo {
  backend: 'webgpu' | 'cpu';
  inputWidth: number;
  inputHeight: number;
  /** Values in an embedding: TACK's K, then with a cost volume the annotation's query. */
  embeddingSize: number;
  /** TACK's K, the latent numbers that say which point. */
  latentSize: number;
  /** Channels of each level of the cost volume's query (0: none). */
  costVolume: number;
  baseChannels: number;
  stages: number;
  steps: number;
  tasks: number;
  note: string;
}

export type Backend = 'auto' | 'webgpu' | 'cpu';

export interface LoadOptions {
  /** URL or bytes of a `.tack` weights file; default: the package's weights. */
  weights?: string | URL | Uint8Array | ArrayBuffer;
  backend?: Backend;
  onProgress?: (progress: { loaded: number; total: number }) => void;
  /**
   * The chosen build's `tack_bg.wasm`, as a URL or its bytes, if not the one beside its glue in
   * `pkg/` or `pkg-webgpu/`. (In Node the defaults read the package's own files from disk.)
   */
  wasmUrl?: string | URL | BufferSource;
}

/** The two builds: `pkg/` (CPU, small) and `pkg-webgpu/` (adds WebGPU, larger, fetched only when used). */
export type Build = 'cpu' | 'webgpu';

export declare const DEFAULT_WEIGHTS_URL: URL;
/** The package's version: the key of the browser cache that holds the wasm and the weights. */
export declare const VERSION: string;
/** Where a download came from: an earlier visit's browser cache, the network, Node's disk, or bytes passed in. */
export type Source = 'cache' | 'network' | 'disk' | 'given';
/** Whether a build's module can be fetched from beside the package (false when it is not built). */
export declare function built(build?: Build): Promise<boolean>;
/** Starts a build once; resolves to its wasm-bindgen exports. */
export declare function start(build?: Build, wasmUrl?: string | URL | BufferSource): Promise<unknown>;

export declare class Tack {
  static load(options?: LoadOptions): Promise<Tack>;
  readonly backend: 'webgpu' | 'cpu';
  /** On WebGPU, the adapter (`fallback`: a software one, slower than the CPU build); else null. */
  readonly gpu: { description: string; fallback: boolean } | null;
  /** Where the module and the weights came from. */
  readonly source: { wasm: Source; weights: Source };
  info(): ModelInfo;
  embed(annotations: Annotation[]): Promise<Float32Array>;
  /** `click`: where this image was annotated, if it was (the crop keeps it in view). */
  detect(embedding: Float32Array, image: ImageInput, click?: { x: number; y: number }): Promise<Detection>;
  /**
   * Starts following keypoints (one embedding each) through video frames. `clicks`: for each
   * keypoint null or where it was clicked; the track starts from a click on a frame of the video.
   */
  startTracking(embeddings: Float32Array[], clicks?: (Annotation | null)[]): void;
  /** The tracked keypoints in the next frame; one frame at a time. */
  trackFrame(image: ImageData | { width: number; height: number; data: Uint8ClampedArray | Uint8Array }, timeMs: number): Promise<TrackPoint[]>;
  /**
   * Crops each image around its shoe from now on (the footwear detector's box, else the
   * network's segmentation); fetches the detector's weights (default the package's, 9.9 MB).
   */
  useFootwear(options?: {
    weights?: string | URL | Uint8Array | ArrayBuffer;
    onProgress?: (progress: { loaded: number; total: number }) => void;
  }): Promise<Source>;
  /** The shoes in an image after `useFootwear`, best first: edges in its pixels. */
  findShoes(image: ImageInput): Promise<ShoeBox[]>;
  free(): void;
}

/** A shoe the footwear detector found: `[x0, y0, x1, y1]` in the image's pixels, score in [0, 1]. */
export interface ShoeBox { box: [number, number, number, number]; score: number; }

/** The footwear detector's weights, shipped with the package. */
export declare const DEFAULT_FOOTWEAR_URL: URL;

export declare function parseCameras(
  text: string,
  format?: 'auto' | 'tack' | 'transforms' | 'colmap',
  imagesText?: string,
): Promise<Calibration>;

export interface ImageName {
  /** File name; only its last path component's name and stem count. */
  name: string;
  width: number;
  height: number;
}

export interface CameraMatch {
  /** Per image: the index of its camera in the calibration, null where none has its name. */
  cameras: (number | null)[];
  /** Whether images and cameras were paired in order, no name agreeing. */
  byOrder: boolean;
}

/** Pairs images with cameras: exact file name, then stem, else in order when the counts agree. */
export declare function matchCameras(
  images: ImageName[],
  cameras: Calibration | CameraEntry[],
): Promise<CameraMatch>;

export declare function triangulate(
  detections: (Detection | null)[],
  cameras: Calibration | CameraEntry[],
): Promise<Triangulation>;

/** XFeat's weights, shipped with the package. */
export declare const DEFAULT_FEATURES_URL: URL;

export interface PhotoOptions {
  /** The photo's file, where `image` is pixels: its EXIF focal length is used. */
  file?: Uint8Array | ArrayBuffer;
  /** The photo's own size, where `image` is a reduced copy of it (same shape). */
  width?: number;
  height?: number;
}

export interface PhotoSummary {
  name: string;
  width: number;
  height: number;
  keypoints: number;
  /** From the file's EXIF data, pixels; null where it says none. */
  focalPx: number | null;
}

export interface CameraEstimate {
  /** The placed photos' cameras, named by photo. */
  calibration: Calibration;
  placed: string[];
  unplaced: string[];
  /** Distances are right up to one unknown factor until `scaleCameras`. */
  units: 'arbitrary';
  rmsPx: number;
  points: number;
}

export declare class CameraEstimator {
  static load(options?: {
    weights?: string | URL | Uint8Array | ArrayBuffer;
    onProgress?: (progress: { loaded: number; total: number }) => void;
    wasmUrl?: string | URL | BufferSource;
  }): Promise<CameraEstimator>;
  addPhoto(name: string, image: ImageInput, options?: PhotoOptions): Promise<PhotoSummary>;
  readonly count: number;
  clear(): void;
  estimate(options?: { fovDeg?: number }): Promise<CameraEstimate>;
  free(): void;
}

export interface ScaledCameras {
  calibration: Calibration;
  metresPerUnit: number;
  /** The length the two points were put apart, metres. */
  lengthM: number;
}

/** Scales cameras so that points `a` and `b` lie `length` apart ("27 cm", "EU 42", …). */
export declare function scaleCameras(
  cameras: Calibration | CameraEntry[],
  a: [number, number, number],
  b: [number, number, number],
  length: string,
): Promise<ScaledCameras>;

export declare function camerasToTackJson(cameras: Calibration | CameraEntry[]): Promise<string>;

export declare function camerasToColmap(
  cameras: Calibration | CameraEntry[],
): Promise<{ cameras: string; images: string }>;
