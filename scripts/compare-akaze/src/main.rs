//! AKAZE keypoints and matches on `tack eval-cameras`' rendered photo sets, through the same
//! reconstruction and the same errors, so the two feature methods are compared on one path.
//!
//! `compare-akaze [SETS] [--known-focal] [--ratio R]` prints one JSON line per set and a summary
//! shaped as `tack eval-cameras`' (the XFeat row comes from that command).

use akaze::Akaze;
use nalgebra::Point2;
use tack::data::photo_set::{PhotoSetConfig, photo_set};
use tack::sfm::accuracy::{keypoint_errors_m, median, pose_errors};
use tack::sfm::reconstruct::{Matches, Photo, ReconstructConfig, reconstruct};

/// AKAZE's 486-bit descriptors, in the crate's 64 bytes.
type Bits = [u8; 64];

fn hamming(a: &Bits, b: &Bits) -> u32 {
    a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum()
}

/// Mutual nearest neighbours by Hamming distance that pass Lowe's ratio test (as XFeat's
/// matches are made, with the ratio binary descriptors are usually matched at).
fn match_mutual(a: &[Bits], b: &[Bits], ratio: f64) -> Vec<(usize, usize)> {
    let nearest = |from: &[Bits], to: &[Bits]| -> Vec<(usize, u32, u32)> {
        from.iter()
            .map(|d| {
                let (mut best, mut first, mut second) = (0, u32::MAX, u32::MAX);
                for (j, e) in to.iter().enumerate() {
                    let h = hamming(d, e);
                    if h < first {
                        (second, first, best) = (first, h, j);
                    } else if h < second {
                        second = h;
                    }
                }
                (best, first, second)
            })
            .collect()
    };
    let (ab, ba) = (nearest(a, b), nearest(b, a));
    ab.iter()
        .enumerate()
        .filter(|&(i, &(j, first, second))| {
            !b.is_empty()
                && ba[j].0 == i
                && (second == u32::MAX || f64::from(first) <= ratio * f64::from(second))
        })
        .map(|(i, &(j, ..))| (i, j))
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let known_focal = args.iter().any(|a| a == "--known-focal");
    let ratio: f64 = args
        .iter()
        .position(|a| a == "--ratio")
        .and_then(|i| args.get(i + 1)?.parse().ok())
        .unwrap_or(0.8);
    let sets: u64 = args.first().and_then(|a| a.parse().ok()).unwrap_or(20);
    let akaze = Akaze::default();
    let config = ReconstructConfig::default();
    let (mut rotation, mut direction, mut keypoint) = (Vec::new(), Vec::new(), Vec::new());
    let (mut placed, mut photos_in, mut refused) = (0, 0, 0);
    for set in 0..sets {
        let truth =
            photo_set(set, &PhotoSetConfig::benchmark(set, 640, 480)).expect("the rendered set");
        let mut photos = Vec::new();
        let mut descriptors = Vec::new();
        for (frame, camera) in truth.photos.iter().zip(&truth.cameras) {
            let gray: Vec<u8> = frame
                .rgb
                .iter()
                .map(|p| {
                    ((0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]).clamp(0.0, 1.0) * 255.0) as u8
                })
                .collect();
            let image = image023::DynamicImage::ImageLuma8(
                image023::ImageBuffer::from_raw(frame.width as u32, frame.height as u32, gray)
                    .expect("a frame's size"),
            );
            let (keypoints, bits) = akaze.extract(&image);
            photos.push(Photo {
                width: frame.width as u32,
                height: frame.height as u32,
                keypoints: keypoints
                    .iter()
                    .map(|k| Point2::new(f64::from(k.point.0), f64::from(k.point.1)))
                    .collect(),
                focal_px: known_focal.then_some(camera.intrinsics.fx),
            });
            descriptors.push(bits.iter().map(|b| b.bytes).collect::<Vec<Bits>>());
        }
        let mut matches = Vec::new();
        for a in 0..photos.len() {
            for b in a + 1..photos.len() {
                let pairs = match_mutual(&descriptors[a], &descriptors[b], ratio);
                if !pairs.is_empty() {
                    matches.push(Matches { a, b, pairs });
                }
            }
        }
        let keypoints: Vec<usize> = photos.iter().map(|p| p.keypoints.len()).collect();
        let record = match reconstruct(&photos, &matches, &config) {
            Err(e) => {
                refused += 1;
                serde_json::json!({"set": set, "views": photos.len(), "keypoints": keypoints, "refused": e.to_string()})
            }
            Ok(r) => {
                let errors = pose_errors(&r.cameras, &truth.cameras);
                let k = keypoint_errors_m(
                    &truth.surface_points,
                    &truth.toe,
                    &truth.heel,
                    &r.cameras,
                    &truth.cameras,
                )
                .and_then(|k| median(&k))
                .map(|m| m * 1e3);
                let registered = r.cameras.iter().flatten().count();
                placed += registered;
                photos_in += photos.len();
                let (rot, dir) = (median(&errors.rotation_deg), median(&errors.direction_deg));
                rotation.extend(rot);
                direction.extend(dir);
                keypoint.extend(k);
                serde_json::json!({"set": set, "views": photos.len(), "keypoints": keypoints,
                    "registered": registered, "rotation_deg": rot, "direction_deg": dir, "keypoint_mm": k})
            }
        };
        println!("{record}");
    }
    println!(
        "{}",
        serde_json::json!({"sets": sets, "refused": refused, "rotation_deg": median(&rotation),
            "direction_deg": median(&direction), "keypoint_mm": median(&keypoint),
            "registered": placed, "photos": photos_in})
    );
}
