//! The wasm API's tests, run both in Node (`tests/web_node.rs`) and in headless Chromium
//! (`tests/web_browser.rs`): loading weights, embedding and detecting on a rendered sample,
//! triangulating, and every bad input coming back as a JS `Error` that leaves the module usable.

use js_sys::{Array, Float32Array, Reflect, Uint8Array};
use tack::calibration::to_tack_json;
use tack::data::scene::{Scene, scene};
use tack::model::TackConfig;
use tack::model::weights::{WeightsMeta, to_bytes};
use tack::web::{Model, match_cameras_js, parse_cameras, triangulate};
use wasm_bindgen::{JsCast, JsError, JsValue};

/// A small random network's weights (the API does not care what the weights learned).
pub fn weights() -> Vec<u8> {
    let config = TackConfig::new()
        .with_width(40)
        .with_height(30)
        .with_base_channels(4)
        .with_stages(2)
        .with_max_channels(8)
        .with_mlp_hidden(8);
    let model = config.init(&burn::tensor::Device::flex()).unwrap();
    to_bytes(&model, &config, &WeightsMeta::default()).unwrap()
}

pub async fn model() -> Model {
    Model::load(Uint8Array::from(weights().as_slice()), "cpu".into())
        .await
        .map_err(JsValue::from)
        .unwrap()
}

/// The demo's first sample scene: 4 calibrated views of a held-out shoe at 160×120.
pub fn sample() -> Scene {
    scene(0).unwrap()
}

/// A view as `ImageData`-like `{width, height, data}`.
pub fn image_data(task: &Scene, view: usize) -> JsValue {
    let v = &task.views[view];
    let (w, h) = (v.camera.width as usize, v.camera.height as usize);
    let plane = w * h;
    let rgba: Vec<u8> = (0..plane)
        .flat_map(|k| {
            let c = |i: usize| (v.image[i * plane + k] * 255.0).round() as u8;
            [c(0), c(1), c(2), 255]
        })
        .collect();
    let o = js_sys::Object::new();
    set(&o, "width", (w as u32).into());
    set(&o, "height", (h as u32).into());
    set(
        &o,
        "data",
        js_sys::Uint8ClampedArray::from(rgba.as_slice()).into(),
    );
    o.into()
}

pub fn set(o: &js_sys::Object, key: &str, value: JsValue) {
    Reflect::set(o, &key.into(), &value).unwrap();
}

pub fn field(o: &JsValue, key: &str) -> JsValue {
    Reflect::get(o, &key.into()).unwrap()
}

/// Asserts that `value`'s `x` and `y` lie in a 160×120 image (pixel-centre convention).
fn assert_in_frame(value: &JsValue) {
    let (x, y) = (
        field(value, "x").as_f64().unwrap(),
        field(value, "y").as_f64().unwrap(),
    );
    assert!(
        (-0.5..=159.5).contains(&x) && (-0.5..=119.5).contains(&y),
        "{x} {y}"
    );
}

pub fn annotation(image: JsValue, x: f64, y: f64) -> JsValue {
    let o = js_sys::Object::new();
    set(&o, "image", image);
    set(&o, "x", x.into());
    set(&o, "y", y.into());
    o.into()
}

/// The message of a JS error.
pub fn message(e: JsError) -> String {
    JsValue::from(e)
        .unchecked_into::<js_sys::Error>()
        .message()
        .into()
}

pub async fn embed_and_detect_on_a_sample() {
    let model = model().await;
    assert_eq!(model.backend(), "cpu");
    let task = sample();
    let v0 = &task.views[0];
    let list = Array::of1(&annotation(image_data(&task, 0), v0.point.x, v0.point.y));
    let embedding = model
        .embed(list.into())
        .await
        .map_err(JsValue::from)
        .unwrap();
    assert_eq!(embedding.length(), 4);
    let info = model.info().map_err(JsValue::from).unwrap();
    assert_eq!(field(&info, "embeddingSize").as_f64(), Some(4.0));
    assert_eq!(field(&info, "latentSize").as_f64(), Some(4.0));
    assert_eq!(field(&info, "costVolume").as_f64(), Some(0.0));
    let d = model
        .detect(embedding, image_data(&task, 1), JsValue::UNDEFINED)
        .await
        .map_err(JsValue::from)
        .unwrap();
    assert_in_frame(&d);
    let (w, h) = (
        field(&d, "width").as_f64().unwrap(),
        field(&d, "height").as_f64().unwrap(),
    );
    assert_eq!((w, h), (40.0, 30.0));
    assert_eq!(field(&d, "imageWidth").as_f64(), Some(160.0));
    let heatmap: Float32Array = field(&d, "heatmap").dyn_into().unwrap();
    assert_eq!(heatmap.length(), 1200);
    let score = field(&d, "score").as_f64().unwrap();
    assert!((0.0..=1.0 + 1e-9).contains(&score));
}

/// The sample's cameras as `parseCameras` returns them.
pub fn sample_cameras(scene: &Scene) -> JsValue {
    let text = to_tack_json(&scene.calibration);
    let parsed = parse_cameras(&text, "auto", None)
        .map_err(JsValue::from)
        .unwrap();
    // A file without warnings still gives the list, empty (the page iterates it).
    let warnings = field(&parsed, "warnings");
    assert!(js_sys::Array::is_array(&warnings), "{warnings:?}");
    assert_eq!(js_sys::Array::from(&warnings).length(), 0);
    parsed
}

/// A detection object whose heatmap is a Gaussian at `x, y` of a 160×120 image, at 40×30.
pub fn gaussian_detection(x: f64, y: f64) -> JsValue {
    let (w, h) = (40usize, 30usize);
    let (mx, my) = ((x + 0.5) / 4.0 - 0.5, (y + 0.5) / 4.0 - 0.5);
    let map: Vec<f32> = (0..w * h)
        .map(|k| {
            let (dx, dy) = ((k % w) as f64 - mx, (k / w) as f64 - my);
            (-(dx * dx + dy * dy) / 2.0).exp() as f32
        })
        .collect();
    let o = js_sys::Object::new();
    set(&o, "x", x.into());
    set(&o, "y", y.into());
    set(&o, "heatmap", Float32Array::from(map.as_slice()).into());
    set(&o, "width", 40.into());
    set(&o, "height", 30.into());
    set(&o, "imageWidth", 160.into());
    set(&o, "imageHeight", 120.into());
    o.into()
}

pub fn triangulates_the_sample_keypoint() {
    let task = sample();
    let cameras = sample_cameras(&task);
    let detections = Array::new();
    for (i, v) in task.views.iter().enumerate() {
        // View 2 is wrong by 30 px: the robust selection must drop it.
        let dx = if i == 2 { 30.0 } else { 0.0 };
        detections.push(&gaussian_detection(v.point.x + dx, v.point.y));
    }
    // A heatmap may also come back as a plain array of numbers (e.g. after JSON).
    let first = detections.get(0);
    let plain = Array::from(&field(&first, "heatmap"));
    set(first.unchecked_ref(), "heatmap", plain.into());
    let t = triangulate(detections.clone().into(), cameras)
        .map_err(JsValue::from)
        .unwrap();
    let point: Vec<f64> = Array::from(&field(&t, "point"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let truth = task.truth.point;
    let err = ((point[0] - truth[0]).powi(2)
        + (point[1] - truth[1]).powi(2)
        + (point[2] - truth[2]).powi(2))
    .sqrt();
    assert!(err < 5e-3, "3D error {err} m");
    let used: Vec<f64> = Array::from(&field(&t, "camerasUsed"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(used.len() >= 2 && !used.contains(&2.0), "{used:?}");
    // A view whose point was not found has no vote, however right its heatmap; the others
    // still make the point.
    set(detections.get(0).unchecked_ref(), "found", false.into());
    let t = triangulate(detections.into(), sample_cameras(&task))
        .map_err(JsValue::from)
        .unwrap();
    let used: Vec<f64> = Array::from(&field(&t, "camerasUsed"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(used, vec![1.0, 3.0]);
}

/// The page matches cameras through this call, `tack detect` through the same Rust function:
/// an exact name wins over a stem match earlier in the file (tests/cli.rs checks the CLI).
pub fn cameras_match_by_exact_name_first() {
    let task = sample();
    let mut calibration = task.calibration.clone();
    for c in &mut calibration.cameras {
        c.name = format!("{}.png", c.name);
    }
    let mut decoy = calibration.cameras[1].clone();
    decoy.name = "view0.jpg".into();
    calibration.cameras.insert(0, decoy);
    let cameras = parse_cameras(&to_tack_json(&calibration), "tack", None)
        .map_err(JsValue::from)
        .unwrap();
    let images = Array::new();
    for i in 0..4 {
        let o = js_sys::Object::new();
        set(&o, "name", format!("view{i}.png").into());
        set(&o, "width", 160.into());
        set(&o, "height", 120.into());
        images.push(&o);
    }
    let m = match_cameras_js(images.clone().into(), cameras.clone())
        .map_err(JsValue::from)
        .unwrap();
    let found: Vec<f64> = Array::from(&field(&m, "cameras"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(found, [1.0, 2.0, 3.0, 4.0]);
    assert_eq!(field(&m, "byOrder").as_bool(), Some(false));
    // One camera for two images is refused, with both names.
    let twice = Array::of2(&images.get(0), &images.get(0));
    let e = match_cameras_js(twice.into(), cameras).err().unwrap();
    assert!(message(e).contains("matches two images"));
}

pub async fn bad_input_is_an_error_and_the_module_lives_on() {
    let model = model().await;
    let task = sample();
    let garbage = Uint8Array::from(&b"not weights"[..]);
    let e = Model::load(garbage, "cpu".into()).await.err().unwrap();
    assert!(message(e).starts_with("weights:"));
    let e = Model::load(Uint8Array::from(weights().as_slice()), "quantum".into())
        .await
        .err()
        .unwrap();
    assert!(message(e).contains("backend must be"));
    // The CPU build refuses WebGPU outright; the WebGPU build the tests run refuses it where the
    // runtime has none (Node) or no usable adapter (Chromium without --enable-unsafe-webgpu).
    let e = Model::load(Uint8Array::from(weights().as_slice()), "webgpu".into())
        .await
        .err()
        .unwrap();
    let m = message(e);
    assert!(m.contains("CPU build") || m.starts_with("WebGPU"), "{m}");
    let e = model.embed(JsValue::from(3)).await.err().unwrap();
    let m = message(e);
    assert!(
        m.starts_with("annotations (an array of {image, x, y})"),
        "{m}"
    );
    let e = model
        .embed(Array::of1(&annotation(JsValue::from("cat.png"), 1.0, 1.0)).into())
        .await
        .err()
        .unwrap();
    let m = message(e);
    assert!(m.contains("annotation 0") && m.contains("ImageData"), "{m}");
    let outside = Array::of1(&annotation(image_data(&task, 0), 500.0, 10.0));
    let e = model.embed(outside.into()).await.err().unwrap();
    assert!(
        message(e).contains("outside the 160×120 image"),
        "{}",
        "outside"
    );
    let not_image = Array::of1(&annotation(
        Uint8Array::from(&b"GIF89a..."[..]).into(),
        1.0,
        1.0,
    ));
    let e = model.embed(not_image.into()).await.err().unwrap();
    assert!(message(e).contains("not a readable PNG, JPEG or WebP image"));
    let e = model.embed(Array::new().into()).await.err().unwrap();
    assert!(message(e).contains("at least one annotation"));
    let e = model
        .detect(
            Float32Array::new_with_length(3),
            image_data(&task, 0),
            JsValue::UNDEFINED,
        )
        .await
        .err()
        .unwrap();
    assert!(message(e).contains("has 3 values"));
    let e = model
        .detect(
            Float32Array::new_with_length(4),
            image_data(&task, 0),
            JsValue::from_str("here"),
        )
        .await
        .err()
        .unwrap();
    assert!(message(e).contains("click must be {x, y}"));
    let e = parse_cameras("{\"cameras\": [{\"name\": 1}]}", "auto", None)
        .err()
        .unwrap();
    assert!(message(e).contains("calibration"));
    let e = parse_cameras("hello", "auto", None).err().unwrap();
    assert!(message(e).contains("not a calibration tack reads"));
    let e = parse_cameras("{}", "yaml", None).err().unwrap();
    assert!(message(e).starts_with("format (\"auto\""), "{}", "yaml");
    let e = parse_cameras("1 PINHOLE 640 480 1 1 1 1\n", "colmap", None)
        .err()
        .unwrap();
    assert!(message(e).contains("images.txt is missing"));
    let e = triangulate(Array::of1(&JsValue::NULL).into(), sample_cameras(&task))
        .err()
        .unwrap();
    assert!(message(e).contains("1 detections for 4 cameras"));
    let only_one = Array::of4(
        &gaussian_detection(10.0, 10.0),
        &JsValue::NULL,
        &JsValue::NULL,
        &JsValue::NULL,
    );
    let e = triangulate(only_one.into(), sample_cameras(&task))
        .err()
        .unwrap();
    assert!(message(e).contains("at least 2"));
    let no_map = gaussian_detection(10.0, 10.0);
    set(no_map.unchecked_ref(), "heatmap", 1200.into());
    let e = triangulate(
        Array::of4(&no_map, &JsValue::NULL, &JsValue::NULL, &JsValue::NULL).into(),
        sample_cameras(&task),
    )
    .err()
    .unwrap();
    assert!(
        message(e).contains("detection 0: heatmap must be"),
        "heatmap"
    );
    // Still alive: a good call works after all of that.
    let v0 = &task.views[0];
    let list = Array::of1(&annotation(image_data(&task, 0), v0.point.x, v0.point.y));
    assert!(model.embed(list.into()).await.is_ok());
}

/// A rendered photo as `ImageData`-like `{width, height, data}`.
fn frame_data(frame: &tack::data::raster::Frame) -> JsValue {
    let rgba: Vec<u8> = frame
        .rgb
        .iter()
        .flat_map(|px| {
            let [r, g, b] = px.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8);
            [r, g, b, 255]
        })
        .collect();
    let o = js_sys::Object::new();
    set(&o, "width", (frame.width as u32).into());
    set(&o, "height", (frame.height as u32).into());
    set(
        &o,
        "data",
        js_sys::Uint8ClampedArray::from(rgba.as_slice()).into(),
    );
    o.into()
}

/// Cameras estimated in wasm from a rendered photo set (4 photos, 320×240), made metric by
/// the true toe and heel, and exported as COLMAP text that parses back to the same cameras;
/// refusals (one photo, a name twice, a length that is none) are errors.
pub fn cameras_from_photos_scale_and_export() {
    use tack::data::photo_set::{PhotoSetConfig, photo_set};
    use tack::web::{CameraEstimator, cameras_to_colmap, scale_cameras};
    let set = photo_set(
        0,
        &PhotoSetConfig {
            views: 4,
            width: 320,
            height: 240,
            ..PhotoSetConfig::default()
        },
    )
    .unwrap();
    let mut estimator = CameraEstimator::load(Uint8Array::from(
        &include_bytes!("../../weights/xfeat.safetensors")[..],
    ))
    .unwrap();
    let e = estimator.estimate(JsValue::UNDEFINED).err().unwrap();
    assert!(message(e).contains("2 or more photos"));
    for (i, frame) in set.photos.iter().enumerate() {
        let summary = estimator
            .add_photo(
                format!("view{i}.png"),
                frame_data(frame),
                JsValue::UNDEFINED,
            )
            .map_err(JsValue::from)
            .unwrap();
        assert!(field(&summary, "keypoints").as_f64().unwrap() > 100.0);
    }
    let e = estimator
        .add_photo(
            "view0.png".into(),
            frame_data(&set.photos[0]),
            JsValue::UNDEFINED,
        )
        .err()
        .unwrap();
    assert!(message(e).contains("two photos are named view0.png"));
    assert_eq!(estimator.count(), 4);
    let estimate = estimator
        .estimate(JsValue::UNDEFINED)
        .map_err(JsValue::from)
        .unwrap();
    assert_eq!(field(&estimate, "units").as_string().unwrap(), "arbitrary");
    let calibration = field(&estimate, "calibration");
    let record: tack::calibration::CalibrationRecord =
        serde_wasm_bindgen::from_value(calibration.clone()).unwrap();
    let found = tack::calibration::Calibration::from_record("estimate", record).unwrap();
    // Measured natively on this set at 320×240: 3 of 4 placed, median rotation 1.25°.
    assert!(
        found.cameras.len() >= 3,
        "{:?}",
        field(&estimate, "unplaced")
    );
    let estimated: Vec<Option<tack::geometry::Camera>> = (0..4)
        .map(|i| found.get(&format!("view{i}.png")).cloned())
        .collect();
    let errors = tack::sfm::accuracy::pose_errors(&estimated, &set.cameras);
    let median = tack::sfm::accuracy::median(&errors.rotation_deg).unwrap();
    assert!(median < 3.0, "{:?}", errors.rotation_deg);

    // Metric: the true toe and heel, triangulated from their true pixels in the estimate.
    let [toe, heel] = [set.toe, set.heel]
        .map(|p| tack::sfm::accuracy::triangulate_truth(&p, &estimated, &set.cameras).unwrap());
    let length = format!("{} m", (set.toe - set.heel).norm());
    let scaled = scale_cameras(
        calibration.clone(),
        toe.coords.as_slice().to_vec(),
        heel.coords.as_slice().to_vec(),
        &length,
    )
    .map_err(JsValue::from)
    .unwrap();
    let per_unit = field(&scaled, "metresPerUnit").as_f64().unwrap();
    assert!(
        ((heel - toe).norm() * per_unit - (set.toe - set.heel).norm()).abs() < 1e-9,
        "{per_unit}"
    );
    for bad in ["27 furlongs", "3 m"] {
        let e = scale_cameras(calibration.clone(), vec![0.0; 3], vec![1.0; 3], bad)
            .err()
            .unwrap();
        assert!(message(e).contains(bad.split(' ').next().unwrap()));
    }
    let e = scale_cameras(calibration.clone(), vec![0.0; 3], vec![0.0; 3], "27 cm")
        .err()
        .unwrap();
    assert!(message(e).contains("coincide"));

    // COLMAP text back through parseCameras: the same cameras.
    let colmap = cameras_to_colmap(field(&scaled, "calibration"))
        .map_err(JsValue::from)
        .unwrap();
    let text = |k: &str| field(&colmap, k).as_string().unwrap();
    let back = parse_cameras(&text("cameras"), "colmap", Some(text("images")))
        .map_err(JsValue::from)
        .unwrap();
    let back: tack::calibration::CalibrationRecord = serde_wasm_bindgen::from_value(back).unwrap();
    let back = tack::calibration::Calibration::from_record("colmap", back).unwrap();
    let metric = found.scaled(per_unit).unwrap();
    assert_eq!(back.cameras.len(), metric.cameras.len());
    for (a, b) in metric.cameras.iter().zip(&back.cameras) {
        assert_eq!(a.name, b.name);
        let d = a.camera.world_from_camera.inverse() * b.camera.world_from_camera;
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
    }
    estimator.clear();
    assert_eq!(estimator.count(), 0);
}

pub async fn tracks_keypoints_through_frames_and_refuses_bad_calls() {
    let model = model().await;
    let task = sample();
    let err = model
        .track_frame(image_data(&task, 0), 0.0)
        .await
        .unwrap_err();
    assert!(message(err).contains("no tracking started"));
    let bad = Array::of1(&Float32Array::new_with_length(3));
    assert!(message(model.start_tracking(bad, None).unwrap_err()).contains("has 3 values"));
    assert!(
        message(model.start_tracking(Array::new(), None).unwrap_err()).contains("at least one")
    );
    let not_typed = Array::of1(&JsValue::from_f64(1.0));
    assert!(message(model.start_tracking(not_typed, None).unwrap_err()).contains("Float32Array"));
    let embed = |view: usize| {
        let v = &task.views[view];
        model.embed(Array::of1(&annotation(image_data(&task, view), v.point.x, v.point.y)).into())
    };
    let a = embed(0).await.map_err(JsValue::from).unwrap();
    let b = embed(1).await.map_err(JsValue::from).unwrap();
    // Clicks: one (or null) per keypoint, each an annotation inside its image.
    let v = &task.views[0];
    let click = || annotation(image_data(&task, 0), v.point.x, v.point.y);
    let refused = |clicks: Array| {
        message(
            model
                .start_tracking(Array::of2(&a, &b), Some(clicks))
                .unwrap_err(),
        )
    };
    assert!(
        refused(Array::of3(&click(), &JsValue::NULL, &JsValue::NULL)).contains("3 clicks for 2")
    );
    assert!(refused(Array::of1(&JsValue::from_f64(1.0))).contains("click 0"));
    let outside = annotation(image_data(&task, 0), -5.0, v.point.y);
    assert!(refused(Array::of2(&JsValue::NULL, &outside)).contains("outside"));
    model
        .start_tracking(
            Array::of2(&a, &b),
            Some(Array::of2(&click(), &JsValue::NULL)),
        )
        .map_err(JsValue::from)
        .unwrap();
    for (i, t) in [(0, 0.0), (1, 100.0)] {
        let points: Array = model
            .track_frame(image_data(&task, i), t)
            .await
            .map_err(JsValue::from)
            .unwrap()
            .dyn_into()
            .unwrap();
        assert_eq!(points.length(), 2);
        for p in points.iter() {
            assert_eq!(field(&p, "t").as_f64(), Some(t / 1e3));
            assert_in_frame(&p);
            // In the first frame the detector's point is taken (weights without a presence
            // head find every point); the next is another view, where the point is found only
            // if it looks as it did.
            let found = field(&p, "found").as_bool().unwrap();
            assert!(found || i == 1);
            let heatmap: Float32Array = field(&p, "heatmap").dyn_into().unwrap();
            let (w, h) = (
                field(&p, "width").as_f64().unwrap(),
                field(&p, "height").as_f64().unwrap(),
            );
            assert_eq!(f64::from(heatmap.length()), w * h);
        }
        if i == 0 {
            assert_eq!(field(&points.get(0), "wholeFrame").as_bool(), Some(true));
            // The first keypoint was clicked on this very frame: the track starts at the click.
            let first = points.get(0);
            assert_eq!(field(&first, "followed").as_bool(), Some(true));
            let (x, y) = (
                field(&first, "rawX").as_f64().unwrap(),
                field(&first, "rawY").as_f64().unwrap(),
            );
            assert!(
                (x - v.point.x).hypot(y - v.point.y) < 0.5,
                "({x}, {y}) for {}",
                v.point
            );
            assert_eq!(field(&points.get(1), "followed").as_bool(), Some(false));
        }
    }
    // One keypoint clicked on the frame it is tracked in: followed there, and in the frame after
    // by optical flow alone, without the network, so without a heatmap.
    model
        .start_tracking(Array::of1(&a), Some(Array::of1(&click())))
        .map_err(JsValue::from)
        .unwrap();
    for (t, looked) in [(0.0, true), (100.0, false)] {
        let points: Array = model
            .track_frame(image_data(&task, 0), t)
            .await
            .map_err(JsValue::from)
            .unwrap()
            .dyn_into()
            .unwrap();
        let p = points.get(0);
        assert_eq!(field(&p, "followed").as_bool(), Some(true));
        assert_eq!(field(&p, "heatmap").is_undefined(), !looked, "at {t} ms");
    }
}
