//! Fixed task sets on disk, for evaluation sets that never change: `manifest.json` plus
//! `shard-NNNNN.bin` files of fixed-size task records.
//!
//! Images and masks are stored as bytes (a 160×120 view is 76.8 kB), the keypoint, camera and
//! pose as little-endian numbers; heatmaps are not stored but rebuilt from the point, so a
//! 4-view task takes 307 kB. Records have a fixed size, so task `i` is one seek away. Shards are
//! written to a temporary name and renamed, so an interrupted write leaves no torn shard.

use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point2, Point3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::task::{Task, TaskError, TaskSampler, View};
use crate::geometry::{Camera, Intrinsics};
use crate::heatmap::gaussian_target;

/// What a dataset folder holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Format version, 1.
    pub version: u32,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Views per task.
    pub views: usize,
    /// Of which conditioning views (the rest are validation views).
    pub conditioning_views: usize,
    /// Target heatmap σ, pixels.
    pub sigma: f32,
    /// Number of tasks.
    pub tasks: usize,
    /// Tasks per shard (the last may hold fewer).
    pub shard_size: usize,
    /// Seed of task 0; task `i` is the sampler's task `first_seed + i`.
    pub first_seed: u64,
    /// Free text: how the set was made (split, options).
    pub description: String,
}

/// Why a dataset could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The manifest is malformed.
    #[error("{path}: {message}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A task index beyond the set.
    #[error("task {index} is out of range: the set has {len} tasks")]
    OutOfRange {
        /// Requested index.
        index: usize,
        /// Tasks in the set.
        len: usize,
    },
    /// Drawing a task failed.
    #[error(transparent)]
    Task(#[from] TaskError),
}

impl Manifest {
    fn view_bytes(&self) -> usize {
        let pixels = self.width * self.height;
        // image + mask + point (2 f64) + visible + intrinsics (4 f64) + pose (7 f64)
        4 * pixels + 16 + 1 + 32 + 56
    }

    fn record_bytes(&self) -> usize {
        // mesh index (u32) + keypoint and surface point (6 f64) + views
        4 + 48 + self.views * self.view_bytes()
    }

    fn shard_path(dir: &Path, shard: usize) -> PathBuf {
        dir.join(format!("shard-{shard:05}.bin"))
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Draws tasks `first_seed .. first_seed + tasks` and writes them to `dir`; `progress(done)` is
/// called after each shard.
pub fn write_dataset(
    dir: &Path,
    sampler: &TaskSampler,
    first_seed: u64,
    tasks: usize,
    shard_size: usize,
    description: &str,
    mut progress: impl FnMut(usize),
) -> Result<Manifest, DatasetError> {
    let config = sampler.config();
    let manifest = Manifest {
        version: 1,
        width: config.width,
        height: config.height,
        views: config.conditioning_views + config.validation_views,
        conditioning_views: config.conditioning_views,
        sigma: config.sigma,
        tasks,
        shard_size: shard_size.max(1),
        first_seed,
        description: description.into(),
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let mut done = 0;
    for shard in 0..tasks.div_ceil(manifest.shard_size) {
        let start = shard * manifest.shard_size;
        let end = (start + manifest.shard_size).min(tasks);
        let drawn = sampler.sample_many(first_seed + start as u64..first_seed + end as u64)?;
        let mut bytes = Vec::with_capacity(drawn.len() * manifest.record_bytes());
        for task in &drawn {
            encode_task(task, &mut bytes);
        }
        write_atomically(&Manifest::shard_path(dir, shard), &bytes)?;
        done = end;
        progress(done);
    }
    debug_assert_eq!(done, tasks);
    let text = serde_json::to_string_pretty(&manifest).expect("plain data serialises");
    write_atomically(&dir.join("manifest.json"), text.as_bytes())?;
    Ok(manifest)
}

/// [`write_atomically`], with the dataset's error.
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    crate::io::atomic::write_atomically(path, bytes).map_err(io(path))
}

fn encode_task(task: &Task, out: &mut Vec<u8>) {
    out.extend((task.mesh as u32).to_le_bytes());
    for p in [task.keypoint, task.surface_point] {
        for v in p.coords.iter() {
            out.extend(v.to_le_bytes());
        }
    }
    for view in &task.views {
        out.extend(
            view.image
                .iter()
                .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8),
        );
        out.extend(view.mask.iter().map(|&v| u8::from(v > 0.5)));
        for v in [view.point.x, view.point.y] {
            out.extend(v.to_le_bytes());
        }
        out.push(u8::from(view.visible));
        let k = view.camera.intrinsics;
        for v in [k.fx, k.fy, k.cx, k.cy] {
            out.extend(v.to_le_bytes());
        }
        let t = view.world_from_object.translation.vector;
        let q = view.world_from_object.rotation.quaternion();
        for v in [t.x, t.y, t.z, q.w, q.i, q.j, q.k] {
            out.extend(v.to_le_bytes());
        }
    }
}

/// A dataset folder opened for reading.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    manifest: Manifest,
}

impl Dataset {
    /// Opens a folder written by [`write_dataset`].
    pub fn open(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| DatasetError::Manifest {
                path: path.clone(),
                message: e.to_string(),
            })?;
        if manifest.version != 1 || manifest.shard_size == 0 || manifest.views == 0 {
            return Err(DatasetError::Manifest {
                path,
                message: "unsupported version, or zero shard size or views".into(),
            });
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
        })
    }

    /// The manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Number of tasks.
    pub fn len(&self) -> usize {
        self.manifest.tasks
    }

    /// Whether the set has no tasks.
    pub fn is_empty(&self) -> bool {
        self.manifest.tasks == 0
    }

    /// Reads task `index`, rebuilding its heatmaps.
    pub fn task(&self, index: usize) -> Result<Task, DatasetError> {
        let m = &self.manifest;
        if index >= m.tasks {
            return Err(DatasetError::OutOfRange {
                index,
                len: m.tasks,
            });
        }
        let path = Manifest::shard_path(&self.dir, index / m.shard_size);
        let mut file = std::fs::File::open(&path).map_err(io(&path))?;
        let offset = (index % m.shard_size) * m.record_bytes();
        file.seek(SeekFrom::Start(offset as u64))
            .map_err(io(&path))?;
        let mut bytes = vec![0; m.record_bytes()];
        file.read_exact(&mut bytes).map_err(io(&path))?;
        Ok(self.decode(&bytes))
    }

    fn decode(&self, bytes: &[u8]) -> Task {
        let m = &self.manifest;
        let pixels = m.width * m.height;
        let mut r = Cursor { bytes, at: 0 };
        let mesh = u32::from_le_bytes(r.take(4).try_into().expect("4 bytes")) as usize;
        let p = r.f64s(6);
        let mut views = Vec::with_capacity(m.views);
        for _ in 0..m.views {
            let image = r
                .take(3 * pixels)
                .iter()
                .map(|&b| f32::from(b) / 255.0)
                .collect();
            let mask = r.take(pixels).iter().map(|&b| f32::from(b)).collect();
            let point = r.f64s(2);
            let visible = r.take(1)[0] != 0;
            let k = r.f64s(4);
            let pose = r.f64s(7);
            let camera = Camera::new(
                Intrinsics {
                    fx: k[0],
                    fy: k[1],
                    cx: k[2],
                    cy: k[3],
                },
                m.width as u32,
                m.height as u32,
                Isometry3::identity(),
            )
            .expect("written from a valid camera");
            views.push(View {
                image,
                heatmap: gaussian_target(
                    m.width,
                    m.height,
                    point[0] as f32,
                    point[1] as f32,
                    m.sigma,
                ),
                mask,
                point: Point2::new(point[0], point[1]),
                visible,
                camera,
                world_from_object: Isometry3::from_parts(
                    Translation3::new(pose[0], pose[1], pose[2]),
                    UnitQuaternion::new_unchecked(Quaternion::new(
                        pose[3], pose[4], pose[5], pose[6],
                    )),
                ),
            });
        }
        Task {
            mesh,
            keypoint: Point3::new(p[0], p[1], p[2]),
            surface_point: Point3::new(p[3], p[4], p[5]),
            views,
        }
    }
}

/// Reads a record front to back.
struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> &'a [u8] {
        let s = &self.bytes[self.at..self.at + n];
        self.at += n;
        s
    }

    fn f64s(&mut self, n: usize) -> Vec<f64> {
        (0..n)
            .map(|_| f64::from_le_bytes(self.take(8).try_into().expect("8 bytes")))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shoe::Split;
    use crate::data::task::TaskConfig;

    #[test]
    fn written_tasks_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let meshes = (0..2).map(|i| Split::Eval.shoe(i).1).collect();
        let sampler = TaskSampler::new(TaskConfig::default(), meshes).unwrap();
        let mut calls = Vec::new();
        let manifest =
            write_dataset(dir.path(), &sampler, 40, 5, 2, "test", |d| calls.push(d)).unwrap();
        assert_eq!(calls, vec![2, 4, 5]);
        assert!(dir.path().join("shard-00002.bin").is_file());
        assert!(!dir.path().join("shard-00002.tmp").exists());
        let set = Dataset::open(dir.path()).unwrap();
        assert_eq!(set.manifest(), &manifest);
        for i in 0..5 {
            let stored = set.task(i).unwrap();
            let fresh = sampler.sample(40 + i as u64).unwrap();
            assert_eq!(stored.mesh, fresh.mesh);
            assert_eq!(stored.keypoint, fresh.keypoint);
            for (a, b) in stored.views.iter().zip(&fresh.views) {
                assert_eq!(a.point, b.point);
                assert_eq!(a.visible, b.visible);
                assert_eq!(a.mask, b.mask);
                assert_eq!(a.heatmap, b.heatmap);
                assert_eq!(a.camera, b.camera);
                assert!(
                    (a.world_from_object.translation.vector
                        - b.world_from_object.translation.vector)
                        .norm()
                        < 1e-12
                );
                assert!(
                    a.image
                        .iter()
                        .zip(&b.image)
                        .all(|(x, y)| (x - y).abs() <= 0.5 / 255.0 + 1e-6)
                );
            }
        }
        assert!(matches!(
            set.task(5),
            Err(DatasetError::OutOfRange { index: 5, len: 5 })
        ));
    }

    #[test]
    fn damaged_sets_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            Dataset::open(dir.path()),
            Err(DatasetError::Io { .. })
        ));
        std::fs::write(dir.path().join("manifest.json"), "{\"version\": 1}").unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("manifest.json") && e.contains("missing field"),
            "{e}"
        );
        let meshes = vec![Split::Eval.shoe(0).1];
        let sampler = TaskSampler::new(TaskConfig::default(), meshes).unwrap();
        write_dataset(dir.path(), &sampler, 0, 2, 2, "", |_| {}).unwrap();
        // Truncate the shard: the second task can no longer be read in full.
        let shard = dir.path().join("shard-00000.bin");
        let len = std::fs::metadata(&shard).unwrap().len();
        std::fs::OpenOptions::new()
            .write(true)
            .open(&shard)
            .unwrap()
            .set_len(len - 10)
            .unwrap();
        let set = Dataset::open(dir.path()).unwrap();
        assert!(set.task(0).is_ok());
        assert!(matches!(set.task(1), Err(DatasetError::Io { .. })));
    }
}
