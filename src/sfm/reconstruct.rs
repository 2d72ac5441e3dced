//! Incremental reconstruction: cameras for a set of photos from the keypoint matches between
//! them (Schönberger & Frahm, "Structure-from-Motion Revisited", CVPR 2016, in outline).
//!
//! Matches that agree with their pair's relative pose are joined into tracks (one scene point
//! seen in several photos). The pair of photos
//! with the most matches that agree with a relative pose *and* see them under enough parallax
//! starts the reconstruction ([`super::two_view`]); what they share is triangulated; then the
//! photo that sees the most triangulated points is registered by [`super::pnp`], its new tracks
//! triangulated, and everything refined by [`super::bundle`], until no photo can be added.
//! The result is in the first photo's frame at an arbitrary scale ([`crate::calibration::Calibration::scaled`]
//! makes it metric from one known length). A photo that cannot be registered is named, not
//! guessed.

use nalgebra::{Isometry3, Point2, Point3, UnitQuaternion};

use super::bundle::{self, BundleCamera, BundleConfig, BundleObservation};
use super::homography;
use super::pnp::{self, Observation};
use super::ransac::{RansacConfig, RansacError};
use super::two_view::{self, Correspondence, Epipolar};
use crate::calibration::{Calibration, NamedCamera};
use crate::geometry::{Camera, CameraError, Intrinsics, TriangulationConfig, intersect_rays};

/// One photo: its size, its keypoints in pixels, and its focal length where the file says it.
#[derive(Debug, Clone, PartialEq)]
pub struct Photo {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Keypoints, pixels (pixel-centre convention).
    pub keypoints: Vec<Point2<f64>>,
    /// Focal length in pixels from the file (EXIF), held fixed; `None`: the default field of
    /// view's, refined by the bundle adjustment.
    pub focal_px: Option<f64>,
}

/// Keypoint `i` of photo `a` and keypoint `j` of photo `b` show the same point, for each
/// `(i, j)` in `pairs`.
#[derive(Debug, Clone, PartialEq)]
pub struct Matches {
    /// First photo.
    pub a: usize,
    /// Second photo.
    pub b: usize,
    /// Keypoint indices.
    pub pairs: Vec<(usize, usize)>,
}

/// Choices of the reconstruction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReconstructConfig {
    /// Horizontal field of view assumed for a photo without a focal length, degrees.
    pub default_fov_deg: f64,
    /// Inlier threshold of the two-view and PnP estimates, pixels.
    pub threshold_px: f64,
    /// Fewest inliers of a view pair or a registration.
    pub min_inliers: usize,
    /// Least fraction of a pair's matches that must agree with its geometry. Random matches
    /// fit some fundamental matrix at a few per cent (through an epipole in the image), real
    /// ones at tens of per cent (COLMAP's geometric verification uses the same 0.25).
    pub min_inlier_ratio: f64,
    /// Least median parallax of the starting pair, degrees: below it the two photos were taken
    /// from nearly the same place and depth is not observable.
    pub min_parallax_deg: f64,
    /// Seed of the random sampling.
    pub seed: u64,
}

impl Default for ReconstructConfig {
    fn default() -> Self {
        Self {
            default_fov_deg: 60.0,
            threshold_px: 2.0,
            min_inliers: 30,
            min_inlier_ratio: 0.25,
            min_parallax_deg: 2.0,
            seed: 0,
        }
    }
}

/// Cameras and points for a photo set.
#[derive(Debug, Clone, PartialEq)]
pub struct Reconstruction {
    /// Per photo, its camera, or `None` where it could not be registered.
    pub cameras: Vec<Option<Camera>>,
    /// Triangulated scene points.
    pub points: Vec<ScenePoint>,
    /// The photos it started from.
    pub initial_pair: (usize, usize),
    /// RMS reprojection error after the last bundle adjustment, pixels.
    pub rms_px: f64,
}

/// A triangulated point and the (photo, keypoint) pairs that see it.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenePoint {
    /// Where, in the reconstruction's frame.
    pub position: Point3<f64>,
    /// Who sees it: (photo, keypoint index).
    pub track: Vec<(usize, usize)>,
}

/// One decision of a reconstruction, in the order taken: what `tack cameras --verbose` prints,
/// so that a person can see where a photo set's chain broke (its matches, a pair's check, the
/// start, or a registration).
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// A photo pair's matches checked against its two-view geometry.
    Pair(PairCheck),
    /// The pair the reconstruction started from, and how many of its points triangulated.
    Start {
        /// First photo.
        a: usize,
        /// Second photo.
        b: usize,
        /// Matches that agree with their relative pose.
        inliers: usize,
        /// Their median parallax, degrees.
        parallax_deg: f64,
        /// Points triangulated from them.
        points: usize,
    },
    /// A photo placed against the points known so far (an [`Step::Undone`] follows if the
    /// adjusted whole does not keep it).
    Placed {
        /// Which photo.
        photo: usize,
        /// Known points it sees.
        known: usize,
        /// Of those, how many agree with its pose.
        agreeing: usize,
        /// `Some(neighbour)` when placed through its relative pose to a placed photo, `None`
        /// when by PnP on the known points alone.
        through: Option<usize>,
        /// RMS reprojection error of the whole after the adjustment that follows, pixels.
        rms_px: f64,
    },
    /// A photo's placement undone.
    Undone {
        /// Which photo.
        photo: usize,
        /// Why.
        why: Undo,
    },
    /// A photo left out: it sees too few known points for any pose.
    Unplaced {
        /// Which photo.
        photo: usize,
        /// Known points it sees.
        known: usize,
    },
}

/// Why a photo's placement was undone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Undo {
    /// Adjusted with it, the whole's RMS reprojection error went over twice the threshold
    /// (pixels).
    Rms(f64),
    /// The adjusted whole turned it `deg` degrees from its own relative pose to `neighbour`:
    /// the photo it was placed through, or another whose matches mostly agree with their
    /// pair's pose ([`MAX_PAIR_TURN_DEG`]).
    Turned {
        /// The photo whose pair pose it left.
        neighbour: usize,
        /// How far it turned, degrees.
        deg: f64,
    },
    /// The adjusted whole's epipolar geometry between it and `neighbour` keeps only `share`
    /// of the matches of their strong pair ([`Builder::off_epipolar`]).
    OffEpipolar {
        /// The photo whose matches it no longer fits.
        neighbour: usize,
        /// The share of the pair's matches still within the limit.
        share: f64,
    },
}

/// What one photo pair's check found.
#[derive(Debug, Clone, PartialEq)]
pub struct PairCheck {
    /// First photo.
    pub a: usize,
    /// Second photo.
    pub b: usize,
    /// Its matches.
    pub matches: usize,
    /// Of those, how many agree with the best fundamental matrix.
    pub fundamental: usize,
    /// Of those, how many agree with the relative pose too, where one was found.
    pub pose: Option<usize>,
    /// The relative pose's median parallax, degrees, where one was found.
    pub parallax_deg: Option<f64>,
    /// What the check decided.
    pub verdict: PairVerdict,
}

/// What a pair's check decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairVerdict {
    /// Too few matches agree with any fundamental matrix.
    TooFewAgree,
    /// Some agree, but under the least share of its matches (random matches do that).
    SmallShare,
    /// No relative pose fits.
    NoPose,
    /// Nearly every match fits one homography that allows no translation: one place.
    SamePlace,
    /// Verified: its matches join tracks, and it may start the reconstruction.
    Verified,
    /// Verified, but under the least parallax: its matches join tracks, but it neither starts
    /// nor places a photo through its relative pose.
    VerifiedWithoutParallax,
}

impl Step {
    /// The step in words, each photo named by `name` (its index, or its file name).
    pub fn describe(&self, name: &dyn Fn(usize) -> String) -> String {
        match self {
            Step::Pair(p) => {
                let mut text = format!(
                    "pair {}–{}: {} matches, {} fit a fundamental matrix",
                    name(p.a),
                    name(p.b),
                    p.matches,
                    p.fundamental
                );
                if let (Some(pose), Some(parallax)) = (p.pose, p.parallax_deg) {
                    text += &format!(", {pose} a pose at {parallax:.1}° of parallax");
                }
                let verdict = match p.verdict {
                    PairVerdict::TooFewAgree => "too few agree",
                    PairVerdict::SmallShare => "too small a share agrees",
                    PairVerdict::NoPose => "no pose fits",
                    PairVerdict::SamePlace => "taken from one place",
                    PairVerdict::Verified => "verified",
                    PairVerdict::VerifiedWithoutParallax => "verified, too little parallax",
                };
                text + ": " + verdict
            }
            Step::Start {
                a,
                b,
                inliers,
                parallax_deg,
                points,
            } => format!(
                "start: photos {} and {} ({inliers} matches, {parallax_deg:.1}° of parallax), {points} points",
                name(*a),
                name(*b)
            ),
            Step::Placed {
                photo,
                known,
                agreeing,
                through,
                rms_px,
            } => {
                let mut text = format!(
                    "placed photo {}: {agreeing} of the {known} known points it sees agree",
                    name(*photo)
                );
                if let Some(n) = through {
                    text += &format!(", through its pose to photo {}", name(*n));
                }
                text + &format!("; adjusted, RMS {rms_px:.2} px")
            }
            Step::Undone {
                photo,
                why: Undo::Rms(rms_px),
            } => format!(
                "undid photo {}: adjusted with it, the whole is at RMS {rms_px:.2} px",
                name(*photo)
            ),
            Step::Undone {
                photo,
                why: Undo::Turned { neighbour, deg },
            } => format!(
                "undid photo {}: adjusted, it turned {deg:.1}° from its pose to photo {}",
                name(*photo),
                name(*neighbour)
            ),
            Step::Undone {
                photo,
                why: Undo::OffEpipolar { neighbour, share },
            } => format!(
                "undid photo {}: adjusted, it fits only {:.0} % of its matches with photo {}",
                name(*photo),
                100.0 * share,
                name(*neighbour)
            ),
            Step::Unplaced { photo, known } => format!(
                "left out photo {}: it sees {known} known points, and no pose that fits them fits the whole",
                name(*photo)
            ),
        }
    }
}

impl std::fmt::Display for Step {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.describe(&|i| i.to_string()))
    }
}

/// Why photos give no cameras.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReconstructError {
    /// Fewer than two photos.
    #[error("{0} photo(s): cameras need at least two photos of the same object")]
    TooFewPhotos(usize),
    /// A match names a photo or keypoint that is not there.
    #[error("matches between photos {a} and {b} name a photo or keypoint that is not there")]
    BadMatch {
        /// First photo.
        a: usize,
        /// Second photo.
        b: usize,
    },
    /// No two photos share enough consistent matches.
    #[error(
        "no two photos share enough matches that agree with one another ({best} at best, {needed} needed): {photos}"
    )]
    NothingShared {
        /// The best pair's inliers.
        best: usize,
        /// The least accepted.
        needed: usize,
        /// The photos and their best pair, in words.
        photos: String,
    },
    /// The best pairs were taken from (nearly) the same place.
    #[error(
        "photos {a} and {b} share {inliers} matches but were taken from nearly the same place ({parallax_deg:.2}° of parallax, {min_deg}° needed): move around the object between photos"
    )]
    NoParallax {
        /// First photo.
        a: usize,
        /// Second photo.
        b: usize,
        /// Their agreeing matches.
        inliers: usize,
        /// Their median parallax.
        parallax_deg: f64,
        /// The least accepted.
        min_deg: f64,
    },
    /// A photo's size or focal length cannot make a camera.
    #[error("photo {photo}: {source}")]
    BadCamera {
        /// Which photo.
        photo: usize,
        /// Why.
        source: CameraError,
    },
}

/// Union–find: over (photo, keypoint) nodes for the tracks, over photos for the groups that
/// verified pairs link.
struct Tracks {
    parent: Vec<usize>,
}

impl Tracks {
    fn find(&mut self, mut i: usize) -> usize {
        while self.parent[i] != i {
            self.parent[i] = self.parent[self.parent[i]];
            i = self.parent[i];
        }
        i
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[ra.max(rb)] = ra.min(rb);
        }
    }
}

/// The tracks of `matches`: each a list of (photo, keypoint), at most one keypoint per photo
/// (a track that reaches two keypoints of one photo is contradictory and dropped).
fn tracks(photos: &[Photo], matches: &[Matches]) -> Vec<Vec<(usize, usize)>> {
    let offsets: Vec<usize> = photos
        .iter()
        .scan(0, |at, p| {
            let start = *at;
            *at += p.keypoints.len();
            Some(start)
        })
        .collect();
    let total = photos.iter().map(|p| p.keypoints.len()).sum();
    let mut uf = Tracks {
        parent: (0..total).collect(),
    };
    let mut linked = vec![false; total];
    for m in matches {
        for &(i, j) in &m.pairs {
            let (x, y) = (offsets[m.a] + i, offsets[m.b] + j);
            uf.union(x, y);
            linked[x] = true;
            linked[y] = true;
        }
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<(usize, usize)>> = Default::default();
    for (photo, &offset) in offsets.iter().enumerate() {
        for k in 0..photos[photo].keypoints.len() {
            if linked[offset + k] {
                let root = uf.find(offset + k);
                groups.entry(root).or_default().push((photo, k));
            }
        }
    }
    groups
        .into_values()
        .filter(|t| t.len() >= 2 && t.windows(2).all(|w| w[0].0 != w[1].0))
        .collect()
}

/// A photo's starting camera model: focal length (from the file or the default field of view)
/// and the principal point at the image centre.
fn starting_camera(
    photo: &Photo,
    config: &ReconstructConfig,
    pose: Isometry3<f64>,
) -> BundleCamera {
    let focal = photo.focal_px.unwrap_or_else(|| {
        0.5 * f64::from(photo.width) / (0.5 * config.default_fov_deg.to_radians()).tan()
    });
    BundleCamera {
        camera_from_world: pose,
        focal,
        principal: Point2::new(
            (f64::from(photo.width) - 1.0) / 2.0,
            (f64::from(photo.height) - 1.0) / 2.0,
        ),
    }
}

fn normalised(camera: &BundleCamera, pixel: &Point2<f64>) -> Point2<f64> {
    Point2::from((pixel - camera.principal) / camera.focal)
}

fn to_camera(photo: &Photo, c: &BundleCamera) -> Result<Camera, CameraError> {
    Camera::new(
        Intrinsics {
            fx: c.focal,
            fy: c.focal,
            cx: c.principal.x,
            cy: c.principal.y,
        },
        photo.width,
        photo.height,
        c.camera_from_world.inverse(),
    )
}

/// The state of a reconstruction in progress.
struct Builder<'a> {
    photos: &'a [Photo],
    tracks: Vec<Vec<(usize, usize)>>,
    config: ReconstructConfig,
    cameras: Vec<Option<BundleCamera>>,
    /// Per track, its point once triangulated.
    points: Vec<Option<Point3<f64>>>,
    /// The relative pose of every verified photo pair seen with parallax enough.
    pair_poses: Vec<PairPose>,
    /// RMS reprojection error after the last adjustment that was kept, pixels.
    rms_px: f64,
    /// Photos whose placement was undone ([`Builder::place_next`]): not tried again until
    /// another photo is placed.
    refused: Vec<bool>,
    /// The decisions so far.
    steps: &'a mut Vec<Step>,
}

impl Builder<'_> {
    /// Triangulates every track seen by at least two registered cameras that has no point yet,
    /// keeping those in front of their cameras, with parallax, within the threshold.
    fn triangulate(&mut self) {
        let config = TriangulationConfig {
            min_ray_angle_deg: 1.0,
            ..TriangulationConfig::default()
        };
        let cameras: Vec<Option<Camera>> = self
            .cameras
            .iter()
            .zip(self.photos)
            .map(|(c, photo)| c.and_then(|c| to_camera(photo, &c).ok()))
            .collect();
        for (t, track) in self.tracks.iter().enumerate() {
            if self.points[t].is_some() {
                continue;
            }
            let seen: Vec<(usize, BundleCamera, Point2<f64>)> = track
                .iter()
                .filter_map(|&(photo, k)| {
                    self.cameras[photo].map(|c| (photo, c, self.photos[photo].keypoints[k]))
                })
                .collect();
            if seen.len() < 2 {
                continue;
            }
            let rays: Vec<_> = seen
                .iter()
                .filter_map(|(photo, _, pixel)| cameras[*photo].as_ref().map(|cam| cam.ray(pixel)))
                .collect();
            let Ok(point) = intersect_rays(&rays, &config) else {
                continue;
            };
            let fits = seen.iter().all(|(_, c, pixel)| {
                let (p, depth) = c.project(&point);
                depth > 0.0 && (p - pixel).norm() < 2.0 * self.config.threshold_px
            });
            if fits {
                self.points[t] = Some(point);
            }
        }
    }

    /// Bundle adjustment of every registered camera and triangulated point; points left far
    /// from any of their observations are dropped afterwards. The RMS reprojection error of
    /// the points kept: over all of them, a track that joined a wrong match (a few per cent of
    /// the points, hundreds of pixels off) would swamp it.
    fn adjust(&mut self) -> f64 {
        let registered: Vec<usize> = (0..self.photos.len())
            .filter(|&i| self.cameras[i].is_some())
            .collect();
        let index_of = |photo: usize| registered.iter().position(|&r| r == photo);
        let known: Vec<usize> = (0..self.tracks.len())
            .filter(|&t| self.points[t].is_some())
            .collect();
        let mut cameras: Vec<BundleCamera> =
            registered.iter().filter_map(|&i| self.cameras[i]).collect();
        let mut points: Vec<Point3<f64>> = known.iter().filter_map(|&t| self.points[t]).collect();
        let photos = self.photos;
        let tracks = &self.tracks;
        let index_of = &index_of;
        let observations: Vec<BundleObservation> = known
            .iter()
            .enumerate()
            .flat_map(|(p, &t)| {
                tracks[t].iter().filter_map(move |&(photo, k)| {
                    index_of(photo).map(|camera| BundleObservation {
                        camera,
                        point: p,
                        pixel: photos[photo].keypoints[k],
                    })
                })
            })
            .collect();
        let config = BundleConfig {
            huber_px: self.config.threshold_px,
            ..BundleConfig::default()
        };
        // Photos without a focal length of their own and of one size share one, refined:
        // photos of one object are mostly from one camera. A file's focal length is held.
        let mut sizes: Vec<(u32, u32)> = Vec::new();
        let groups: Vec<Option<usize>> = registered
            .iter()
            .map(|&i| {
                let photo = &self.photos[i];
                photo.focal_px.is_none().then(|| {
                    let size = (photo.width, photo.height);
                    sizes.iter().position(|s| *s == size).unwrap_or_else(|| {
                        sizes.push(size);
                        sizes.len() - 1
                    })
                })
            })
            .collect();
        let Ok(_) = bundle::adjust(&mut cameras, &groups, &mut points, &observations, &config)
        else {
            unreachable!("observations are built from the registered cameras and known points")
        };
        for (&photo, camera) in registered.iter().zip(&cameras) {
            self.cameras[photo] = Some(*camera);
        }
        for (&t, point) in known.iter().zip(&points) {
            let far = self.tracks[t].iter().any(|&(photo, k)| {
                self.cameras[photo].is_some_and(|c| {
                    let (p, depth) = c.project(point);
                    depth <= 0.0
                        || (p - self.photos[photo].keypoints[k]).norm()
                            > 4.0 * self.config.threshold_px
                })
            });
            self.points[t] = (!far).then_some(*point);
        }
        self.rms_px = self.kept_rms();
        self.rms_px
    }

    /// RMS reprojection error over every observation of a known point by a placed photo.
    fn kept_rms(&self) -> f64 {
        let (sum, n) = self
            .tracks
            .iter()
            .zip(&self.points)
            .filter_map(|(track, point)| point.map(|p| (track, p)))
            .flat_map(|(track, point)| {
                track.iter().filter_map(move |&(photo, k)| {
                    self.cameras[photo].map(|c| {
                        (c.project(&point).0 - self.photos[photo].keypoints[k]).norm_squared()
                    })
                })
            })
            .fold((0.0, 0usize), |(s, n), r| (s + r, n + 1));
        if n == 0 {
            f64::INFINITY
        } else {
            (sum / n as f64).sqrt()
        }
    }

    /// The starting camera of a photo to register: without a focal length of its own, the
    /// median of those the adjustment found for the registered photos without one (photos of
    /// one object are mostly from one camera), or the default field of view's.
    fn starting_camera(&self, photo: usize) -> BundleCamera {
        let mut start = starting_camera(&self.photos[photo], &self.config, Isometry3::identity());
        if self.photos[photo].focal_px.is_none() {
            let mut found: Vec<f64> = self
                .cameras
                .iter()
                .zip(self.photos)
                .filter_map(|(c, p)| c.filter(|_| p.focal_px.is_none()).map(|c| c.focal))
                .collect();
            found.sort_by(f64::total_cmp);
            if let Some(&median) = found.get(found.len() / 2) {
                start.focal = median;
            }
        }
        start
    }

    /// Places one more photo and adjusts the whole, or undoes the placement when the adjusted
    /// whole no longer fits (a wrong pose drags every camera with it: fox photos 40° apart
    /// placed through a 10 % agreement gave a reconstruction at 17 px RMS, 34° off); `false`
    /// when no photo can be added.
    fn place_next(&mut self) -> bool {
        let before = (self.cameras.clone(), self.points.clone(), self.rms_px);
        let Some(placement) = self.register_next() else {
            return false;
        };
        let photo = placement.photo;
        self.triangulate();
        let rms_px = self.adjust();
        self.steps.push(Step::Placed {
            photo,
            known: placement.known,
            agreeing: placement.agreeing,
            through: placement.through,
            rms_px,
        });
        let why = if rms_px > MAX_RMS_FACTOR * self.config.threshold_px {
            Some(Undo::Rms(rms_px))
        } else {
            self.turned_from_pairs(photo, placement.through)
                .or_else(|| self.off_epipolar(photo))
        };
        if let Some(why) = why {
            (self.cameras, self.points, self.rms_px) = before;
            self.refused[photo] = true;
            self.steps.push(Step::Undone { photo, why });
            return true;
        }
        self.triangulate();
        // More is known now: an undone photo may fit.
        self.refused.fill(false);
        true
    }

    /// For `photo`, just placed (through its relative pose to `through`, if so): the placed
    /// photo whose pair pose the adjusted whole turned it furthest from, if past that pair's
    /// limit. A pair's pose came from its own matches. For the neighbour it was placed
    /// through, a whole that keeps the photo only by turning it more than
    /// [`MAX_NEIGHBOUR_TURN_DEG`] away says the few known points it was scaled on are wrong (a
    /// rendered wide set: 14 of 32 points agreeing, the photo turned 10° and the set 8° off).
    /// For any other placed photo whose matches with it mostly agree with their pose
    /// ([`STRONG_PAIR_SHARE`]), more than [`MAX_PAIR_TURN_DEG`] says the same (rendered
    /// standard set 8 kept a photo 7.2° off without it). Only where both photos' files gave their focal
    /// lengths: the pair's pose was found through the guessed ones otherwise, and is itself
    /// that far off (the fox photos, a focal length guessed 32 % short: right photos turned
    /// 10–16° from their pairs' poses).
    fn turned_from_pairs(&self, photo: usize, through: Option<usize>) -> Option<Undo> {
        let this = self.cameras[photo]?;
        self.pair_poses
            .iter()
            .filter_map(|pair| {
                let (neighbour, own) = pair.rotation_from(photo)?;
                let other = self.cameras[neighbour]?;
                let from_files = self.photos[photo].focal_px.is_some()
                    && self.photos[neighbour].focal_px.is_some();
                if !from_files {
                    return None;
                }
                let limit = if Some(neighbour) == through {
                    MAX_NEIGHBOUR_TURN_DEG
                } else if pair.share >= STRONG_PAIR_SHARE {
                    MAX_PAIR_TURN_DEG
                } else {
                    return None;
                };
                let placed =
                    this.camera_from_world.rotation * other.camera_from_world.rotation.inverse();
                let deg = placed.angle_to(&own).to_degrees();
                (deg > limit).then_some((neighbour, deg))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(neighbour, deg)| Undo::Turned { neighbour, deg })
    }

    /// For `photo`, just placed: the placed photo of a strong pair with it (half its matches
    /// or more fitting the pair's fundamental matrix, [`STRONG_PAIR_SHARE`]) whose matches the
    /// adjusted cameras' own epipolar geometry mostly refuses, if any: fewer than
    /// [`MIN_EPIPOLAR_SHARE`] of them within [`EPIPOLAR_FACTOR`] times the threshold. Unlike
    /// [`Self::turned_from_pairs`] it needs no pair pose, only the fundamental matrix's
    /// matches in pixels, so it holds where the focal lengths are guessed: rendered standard
    /// set 8 placed a photo 8.6° from a neighbour whose 355 matches it shared, on 31 known
    /// points that all fitted, at RMS 0.6 px.
    fn off_epipolar(&self, photo: usize) -> Option<Undo> {
        let this = self.cameras[photo]?;
        self.pair_poses
            .iter()
            .filter(|pair| pair.share >= STRONG_PAIR_SHARE)
            .filter_map(|pair| {
                let (neighbour, _) = pair.pose_from(photo)?;
                let other = self.cameras[neighbour]?;
                let (a, b) = if pair.a == photo {
                    (this, other)
                } else {
                    (other, this)
                };
                let share = epipolar_share(
                    &a,
                    &b,
                    &pair.agreeing,
                    EPIPOLAR_FACTOR * self.config.threshold_px,
                )?;
                (share < MIN_EPIPOLAR_SHARE).then_some((neighbour, share))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(neighbour, share)| Undo::OffEpipolar { neighbour, share })
    }

    /// Registers the unregistered photo that sees the most triangulated points, if PnP finds
    /// its pose; which one and how, or `None` when no photo can be added.
    fn register_next(&mut self) -> Option<Placement> {
        let mut candidates: Vec<(usize, Vec<Observation>, BundleCamera)> = (0..self.photos.len())
            .filter(|&i| self.cameras[i].is_none() && !self.refused[i])
            .map(|photo| {
                let start = self.starting_camera(photo);
                let observations = self
                    .tracks
                    .iter()
                    .zip(&self.points)
                    .filter_map(|(track, point)| {
                        let point = (*point)?;
                        let &(_, k) = track.iter().find(|&&(p, _)| p == photo)?;
                        Some(Observation {
                            world: point,
                            image: normalised(&start, &self.photos[photo].keypoints[k]),
                        })
                    })
                    .collect();
                (photo, observations, start)
            })
            .collect();
        candidates.sort_by_key(|(_, obs, _)| std::cmp::Reverse(obs.len()));
        for (photo, observations, start) in candidates {
            let config = RansacConfig {
                min_inliers: self.config.min_inliers.min(observations.len().max(12)),
                seed: self.config.seed,
                // Twice the threshold: the focal length is the other photos' so far, and the
                // bundle adjustment that follows fits it.
                ..RansacConfig::pixels(2.0 * self.config.threshold_px, start.focal)
            };
            let pose = pnp::estimate(&observations, &config)
                .map(|found| {
                    let agreeing = found.inliers.iter().filter(|&&i| i).count();
                    (found.camera_from_world, agreeing, None)
                })
                .ok()
                .or_else(|| {
                    self.through_neighbour(photo, &observations, config.threshold)
                        .map(|(n, agreeing, pose)| (pose, agreeing, Some(n)))
                });
            if let Some((camera_from_world, agreeing, through)) = pose {
                self.cameras[photo] = Some(BundleCamera {
                    camera_from_world,
                    ..start
                });
                return Some(Placement {
                    photo,
                    known: observations.len(),
                    agreeing,
                    through,
                });
            }
        }
        None
    }

    /// The pose of `photo` from its relative pose to a registered photo, when too few of the
    /// points it sees are known for PnP: photos taken 30° apart share many matches with
    /// each neighbour but few tracks that reach three photos. The relative pose gives the
    /// rotation and the translation's direction; the known points it sees give the
    /// translation's length (each point's least-squares length along it, the median of them).
    /// `None` unless at least [`MIN_SCALE_POINTS`] points agree with the result; else the
    /// neighbour, how many agree, and the pose.
    fn through_neighbour(
        &self,
        photo: usize,
        observations: &[Observation],
        threshold: f64,
    ) -> Option<(usize, usize, Isometry3<f64>)> {
        let mut best: Option<(usize, usize, Isometry3<f64>)> = None;
        for pair in &self.pair_poses {
            let Some((other, this_from_other)) = pair.pose_from(photo) else {
                continue;
            };
            let Some(other_camera) = self.cameras[other] else {
                continue;
            };
            let rotation = this_from_other.rotation * other_camera.camera_from_world.rotation;
            let direction = this_from_other.translation.vector;
            // In `photo`'s frame a point X sits at R X + c + λ t, with c the turned origin;
            // for each observation, the λ that best lines it up with its ray.
            let offset =
                this_from_other.rotation * other_camera.camera_from_world.translation.vector;
            let mut lengths: Vec<f64> = observations
                .iter()
                .filter_map(|o| {
                    let ray = o.image.to_homogeneous();
                    let known = ray.cross(&(rotation * o.world.coords + offset));
                    let along = ray.cross(&direction);
                    let norm = along.norm_squared();
                    (norm > 1e-12).then(|| -known.dot(&along) / norm)
                })
                .filter(|l| l.is_finite())
                .collect();
            if lengths.len() < MIN_SCALE_POINTS {
                continue;
            }
            lengths.sort_by(f64::total_cmp);
            let length = lengths[lengths.len() / 2];
            // The relative pose is the two photos' alone, not yet adjusted with the others: a
            // robust refinement on every known point it sees comes first.
            let pose = pnp::refine(
                &Isometry3::from_parts((offset + length * direction).into(), rotation),
                observations,
                threshold,
            );
            let agreeing: Vec<Observation> = observations
                .iter()
                .filter(|o| pnp::reprojection_error(&pose, o) < threshold)
                .copied()
                .collect();
            if agreeing.len() >= MIN_SCALE_POINTS
                && agreeing.len() as f64 >= MIN_AGREEING_SHARE * observations.len() as f64
                && best.as_ref().is_none_or(|(_, n, _)| agreeing.len() > *n)
            {
                best = Some((
                    other,
                    agreeing.len(),
                    pnp::refine(&pose, &agreeing, threshold),
                ));
            }
        }
        best
    }
}

/// The share of `pairs` (pixels of photos `a` and `b`) within `threshold_px` of the two
/// cameras' epipolar geometry (Sampson distance); `None` without pairs or with a singular
/// intrinsics matrix.
fn epipolar_share(
    a: &BundleCamera,
    b: &BundleCamera,
    pairs: &[Correspondence],
    threshold_px: f64,
) -> Option<f64> {
    if pairs.is_empty() {
        return None;
    }
    let f = two_view::fundamental_from_cameras(
        &a.intrinsics_matrix(),
        &b.intrinsics_matrix(),
        &(b.camera_from_world * a.camera_from_world.inverse()),
    )?;
    let within = pairs
        .iter()
        .filter(|p| two_view::sampson_distance(&f, p) <= threshold_px)
        .count();
    Some(within as f64 / pairs.len() as f64)
}

/// A verified photo pair seen with parallax enough: `b`'s camera from `a`'s, up to the
/// translation's length, the share of the pair's matches that agree with it, and those
/// matches (pixels; they fit the pair's fundamental matrix, which needs no focal length).
#[derive(Debug, Clone, PartialEq)]
struct PairPose {
    a: usize,
    b: usize,
    b_from_a: Isometry3<f64>,
    share: f64,
    agreeing: Vec<Correspondence>,
}

impl PairPose {
    /// For one of the pair's photos, the other and this photo's camera from the other's.
    fn pose_from(&self, photo: usize) -> Option<(usize, Isometry3<f64>)> {
        match (self.a == photo, self.b == photo) {
            (false, true) => Some((self.a, self.b_from_a)),
            (true, false) => Some((self.b, self.b_from_a.inverse())),
            _ => None,
        }
    }

    /// [`Self::pose_from`]'s rotation alone.
    fn rotation_from(&self, photo: usize) -> Option<(usize, UnitQuaternion<f64>)> {
        self.pose_from(photo)
            .map(|(other, pose)| (other, pose.rotation))
    }
}

/// A photo registered, before the adjustment that keeps or undoes it.
struct Placement {
    photo: usize,
    /// Known points it sees.
    known: usize,
    /// Of those, how many agree with its pose.
    agreeing: usize,
    /// The neighbour it was placed through, if not by PnP.
    through: Option<usize>,
}

/// The best starting pair: its photos, relative pose, inliers and parallax.
struct Start {
    a: usize,
    b: usize,
    b_from_a: Isometry3<f64>,
    inliers: usize,
    parallax_deg: f64,
}

/// Fewest known points that must agree with a pose found through a neighbouring photo.
const MIN_SCALE_POINTS: usize = 6;

/// Least share of the known points a photo sees that must agree with a pose found through a
/// neighbouring photo: a right pose fits most of them, a wrong one a few (16 of 151 on the fox
/// photos).
const MIN_AGREEING_SHARE: f64 = 0.25;

/// Largest turn of a photo placed through a neighbour away from its pose to it, once the whole
/// is adjusted, degrees.
const MAX_NEIGHBOUR_TURN_DEG: f64 = 3.0;

/// Largest turn of a photo away from its pose to any other placed photo of a strong pair, once
/// the whole is adjusted, degrees: issue 41's bar for a wrong photo.
const MAX_PAIR_TURN_DEG: f64 = 5.0;

/// Least share of a pair's matches agreeing with its pose for the pair to check every photo
/// placed beside it: below it the pose rests on few matches and may itself be a few degrees
/// off.
const STRONG_PAIR_SHARE: f64 = 0.5;

/// Largest RMS reprojection error of the adjusted whole after a photo is placed, in multiples
/// of the inlier threshold; above it the placement is undone.
const MAX_RMS_FACTOR: f64 = 2.0;

/// Of a strong pair's matches, the share the adjusted cameras' epipolar geometry must keep
/// ([`Builder::off_epipolar`]).
const MIN_EPIPOLAR_SHARE: f64 = 0.5;

/// How far from the adjusted cameras' epipolar lines a strong pair's match may lie, in units
/// of the inlier threshold ([`Builder::off_epipolar`]).
const EPIPOLAR_FACTOR: f64 = 2.0;

/// Least median parallax of a preferred starting pair, degrees: depth from less is too
/// uncertain for the next photos to be placed on it (fox photos 9° apart at 3.6° of parallax
/// started a reconstruction none of the others fitted). Without such a pair, any pair with
/// [`ReconstructConfig::min_parallax_deg`] may start.
const START_PARALLAX_DEG: f64 = 12.0;

/// How much looser than the pixel threshold a pose's epipolar check is (in normalised units,
/// through guessed focal lengths that may be 20 % off).
const POSE_TOLERANCE: f64 = 2.0;

/// Cameras for `photos` from `matches` between them.
pub fn reconstruct(
    photos: &[Photo],
    matches: &[Matches],
    config: &ReconstructConfig,
) -> Result<Reconstruction, ReconstructError> {
    reconstruct_explained(photos, matches, config, &mut Vec::new())
}

/// [`reconstruct`], with each decision it takes pushed onto `steps`, on success or failure.
pub fn reconstruct_explained(
    photos: &[Photo],
    matches: &[Matches],
    config: &ReconstructConfig,
    steps: &mut Vec<Step>,
) -> Result<Reconstruction, ReconstructError> {
    if photos.len() < 2 {
        return Err(ReconstructError::TooFewPhotos(photos.len()));
    }
    for (photo, p) in photos.iter().enumerate() {
        let c = starting_camera(p, config, Isometry3::identity());
        to_camera(p, &c).map_err(|source| ReconstructError::BadCamera { photo, source })?;
    }
    for m in matches {
        let bad = m.a >= photos.len()
            || m.b >= photos.len()
            || m.a == m.b
            || m.pairs.iter().any(|&(i, j)| {
                i >= photos[m.a].keypoints.len() || j >= photos[m.b].keypoints.len()
            });
        if bad {
            return Err(ReconstructError::BadMatch { a: m.a, b: m.b });
        }
    }
    // Every pair's matches checked against a fundamental matrix, in pixels (the focal lengths
    // are guesses yet); its relative pose from the essential matrix the guesses make of it.
    // The start is the pair with the most inliers among those with parallax enough (the best
    // without it says why nothing starts).
    let mut starts: Vec<Start> = Vec::new();
    let mut best_without_parallax: Option<Start> = None;
    let mut linked = Tracks {
        parent: (0..photos.len()).collect(),
    };
    let mut best_inliers = (0, 0, 0);
    // Tracks join only matches that agree with their pair's geometry: one wrong match between
    // two tracks would otherwise merge them, and a few hundred merge everything.
    let mut verified = Vec::new();
    let mut pair_poses = Vec::new();
    for m in matches {
        let (ca, cb) = (
            starting_camera(&photos[m.a], config, Isometry3::identity()),
            starting_camera(&photos[m.b], config, Isometry3::identity()),
        );
        let pixels: Vec<Correspondence> = m
            .pairs
            .iter()
            .map(|&(i, j)| Correspondence {
                a: photos[m.a].keypoints[i],
                b: photos[m.b].keypoints[j],
            })
            .collect();
        let ransac = RansacConfig {
            min_inliers: config.min_inliers,
            seed: config.seed,
            ..RansacConfig::pixels(config.threshold_px, 1.0)
        };
        let mut check = PairCheck {
            a: m.a,
            b: m.b,
            matches: pixels.len(),
            fundamental: 0,
            pose: None,
            parallax_deg: None,
            verdict: PairVerdict::TooFewAgree,
        };
        let checked = match two_view::ransac(&pixels, &ransac, Epipolar::Fundamental) {
            Ok(checked) => checked,
            Err(RansacError::NoConsensus { inliers, .. }) => {
                if inliers > best_inliers.0 {
                    best_inliers = (inliers, m.a, m.b);
                }
                check.fundamental = inliers;
                steps.push(Step::Pair(check));
                continue;
            }
            Err(_) => {
                steps.push(Step::Pair(check));
                continue;
            }
        };
        check.fundamental = checked.inlier_count();
        let normalised_pairs: Vec<Correspondence> = pixels
            .iter()
            .map(|p| Correspondence {
                a: normalised(&ca, &p.a),
                b: normalised(&cb, &p.b),
            })
            .collect();
        // The pose: the essential matrix's four candidates and a plane's eight (photos of a
        // shoe on a floor are mostly floor, where the fundamental matrix is degenerate), the
        // one that the most matches agree with. Scored on every match, not only those the
        // fundamental matrix kept: a degenerate one drops the matches off the plane.
        let focal = (ca.focal + cb.focal) / 2.0;
        let mut candidates: Vec<_> = two_view::essential_from_fundamental(
            &checked.matrix,
            &ca.intrinsics_matrix(),
            &cb.intrinsics_matrix(),
        )
        .and_then(|e| two_view::decompose(&e))
        .into_iter()
        .flatten()
        .collect();
        let plane = RansacConfig {
            seed: config.seed,
            ..RansacConfig::pixels(config.threshold_px, focal)
        };
        let mut plane_mask = None;
        if let Some((h, mask)) = homography::ransac(&normalised_pairs, &plane) {
            let poses = homography::decompose(&h);
            // Nearly every match on one homography that allows no translation: the photos
            // were taken from one place (or are one photo twice), and depth is unobservable.
            let on_plane = mask.iter().filter(|&&i| i).count();
            if poses.is_empty()
                && on_plane >= config.min_inliers
                && 10 * on_plane >= 9 * pixels.len()
            {
                if best_without_parallax
                    .as_ref()
                    .is_none_or(|s| on_plane > s.inliers)
                {
                    best_without_parallax = Some(Start {
                        a: m.a,
                        b: m.b,
                        b_from_a: Isometry3::identity(),
                        inliers: on_plane,
                        parallax_deg: 0.0,
                    });
                }
                check.verdict = PairVerdict::SamePlace;
                steps.push(Step::Pair(check));
                continue;
            }
            candidates.extend(poses);
            plane_mask = Some(mask);
        }
        // The focal lengths are guesses yet, so the epipolar check in normalised units is
        // looser than the pixel one.
        let Some(pose) = two_view::best_pose(
            &candidates,
            &normalised_pairs,
            POSE_TOLERANCE * config.threshold_px / focal,
            plane_mask.as_deref(),
        ) else {
            check.verdict = PairVerdict::NoPose;
            steps.push(Step::Pair(check));
            continue;
        };
        check.pose = Some(pose.inlier_count());
        check.parallax_deg = Some(pose.median_parallax_deg);
        // The share of matches that agree with the fundamental matrix. (Counting those that
        // agree with the pose too let pairs of photos 60° and more apart through on wrong
        // matches of the floor's repeated pattern: a fifth of them fit some fundamental matrix
        // and another few per cent the pose, and their tracks merged unrelated points.)
        let agreeing = checked.inlier_count();
        if (agreeing as f64) < config.min_inlier_ratio * pixels.len() as f64 {
            if agreeing > best_inliers.0 {
                best_inliers = (agreeing, m.a, m.b);
            }
            check.verdict = PairVerdict::SmallShare;
            steps.push(Step::Pair(check));
            continue;
        }
        // Tracks join only the matches that agree with both, which a wrong match seldom does.
        verified.push(Matches {
            pairs: m
                .pairs
                .iter()
                .zip(checked.inliers.iter().zip(&pose.inliers))
                .filter(|(_, (f, e))| **f && **e)
                .map(|(pair, _)| *pair)
                .collect(),
            ..m.clone()
        });
        let start = Start {
            a: m.a,
            b: m.b,
            b_from_a: pose.b_from_a,
            inliers: pose.inlier_count(),
            parallax_deg: pose.median_parallax_deg,
        };
        if start.inliers > best_inliers.0 {
            best_inliers = (start.inliers, m.a, m.b);
        }
        if start.inliers < config.min_inliers {
            steps.push(Step::Pair(check));
            continue;
        }
        // Without parallax the translation's direction is not observed, and a photo placed
        // through it would be placed wrong (rendered set 19: photos 47° apart at 1.6° of
        // parallax, a pose 7° off that the known points it sees could not refute). Nor does a
        // pair too few of whose matches agree with its pose lend it (rendered set 8: photos
        // 60° apart, 21 matches, a photo turned 16°).
        if pose.median_parallax_deg >= config.min_parallax_deg {
            pair_poses.push(PairPose {
                a: m.a,
                b: m.b,
                b_from_a: pose.b_from_a,
                share: agreeing as f64 / pixels.len() as f64,
                agreeing: pixels
                    .iter()
                    .enumerate()
                    .filter(|&(i, _)| {
                        checked.inliers[i] && !plane_mask.as_ref().is_some_and(|m| m[i])
                    })
                    .map(|(_, p)| *p)
                    .collect(),
            });
        }
        linked.union(m.a, m.b);
        check.verdict = if start.parallax_deg >= config.min_parallax_deg {
            PairVerdict::Verified
        } else {
            PairVerdict::VerifiedWithoutParallax
        };
        steps.push(Step::Pair(check));
        if start.parallax_deg >= config.min_parallax_deg {
            starts.push(start);
        } else if best_without_parallax
            .as_ref()
            .is_none_or(|s| start.inliers > s.inliers)
        {
            best_without_parallax = Some(start);
        }
    }
    // The start lies among the photos that pairs link into the largest group, so a small
    // group whose one pair happens to agree best cannot strand the rest (photos taken 30°
    // apart are linked in a chain, and one weak pair splits it).
    let mut group_size = vec![0usize; photos.len()];
    for photo in 0..photos.len() {
        group_size[linked.find(photo)] += 1;
    }
    let best = starts.into_iter().max_by_key(|s| {
        (
            group_size[linked.find(s.a)],
            s.parallax_deg >= START_PARALLAX_DEG,
            s.inliers,
        )
    });
    let Some(start) = best else {
        if let Some(s) = best_without_parallax {
            return Err(ReconstructError::NoParallax {
                a: s.a,
                b: s.b,
                inliers: s.inliers,
                parallax_deg: s.parallax_deg,
                min_deg: config.min_parallax_deg,
            });
        }
        let (best, a, b) = best_inliers;
        return Err(ReconstructError::NothingShared {
            best,
            needed: config.min_inliers,
            photos: if best > 0 {
                format!("{} photos, the best pair photos {a} and {b}", photos.len())
            } else {
                format!("none of the {} photos' pairs", photos.len())
            },
        });
    };
    let mut builder = Builder {
        photos,
        tracks: tracks(photos, &verified),
        config: *config,
        cameras: vec![None; photos.len()],
        points: Vec::new(),
        pair_poses,
        rms_px: f64::INFINITY,
        refused: vec![false; photos.len()],
        steps,
    };
    builder.points = vec![None; builder.tracks.len()];
    builder.cameras[start.a] = Some(starting_camera(
        &photos[start.a],
        config,
        Isometry3::identity(),
    ));
    builder.cameras[start.b] = Some(starting_camera(&photos[start.b], config, start.b_from_a));
    builder.triangulate();
    builder.adjust();
    let started = builder.points.iter().flatten().count();
    builder.steps.push(Step::Start {
        a: start.a,
        b: start.b,
        inliers: start.inliers,
        parallax_deg: start.parallax_deg,
        points: started,
    });
    if started < config.min_inliers {
        return Err(ReconstructError::NothingShared {
            best: started,
            needed: config.min_inliers,
            photos: format!(
                "photos {} and {} agree on a pose but only {started} of their points triangulate",
                start.a, start.b
            ),
        });
    }
    while builder.place_next() {}
    for photo in (0..photos.len()).filter(|&i| builder.cameras[i].is_none()) {
        let known = builder
            .tracks
            .iter()
            .zip(&builder.points)
            .filter(|(track, point)| point.is_some() && track.iter().any(|&(p, _)| p == photo))
            .count();
        builder.steps.push(Step::Unplaced { photo, known });
    }
    let cameras = photos
        .iter()
        .zip(&builder.cameras)
        .enumerate()
        .map(|(photo, (p, c))| {
            c.map(|c| to_camera(p, &c))
                .transpose()
                .map_err(|source| ReconstructError::BadCamera { photo, source })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let points = builder
        .tracks
        .iter()
        .zip(&builder.points)
        .filter_map(|(track, point)| {
            point.map(|position| ScenePoint {
                position,
                track: track.clone(),
            })
        })
        .collect();
    Ok(Reconstruction {
        cameras,
        points,
        initial_pair: (start.a, start.b),
        rms_px: builder.rms_px,
    })
}

impl Reconstruction {
    /// The placed photos' cameras named by `names` (the photos' names, in the order the photos
    /// were given), and which photos were placed and which not: what every front end reports.
    pub fn calibration(&self, names: &[String]) -> PlacedPhotos {
        let mut placed = PlacedPhotos::default();
        for (name, camera) in names.iter().zip(&self.cameras) {
            match camera {
                Some(camera) => {
                    placed.calibration.cameras.push(NamedCamera {
                        name: name.clone(),
                        camera: camera.clone(),
                    });
                    placed.placed.push(name.clone());
                }
                None => placed.unplaced.push(name.clone()),
            }
        }
        placed
    }
}

/// A [`Reconstruction`]'s cameras by photo name ([`Reconstruction::calibration`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlacedPhotos {
    /// One camera per placed photo, named as the photo, in the photos' order; at an arbitrary
    /// scale until [`Calibration::scaled`].
    pub calibration: Calibration,
    /// The photos with a camera.
    pub placed: Vec<String>,
    /// The photos that could not be placed.
    pub unplaced: Vec<String>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector2, Vector3};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// `views` cameras on an arc around 400 points on a 30 cm object, 800×600 at focal 700;
    /// each photo's keypoint `i` is point `i` where the photo sees it, with `noise_px` of noise,
    /// and matches join every pair of photos, a fraction `wrong` of them to a random keypoint.
    fn scene(
        views: usize,
        noise_px: f64,
        wrong: f64,
    ) -> (Vec<Photo>, Vec<Matches>, Vec<Camera>, Vec<Point3<f64>>) {
        let angles: Vec<f64> = (0..views)
            .map(|i| -0.8 + 1.6 * i as f64 / (views - 1) as f64)
            .collect();
        scene_at(&angles, noise_px, wrong)
    }

    /// [`scene`] with the cameras at `angles` round the object, radians.
    fn scene_at(
        angles: &[f64],
        noise_px: f64,
        wrong: f64,
    ) -> (Vec<Photo>, Vec<Matches>, Vec<Camera>, Vec<Point3<f64>>) {
        let views = angles.len();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let points: Vec<Point3<f64>> = (0..400)
            .map(|_| {
                Point3::new(
                    rng.random_range(-0.15..0.15),
                    rng.random_range(-0.05..0.05),
                    rng.random_range(-0.05..0.05),
                )
            })
            .collect();
        let intrinsics = Intrinsics {
            fx: 700.0,
            fy: 700.0,
            cx: 399.5,
            cy: 299.5,
        };
        let cameras: Vec<Camera> = angles
            .iter()
            .map(|&angle| {
                let eye = Point3::new(0.6 * angle.sin(), 0.25, -0.6 * angle.cos());
                Camera::look_at(intrinsics, 800, 600, eye, Point3::origin(), Vector3::y()).unwrap()
            })
            .collect();
        let photos: Vec<Photo> = cameras
            .iter()
            .map(|c| Photo {
                width: 800,
                height: 600,
                keypoints: points
                    .iter()
                    .map(|p| {
                        c.project(p).unwrap().pixel
                            + Vector2::new(
                                rng.random_range(-noise_px..=noise_px),
                                rng.random_range(-noise_px..=noise_px),
                            )
                    })
                    .collect(),
                focal_px: None,
            })
            .collect();
        let mut matches = Vec::new();
        for a in 0..views {
            for b in a + 1..views {
                let pairs = (0..points.len())
                    .map(|i| {
                        if rng.random_range(0.0..1.0) < wrong {
                            (i, rng.random_range(0..points.len()))
                        } else {
                            (i, i)
                        }
                    })
                    .collect();
                matches.push(Matches { a, b, pairs });
            }
        }
        (photos, matches, cameras, points)
    }

    #[test]
    fn six_photos_with_noise_and_wrong_matches_give_their_cameras() {
        let (photos, matches, truth, points) = scene(6, 0.5, 0.2);
        let found = reconstruct(&photos, &matches, &ReconstructConfig::default()).unwrap();
        assert!(found.cameras.iter().all(Option::is_some));
        // Scaled by the true distance between two triangulated points (as by a shoe's length),
        // then aligned on the first camera: rotations, centres and focal lengths are the truth's.
        assert!(found.rms_px < 1.0, "{}", found.rms_px);
        let truth_of = |p: &ScenePoint| points[p.track[0].1];
        let (p, q) = (&found.points[0], &found.points[1]);
        let s = (truth_of(p) - truth_of(q)).norm() / (p.position - q.position).norm();
        let names: Vec<String> = (0..6).map(|i| format!("photo{i}.jpg")).collect();
        let named = found.calibration(&names);
        assert_eq!(named.placed, names);
        assert!(named.unplaced.is_empty());
        let metric = named.calibration.scaled(s).unwrap();
        let (a, _) = found.initial_pair;
        let found_first = metric.cameras[a].camera.world_from_camera;
        let true_first = truth[a].world_from_camera;
        for (found, truth) in metric.cameras.iter().map(|c| &c.camera).zip(&truth) {
            let f = found_first.inverse() * found.world_from_camera;
            let t = true_first.inverse() * truth.world_from_camera;
            let rotation = f.rotation.angle_to(&t.rotation).to_degrees();
            let centre = (f.translation.vector - t.translation.vector).norm();
            assert!(rotation < 0.5, "{rotation}°");
            assert!(centre < 0.01, "{centre} m");
            assert!(
                (found.intrinsics.fx - 700.0).abs() < 10.0,
                "{}",
                found.intrinsics.fx
            );
        }
    }

    #[test]
    fn the_steps_name_every_pair_the_start_and_each_photo_placed() {
        let (photos, matches, ..) = scene(5, 0.5, 0.2);
        let mut steps = Vec::new();
        let found =
            reconstruct_explained(&photos, &matches, &ReconstructConfig::default(), &mut steps)
                .unwrap();
        let pairs = steps.iter().filter(|s| matches!(s, Step::Pair(_))).count();
        assert_eq!(pairs, 10);
        let starts: Vec<&Step> = steps
            .iter()
            .filter(|s| matches!(s, Step::Start { .. }))
            .collect();
        let (a, b) = found.initial_pair;
        assert!(
            matches!(starts[..], [Step::Start { a: sa, b: sb, points, .. }] if (*sa, *sb) == (a, b) && *points >= 30),
            "{starts:?}"
        );
        let placed: Vec<usize> = steps
            .iter()
            .filter_map(|s| match s {
                Step::Placed { photo, rms_px, .. } => {
                    assert!(*rms_px < 1.0, "{s}");
                    Some(*photo)
                }
                _ => None,
            })
            .collect();
        let mut all: Vec<usize> = placed.iter().copied().chain([a, b]).collect();
        all.sort_unstable();
        assert_eq!(all, vec![0, 1, 2, 3, 4]);
        // Photos by name, and by index in the default text.
        let named = steps[pairs].describe(&|i| format!("photo{i}.jpg"));
        assert!(
            named.starts_with(&format!("start: photos photo{a}.jpg and photo{b}.jpg (")),
            "{named}"
        );
        assert!(
            steps[pairs]
                .to_string()
                .starts_with(&format!("start: photos {a} and {b} (")),
            "{}",
            steps[pairs]
        );
    }

    #[test]
    fn a_start_with_parallax_is_preferred_to_more_matches_without() {
        // Photos 0 and 1 are 9° apart, with every match; the other pairs, 21° and more
        // apart, lose a third of theirs. Started from 0 and 1, depth would be twice as
        // uncertain as from a pair 21° apart.
        let (photos, mut matches, truth, _) =
            scene_at(&[-0.8, -0.64, -0.2, 0.2, 0.5, 0.8], 0.5, 0.0);
        for m in &mut matches {
            if (m.a, m.b) != (0, 1) {
                m.pairs.truncate(270);
            }
        }
        let mut steps = Vec::new();
        let found =
            reconstruct_explained(&photos, &matches, &ReconstructConfig::default(), &mut steps)
                .unwrap();
        // The premise: 0 and 1 are verified with parallax, and with the most inliers.
        let close = steps.iter().find_map(|s| match s {
            Step::Pair(p) if (p.a, p.b) == (0, 1) => Some(p.clone()),
            _ => None,
        });
        assert!(
            close
                .as_ref()
                .is_some_and(|p| p.verdict == PairVerdict::Verified
                    && p.pose.is_some_and(|n| n > 270)
                    && p.parallax_deg.is_some_and(|d| d < START_PARALLAX_DEG)),
            "{close:?}"
        );
        assert_ne!(found.initial_pair, (0, 1));
        assert!(found.cameras.iter().all(Option::is_some));
        let estimated: Vec<Option<Camera>> = found.cameras.clone();
        let errors = super::super::accuracy::pose_errors(&estimated, &truth);
        assert!(
            errors.rotation_deg.iter().all(|&e| e < 0.5),
            "{:?}",
            errors.rotation_deg
        );
    }

    #[test]
    fn a_photo_turned_from_its_pairs_poses_is_undone() {
        use nalgebra::Translation3;
        let (guessed, ..) = scene(2, 0.0, 0.0);
        let mut from_files = guessed.clone();
        for p in &mut from_files {
            p.focal_px = Some(700.0);
        }
        // Photo 0's pair pose with photo 1, `share` of its matches agreeing, turns 1 by 20°
        // about y; the whole puts it at 20° + `extra`, having placed it `through` photo 0 or
        // by PnP.
        let turned = |photos: &[Photo], extra_deg: f64, through: Option<usize>, share: f64| {
            let at = |deg: f64| BundleCamera {
                camera_from_world: Isometry3::from_parts(
                    Translation3::new(0.1, 0.0, 0.0),
                    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), deg.to_radians()),
                ),
                focal: 700.0,
                principal: Point2::new(399.5, 299.5),
            };
            let mut steps = Vec::new();
            let pair = [PairPose {
                a: 0,
                b: 1,
                b_from_a: Isometry3::rotation(Vector3::y() * 20f64.to_radians()),
                share,
                agreeing: Vec::new(),
            }];
            let builder = Builder {
                photos,
                tracks: Vec::new(),
                config: ReconstructConfig::default(),
                cameras: vec![Some(at(0.0)), Some(at(20.0 + extra_deg))],
                points: Vec::new(),
                pair_poses: pair.to_vec(),
                rms_px: 0.5,
                refused: vec![false; 2],
                steps: &mut steps,
            };
            builder.turned_from_pairs(1, through)
        };
        let degrees = |undo: Option<Undo>| match undo {
            Some(Undo::Turned { neighbour: 0, deg }) => Some(deg),
            None => None,
            other => panic!("{other:?}"),
        };
        // Through photo 0: more than 3° is too far, whatever the pair's share.
        assert_eq!(turned(&from_files, 0.0, Some(0), 0.3), None);
        assert_eq!(turned(&from_files, 2.5, Some(0), 0.3), None);
        let deg = degrees(turned(&from_files, -10.0, Some(0), 0.3)).unwrap();
        assert!((deg - 10.0).abs() < 1e-9, "{deg}");
        // Placed by PnP: a strong pair allows 5°, a weak one says nothing.
        assert_eq!(turned(&from_files, 4.0, None, 0.6), None);
        let deg = degrees(turned(&from_files, 6.0, None, 0.6)).unwrap();
        assert!((deg - 6.0).abs() < 1e-9, "{deg}");
        assert_eq!(turned(&from_files, 10.0, None, 0.3), None);
        // With guessed focal lengths the pair's own pose is no better than the whole's.
        assert_eq!(turned(&guessed, -10.0, Some(0), 0.6), None);
        assert_eq!(turned(&guessed, -10.0, None, 0.6), None);
    }

    #[test]
    fn a_photo_whose_strong_pairs_matches_leave_its_epipolar_lines_is_undone() {
        // Two photos of the scene, placed where they are, and their pair's matches in pixels:
        // every match fits. Photo 1 turned 8° on the spot fits few of them; a pair too few of
        // whose matches agreed with it (a weak pair) says nothing either way.
        let (photos, _, cameras, points) = scene(2, 0.0, 0.0);
        let placed = |c: &Camera| BundleCamera {
            camera_from_world: c.world_from_camera.inverse(),
            focal: c.intrinsics.fx,
            principal: Point2::new(c.intrinsics.cx, c.intrinsics.cy),
        };
        let agreeing: Vec<Correspondence> = points
            .iter()
            .map(|p| Correspondence {
                a: cameras[0].project(p).unwrap().pixel,
                b: cameras[1].project(p).unwrap().pixel,
            })
            .collect();
        let off = |turn_deg: f64, share: f64| {
            let mut one = placed(&cameras[1]);
            let turn = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), turn_deg.to_radians());
            one.camera_from_world = Isometry3::from_parts(
                (turn * one.camera_from_world.translation.vector).into(),
                turn * one.camera_from_world.rotation,
            );
            let mut steps = Vec::new();
            let builder = Builder {
                photos: &photos,
                tracks: Vec::new(),
                config: ReconstructConfig::default(),
                cameras: vec![Some(placed(&cameras[0])), Some(one)],
                points: Vec::new(),
                pair_poses: vec![PairPose {
                    a: 0,
                    b: 1,
                    b_from_a: Isometry3::identity(),
                    share,
                    agreeing: agreeing.clone(),
                }],
                rms_px: 0.5,
                refused: vec![false; 2],
                steps: &mut steps,
            };
            builder.off_epipolar(1)
        };
        assert_eq!(off(0.0, 0.8), None);
        match off(8.0, 0.8) {
            Some(Undo::OffEpipolar {
                neighbour: 0,
                share,
            }) => {
                assert!(share < MIN_EPIPOLAR_SHARE, "{share}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(off(8.0, 0.3), None);
        // The share itself: half the matches moved 30 px down in photo 1 leave its lines.
        let moved: Vec<Correspondence> = agreeing
            .iter()
            .enumerate()
            .map(|(i, c)| Correspondence {
                b: c.b + Vector2::new(0.0, if i % 2 == 0 { 30.0 } else { 0.0 }),
                ..*c
            })
            .collect();
        let (a, b) = (placed(&cameras[0]), placed(&cameras[1]));
        assert_eq!(epipolar_share(&a, &b, &agreeing, 1e-6), Some(1.0));
        assert_eq!(epipolar_share(&a, &b, &moved, 4.0), Some(0.5));
        assert_eq!(epipolar_share(&a, &b, &[], 4.0), None);
    }

    #[test]
    fn photos_that_share_nothing_or_one_place_are_refused_by_name() {
        let (photos, ..) = scene(3, 0.0, 0.0);
        assert_eq!(
            reconstruct(&photos[..1], &[], &ReconstructConfig::default()),
            Err(ReconstructError::TooFewPhotos(1))
        );
        // Unrelated photos: every match random.
        let (photos, matches, ..) = scene(3, 0.5, 1.0);
        let err = reconstruct(&photos, &matches, &ReconstructConfig::default()).unwrap_err();
        assert!(
            matches!(err, ReconstructError::NothingShared { .. }),
            "{err}"
        );
        // The same photo twice: no parallax.
        let (mut photos, ..) = scene(2, 0.0, 0.0);
        photos[1] = photos[0].clone();
        let same = vec![Matches {
            a: 0,
            b: 1,
            pairs: (0..400).map(|i| (i, i)).collect(),
        }];
        let err = reconstruct(&photos, &same, &ReconstructConfig::default()).unwrap_err();
        assert!(
            matches!(
                err,
                ReconstructError::NoParallax { .. } | ReconstructError::NothingShared { .. }
            ),
            "{err}"
        );
        // A match that names a keypoint that is not there.
        let bad = vec![Matches {
            a: 0,
            b: 1,
            pairs: vec![(0, 9999)],
        }];
        assert_eq!(
            reconstruct(&photos, &bad, &ReconstructConfig::default()),
            Err(ReconstructError::BadMatch { a: 0, b: 1 })
        );
    }
}
