//! `tack train` and `tack eval` end to end: the real binary trains a tiny model, resumes it,
//! and evaluates the weights on procedural and on loaded meshes.

use std::ffi::OsString;
use std::process::Command;

use serde_json::Value;

fn tack(args: &[OsString]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tack"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn os(parts: &[&str]) -> Vec<OsString> {
    parts.iter().map(OsString::from).collect()
}

#[test]
fn train_resume_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let run_s = run.to_str().unwrap();
    let mut args = tiny_run(&run, 4, 2);
    args.extend(os(&["--stop-at", "2"]));
    let (ok, _, err) = tack(&args);
    assert!(ok, "{err}");
    assert!(err.contains("at step 2/4"), "{err}");
    // Resuming with other options is refused; plain resume finishes the run.
    let (ok, _, err) = tack(&os(&["train", "--out", run_s, "--resume", "--steps", "9"]));
    assert!(!ok && err.contains("--resume continues"), "{err}");
    let (ok, _, err) = tack(&os(&["train", "--out", run_s, "--resume"]));
    assert!(ok, "{err}");
    assert!(err.contains("at step 4/4"), "{err}");
    // Starting over in the same folder is refused.
    let (ok, _, err) = tack(&args);
    assert!(!ok && err.contains("already holds a run"), "{err}");

    let weights = run.join("latest.tack");
    let figure = dir.path().join("eval.png");
    let (ok, out, err) = tack(&os(&[
        "eval",
        "--weights",
        weights.to_str().unwrap(),
        "--tasks",
        "3",
        "--json",
        "--figure",
        figure.to_str().unwrap(),
    ]));
    assert!(ok, "{err}");
    let report: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(report["tasks"], 3);
    assert!(report["adapt_rms_px"].as_f64().unwrap() > 0.0);
    assert!(report["autoenc_rms_px"].as_f64().unwrap() > 0.0);
    assert_eq!(report["adapt"]["count"], 3);
    assert_eq!(report["autoenc"]["count"], 9);
    // Each novel view's score against its presence (every one shows the point here) and
    // against its visibility.
    let count =
        |curve: &Value| curve["positive"].as_u64().unwrap() + curve["negative"].as_u64().unwrap();
    let (found, sight) = (&report["found"], &report["in_sight"]);
    assert_eq!((count(found), found["negative"].as_u64()), (3, Some(0)));
    assert_eq!(count(sight), 3);
    assert!((0.0..=1.0).contains(&sight["auc"].as_f64().unwrap()));
    // 3 tasks × 4 views of 160×120 with 2 px gaps, scaled 2×.
    assert_eq!(
        image::image_dimensions(&figure).unwrap(),
        (2 * 4 * 162, 2 * 3 * 122)
    );

    // Real meshes: a folder with one object in the Google Scanned Objects layout.
    let meshes = dir.path().join("meshes");
    std::fs::create_dir_all(meshes.join("wedge/meshes")).unwrap();
    std::fs::write(
        meshes.join("wedge/meshes/model.obj"),
        "v 0 0 0\nv 0.3 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n",
    )
    .unwrap();
    let (ok, out, err) = tack(&os(&[
        "eval",
        "--weights",
        weights.to_str().unwrap(),
        "--tasks",
        "2",
        "--annotations",
        "2",
        "--meshes",
        meshes.to_str().unwrap(),
        "--figure",
        figure.to_str().unwrap(),
    ]));
    assert!(ok, "{err}");
    assert!(
        out.contains("task adaptation")
            && out.contains("autoencoder")
            && out.contains("score as \"point here\"")
            && out.contains("score as \"point in sight\""),
        "{out}"
    );

    // Damaged weights are refused with a reason.
    let bad = dir.path().join("bad.tack");
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() - 10]).unwrap();
    let (ok, _, err) = tack(&os(&[
        "eval",
        "--weights",
        bad.to_str().unwrap(),
        "--tasks",
        "1",
    ]));
    assert!(!ok && err.contains("truncated"), "{err}");
    std::fs::write(&bad, b"not weights").unwrap();
    let (ok, _, err) = tack(&os(&[
        "eval",
        "--weights",
        bad.to_str().unwrap(),
        "--tasks",
        "1",
    ]));
    assert!(!ok && err.contains("not a tack weights file"), "{err}");
}

#[test]
fn a_visibility_head_trains_and_eval_writes_its_found_threshold() {
    // A tiny pretrained-trunk run with a presence head; `tack eval --set-found-threshold` on
    // tasks where half the novel views lack the point then writes into the weights exactly
    // the threshold its report chose, or, when none reaches the precision, says so and leaves
    // the file as it was.
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let (ok, _, err) = tack(&os(&[
        "train",
        "--out",
        run.to_str().unwrap(),
        "--trunk",
        "objectron",
        "--width",
        "64",
        "--height",
        "48",
        "--base-channels",
        "8",
        "--batch",
        "2",
        "--steps",
        "2",
        "--split",
        "eval",
        "--visibility",
        "--novel-views",
        "2",
        "--annotate-in-sight",
    ]));
    assert!(ok, "{err}");
    // The data options reach the run's config, the number of novel views among them.
    let config: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["data"]["validation_views"], 2);
    assert_eq!(config["data"]["annotate_in_sight"], true);
    let weights = run.join("latest.tack");
    let before = std::fs::read(&weights).unwrap();
    let figure = dir.path().join("eval.png");
    let eval = |extra: &[&str]| {
        let mut a = os(&[
            "eval",
            "--weights",
            weights.to_str().unwrap(),
            "--tasks",
            "12",
            "--json",
            "--figure",
            figure.to_str().unwrap(),
        ]);
        a.extend(os(extra));
        tack(&a)
    };
    let (ok, out, err) = eval(&["--set-found-threshold", "--absent-share", "0.5"]);
    let report: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(report["found_from"], "presence");
    // Every novel view is counted by the presence test, once.
    let found = &report["found"];
    assert_eq!(
        found["positive"].as_u64().unwrap() + found["negative"].as_u64().unwrap(),
        12
    );
    assert_eq!(
        found["negative"].as_u64().unwrap(),
        report["absent"].as_u64().unwrap()
    );
    // The in-sight test where the detection is right counts a subset of the in-sight test's
    // views: those that show the point.
    let views =
        |curve: &Value| curve["positive"].as_u64().unwrap() + curve["negative"].as_u64().unwrap();
    assert_eq!(
        views(&report["in_sight"]),
        found["positive"].as_u64().unwrap()
    );
    assert!(views(&report["in_sight_where_right"]) <= views(&report["in_sight"]));
    let (config, meta) =
        tack::model::weights::read_header(&std::fs::read(&weights).unwrap()).unwrap();
    assert!(config.visibility);
    match report["found"]["threshold"]["threshold"].as_f64() {
        Some(t) => {
            assert!(ok, "{err}");
            assert_eq!(meta.found_threshold, Some(t));
        }
        None => {
            assert!(!ok && err.contains("no presence threshold"), "{err}");
            assert_eq!(std::fs::read(&weights).unwrap(), before);
        }
    }
    // At a recall instead: the most precise threshold that calls at least that share found,
    // from the curve the report gives; the hidden probability is reported only where it
    // reached the bar.
    let (ok, out, err) = eval(&[
        "--set-found-threshold",
        "--found-recall",
        "0.9",
        "--absent-share",
        "0.5",
    ]);
    assert!(ok, "{err}");
    let report: Value = serde_json::from_str(&out).unwrap();
    let chosen = report["found"]["curve"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|o| o["recall"].as_f64().unwrap() >= 0.9)
        .map(|o| {
            (
                o["precision"].as_f64().unwrap(),
                o["threshold"].as_f64().unwrap(),
            )
        })
        .max_by(|a, b| a.partial_cmp(b).unwrap())
        .unwrap();
    let (_, meta) = tack::model::weights::read_header(&std::fs::read(&weights).unwrap()).unwrap();
    assert_eq!(meta.found_threshold, Some(chosen.1));
    assert_eq!(
        meta.reports_hidden,
        report["in_sight"]["auc"].as_f64().unwrap() >= 0.85
    );
    let (ok, _, err) = eval(&["--set-found-threshold", "--found-recall", "1.5"]);
    assert!(!ok && err.contains("--found-recall"), "{err}");

    // Weights without a head have no presence to threshold.
    let plain = dir.path().join("plain");
    let (ok, _, err) = tack(&tiny_run(&plain, 1, 1));
    assert!(ok, "{err}");
    let plain = plain.join("latest.tack");
    let (ok, _, err) = tack(&os(&[
        "eval",
        "--weights",
        plain.to_str().unwrap(),
        "--tasks",
        "1",
        "--set-found-threshold",
    ]));
    assert!(
        !ok && err.contains("needs weights with a visibility head"),
        "{err}"
    );
}

/// `tack train` options of a tiny run in `out`: `steps` steps, a checkpoint every `every`.
fn tiny_run(out: &std::path::Path, steps: u64, every: u64) -> Vec<OsString> {
    let (steps, every) = (steps.to_string(), every.to_string());
    os(&[
        "train",
        "--out",
        out.to_str().unwrap(),
        "--width",
        "40",
        "--height",
        "30",
        "--base-channels",
        "4",
        "--stages",
        "2",
        "--max-channels",
        "8",
        "--batch",
        "2",
        "--steps",
        &steps,
        "--checkpoint-every",
        &every,
        "--split",
        "eval",
    ])
}

/// What a weights file's network computes on a fixed input: equal exactly when the parameters
/// are (the file's bytes also hold the run's folder and random parameter ids).
fn parameters(path: &std::path::Path) -> Vec<f32> {
    use burn::tensor::{Device, Tensor, TensorData};
    let dev = Device::flex();
    let bytes = std::fs::read(path).unwrap();
    let (model, _, _) = tack::model::weights::from_bytes(&bytes, &dev).unwrap();
    let wave = |n: usize, f: f32| -> Vec<f32> {
        (0..n).map(|i| 0.5 + 0.5 * (i as f32 * f).sin()).collect()
    };
    let images = Tensor::<4>::from_data(
        TensorData::new(wave(3 * 30 * 40, 0.37), [1, 3, 30, 40]),
        &dev,
    );
    let targets =
        Tensor::<4>::from_data(TensorData::new(wave(30 * 40, 0.11), [1, 1, 30, 40]), &dev);
    let embedding = model.encode(images.clone(), targets);
    let mut out: Vec<f32> = embedding.clone().into_data().try_to_vec().unwrap();
    out.extend(
        model
            .decode(embedding, images)
            .heatmap
            .into_data()
            .try_to_vec::<f32>()
            .unwrap(),
    );
    out
}

/// An uninterrupted tiny run of `steps` steps in `dir/whole`, and the checkpoints folder of a
/// second run in `dir/name`, made so that a test can tamper with it first: (whole, second,
/// second's checkpoints).
fn uninterrupted_and(
    dir: &std::path::Path,
    name: &str,
    steps: u64,
) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    let (whole, second) = (dir.join("whole"), dir.join(name));
    let (ok, _, err) = tack(&tiny_run(&whole, steps, 2));
    assert!(ok, "{err}");
    let checkpoints = second.join("checkpoints");
    std::fs::create_dir_all(&checkpoints).unwrap();
    (whole, second, checkpoints)
}

/// Resumes the run in `out` to its end.
fn finish(out: &std::path::Path) {
    let (ok, _, err) = tack(&os(&["train", "--out", out.to_str().unwrap(), "--resume"]));
    assert!(ok, "{err}");
}

#[test]
fn training_killed_at_any_moment_resumes_to_the_uninterrupted_parameters() {
    use std::process::Stdio;
    use std::time::Duration;
    let dir = tempfile::tempdir().unwrap();
    let (whole, killed, checkpoints) = uninterrupted_and(dir.path(), "killed", 12);
    // Killed inside a checkpoint write: the checkpoint of step 4 goes into a named pipe that
    // takes a few kilobytes and then stops reading, so the writer is stuck mid-file when
    // SIGKILL comes; what the pipe took is left as the torn temporary a crash leaves.
    let torn = checkpoints.join("step-00000004.ckpt.tmp");
    assert!(
        Command::new("mkfifo")
            .arg(&torn)
            .status()
            .unwrap()
            .success()
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_tack"))
        .args(tiny_run(&killed, 12, 2))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut head = vec![0u8; 4096];
    {
        use std::io::Read;
        // Opening the pipe's reading end waits for the trainer to open its writing end.
        let mut pipe = std::fs::File::open(&torn).unwrap();
        pipe.read_exact(&mut head).unwrap();
        child.kill().unwrap();
        child.wait().unwrap();
    }
    std::fs::remove_file(&torn).unwrap();
    std::fs::write(&torn, &head).unwrap();
    assert!(!checkpoints.join("step-00000004.ckpt").exists());

    // Then killed at moments drawn from a fixed seed, resuming each time.
    let mut seed = 0x9E37_79B9_7F4A_7C15u64;
    for _ in 0..4 {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        let mut child = Command::new(env!("CARGO_BIN_EXE_tack"))
            .args(os(&[
                "train",
                "--out",
                killed.to_str().unwrap(),
                "--resume",
            ]))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(200 + seed % 1500));
        let _ = child.kill();
        child.wait().unwrap();
    }
    finish(&killed);
    assert_eq!(
        parameters(&killed.join("latest.tack")),
        parameters(&whole.join("latest.tack")),
        "the killed and resumed run ended with other parameters"
    );
}

#[test]
fn a_full_disk_during_a_checkpoint_keeps_the_previous_one_and_says_why() {
    // The checkpoint of step 4 is written where every write fails with ENOSPC (/dev/full, as a
    // full disk does): the run stops with the reason, the checkpoint of step 2 stays, and the
    // run resumes from it to the uninterrupted run's parameters.
    let dir = tempfile::tempdir().unwrap();
    let (whole, full, checkpoints) = uninterrupted_and(dir.path(), "full", 6);
    let doomed = checkpoints.join("step-00000004.ckpt.tmp");
    std::os::unix::fs::symlink("/dev/full", &doomed).unwrap();
    let (ok, _, err) = tack(&tiny_run(&full, 6, 2));
    assert!(!ok, "a failed checkpoint write must fail the run");
    assert!(
        err.contains("step-00000004.ckpt") && err.to_lowercase().contains("no space left"),
        "{err}"
    );
    assert!(checkpoints.join("step-00000002.ckpt").exists());
    std::fs::remove_file(&doomed).unwrap();
    finish(&full);
    assert_eq!(
        parameters(&full.join("latest.tack")),
        parameters(&whole.join("latest.tack"))
    );
}
