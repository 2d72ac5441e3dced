//! `tack clip`: a rendered video with a known keypoint track, for the page's webcam tests
//! (Chromium's fake camera plays `.y4m`) and `scripts/bench-web.mjs --track`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use tack::data::clip::{ClipConfig, clip};
use tack::io::atomic::write_atomically;
use tack::io::y4m;

/// Options of `tack clip`.
#[derive(Args)]
pub struct ClipArgs {
    /// Output folder: clip.y4m, frame0.png (the first frame, to annotate) and truth.json.
    #[arg(long)]
    out: PathBuf,
    /// Which clip (evaluation shoe and room).
    #[arg(long, default_value_t = 0)]
    index: u64,
    /// Frames.
    #[arg(long, default_value_t = 60)]
    frames: usize,
    /// Frames per second the .y4m says it plays at.
    #[arg(long, default_value_t = 10)]
    fps: u32,
    /// Frame size, WIDTHxHEIGHT (even sides).
    #[arg(long, default_value = "320x240")]
    size: String,
    /// Frames in the clip's middle during which the camera looks away from the shoe (it pans
    /// there and back over 4 frames on each side): the leave-and-return clip. 0: none.
    #[arg(long, default_value_t = 0)]
    away: usize,
}

/// Runs `tack clip`.
pub fn run(args: &ClipArgs) -> Result<()> {
    let (width, height) = crate::parse_size(&args.size)?;
    if width % 2 == 1 || height % 2 == 1 || args.fps == 0 {
        anyhow::bail!("--size needs even sides and --fps a positive rate");
    }
    let config = ClipConfig {
        frames: args.frames,
        width: width as u32,
        height: height as u32,
        away_frames: args.away,
        ..ClipConfig::default()
    };
    let bar = indicatif::ProgressBar::new(1).with_message("rendering");
    bar.enable_steady_tick(std::time::Duration::from_millis(200));
    let c = clip(args.index, &config)?;
    bar.finish_and_clear();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;
    let mut video = y4m::header(width, height, args.fps).into_bytes();
    for frame in &c.frames {
        video.extend(y4m::frame(&frame.rgb, width, height));
    }
    let write = |name: &str, bytes: &[u8]| {
        let path = args.out.join(name);
        write_atomically(&path, bytes).with_context(|| format!("{}: cannot write", path.display()))
    };
    write("clip.y4m", &video)?;
    let mut png = Vec::new();
    c.frames[0]
        .picture()
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    write("frame0.png", &png)?;
    let truth = serde_json::json!({
        "fps": args.fps,
        "width": width,
        "height": height,
        "keypoint": [c.keypoint.x, c.keypoint.y, c.keypoint.z],
        "track": c.track,
    });
    write(
        "truth.json",
        serde_json::to_string_pretty(&truth)?.as_bytes(),
    )?;
    eprintln!(
        "tack: wrote {} frames of {width}×{height} at {} fps to {}",
        c.frames.len(),
        args.fps,
        args.out.display()
    );
    Ok(())
}
