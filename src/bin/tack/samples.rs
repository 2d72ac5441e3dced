//! `tack samples`: the demo page's sample scenes, rendered by this project's own renderer.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;

use tack::calibration::to_tack_json;
use tack::data::photo_set::{PhotoSetConfig, photo_set};
use tack::data::preview::plain_image;
use tack::data::scene::scene;
use tack::data::shoe::Split;
use tack::io::atomic::write_atomically;

use crate::cameras::{PhotoFormat, save_set};

/// Options of `tack samples`.
#[derive(Args)]
pub struct SamplesArgs {
    /// Output folder (the page reads www/samples).
    #[arg(long, default_value = "www/samples")]
    out: PathBuf,
    /// Number of scenes (one per evaluation shoe).
    #[arg(long, default_value_t = 3)]
    scenes: u64,
}

fn write(path: PathBuf, bytes: &[u8]) -> Result<()> {
    write_atomically(&path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}

/// Runs `tack samples`.
pub fn run(args: &SamplesArgs) -> Result<()> {
    let (out, scenes) = (args.out.as_path(), args.scenes);
    if !(1..=Split::Eval.len()).contains(&scenes) {
        bail!("--scenes must be 1 to {}", Split::Eval.len());
    }
    let mut index = Vec::new();
    for i in 0..scenes {
        index.push(write_scene(out, i)?);
    }
    index.extend(write_photos(out, 0)?);
    let text = serde_json::to_string_pretty(&serde_json::json!({ "scenes": index }))?;
    write(out.join("index.json"), text.as_bytes())?;
    eprintln!(
        "tack: wrote {scenes} scenes, a photo set without calibration and its room to {}",
        out.display()
    );
    Ok(())
}

/// Writes photo set `i` (4 photos 640×480 of a held-out shoe on a patterned floor, as JPEG, as
/// a phone takes them) into `photos{i}` under `out`: the page's sample without a calibration,
/// for "Estimate cameras". Its true cameras and shoe (cameras.json, shoe.json) are for the
/// tests, and so is a fifth photo, `view4.jpg`, of the room alone from the first one's place
/// (a photo with no shoe). Its two index.json entries: the four photos without cameras, and
/// `room{i}`, three of them and the room's photo with their true cameras, where the room's
/// says "not found" and the point is triangulated from the others.
fn write_photos(out: &Path, i: u64) -> Result<[serde_json::Value; 2]> {
    let config = PhotoSetConfig {
        views: 4,
        away: 1,
        ..PhotoSetConfig::default()
    };
    let set = photo_set(i, &config)?;
    let name = format!("photos{i}");
    let files = save_set(&out.join(&name), &set, PhotoFormat::Jpeg)?;
    let views = |k: &[usize]| -> Vec<String> {
        k.iter().map(|&k| format!("{name}/{}", files[k])).collect()
    };
    Ok([
        serde_json::json!({
            "name": name,
            "shoe": "photos of a held-out shoe, no calibration",
            "views": views(&[0, 1, 2, 3]),
            "cameras": null,
            "truth": format!("{name}/shoe.json"),
            "trueCameras": format!("{name}/cameras.json"),
        }),
        serde_json::json!({
            "name": format!("room{i}"),
            "shoe": "three of those photos and one of the room without the shoe, with their cameras",
            "views": views(&[0, 1, 2, config.views]),
            "cameras": format!("{name}/cameras.json"),
            "truth": format!("{name}/shoe.json"),
        }),
    ])
}

/// Writes scene `i` into its folder under `out`; its entry of index.json.
fn write_scene(out: &Path, i: u64) -> Result<serde_json::Value> {
    let s = scene(i)?;
    let name = format!("scene{i}");
    let dir = out.join(&name);
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let mut views = Vec::new();
    for (k, v) in s.views.iter().enumerate() {
        let file = format!("view{k}.png");
        let mut png = Vec::new();
        plain_image(v).write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        write(dir.join(&file), &png)?;
        views.push(format!("{name}/{file}"));
    }
    write(
        dir.join("cameras.json"),
        to_tack_json(&s.calibration).as_bytes(),
    )?;
    write(
        dir.join("truth.json"),
        serde_json::to_string_pretty(&s.truth)?.as_bytes(),
    )?;
    Ok(serde_json::json!({
        "name": name,
        "shoe": format!("evaluation shoe {i}"),
        "views": views,
        "cameras": format!("{name}/cameras.json"),
        "truth": format!("{name}/truth.json"),
    }))
}
