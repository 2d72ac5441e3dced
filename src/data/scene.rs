//! Sample scenes for the demo: calibrated views of a held-out shoe with a known keypoint.
//!
//! A scene is one task of the paper's sampler on an evaluation shoe, seen as a camera rig: each
//! view's camera is expressed in the shoe's frame (the sampler moves the shoe in front of a
//! fixed camera; the inverse moves the camera around a fixed shoe), so the views share one world
//! and the task's keypoint is a 3D point in it. The demo page bundles the scenes, and its tests
//! click the keypoint in one view and check the detections and the triangulated point against
//! this truth.

use nalgebra::{Point2, Point3};
use serde::{Deserialize, Serialize};

use super::shoe::Split;
use super::task::{TaskConfig, TaskError, TaskSampler, View};
use crate::calibration::{Calibration, NamedCamera};

/// Views per scene.
pub const SCENE_VIEWS: usize = 4;

/// Task seed of scene 0; scene `i` uses `SCENE_SEED + i` on evaluation shoe `i`.
pub const SCENE_SEED: u64 = 1 << 41;

/// Where the keypoint is in every view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneTruth {
    /// The keypoint in world (= shoe) coordinates, metres.
    pub point: [f64; 3],
    /// Its projection in each view, pixels.
    pub pixels: Vec<[f64; 2]>,
    /// Whether it is unoccluded in each view.
    pub visible: Vec<bool>,
}

/// A rendered scene.
pub struct Scene {
    /// The views, in camera order.
    pub views: Vec<View>,
    /// Their cameras, named `view0…`.
    pub calibration: Calibration,
    /// The keypoint.
    pub truth: SceneTruth,
}

/// Views of a scene vary less than the paper's training views: orientation noise σ 0.1 and an
/// in-plane roll of at most 30°, as a rig of roughly upright cameras around a shoe gives (the
/// paper's σ 0.2 and any roll are augmentation). It is also the distribution the shipped
/// weights were trained to (weights/README.md).
pub const SCENE_ORIENTATION_SIGMA: f64 = 0.1;
/// See [`SCENE_ORIENTATION_SIGMA`].
pub const SCENE_MAX_ROLL_DEG: f64 = 30.0;

/// Scene `index`: evaluation shoe `index`, rendered at the paper's 160×120 on black.
pub fn scene(index: u64) -> Result<Scene, TaskError> {
    let config = TaskConfig {
        conditioning_views: SCENE_VIEWS,
        validation_views: 0,
        orientation_sigma: SCENE_ORIENTATION_SIGMA,
        max_roll_deg: SCENE_MAX_ROLL_DEG,
        ..TaskConfig::default()
    };
    let sampler = TaskSampler::new(config, vec![Split::Eval.shoe(index).1])?;
    let task = sampler.sample(SCENE_SEED + index)?;
    let cameras = task
        .views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let mut camera = v.camera.clone();
            camera.world_from_camera = v.world_from_object.inverse() * v.camera.world_from_camera;
            NamedCamera {
                name: format!("view{i}"),
                camera,
            }
        })
        .collect();
    let keypoint: Point3<f64> = task.keypoint;
    let truth = SceneTruth {
        point: [keypoint.x, keypoint.y, keypoint.z],
        pixels: task.views.iter().map(|v| point(v.point)).collect(),
        visible: task.views.iter().map(|v| v.visible).collect(),
    };
    Ok(Scene {
        views: task.views,
        calibration: Calibration {
            cameras,
            warnings: Vec::new(),
        },
        truth,
    })
}

fn point(p: Point2<f64>) -> [f64; 2] {
    [p.x, p.y]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rig_sees_the_keypoint_where_the_views_show_it() {
        let s = scene(1).unwrap();
        assert_eq!(s.views.len(), SCENE_VIEWS);
        let world = Point3::from(s.truth.point);
        for (named, px) in s.calibration.cameras.iter().zip(&s.truth.pixels) {
            let p = named.camera.project(&world).unwrap();
            assert!(!p.is_behind());
            assert!((p.pixel - Point2::from(*px)).norm() < 1e-9);
        }
        // Distinct cameras: the rig has a baseline to triangulate with.
        let c0 = s.calibration.cameras[0].camera.center();
        assert!(
            s.calibration.cameras[1..]
                .iter()
                .all(|c| (c.camera.center() - c0).norm() > 1e-2)
        );
    }
}
