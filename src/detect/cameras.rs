//! Which calibrated camera took which image: the one rule the command line and the page share.
//!
//! An image finds its camera by name ([`Calibration::for_image`]: the exact file name first, then
//! the first camera whose stem agrees). When no image is named like any camera and there are as
//! many cameras as images, they pair in order. A camera claimed by two images, or one whose size
//! is not its image's, is an error: the calibration does not belong to these images.

use serde::{Deserialize, Serialize};

use crate::calibration::Calibration;

/// What matching needs to know of an image.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageInfo {
    /// File name (a path works too: only its last component's name and stem count).
    pub name: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

/// Per image, the index of its camera in the calibration.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct CameraMatch {
    /// Per image: its camera, `None` where no camera has its name.
    pub cameras: Vec<Option<usize>>,
    /// Whether images and cameras were paired in order, no name agreeing.
    pub by_order: bool,
}

impl CameraMatch {
    /// Images that found a camera.
    pub fn matched(&self) -> usize {
        self.cameras.iter().flatten().count()
    }
}

/// Why a calibration does not fit the images.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MatchError {
    /// Two images found the same camera.
    #[error("camera {camera:?} matches two images, {first} and {second}")]
    TwoImages {
        /// The camera's name.
        camera: String,
        /// One image.
        first: String,
        /// The other.
        second: String,
    },
    /// A camera is calibrated for another image size.
    #[error("camera {camera:?} is {camera_width}×{camera_height} but {image} is {width}×{height}")]
    Size {
        /// The camera's name.
        camera: String,
        /// Its calibrated width.
        camera_width: u32,
        /// Its calibrated height.
        camera_height: u32,
        /// The image.
        image: String,
        /// The image's width.
        width: u32,
        /// The image's height.
        height: u32,
    },
}

/// Pairs `images` with the cameras of `calibration` (rules in the module doc).
pub fn match_cameras(
    calibration: &Calibration,
    images: &[ImageInfo],
) -> Result<CameraMatch, MatchError> {
    let by_name: Vec<Option<usize>> = images
        .iter()
        .map(|image| calibration.for_image(&image.name))
        .collect();
    let by_order = by_name.iter().all(Option::is_none)
        && !images.is_empty()
        && calibration.cameras.len() == images.len();
    let cameras = if by_order {
        (0..images.len()).map(Some).collect()
    } else {
        by_name
    };
    for (i, camera) in cameras.iter().enumerate() {
        let Some(c) = *camera else { continue };
        let named = &calibration.cameras[c];
        if let Some(first) = cameras[..i].iter().position(|&o| o == Some(c)) {
            return Err(MatchError::TwoImages {
                camera: named.name.clone(),
                first: images[first].name.clone(),
                second: images[i].name.clone(),
            });
        }
        let image = &images[i];
        if (named.camera.width, named.camera.height) != (image.width, image.height) {
            return Err(MatchError::Size {
                camera: named.name.clone(),
                camera_width: named.camera.width,
                camera_height: named.camera.height,
                image: image.name.clone(),
                width: image.width,
                height: image.height,
            });
        }
    }
    Ok(CameraMatch { cameras, by_order })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::tests::named_rig as calibration;

    fn images(names: &[&str]) -> Vec<ImageInfo> {
        names
            .iter()
            .map(|name| ImageInfo {
                name: (*name).into(),
                width: 160,
                height: 120,
            })
            .collect()
    }

    #[test]
    fn an_exact_name_wins_over_an_earlier_stem() {
        // The rule the page's own copy got wrong: it took the first camera whose name *or* stem
        // agreed, so view0.png went to the camera "view0.jpg".
        let c = calibration(&["view0.jpg", "view0.png", "view1"]);
        let m = match_cameras(&c, &images(&["shots/view0.png", "view1.webp"])).unwrap();
        assert_eq!(m.cameras, vec![Some(1), Some(2)]);
        assert!(!m.by_order);
        let m = match_cameras(&c, &images(&["view0.jpg", "view0.png"])).unwrap();
        assert_eq!(m.cameras, vec![Some(0), Some(1)]);
    }

    #[test]
    fn unnamed_images_pair_in_order_only_when_the_counts_agree() {
        let c = calibration(&["a", "b"]);
        let m = match_cameras(&c, &images(&["x.png", "y.png"])).unwrap();
        assert_eq!((m.cameras, m.by_order), (vec![Some(0), Some(1)], true));
        let m = match_cameras(&c, &images(&["x.png", "y.png", "z.png"])).unwrap();
        assert_eq!(m.cameras, vec![None, None, None]);
        assert_eq!(m.matched(), 0);
        // Some named, some not: no pairing in order.
        let m = match_cameras(&c, &images(&["b.png", "y.png"])).unwrap();
        assert_eq!((m.cameras, m.by_order), (vec![Some(1), None], false));
    }

    #[test]
    fn a_camera_for_two_images_or_another_size_is_refused() {
        let c = calibration(&["view0", "view1"]);
        let err = match_cameras(&c, &images(&["view0.png", "a/view0.jpg"])).unwrap_err();
        assert_eq!(
            err.to_string(),
            "camera \"view0\" matches two images, view0.png and a/view0.jpg"
        );
        let mut wrong = images(&["view0.png", "view1.png"]);
        wrong[1].width = 320;
        let err = match_cameras(&c, &wrong).unwrap_err();
        assert_eq!(
            err.to_string(),
            "camera \"view1\" is 160×120 but view1.png is 320×120"
        );
    }
}
