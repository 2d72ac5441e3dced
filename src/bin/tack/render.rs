//! `tack render`: one mesh from a random view, to look at a mesh the way the sampler sees it.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use tack::data::load::load_mesh;
use tack::data::preview::view_image;
use tack::data::task::{TaskConfig, TaskSampler};

/// Options of `tack render`.
#[derive(Args)]
pub struct RenderArgs {
    /// Mesh file or folder (e.g. a Google Scanned Objects model folder).
    #[arg(long)]
    mesh: PathBuf,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the view.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image width.
    #[arg(long, default_value_t = 320)]
    width: usize,
    /// Image height.
    #[arg(long, default_value_t = 240)]
    height: usize,
}

/// Runs `tack render`.
pub fn run(args: &RenderArgs) -> Result<()> {
    let loaded = load_mesh(&args.mesh)?;
    crate::warn_all(&loaded.warnings);
    let config = TaskConfig {
        width: args.width,
        height: args.height,
        conditioning_views: 1,
        validation_views: 0,
        pad: 0,
        ..TaskConfig::default()
    };
    let sampler = TaskSampler::new(config, vec![loaded.mesh])?;
    let task = sampler.sample(args.seed)?;
    view_image(&task.views[0])
        .save(&args.out)
        .with_context(|| format!("{}: cannot write", args.out.display()))?;
    eprintln!("tack: wrote {}", args.out.display());
    Ok(())
}
