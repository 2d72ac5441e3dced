//! JSON Lines logs (one JSON object per line, appended as work goes): training metrics and the
//! experiments' measurements. A process killed mid-append leaves at most a torn last line, which
//! reading skips, so a log is always readable and a resumed job redoes only the lost entry.

use std::io::Write;
use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Appends `entry` as one line (the file is created if needed).
pub fn append<T: Serialize>(path: &Path, entry: &T) -> std::io::Result<()> {
    let mut line = serde_json::to_string(entry).map_err(std::io::Error::other)?;
    line.push('\n');
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)?
        .write_all(line.as_bytes())
}

/// Reads every entry; a missing file has none, and lines that do not parse (a torn last line)
/// are skipped.
pub fn read<T: DeserializeOwned>(path: &Path) -> std::io::Result<Vec<T>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    Ok(std::fs::read_to_string(path)?
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_append_and_a_torn_line_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("log.jsonl");
        assert!(read::<u32>(&path).unwrap().is_empty());
        append(&path, &1u32).unwrap();
        append(&path, &2u32).unwrap();
        let mut file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .unwrap();
        file.write_all(b"{\"torn").unwrap();
        assert_eq!(read::<u32>(&path).unwrap(), [1, 2]);
    }
}
