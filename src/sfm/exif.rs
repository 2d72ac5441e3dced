//! A photo's focal length in pixels from its EXIF data (read by the `kamadak-exif` crate), the
//! intrinsics a reconstruction starts from.
//!
//! Two ways, the first that the file allows:
//! - `FocalLengthIn35mmFilm`: the focal length a 36 × 24 mm frame would need for the same
//!   field of view. Phones write it; it is scaled by the diagonals, the image's in pixels over
//!   the frame's 43.27 mm, which holds whatever the photo's aspect ratio.
//! - `FocalLength` in mm with `FocalPlaneXResolution` (sensor pixels per unit, the unit from
//!   `FocalPlaneResolutionUnit`), scaled by the photo's width over `PixelXDimension` when the
//!   photo was resized after it was taken.
//!
//! Neither is a calibration: both say the lens's nominal focal length, which the bundle
//! adjustment refines no further when the file gives it (it is usually within a few per cent).
//! A photo without either gets the reconstruction's default field of view, refined.

use exif::{In, Reader, Tag, Value};

/// How a focal length was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FocalSource {
    /// From `FocalLengthIn35mmFilm`.
    Equivalent35mm,
    /// From `FocalLength` and `FocalPlaneXResolution`.
    FocalPlane,
}

/// A focal length in pixels and where it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Focal {
    /// Pixels.
    pub pixels: f64,
    /// Which tags gave it.
    pub source: FocalSource,
}

/// The diagonal of a 36 × 24 mm frame, mm.
const FULL_FRAME_DIAGONAL_MM: f64 = 43.266_615_305_567_87;

fn number(value: &Value) -> Option<f64> {
    match value {
        Value::Rational(r) => r.first().filter(|r| r.denom != 0).map(|r| r.to_f64()),
        other => other.get_uint(0).map(f64::from),
    }
}

/// The focal length in pixels of a photo `width` × `height` pixels (as decoded, whatever its
/// orientation tag) from the EXIF data in its file `bytes` (JPEG, PNG, WebP, HEIF or TIFF);
/// `None` when the file has no EXIF data or neither way applies.
pub fn focal_length(bytes: &[u8], width: u32, height: u32) -> Option<Focal> {
    let exif = Reader::new()
        .read_from_container(&mut std::io::Cursor::new(bytes))
        .ok()?;
    let field = |tag| {
        exif.get_field(tag, In::PRIMARY)
            .and_then(|f| number(&f.value))
            .filter(|v| v.is_finite() && *v > 0.0)
    };
    let (w, h) = (f64::from(width), f64::from(height));
    if let Some(f35) = field(Tag::FocalLengthIn35mmFilm) {
        return Some(Focal {
            pixels: f35 * w.hypot(h) / FULL_FRAME_DIAGONAL_MM,
            source: FocalSource::Equivalent35mm,
        });
    }
    let focal_mm = field(Tag::FocalLength)?;
    let per_unit = field(Tag::FocalPlaneXResolution)?;
    let unit_mm = match exif
        .get_field(Tag::FocalPlaneResolutionUnit, In::PRIMARY)
        .and_then(|f| f.value.get_uint(0))
        .unwrap_or(2)
    {
        2 => 25.4,
        3 => 10.0,
        4 => 1.0,
        5 => 1e-3,
        _ => return None,
    };
    // The sensor's resolution is of the photo as taken; the long side of what was taken is
    // PixelXDimension (or the decoded width if the tag is missing).
    let taken_width = field(Tag::PixelXDimension).unwrap_or(w.max(h));
    let pixels = focal_mm * per_unit / unit_mm * w.max(h) / taken_width;
    pixels.is_finite().then_some(Focal {
        pixels,
        source: FocalSource::FocalPlane,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use exif::experimental::Writer;
    use exif::{Field, Rational};

    /// 8×8 black pixels encoded as `format`.
    fn encoded(format: image::ImageFormat) -> Vec<u8> {
        let mut bytes = Vec::new();
        image::DynamicImage::new_luma8(8, 8)
            .write_to(&mut std::io::Cursor::new(&mut bytes), format)
            .unwrap();
        bytes
    }

    /// A JPEG of 8×8 black pixels carrying `fields` as its EXIF APP1 segment.
    fn jpeg_with(fields: &[Field]) -> Vec<u8> {
        let mut tiff = std::io::Cursor::new(Vec::new());
        let mut writer = Writer::new();
        for f in fields {
            writer.push_field(f);
        }
        writer.write(&mut tiff, false).unwrap();
        let image = encoded(image::ImageFormat::Jpeg);
        let payload = [b"Exif\0\0".as_slice(), tiff.get_ref()].concat();
        let length = u16::try_from(payload.len() + 2).unwrap().to_be_bytes();
        [&image[..2], &[0xff, 0xe1], &length, &payload, &image[2..]].concat()
    }

    fn field(tag: Tag, value: Value) -> Field {
        Field {
            tag,
            ifd_num: In::PRIMARY,
            value,
        }
    }

    #[test]
    fn a_35mm_equivalent_scales_by_the_diagonal() {
        // 26 mm equivalent (a phone's main camera) on a 4000×3000 photo: 26 · 5000 / 43.27.
        let bytes = jpeg_with(&[field(Tag::FocalLengthIn35mmFilm, Value::Short(vec![26]))]);
        let focal = focal_length(&bytes, 4000, 3000).unwrap();
        assert_eq!(focal.source, FocalSource::Equivalent35mm);
        assert!((focal.pixels - 26.0 * 5000.0 / 43.266_615_305_567_87).abs() < 1e-9);
        // The same photo turned by its orientation tag has the same diagonal.
        assert_eq!(focal_length(&bytes, 3000, 4000), Some(focal));
    }

    #[test]
    fn a_focal_length_in_mm_uses_the_focal_plane_resolution() {
        // 4.25 mm at 1 000 pixels per mm of sensor, taken at 4032 wide, decoded at 2016.
        let rational = |num, denom| Value::Rational(vec![Rational { num, denom }]);
        let bytes = jpeg_with(&[
            field(Tag::FocalLength, rational(425, 100)),
            field(Tag::FocalPlaneXResolution, rational(10_000, 1)),
            field(Tag::FocalPlaneResolutionUnit, Value::Short(vec![3])),
            field(Tag::PixelXDimension, Value::Long(vec![4032])),
        ]);
        let focal = focal_length(&bytes, 2016, 1512).unwrap();
        assert_eq!(focal.source, FocalSource::FocalPlane);
        assert!(
            (focal.pixels - 4.25 * 1000.0 / 2.0).abs() < 1e-9,
            "{}",
            focal.pixels
        );
    }

    #[test]
    fn files_without_the_tags_or_with_nonsense_give_none() {
        let rational = |num, denom| Value::Rational(vec![Rational { num, denom }]);
        // A focal length alone says nothing in pixels.
        assert_eq!(
            focal_length(
                &jpeg_with(&[field(Tag::FocalLength, rational(4, 1))]),
                800,
                600
            ),
            None
        );
        assert_eq!(
            focal_length(
                &jpeg_with(&[field(Tag::FocalLengthIn35mmFilm, Value::Short(vec![0]))]),
                800,
                600
            ),
            None
        );
        assert_eq!(focal_length(&encoded(image::ImageFormat::Png), 8, 8), None);
        assert_eq!(focal_length(b"not an image", 8, 8), None);
        assert_eq!(focal_length(&[], 8, 8), None);
    }
}
