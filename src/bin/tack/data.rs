//! `tack data`: look at the synthetic training data and measure how fast it is made.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;

use tack::data::preview::task_grid;
use tack::data::source::DataSource;

/// The subcommands of `tack data`.
#[derive(Subcommand)]
pub enum DataCommand {
    /// Write a PNG grid of tasks: each view with its target heatmap (blue) and keypoint (white
    /// cross, red when occluded), followed by its mask.
    Preview {
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Seed of the first task.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Number of tasks (rows).
        #[arg(long, default_value_t = 6)]
        tasks: u64,
        #[command(flatten)]
        data: DataSource,
    },
    /// Measure how many frames per second the task generator makes at 160×120.
    Bench {
        /// Number of tasks (4 views each) per measurement.
        #[arg(long, default_value_t = 64)]
        tasks: u64,
        #[command(flatten)]
        data: DataSource,
    },
}

/// Runs `tack data …`.
pub fn run(command: &DataCommand) -> Result<()> {
    match command {
        DataCommand::Preview {
            out,
            seed,
            tasks,
            data,
        } => preview(out, *seed, *tasks, data),
        DataCommand::Bench { tasks, data } => bench(*tasks, data),
    }
}

fn preview(out: &std::path::Path, seed: u64, tasks: u64, data: &DataSource) -> Result<()> {
    if !(1..=64).contains(&tasks) {
        bail!("--tasks must be 1 to 64");
    }
    let (sampler, _) = crate::sampler_of(data)?;
    let drawn = sampler.sample_many(seed..seed + tasks)?;
    task_grid(&drawn, 2)
        .save(out)
        .with_context(|| format!("{}: cannot write", out.display()))?;
    eprintln!("tack: wrote {} ({} tasks)", out.display(), drawn.len());
    Ok(())
}

/// Frames per second of the sampler of `data`: one task after another on one thread, then all
/// at once on every thread (as training's task stream makes them). With several keypoints per
/// render the frames counted are the tasks' views, made from fewer renders.
fn bench(tasks: u64, data: &DataSource) -> Result<()> {
    if tasks == 0 {
        bail!("--tasks must be positive");
    }
    let (sampler, _) = crate::sampler_of(data)?;
    let views = tasks * sampler.config().conditioning_views as u64
        + tasks * sampler.config().validation_views as u64;
    // Warm up caches and the thread pool.
    sampler.sample_many(0..4)?;
    let start = std::time::Instant::now();
    let per_render = sampler.config().keypoints_per_render as u64;
    for first in (0..tasks).step_by(per_render as usize) {
        sampler.sample_many(first..(first + per_render).min(tasks))?;
    }
    let serial = start.elapsed().as_secs_f64();
    let start = std::time::Instant::now();
    sampler.sample_many(0..tasks)?;
    let parallel = start.elapsed().as_secs_f64();
    println!(
        "{{\"tasks\":{tasks},\"frames\":{views},\"frames_per_s_1_thread\":{:.1},\"frames_per_s_all_threads\":{:.1},\"threads\":{}}}",
        views as f64 / serial,
        views as f64 / parallel,
        rayon::current_num_threads()
    );
    Ok(())
}
