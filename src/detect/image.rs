//! The image type detection works on: RGB in `[0, 1]`, planar, from file bytes, a canvas's
//! RGBA pixels or the renderer's planes, its size checked once here.

use super::DetectError;

/// The largest image side accepted, pixels: beyond it decoding alone would exhaust a page's
/// memory, and the model sees at most its input size anyway.
pub const MAX_IMAGE_SIDE: usize = 16_384;

/// An RGB image in `[0, 1]`, planar `[3, height, width]`, as the model takes it. (Named for its
/// layout, so it is not mistaken for `image::RgbImage`, the 8-bit interleaved pictures figures use.)
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarRgb {
    width: usize,
    height: usize,
    planar: Vec<f32>,
}

impl PlanarRgb {
    /// Decodes PNG, JPEG or WebP bytes (alpha is dropped), turned upright as their EXIF
    /// orientation says.
    ///
    /// Phones store a photo as the sensor read it and record in EXIF how to turn it; browsers
    /// apply that (`createImageBitmap`, `<img>`), so the command line and the npm package's
    /// bytes input must too, or a point clicked on the page lands elsewhere here.
    pub fn decode(bytes: &[u8]) -> Result<Self, DetectError> {
        let (decoder, orientation) = oriented_decoder(bytes)?;
        let mut decoded = image::DynamicImage::from_decoder(decoder)
            .map_err(|e| DetectError::Decode(e.to_string()))?;
        decoded.apply_orientation(orientation);
        let decoded = decoded.into_rgb8();
        let (w, h) = (decoded.width() as usize, decoded.height() as usize);
        Self::from_interleaved(w, h, decoded.as_raw(), 3)
    }

    /// The size [`Self::decode`] gives these bytes (upright), read from the header alone: a
    /// batch of files is checked before any is decoded in full, and only one needs to be held
    /// at a time (a 4000×3000 photo is 144 MB as planar floats).
    pub fn probe(bytes: &[u8]) -> Result<(usize, usize), DetectError> {
        use image::metadata::Orientation::{Rotate90, Rotate90FlipH, Rotate270, Rotate270FlipH};
        let (decoder, orientation) = oriented_decoder(bytes)?;
        let (w, h) = image::ImageDecoder::dimensions(&decoder);
        Ok(match orientation {
            Rotate90 | Rotate270 | Rotate90FlipH | Rotate270FlipH => (h as usize, w as usize),
            _ => (w as usize, h as usize),
        })
    }

    /// From 8-bit RGBA pixels, row-major (a canvas's `ImageData`); alpha is dropped.
    pub fn from_rgba8(width: usize, height: usize, rgba: &[u8]) -> Result<Self, DetectError> {
        check_size(width, height)?;
        Self::from_interleaved(width, height, rgba, 4)
    }

    /// From planar RGB in `[0, 1]`, `[3, height, width]` (the renderer's format).
    pub fn from_planar(width: usize, height: usize, planar: Vec<f32>) -> Result<Self, DetectError> {
        check_size(width, height)?;
        if planar.len() != 3 * width * height {
            return Err(DetectError::Image(format!(
                "{width}×{height} RGB needs {} values, got {}",
                3 * width * height,
                planar.len()
            )));
        }
        if planar.iter().any(|v| !v.is_finite()) {
            return Err(DetectError::Image("a pixel value is not finite".into()));
        }
        Ok(Self {
            width,
            height,
            planar,
        })
    }

    fn from_interleaved(
        width: usize,
        height: usize,
        pixels: &[u8],
        channels: usize,
    ) -> Result<Self, DetectError> {
        let plane = width * height;
        if pixels.len() != channels * plane {
            return Err(DetectError::Image(format!(
                "{width}×{height} with {channels} channels needs {} bytes, got {}",
                channels * plane,
                pixels.len()
            )));
        }
        let mut planar = vec![0.0f32; 3 * plane];
        for (k, px) in pixels.chunks_exact(channels).enumerate() {
            for c in 0..3 {
                planar[c * plane + k] = f32::from(px[c]) / 255.0;
            }
        }
        Ok(Self {
            width,
            height,
            planar,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Planar RGB in `[0, 1]`.
    pub fn planar(&self) -> &[f32] {
        &self.planar
    }

    /// The pixels of `region` (which [`super::crop::shoe_region`] keeps inside the image; a
    /// region reaching past the edge is cut at it).
    pub fn crop(&self, region: &super::crop::Region) -> Self {
        let x0 = region.x.min(self.width - 1);
        let y0 = region.y.min(self.height - 1);
        let w = region.width.clamp(1, self.width - x0);
        let h = region.height.clamp(1, self.height - y0);
        let plane = self.width * self.height;
        let mut planar = Vec::with_capacity(3 * w * h);
        for c in 0..3 {
            for y in y0..y0 + h {
                let row = c * plane + y * self.width;
                planar.extend_from_slice(&self.planar[row + x0..row + x0 + w]);
            }
        }
        Self {
            width: w,
            height: h,
            planar,
        }
    }
}

/// A decoder of PNG, JPEG or WebP bytes whose size is checked, and the image's EXIF orientation
/// (none where the EXIF block is missing or damaged: not worth refusing the picture for).
fn oriented_decoder(
    bytes: &[u8],
) -> Result<(impl image::ImageDecoder + '_, image::metadata::Orientation), DetectError> {
    let mut decoder = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| DetectError::Decode(e.to_string()))?
        .into_decoder()
        .map_err(|e| DetectError::Decode(e.to_string()))?;
    let (w, h) = image::ImageDecoder::dimensions(&decoder);
    check_size(w as usize, h as usize)?;
    let orientation = image::ImageDecoder::orientation(&mut decoder)
        .unwrap_or(image::metadata::Orientation::NoTransforms);
    Ok((decoder, orientation))
}

fn check_size(width: usize, height: usize) -> Result<(), DetectError> {
    if width == 0 || height == 0 {
        return Err(DetectError::Image(format!(
            "the image is empty ({width}×{height})"
        )));
    }
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(DetectError::Image(format!(
            "{width}×{height} is larger than {MAX_IMAGE_SIDE} pixels on a side"
        )));
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A `width × height` colour ramp.
    pub(crate) fn gradient(width: usize, height: usize) -> PlanarRgb {
        let rgba: Vec<u8> = (0..width * height)
            .flat_map(|k| {
                let (x, y) = (k % width, k / width);
                [(x * 255 / width) as u8, (y * 255 / height) as u8, 128, 255]
            })
            .collect();
        PlanarRgb::from_rgba8(width, height, &rgba).unwrap()
    }

    #[test]
    fn images_decode_from_png_and_rgba_alike() {
        let img = gradient(7, 5);
        let mut png = Vec::new();
        let rgb = image::RgbImage::from_fn(7, 5, |x, y| {
            image::Rgb([(x * 255 / 7) as u8, (y * 255 / 5) as u8, 128])
        });
        rgb.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        assert_eq!(PlanarRgb::decode(&png).unwrap(), img);
        assert!(matches!(
            PlanarRgb::decode(b"not an image"),
            Err(DetectError::Decode(_))
        ));
        assert!(matches!(
            PlanarRgb::decode(&png[..png.len() / 2]),
            Err(DetectError::Decode(_))
        ));
        assert!(PlanarRgb::from_rgba8(0, 5, &[]).is_err());
        assert!(PlanarRgb::from_rgba8(2, 2, &[0; 15]).is_err());
        assert!(PlanarRgb::from_rgba8(MAX_IMAGE_SIDE + 1, 1, &[]).is_err());
        assert!(PlanarRgb::from_planar(1, 1, vec![0.0, f32::NAN, 0.0]).is_err());
    }

    /// A JPEG of a 24×16 image, black but for its top-left 8×8 block, carrying an EXIF
    /// orientation tag (an APP1 segment after the start marker, as cameras write it).
    pub(crate) fn oriented_jpeg(orientation: u16) -> Vec<u8> {
        let img = image::RgbImage::from_fn(24, 16, |x, y| {
            if x < 8 && y < 8 {
                image::Rgb([255, 255, 255])
            } else {
                image::Rgb([0, 0, 0])
            }
        });
        let mut jpeg = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
        // TIFF header (little-endian, IFD at 8), one IFD entry: tag 0x0112 SHORT ×1 = value,
        // then no next IFD.
        let mut tiff = b"II*\0\x08\0\0\0\x01\0\x12\x01\x03\0\x01\0\0\0".to_vec();
        tiff.extend(orientation.to_le_bytes());
        tiff.extend([0, 0, 0, 0, 0, 0]);
        let mut app1 = b"Exif\0\0".to_vec();
        app1.extend(tiff);
        let mut segment = vec![0xFF, 0xE1];
        segment.extend(((app1.len() + 2) as u16).to_be_bytes());
        segment.extend(app1);
        [&jpeg[..2], &segment, &jpeg[2..]].concat()
    }

    #[test]
    fn every_exif_orientation_is_applied() {
        // Where the white block of the stored 24×16 image (3×2 blocks of 8×8, white at column
        // 0, row 0) ends up, by the EXIF orientations' definitions: 2 mirrors left-right, 3
        // turns 180°, 4 mirrors top-bottom, 5 transposes, 6 turns 90° clockwise, 7 transposes
        // across the other diagonal, 8 turns 90° anticlockwise.
        let expected = [
            (1, (24, 16), (0, 0)),
            (2, (24, 16), (2, 0)),
            (3, (24, 16), (2, 1)),
            (4, (24, 16), (0, 1)),
            (5, (16, 24), (0, 0)),
            (6, (16, 24), (1, 0)),
            (7, (16, 24), (1, 2)),
            (8, (16, 24), (0, 2)),
        ];
        for (orientation, size, white) in expected {
            let img = PlanarRgb::decode(&oriented_jpeg(orientation)).unwrap();
            assert_eq!(
                (img.width(), img.height()),
                size,
                "orientation {orientation}"
            );
            for row in 0..size.1 / 8 {
                for col in 0..size.0 / 8 {
                    let mean = (0..64)
                        .map(|k| img.planar()[(row * 8 + k / 8) * img.width() + col * 8 + k % 8])
                        .sum::<f32>()
                        / 64.0;
                    let is_white = (col, row) == white;
                    assert!(
                        if is_white { mean > 0.8 } else { mean < 0.2 },
                        "orientation {orientation}: block ({col}, {row}) has mean {mean}"
                    );
                }
            }
        }
    }
}
