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
    let tiny = [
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
        "4",
        "--checkpoint-every",
        "2",
        "--split",
        "eval",
    ];
    let mut args = os(&["train", "--out", run_s, "--stop-at", "2"]);
    args.extend(os(&tiny));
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
        out.contains("task adaptation") && out.contains("autoencoder"),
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
