//! `tack study-plot`: the learning-efficiency study's figure from the runs' `evals.jsonl` logs
//! (`scripts/study`).

use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};
use clap::Args;

use tack::train::study::{plot_study, read_study};

/// Options of `tack study-plot`.
#[derive(Args)]
pub struct StudyPlotArgs {
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// The target error drawn as a dotted line, pixels.
    #[arg(long, default_value_t = 6.0)]
    bar_px: f64,
    /// The line under the title: budget and hardware.
    #[arg(long, default_value = "")]
    note: String,
    /// One evals.jsonl per variant.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
}

/// Runs `tack study-plot`.
pub fn run(args: &StudyPlotArgs) -> Result<()> {
    let variants = args
        .logs
        .iter()
        .map(|path| {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read", path.display()))?;
            read_study(&path.display().to_string(), &text).map_err(|e| anyhow!(e))
        })
        .collect::<Result<Vec<_>>>()?;
    plot_study(&variants, args.bar_px, &args.note, &args.out).map_err(|e| anyhow!(e))?;
    eprintln!("tack: wrote {}", args.out.display());
    Ok(())
}
