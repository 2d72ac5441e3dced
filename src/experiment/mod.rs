//! The paper's experiments (Section IV and the appendix), rerun at this machine's scale (native
//! only). `tack experiment NAME` runs one into a folder: `results.json` with every number, a
//! figure drawn by the tool ([`crate::chart::Chart`]), and `commands.txt` with the command that made
//! them. Each experiment is a module with a `run` function and a result type that draws its
//! chart; the command line only loads weights and data and writes the files.

pub mod ablation;
pub mod annotations;
pub mod embedding_map;
pub mod interpolation;
pub mod off_surface;
pub mod saliency;

use std::path::Path;

use serde::Serialize;

use crate::io::atomic::write_atomically;

/// Writes an experiment's `results.json` and `commands.txt` into `dir` (created if needed).
pub fn write_outputs(dir: &Path, results: &impl Serialize, command: &str) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let json = serde_json::to_vec_pretty(results).map_err(std::io::Error::other)?;
    write_atomically(&dir.join("results.json"), &json)?;
    write_atomically(&dir.join("commands.txt"), format!("{command}\n").as_bytes())
}

/// A small seeded detector for the experiments' tests, with an MLP wide enough that the
/// embedding varies with the input.
#[cfg(test)]
pub(crate) fn test_detector() -> crate::detect::Detector {
    let dev = burn::tensor::Device::flex();
    dev.seed(11);
    let config = crate::model::tests::tiny_config().with_mlp_hidden(32);
    crate::detect::Detector::new(
        config.init(&dev).expect("a valid config"),
        config,
        crate::model::weights::WeightsMeta::default(),
        dev,
        "flex",
    )
}
