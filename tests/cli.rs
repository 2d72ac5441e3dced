//! `tack triangulate` end to end: the real binary on calibration files in every format.

use std::path::Path;
use std::process::Command;

use nalgebra::{Point3, Vector3};
use serde_json::Value;
use tack::calibration::{Calibration, NamedCamera, to_tack_json};
use tack::geometry::{Camera, Intrinsics};

/// Four 640×480 cameras on a ring of radius 2 m, 1 m up, looking at the origin.
fn rig() -> Calibration {
    let k = Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: 319.5,
        cy: 239.5,
    };
    let cameras = (0..4)
        .map(|i| {
            let a = f64::from(i) * std::f64::consts::FRAC_PI_2 + 0.3;
            let eye = Point3::new(2.0 * a.cos(), 2.0 * a.sin(), 1.0);
            let camera = Camera::look_at(k, 640, 480, eye, Point3::origin(), Vector3::z()).unwrap();
            NamedCamera {
                name: format!("cam{i}"),
                camera,
            }
        })
        .collect();
    Calibration {
        cameras,
        warnings: vec![],
    }
}

fn observations(calibration: &Calibration, truth: Point3<f64>, wrong: Option<usize>) -> String {
    let obs: Vec<Value> = calibration
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let p = c.camera.project(&truth).unwrap().pixel;
            let (x, y) = if Some(i) == wrong {
                (30.0, 400.0)
            } else {
                (p.x, p.y)
            };
            serde_json::json!({"camera": c.name, "x": x, "y": y})
        })
        .collect();
    serde_json::json!({ "observations": obs }).to_string()
}

/// Runs a command: whether it succeeded, its stdout and its stderr.
fn outcome(command: &mut Command) -> (bool, String, String) {
    let out = command.output().unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn run(cameras: &Path, points: &Path) -> (bool, String, String) {
    outcome(
        Command::new(env!("CARGO_BIN_EXE_tack"))
            .args(["triangulate", "--cameras"])
            .arg(cameras)
            .arg("--points")
            .arg(points),
    )
}

#[test]
fn triangulates_from_tack_json_and_votes_out_a_wrong_camera() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = rig();
    let truth = Point3::new(0.05, -0.1, 0.2);
    let cams = dir.path().join("rig.json");
    std::fs::write(&cams, to_tack_json(&calibration)).unwrap();
    let pts = dir.path().join("points.json");
    std::fs::write(&pts, observations(&calibration, truth, Some(2))).unwrap();
    let (ok, stdout, stderr) = run(&cams, &pts);
    assert!(ok, "{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    let p: Vec<f64> = v["point"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(
        (Point3::new(p[0], p[1], p[2]) - truth).norm() < 1e-6,
        "{stdout}"
    );
    assert_eq!(
        v["camerasUsed"],
        serde_json::json!(["cam0", "cam1", "cam3"])
    );
    // Per-view lists follow the points file, which lists cam0…cam3 in order.
    assert!(v["reprojectionPx"][2].as_f64().unwrap() > 50.0);
    assert!(v["reprojectionPx"][0].as_f64().unwrap() < 1e-6);
    assert_eq!(v["score"], 3.0);
}

#[test]
fn reads_colmap_and_transforms_json() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = rig();
    let truth = Point3::new(-0.1, 0.02, 0.1);
    // COLMAP: camera_from_world poses, principal points with the top-left pixel centre at 0.5.
    let mut cameras_txt = String::from("# Camera list\n");
    let mut images_txt = String::from("# Image list\n");
    let mut frames = Vec::new();
    for (i, c) in calibration.cameras.iter().enumerate() {
        let k = c.camera.intrinsics;
        cameras_txt += &format!(
            "{} PINHOLE 640 480 {} {} {} {}\n",
            i + 1,
            k.fx,
            k.fy,
            k.cx + 0.5,
            k.cy + 0.5
        );
        let cw = c.camera.world_from_camera.inverse();
        let (q, t) = (cw.rotation.quaternion(), cw.translation.vector);
        images_txt += &format!(
            "{} {} {} {} {} {} {} {} {} {}\n\n",
            i + 1,
            q.w,
            q.i,
            q.j,
            q.k,
            t.x,
            t.y,
            t.z,
            i + 1,
            c.name
        );
        // transforms.json: OpenGL axes (flip camera y and z).
        let m = c.camera.world_from_camera.to_homogeneous()
            * nalgebra::Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
        let rows: Vec<Vec<f64>> = (0..4)
            .map(|r| (0..4).map(|col| m[(r, col)]).collect())
            .collect();
        frames.push(serde_json::json!({"file_path": c.name, "transform_matrix": rows}));
    }
    let colmap = dir.path().join("sparse");
    std::fs::create_dir(&colmap).unwrap();
    std::fs::write(colmap.join("cameras.txt"), cameras_txt).unwrap();
    std::fs::write(colmap.join("images.txt"), images_txt).unwrap();
    let transforms = dir.path().join("transforms.json");
    let k = calibration.cameras[0].camera.intrinsics;
    let tj = serde_json::json!({"fl_x": k.fx, "fl_y": k.fy, "cx": 320.0, "cy": 240.0, "w": 640, "h": 480, "frames": frames});
    std::fs::write(&transforms, tj.to_string()).unwrap();
    let pts = dir.path().join("points.json");
    std::fs::write(&pts, observations(&calibration, truth, None)).unwrap();
    for cams in [colmap.clone(), colmap.join("images.txt"), transforms] {
        let (ok, stdout, stderr) = run(&cams, &pts);
        assert!(ok, "{}: {stderr}", cams.display());
        let v: Value = serde_json::from_str(&stdout).unwrap();
        let p: Vec<f64> = v["point"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert!(
            (Point3::new(p[0], p[1], p[2]) - truth).norm() < 1e-6,
            "{}: {stdout}",
            cams.display()
        );
        assert_eq!(v["camerasUsed"].as_array().unwrap().len(), 4);
    }
}

#[test]
fn bad_input_exits_non_zero_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let calibration = rig();
    let cams = dir.path().join("rig.json");
    std::fs::write(&cams, to_tack_json(&calibration)).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let good = write(
        "good.json",
        &observations(&calibration, Point3::origin(), None),
    );
    let cases = [
        (
            cams.clone(),
            write(
                "unknown.json",
                r#"{"observations":[{"camera":"nope","x":1,"y":1},{"camera":"cam0","x":1,"y":1}]}"#,
            ),
            "no camera named \"nope\"",
        ),
        (
            cams.clone(),
            write(
                "outside.json",
                r#"{"observations":[{"camera":"cam0","x":700,"y":1},{"camera":"cam1","x":1,"y":1}]}"#,
            ),
            "lies outside \"cam0\"'s 640×480 image",
        ),
        (
            cams.clone(),
            write(
                "one.json",
                r#"{"observations":[{"camera":"cam0","x":7,"y":1}]}"#,
            ),
            "need at least 2 rays",
        ),
        (
            cams.clone(),
            write(
                "twice.json",
                r#"{"observations":[{"camera":"cam0","x":7,"y":1},{"camera":"cam0","x":7,"y":1}]}"#,
            ),
            "observed twice",
        ),
        (
            cams.clone(),
            write("garbage.json", "{\"observations\": ["),
            "not a points file",
        ),
        (
            write("bad_rig.json", "{\"cameras\": [{\"name\": 3}]}"),
            good.clone(),
            "bad_rig.json: line 1",
        ),
        (
            write("other.json", "{\"hello\": 1}"),
            good.clone(),
            "not a calibration tack reads",
        ),
        (
            dir.path().join("missing.json"),
            good.clone(),
            "missing.json",
        ),
    ];
    for (cams, pts, expected) in cases {
        let (ok, stdout, stderr) = run(&cams, &pts);
        assert!(!ok, "{expected}: {stdout}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(
            stderr.contains(expected),
            "expected {expected:?} in {stderr:?}"
        );
    }
}

fn tack(args: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tack"))
        .args(args)
        .output()
        .unwrap();
    (out.status.success(), String::from_utf8(out.stderr).unwrap())
}

#[test]
fn data_preview_and_render() {
    let dir = tempfile::tempdir().unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let grid = dir.path().join("grid.png");
    let (ok, err) = tack(&[
        &os("data"),
        &os("preview"),
        &os("--out"),
        grid.as_os_str(),
        &os("--tasks"),
        &os("2"),
        &os("--split"),
        &os("eval"),
        &os("--background"),
        &os("random"),
    ]);
    assert!(ok, "{err}");
    // 2 tasks × (4 views × image and mask) of 160×120 with 2 px gaps, scaled 2×.
    assert_eq!(
        image::image_dimensions(&grid).unwrap(),
        (2 * 8 * 162, 2 * 2 * 122)
    );

    let mesh = dir.path().join("tri.ply");
    std::fs::write(&mesh, "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n0.3 0 0\n0 0.1 0\n0 0 0.1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n").unwrap();
    let png = dir.path().join("render.png");
    let (ok, err) = tack(&[
        &os("render"),
        &os("--mesh"),
        mesh.as_os_str(),
        &os("--out"),
        png.as_os_str(),
    ]);
    assert!(ok, "{err}");
    assert_eq!(image::image_dimensions(&png).unwrap(), (320, 240));

    for args in [
        vec![
            os("render"),
            os("--mesh"),
            dir.path().join("none.obj").into_os_string(),
            os("--out"),
            png.clone().into_os_string(),
        ],
        vec![
            os("data"),
            os("preview"),
            os("--out"),
            grid.clone().into_os_string(),
            os("--meshes"),
            dir.path().join("nothing").into_os_string(),
        ],
    ] {
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        let (ok, err) = tack(&refs);
        assert!(!ok && err.lines().count() == 1, "{err}");
    }
    // A choice outside its values is refused by the option parser, which lists them.
    let (ok, err) = tack(&[
        &os("data"),
        &os("preview"),
        &os("--out"),
        grid.as_os_str(),
        &os("--split"),
        &os("test"),
    ]);
    assert!(!ok && err.contains("possible values: train, eval"), "{err}");
}

/// The demo's bundled sample scenes are exactly what `tack samples` renders, so the page tests
/// check the model against this project's own renderer, not against stale files.
#[test]
fn the_bundled_sample_scenes_are_reproducible() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tack"))
        .args(["samples", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("www/samples");
    let mut files = vec!["index.json".to_string()];
    for scene in 0..3 {
        for f in [
            "cameras.json",
            "truth.json",
            "view0.png",
            "view1.png",
            "view2.png",
            "view3.png",
        ] {
            files.push(format!("scene{scene}/{f}"));
        }
    }
    for f in [
        "cameras.json",
        "shoe.json",
        "view0.jpg",
        "view1.jpg",
        "view2.jpg",
        "view3.jpg",
    ] {
        files.push(format!("photos0/{f}"));
    }
    for f in files {
        let made = std::fs::read(dir.path().join(&f)).unwrap();
        let committed = std::fs::read(shipped.join(&f)).unwrap();
        assert!(
            made == committed,
            "www/samples/{f} differs from `tack samples`"
        );
    }
}

/// `tack detect` on a bundled sample scene, annotated at the keypoint's true projection in view 0,
/// with the built-in (shipped) weights unless `weights` says otherwise.
fn detect(weights: Option<&Path>, extra: &[&std::ffi::OsStr]) -> (bool, String, String) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let scene = root.join("www/samples/scene0");
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(scene.join("truth.json")).unwrap()).unwrap();
    let [x, y] = [0, 1].map(|k| truth["pixels"][0][k].as_f64().unwrap());
    let mut command = Command::new(env!("CARGO_BIN_EXE_tack"));
    command.current_dir(&scene).arg("detect");
    if let Some(path) = weights {
        command.arg("--weights").arg(path);
    }
    outcome(
        command
            .arg("--annotate")
            .arg(format!("view0.png@{x},{y}"))
            .args(["view0.png", "view1.png", "view2.png", "view3.png"])
            .args(extra),
    )
}

/// A photo with no shoe in it (the sample photo set's fifth photo, the room alone from the
/// first one's place) is "not found" with the shipped weights and left out of the
/// triangulation, while the photos that show the shoe find its toe (issue 42).
#[test]
fn a_photo_without_the_shoe_is_not_found_and_not_triangulated() {
    let photos = Path::new(env!("CARGO_MANIFEST_DIR")).join("www/samples/photos0");
    let shoe: Value =
        serde_json::from_str(&std::fs::read_to_string(photos.join("shoe.json")).unwrap()).unwrap();
    let toe = |view: &str| [0, 1].map(|k| shoe["pixels"][view]["toe"][k].as_f64().unwrap());
    let [x, y] = toe("view0.jpg");
    let (ok, stdout, stderr) = outcome(
        Command::new(env!("CARGO_BIN_EXE_tack"))
            .current_dir(&photos)
            .arg("detect")
            .arg("--annotate")
            .arg(format!("view0.jpg@{x},{y}"))
            .args(["view0.jpg", "view1.jpg", "view4.jpg"])
            .args(["--cameras", "cameras.json"]),
    );
    assert!(ok, "{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    let detections = v["detections"].as_array().unwrap();
    let found: Vec<Option<bool>> = detections.iter().map(|d| d["found"].as_bool()).collect();
    assert_eq!(found, [Some(true), Some(true), Some(false)], "{stdout}");
    for d in detections {
        let p = d["presence"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&p), "{d}");
        // The shipped head's hidden probability is at chance: not reported.
        assert!(d["hidden"].is_null(), "{d}");
    }
    for d in &detections[..2] {
        let view = d["image"].as_str().unwrap();
        let [tx, ty] = toe(view);
        let off = (d["x"].as_f64().unwrap() - tx).hypot(d["y"].as_f64().unwrap() - ty);
        assert!(off < 10.0, "{view}: {off} px from the toe");
    }
    let t = &v["triangulation"];
    assert_eq!(
        t["camerasUsed"],
        serde_json::json!(["view0.jpg", "view1.jpg"]),
        "{t}"
    );
    assert!(t["reprojected"][2].is_null(), "{t}");
    let point: Vec<f64> = (0..3).map(|k| t["point"][k].as_f64().unwrap()).collect();
    let truth: Vec<f64> = (0..3).map(|k| shoe["toe"][k].as_f64().unwrap()).collect();
    let off = point
        .iter()
        .zip(&truth)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(off < 0.03, "the toe triangulated {off} m off");
}

#[test]
fn detect_finds_the_annotated_point_and_triangulates_it() {
    let dir = tempfile::tempdir().unwrap();
    let (ok, stdout, stderr) = detect(
        None,
        &[
            "--cameras".as_ref(),
            "cameras.json".as_ref(),
            "--overlays".as_ref(),
            dir.path().as_os_str(),
        ],
    );
    assert!(ok, "{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    let truth: Value = serde_json::from_str(
        &std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("www/samples/scene0/truth.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let detections = v["detections"].as_array().unwrap();
    assert_eq!(detections.len(), 4);
    for (i, d) in detections.iter().enumerate() {
        assert_eq!(d["camera"], format!("view{i}"));
        let (x, y) = (d["x"].as_f64().unwrap(), d["y"].as_f64().unwrap());
        assert!(
            (-0.5..159.5).contains(&x) && (-0.5..119.5).contains(&y),
            "{d}"
        );
        let score = d["score"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&score), "{d}");
    }
    // The annotated view itself (the autoencoder setting): the point comes back where it was put.
    let err = (detections[0]["x"].as_f64().unwrap() - truth["pixels"][0][0].as_f64().unwrap())
        .hypot(detections[0]["y"].as_f64().unwrap() - truth["pixels"][0][1].as_f64().unwrap());
    assert!(err < 8.0, "the annotated view's detection is {err} px off");
    let t = &v["triangulation"];
    let used = t["camerasUsed"].as_array().unwrap();
    assert!(used.len() >= 2, "{t}");
    assert!(
        used.iter().all(|c| c.as_str().unwrap().starts_with("view")),
        "{t}"
    );
    assert_eq!(t["reprojectionPx"].as_array().unwrap().len(), 4);
    assert_eq!(t["reprojected"].as_array().unwrap().len(), 4);
    let shipped = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/tack.tack"));
    let (config, _) = tack::model::weights::read_header(&shipped.unwrap()).unwrap();
    assert_eq!(
        v["embedding"].as_array().unwrap().len(),
        config.embedding_len()
    );
    assert_eq!(v["backend"], "flex");
    for i in 0..4 {
        let png = image::open(dir.path().join(format!("0{i}-view{i}.png"))).unwrap();
        assert_eq!((png.width(), png.height()), (160, 120));
    }
}

#[test]
fn detect_rejects_bad_input_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    let not_image = write("notes.png", b"hello");
    let garbage = write("garbage.tack", b"TACK but not really");
    let small = write(
        "small.json",
        br#"{"cameras":[{"name":"view0","width":80,"height":60,"fx":50,"fy":50,"cx":40,"cy":30,
            "world_from_camera":[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
    );
    let one = write(
        "one.json",
        br#"{"cameras":[{"name":"view0","width":160,"height":120,"fx":50,"fy":50,"cx":80,"cy":60,
            "world_from_camera":[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
    );
    let (ok, _, stderr) = detect(Some(&garbage), &[]);
    assert!(!ok && stderr.trim_end().lines().count() == 1, "{stderr}");
    assert!(stderr.contains("garbage.tack"), "{stderr}");
    let cases: [(Vec<&std::ffi::OsStr>, &str); 4] = [
        (vec![not_image.as_os_str()], "not a readable PNG"),
        (
            vec!["--annotate".as_ref(), "view1.png@400,3".as_ref()],
            "lies outside the 160×120 image",
        ),
        (
            vec!["--cameras".as_ref(), small.as_os_str()],
            "camera \"view0\" is 80×60 but",
        ),
        (
            vec!["--cameras".as_ref(), one.as_os_str()],
            "no camera for view1.png",
        ),
    ];
    for (extra, expected) in cases {
        let (ok, stdout, stderr) = detect(None, &extra);
        assert!(!ok, "{expected}: {stdout}");
        assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
        assert!(
            stderr.contains(expected),
            "expected {expected:?} in {stderr:?}"
        );
    }
}

/// The rule the page's own copy of camera matching got wrong: it took the first camera whose
/// name *or* stem agreed with the image's. `tack detect` and the page (through the wasm API's
/// `matchCameras`, tested in tests/web_common) now share one rule: an exact name first.
#[test]
fn detect_prefers_a_cameras_exact_name_over_an_earlier_stem() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("www/samples/scene0/cameras.json")).unwrap();
    let mut rig: Value = serde_json::from_str(&text).unwrap();
    let cameras = rig["cameras"].as_array_mut().unwrap();
    for c in cameras.iter_mut() {
        c["name"] = format!("{}.png", c["name"].as_str().unwrap()).into();
    }
    // A decoy first: view1's camera, named with view0's stem.
    let mut decoy = cameras[1].clone();
    decoy["name"] = "view0.jpg".into();
    cameras.insert(0, decoy);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cameras.json");
    std::fs::write(&path, rig.to_string()).unwrap();
    let (ok, stdout, stderr) = detect(None, &["--cameras".as_ref(), path.as_os_str()]);
    assert!(ok, "{stderr}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    let named: Vec<&str> = v["detections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["camera"].as_str().unwrap())
        .collect();
    assert_eq!(named, ["view0.png", "view1.png", "view2.png", "view3.png"]);
}

/// Whether two JSON values are equal, numbers to a relative 1e-12.
fn same_numbers(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            (x - y).abs() <= 1e-12 * x.abs().max(y.abs())
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same_numbers(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| same_numbers(v, w)))
        }
        _ => a == b,
    }
}

#[test]
fn trained_experiments_run_end_to_end_and_resume() {
    // A budget that one step of 2 tasks spends: every variant of each experiment trains, is
    // measured on 2 held-out tasks and drawn; a second call finds every run done.
    let dir = tempfile::tempdir().unwrap();
    for (name, variants) in [
        ("conditioning", 3),
        ("losses", 3),
        ("embedding-size", 5),
        ("baseline-don", 3),
    ] {
        let out = dir.path().join(name);
        let args = [
            "experiment",
            name,
            "--budget-minutes",
            "0.0001",
            "--seeds",
            "1",
            "--measurements",
            "1",
            "--tasks",
            "2",
            "--batch",
            "2",
            "--out",
            out.to_str().unwrap(),
        ];
        let os: Vec<std::ffi::OsString> = args.iter().map(std::ffi::OsString::from).collect();
        let refs: Vec<&std::ffi::OsStr> = os.iter().map(|a| a.as_os_str()).collect();
        let (ok, err) = tack(&refs);
        assert!(ok, "{name}: {err}");
        let read = || -> serde_json::Value {
            serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap())
                .unwrap()
        };
        let results = read();
        let runs = results["runs"].as_array().unwrap();
        assert_eq!(runs.len(), variants, "{name}");
        for run in runs {
            let m = &run["measurements"][0];
            assert_eq!(m["steps"], 1, "{name}: {run}");
            assert_eq!(m["adapt"]["count"], 2);
        }
        assert_eq!(
            image::image_dimensions(out.join(format!("{name}.png"))).unwrap(),
            (900, 560)
        );
        let (ok, err) = tack(&refs);
        assert!(ok, "{name}, again: {err}");
        // The second call reads the measurements back from the runs' logs (numbers equal to
        // the last digit or so: JSON's text form of an f64).
        assert!(
            same_numbers(&read(), &results),
            "{name}: something was retrained"
        );
    }
}

#[test]
fn experiment_annotations_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let out = dir.path().join("annotations");
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/shared-step3000.tack");
    let (ok, err) = tack(&[
        &os("experiment"),
        &os("annotations"),
        &os("--weights"),
        weights.as_os_str(),
        &os("--tasks"),
        &os("2"),
        &os("--out"),
        out.as_os_str(),
        &os("--max-roll"),
        &os("30"),
    ]);
    assert!(ok, "{err}");
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let counts = results["counts"].as_array().unwrap();
    let ls: Vec<u64> = counts
        .iter()
        .map(|c| c["annotations"].as_u64().unwrap())
        .collect();
    assert_eq!(ls, [1, 2, 3, 5, 8]);
    assert!(counts.iter().all(|c| c["adapt"]["count"] == 2));
    assert_eq!(
        image::image_dimensions(out.join("annotations.png")).unwrap(),
        (900, 560)
    );
    let command = std::fs::read_to_string(out.join("commands.txt")).unwrap();
    assert!(
        command.starts_with("tack experiment annotations"),
        "{command}"
    );
    let (ok, err) = tack(&[
        &os("experiment"),
        &os("annotations"),
        &os("--weights"),
        weights.as_os_str(),
        &os("--tasks"),
        &os("1"),
        &os("--out"),
        out.as_os_str(),
    ]);
    assert!(!ok && err.contains("at least 2"), "{err}");
    let same_weights = weights.to_str().unwrap();
    for (name, extra) in [
        ("embedding-map", vec!["--tasks", "2"]),
        ("interpolation", vec!["--tasks", "2"]),
        ("saliency", vec!["--tasks", "2"]),
        (
            "off-surface",
            vec!["--tasks", "2", "--trained-off-surface", same_weights],
        ),
    ] {
        let out = dir.path().join(name);
        let mut args = vec![
            os("experiment"),
            os(name),
            os("--weights"),
            weights.clone().into_os_string(),
            os("--out"),
            out.clone().into_os_string(),
            os("--figure-tasks"),
            os("1"),
        ];
        args.extend(extra.iter().map(|a| os(a)));
        let refs: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        let (ok, err) = tack(&refs);
        assert!(ok, "{name}: {err}");
        let results: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap())
                .unwrap();
        assert!(results.is_object(), "{name}");
        let (w, h) = image::image_dimensions(out.join(format!("{name}.png"))).unwrap();
        assert!(w > 100 && h > 100, "{name}: {w}×{h}");
    }
}

#[test]
fn data_preview_shows_the_realistic_options() {
    let dir = tempfile::tempdir().unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let photos = dir.path().join("photos");
    std::fs::create_dir(&photos).unwrap();
    image::RgbImage::from_fn(64, 48, |x, y| {
        image::Rgb([(x * 4) as u8, (y * 5) as u8, 90])
    })
    .save(photos.join("wall.png"))
    .unwrap();
    let grid = dir.path().join("grid.png");
    let (ok, err) = tack(&[
        &os("data"),
        &os("preview"),
        &os("--out"),
        grid.as_os_str(),
        &os("--tasks"),
        &os("2"),
        &os("--background"),
        &os("mixed"),
        &os("--backgrounds"),
        photos.as_os_str(),
        &os("--lighting"),
        &os("varied"),
        &os("--camera-effects"),
        &os("--shoe-width"),
        &os("0.2-0.9"),
        &os("--shoe-detail"),
        &os("sided"),
        &os("--keypoints-per-render"),
        &os("2"),
    ]);
    assert!(ok, "{err}");
    assert_eq!(
        image::image_dimensions(&grid).unwrap(),
        (2 * 8 * 162, 2 * 2 * 122)
    );
    let (ok, err) = tack(&[
        &os("data"),
        &os("preview"),
        &os("--out"),
        grid.as_os_str(),
        &os("--shoe-width"),
        &os("0.9-0.2"),
    ]);
    assert!(!ok && err.contains("expected LO-HI"), "{err}");
}

/// `tack eval-cameras` writes a rendered photo set with its true cameras; `tack cameras` on
/// those photos alone (no calibration) must give back cameras that agree with the truth, and
/// refuse photo sets that cannot have cameras.
#[test]
fn cameras_from_photos_match_the_rendered_truth_and_bad_sets_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let (ok, err) = tack(&[
        &os("eval-cameras"),
        &os("--sets"),
        &os("1"),
        &os("--out"),
        dir.path().as_os_str(),
        &os("--photos"),
    ]);
    assert!(ok, "{err}");
    let set = dir.path().join("set0");
    let photos: Vec<std::path::PathBuf> =
        (0..4).map(|i| set.join(format!("view{i}.png"))).collect();
    let estimate = dir.path().join("estimate.json");
    let (ok, out, err) = outcome(
        Command::new(env!("CARGO_BIN_EXE_tack"))
            .arg("cameras")
            .args(&photos)
            .arg("--out")
            .arg(&estimate)
            .arg("--verbose"),
    );
    assert!(ok, "{err}");
    let summary: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["units"], "arbitrary");
    // --verbose: every pair's check and the start, photos by file name.
    assert_eq!(err.matches("tack: pair ").count(), 6, "{err}");
    assert!(err.contains("tack: start: photos "), "{err}");
    assert!(err.contains(" (view0.png)"), "{err}");
    let truth = tack::calibration::load_calibration(&set.join("cameras.json")).unwrap();
    let found = tack::calibration::load_calibration(&estimate).unwrap();
    assert!(found.cameras.len() >= 3, "{summary}");
    let estimated: Vec<Option<Camera>> = truth
        .cameras
        .iter()
        .map(|t| found.get(&t.name).cloned())
        .collect();
    let truth: Vec<Camera> = truth.cameras.into_iter().map(|c| c.camera).collect();
    // PNGs carry no focal length: the default field of view, refined. Measured: median
    // 0.35°, worst pair 0.59°.
    let errors = tack::sfm::accuracy::pose_errors(&estimated, &truth);
    let median = tack::sfm::accuracy::median(&errors.rotation_deg).unwrap();
    assert!(
        median < 1.0 && errors.rotation_deg.iter().all(|&e| e < 1.5),
        "{:?}",
        errors.rotation_deg
    );
    // Metric: the toe and heel clicked in two photos each, at their true pixels (shoe.json),
    // scale the world to the shoe's true length. What is left is the estimate's own shape
    // error (its focal length is guessed): measured, camera distances 2.4 % long (median).
    let shoe: Value =
        serde_json::from_str(&std::fs::read_to_string(set.join("shoe.json")).unwrap()).unwrap();
    let click = |view: &str, point: &str| {
        let p = &shoe["pixels"][view][point];
        let path = set.join(view);
        format!("{}@{},{}", path.display(), p[0], p[1])
    };
    let length = format!("{}m", shoe["length_m"].as_f64().unwrap());
    let metric = dir.path().join("metric.json");
    let (ok, out, err) = outcome(
        Command::new(env!("CARGO_BIN_EXE_tack"))
            .arg("cameras")
            .args(&photos)
            .args(["--out".as_ref(), metric.as_os_str()])
            .args(["--shoe-length", &length])
            .args(["--toe", &click("view0.png", "toe")])
            .args(["--toe", &click("view1.png", "toe")])
            .args(["--heel", &click("view0.png", "heel")])
            .args(["--heel", &click("view2.png", "heel")]),
    );
    assert!(ok, "{err}");
    let summary: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["units"], "metres");
    assert_eq!(summary["scale"]["toe_from"]["by"], "clicks");
    let metric = tack::calibration::load_calibration(&metric).unwrap();
    let centre = |c: &Camera| c.world_from_camera.translation.vector;
    let mut ratios: Vec<f64> = Vec::new();
    for (i, a) in truth.iter().enumerate() {
        for (j, b) in truth.iter().enumerate().skip(i + 1) {
            let names = [format!("view{i}.png"), format!("view{j}.png")];
            if let (Some(ea), Some(eb)) = (metric.get(&names[0]), metric.get(&names[1])) {
                ratios.push((centre(ea) - centre(eb)).norm() / (centre(a) - centre(b)).norm());
            }
        }
    }
    let ratio = tack::sfm::accuracy::median(&ratios).unwrap();
    assert!((0.94..1.06).contains(&ratio), "{ratios:?}");
    let (ok, err) = tack(&[
        &os("cameras"),
        photos[0].as_os_str(),
        photos[1].as_os_str(),
        &os("--out"),
        dir.path().join("furlongs.json").as_os_str(),
        &os("--shoe-length"),
        &os("27 furlongs"),
        &os("--toe"),
        &os(&click("view0.png", "toe")),
        &os("--heel"),
        &os(&click("view0.png", "heel")),
    ]);
    assert!(!ok && err.contains("neither a length"), "{err}");
    assert!(!dir.path().join("furlongs.json").exists());

    // A phone photo held sideways: its pixels stored turned a quarter anticlockwise, and its
    // EXIF orientation (6: turn 90° clockwise to show) puts it upright again. It is read
    // upright, so it gets a 640×480 camera in the same place.
    let upright = image::open(&photos[1]).unwrap().to_rgb8();
    let mut jpeg = Vec::new();
    image::imageops::rotate270(&upright)
        .write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    // TIFF (little-endian, IFD at 8) with one entry, Orientation (0x0112) SHORT = 6, in an
    // APP1 segment after the start marker.
    let tiff = b"II*\0\x08\0\0\0\x01\0\x12\x01\x03\0\x01\0\0\0\x06\0\0\0\0\0\0\0";
    let app1 = [b"Exif\0\0".as_slice(), tiff].concat();
    let length = u16::try_from(app1.len() + 2).unwrap().to_be_bytes();
    let turned = dir.path().join("turned.jpg");
    std::fs::write(
        &turned,
        [&jpeg[..2], &[0xff, 0xe1], &length, &app1, &jpeg[2..]].concat(),
    )
    .unwrap();
    let turned_out = dir.path().join("turned.json");
    let (ok, _, err) = outcome(
        Command::new(env!("CARGO_BIN_EXE_tack"))
            .arg("cameras")
            .args([&photos[0], &turned, &photos[2], &photos[3]])
            .arg("--out")
            .arg(&turned_out),
    );
    assert!(ok, "{err}");
    let turned_cameras = tack::calibration::load_calibration(&turned_out).unwrap();
    let camera = turned_cameras
        .get("turned.jpg")
        .expect("the turned photo is placed");
    assert_eq!((camera.width, camera.height), (640, 480));
    let with_turned: Vec<Option<Camera>> = ["view0.png", "turned.jpg", "view2.png", "view3.png"]
        .iter()
        .map(|n| turned_cameras.get(n).cloned())
        .collect();
    let errors = tack::sfm::accuracy::pose_errors(&with_turned, &truth);
    let median = tack::sfm::accuracy::median(&errors.rotation_deg).unwrap();
    assert!(median < 3.0, "{:?}", errors.rotation_deg);

    // The same photo twice has no parallax; a photo of another set shares nothing.
    let other = dir.path().join("other");
    let (ok, err) = tack(&[
        &os("eval-cameras"),
        &os("--sets"),
        &os("1"),
        &os("--first"),
        &os("3"),
        &os("--out"),
        other.as_os_str(),
        &os("--photos"),
    ]);
    assert!(ok, "{err}");
    let copy = dir.path().join("copy.png");
    std::fs::copy(&photos[0], &copy).unwrap();
    for (pair, expected) in [
        ([photos[0].clone(), copy], "nearly the same place"),
        ([photos[0].clone(), other.join("set3/view3.png")], "share"),
    ] {
        let (ok, _, err) = outcome(
            Command::new(env!("CARGO_BIN_EXE_tack"))
                .arg("cameras")
                .args(&pair)
                .arg("--out")
                .arg(dir.path().join("refused.json")),
        );
        assert!(!ok && err.contains(expected), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    assert!(!dir.path().join("refused.json").exists());
    let (ok, err) = tack(&[
        &os("cameras"),
        photos[0].as_os_str(),
        &os("--out"),
        dir.path().join("one.json").as_os_str(),
    ]);
    assert!(!ok && err.contains("2"), "{err}");
}

/// Writes a `tack clip` with `args` into `dir`; its truth.json.
fn clip(dir: &Path, args: &[&str]) -> Value {
    let mut all = vec![std::ffi::OsString::from("clip"), "--out".into(), dir.into()];
    all.extend(args.iter().map(std::ffi::OsString::from));
    let refs: Vec<&std::ffi::OsStr> = all.iter().map(|a| a.as_os_str()).collect();
    let (ok, err) = tack(&refs);
    assert!(ok, "{err}");
    serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap()
}

/// `tack track --truth` of `video` with the keypoint clicked on the clip in `dir` (frame0.png)
/// where its truth puts the toe in the first frame, then `extra`.
fn track_clip(
    dir: &Path,
    truth: &Value,
    video: &Path,
    extra: &[&std::ffi::OsStr],
) -> (bool, String, String) {
    let [x, y] = [0, 1].map(|k| truth["track"][0]["pixel"][k].as_f64().unwrap());
    let mut keypoint = dir.join("frame0.png").into_os_string();
    keypoint.push(format!("@{x},{y}"));
    outcome(
        Command::new(env!("CARGO_BIN_EXE_tack"))
            .arg("track")
            .arg("--keypoint")
            .arg(&keypoint)
            .arg(video)
            .arg("--truth")
            .arg(dir.join("truth.json"))
            .args(extra),
    )
}

/// `tack track` follows the toe of `tack clip`'s rendered video, clicked on its first frame,
/// and says how far the track is from the truth; a file that is no video is refused.
#[test]
fn track_follows_a_clicked_point_through_a_clip() {
    let dir = tempfile::tempdir().unwrap();
    let truth = clip(dir.path(), &["--frames", "8"]);
    let out = dir.path().join("track.json");
    let run = |video: &Path| {
        track_clip(
            dir.path(),
            &truth,
            video,
            &["--out".as_ref(), out.as_os_str()],
        )
    };
    let (ok, stdout, stderr) = run(&dir.path().join("clip.y4m"));
    assert!(ok, "{stderr}");
    let accuracy: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(accuracy["frames"], 8, "{stdout}");
    // It follows the toe: a point anywhere else on the shoe would be several times further off
    // (the issue's 10 px bar is measured in the model card).
    let median = accuracy["median_px"].as_f64().unwrap();
    assert!(median <= 40.0, "{stdout}");
    let rows: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(rows.as_array().unwrap().len(), 8);
    // The click was on the first frame (saved as PNG): optical flow starts the track there,
    // not at the detector's point.
    let [x, y] = [0, 1].map(|k| truth["track"][0]["pixel"][k].as_f64().unwrap());
    let first = &rows[0];
    assert_eq!(first["followed"], true, "{first}");
    let (rx, ry) = (
        first["rawX"].as_f64().unwrap(),
        first["rawY"].as_f64().unwrap(),
    );
    assert!((rx - x).hypot(ry - y) < 0.5, "{first}");
    assert_eq!(rows[7]["frame"], 7);
    assert!(
        (rows[7]["t"].as_f64().unwrap() - 0.7).abs() < 1e-9,
        "{}",
        rows[7]
    );

    let (ok, _, stderr) = run(&dir.path().join("frame0.png"));
    assert!(!ok);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(stderr.contains("not a YUV4MPEG2"), "{stderr}");
}

/// `tack clip --away N` films a shoe that leaves the frame for N frames and comes back, and
/// `tack track --truth` counts those frames and says how the track did there.
#[test]
fn track_reports_the_frames_a_leaving_shoe_is_away() {
    let dir = tempfile::tempdir().unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let truth = clip(
        dir.path(),
        &["--frames", "24", "--away", "8", "--size", "160x120"],
    );
    let away: Vec<bool> = truth["track"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| !p["shoe_in_frame"].as_bool().unwrap())
        .collect();
    // The 8 middle frames look away (the shoe may leave during the pan too), the ends not.
    let count = away.iter().filter(|&&a| a).count();
    assert!(away[8..16].iter().all(|&a| a), "{away:?}");
    assert!(!away[0] && !away[23], "{away:?}");
    let (ok, stdout, stderr) = track_clip(dir.path(), &truth, &dir.path().join("clip.y4m"), &[]);
    assert!(ok, "{stderr}");
    let accuracy: Value = serde_json::from_str(stdout.trim().lines().last().unwrap()).unwrap();
    assert_eq!(accuracy["absent_frames"], count, "{stdout}");
    // Issue 42's bar: "not found" in at least 90 % of the frames without the shoe (the flow
    // loses the toe as it leaves, and nothing in the room looks like it).
    let not_found = accuracy["not_found_absent"].as_u64().unwrap();
    assert!(
        not_found as f64 >= 0.9 * count as f64 && not_found <= count as u64,
        "{stdout}"
    );
    assert!(accuracy.get("reacquired_after").is_some(), "{stdout}");

    // Too short a clip for its frames away is refused in one line.
    let (ok, err) = tack(&[
        &os("clip"),
        &os("--out"),
        dir.path().as_os_str(),
        &os("--frames"),
        &os("12"),
        &os("--away"),
        &os("8"),
    ]);
    assert!(!ok && err.contains("at least 18 frames"), "{err}");
}

/// `tack shoes` finds a real scanned shoe rendered whole in the frame, where its pixels are
/// (the render's background is black), finds none in a flat grey photo, and refuses what is
/// not an image in one line.
#[test]
fn shoes_are_found_where_the_scanned_shoe_is_and_nowhere_in_grey() {
    let dir = tempfile::tempdir().unwrap();
    let os = |s: &str| std::ffi::OsString::from(s);
    let shoe = dir.path().join("shoe.png");
    // Seed 3 shows the whole shoe from the side (seeds 0–7 were tried: the detector's best box
    // is right in 4 of them; the others cut the shoe at the frame or show its sole).
    let (ok, err) = tack(&[
        &os("render"),
        &os("--mesh"),
        &os(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/scans/materials-variants-shoe-street"
        )),
        &os("--out"),
        shoe.as_os_str(),
        &os("--seed"),
        &os("3"),
        &os("--width"),
        &os("640"),
        &os("--height"),
        &os("480"),
    ]);
    assert!(ok, "{err}");
    let grey = dir.path().join("grey.png");
    image::RgbImage::from_pixel(400, 300, image::Rgb([128, 128, 128]))
        .save(&grey)
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_tack"))
        .args([&os("shoes"), &os("--min-score"), &os("0.1")])
        .args([shoe.as_os_str(), grey.as_os_str()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let found: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rgb = image::open(&shoe).unwrap().to_rgb8();
    let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
    for (x, y, p) in rgb.enumerate_pixels() {
        if p.0.iter().map(|&c| u32::from(c)).sum::<u32>() > 30 {
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
    }
    let truth = [x0, y0, x1, y1].map(f64::from);
    let best: Vec<f64> = found[0]["shoes"][0]["box"]
        .as_array()
        .expect("a shoe found")
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let inter = (truth[2].min(best[2]) - truth[0].max(best[0])).max(0.0)
        * (truth[3].min(best[3]) - truth[1].max(best[1])).max(0.0);
    let area = |b: &[f64]| (b[2] - b[0]) * (b[3] - b[1]);
    let iou = inter / (area(&truth) + area(&best) - inter);
    assert!(
        iou > 0.8,
        "box {best:?} against the shoe's {truth:?}: IoU {iou}"
    );
    assert_eq!(found[1]["shoes"].as_array().unwrap().len(), 0, "{found}");

    let text = dir.path().join("notes.png");
    std::fs::write(&text, "not an image").unwrap();
    let (ok, err) = tack(&[&os("shoes"), text.as_os_str()]);
    assert!(
        !ok && err.lines().count() == 1 && err.contains("notes.png"),
        "{err}"
    );
    // eval-shoes' judges of the network's own boxes say they need its weights.
    for judge in ["--tiles", "--correlation=0.3"] {
        let (ok, err) = tack(&[&os("eval-shoes"), &os("--tasks"), &os("1"), &os(judge)]);
        assert!(!ok && err.contains("--weights"), "{judge}: {err}");
    }
}

/// A whole photo (a side over 1000 px) is cropped around its shoe by default, as the page does,
/// and `--no-crop` looks at it whole; both find the click in its own photo.
#[test]
fn detect_crops_whole_photos_unless_told_not_to() {
    let dir = tempfile::tempdir().unwrap();
    let photo = dir.path().join("photo.png");
    let (ok, err) = tack(&[
        "render".as_ref(),
        "--mesh".as_ref(),
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/scans/materials-variants-shoe-street"
        )
        .as_ref(),
        "--out".as_ref(),
        photo.as_os_str(),
        "--seed".as_ref(),
        "3".as_ref(),
        "--width".as_ref(),
        "1200".as_ref(),
        "--height".as_ref(),
        "900".as_ref(),
    ]);
    assert!(ok, "{err}");
    // A pixel on the shoe (seed 3 shows it from the side, across x 650–1060, y 120–300).
    let mut annotate = photo.clone().into_os_string();
    annotate.push("@850,210");
    for (extra, cropped) in [(None, true), (Some("--no-crop"), false)] {
        let mut command = Command::new(env!("CARGO_BIN_EXE_tack"));
        command
            .arg("detect")
            .arg("--annotate")
            .arg(&annotate)
            .arg(&photo);
        command.args(extra);
        let (ok, stdout, stderr) = outcome(&mut command);
        assert!(ok, "{stderr}");
        assert_eq!(stderr.contains("whole photos"), cropped, "{stderr}");
        let out: Value = serde_json::from_str(&stdout).unwrap();
        let d = &out["detections"][0];
        let off = (d["x"].as_f64().unwrap() - 850.0).hypot(d["y"].as_f64().unwrap() - 210.0);
        assert!(off < 60.0, "{extra:?}: {off} px from the click");
    }
}
