//! YUV4MPEG2 (`.y4m`) video: the raw format Chromium's fake camera plays
//! (`--use-file-for-fake-video-capture`), so page tests can film a rendered clip, and a
//! format `ffmpeg -i VIDEO -pix_fmt yuv420p out.y4m` makes of any video for `tack track`.
//!
//! Frames are 4:2:0 (`C420jpeg`: chroma sited between the luma samples, each chroma sample the
//! mean of a 2×2 block) in full-range BT.601, the JPEG convention:
//! `Y = 0.299 R + 0.587 G + 0.114 B`, `U = 128 + 0.564 (B − Y)`, `V = 128 + 0.713 (R − Y)`.

/// Chroma's zero, 128 of 255.
const MID: f32 = 128.0 / 255.0;
/// BT.601's luma weights of R, G and B.
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];
/// The scale of `B − Y` into U.
const U_SCALE: f32 = 0.564;
/// The scale of `R − Y` into V.
const V_SCALE: f32 = 0.713;

fn luma([r, g, b]: [f32; 3]) -> f32 {
    LUMA[0] * r + LUMA[1] * g + LUMA[2] * b
}

/// The stream header of `width × height` frames at `fps` frames per second.
pub fn header(width: usize, height: usize, fps: u32) -> String {
    format!("YUV4MPEG2 W{width} H{height} F{fps}:1 Ip A1:1 C420jpeg\n")
}

/// One frame (`FRAME` and its planes) of display RGB in `[0, 1]`, row-major, `width × height`
/// with even sides.
///
/// # Panics
/// If a side is odd or `rgb` is not `width × height`.
pub fn frame(rgb: &[[f32; 3]], width: usize, height: usize) -> Vec<u8> {
    assert!(
        width.is_multiple_of(2) && height.is_multiple_of(2),
        "4:2:0 needs even sides"
    );
    assert_eq!(rgb.len(), width * height, "frame size");
    let byte = |v: f32| (v * 255.0).round().clamp(0.0, 255.0) as u8;
    let mut out = Vec::with_capacity(6 + width * height * 3 / 2);
    out.extend_from_slice(b"FRAME\n");
    out.extend(rgb.iter().map(|&p| byte(luma(p))));
    let (cw, ch) = (width / 2, height / 2);
    let mut u = Vec::with_capacity(cw * ch);
    let mut v = Vec::with_capacity(cw * ch);
    for y in 0..ch {
        for x in 0..cw {
            let mut mean = [0.0f32; 3];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let p = rgb[(2 * y + dy) * width + 2 * x + dx];
                for (m, c) in mean.iter_mut().zip(p) {
                    *m += c / 4.0;
                }
            }
            let l = luma(mean);
            u.push(byte(MID + U_SCALE * (mean[2] - l)));
            v.push(byte(MID + V_SCALE * (mean[0] - l)));
        }
    }
    out.extend(u);
    out.extend(v);
    out
}

/// Why a `.y4m` stream cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Y4mError {
    /// The stream does not start with a YUV4MPEG2 header line.
    #[error("not a YUV4MPEG2 (.y4m) video: the file does not start with \"YUV4MPEG2 \"")]
    NotY4m,
    /// A header field is missing, malformed or unsupported.
    #[error("y4m header: {0}")]
    Header(String),
    /// A frame is cut short or does not start with `FRAME`.
    #[error("y4m frame {index}: {reason}")]
    Frame {
        /// Which frame (0-based).
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
}

/// What a stream's header says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Y4mHeader {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Frames per second.
    pub fps: f64,
    /// What the chroma planes are.
    pub chroma: Chroma,
}

/// A stream's chroma planes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Chroma {
    /// `⌈width/2⌉ × ⌈height/2⌉` (4:2:0, any siting).
    Half,
    /// Full size (4:4:4).
    Full,
    /// None: luma only (`Cmono`).
    Mono,
}

impl Y4mHeader {
    /// Bytes of one frame's planes.
    fn planes_len(&self) -> usize {
        let luma = self.width * self.height;
        luma + match self.chroma {
            Chroma::Half => 2 * self.width.div_ceil(2) * self.height.div_ceil(2),
            Chroma::Full => 2 * luma,
            Chroma::Mono => 0,
        }
    }
}

/// Reads the header of a stream and splits off its frames' bytes. Frames of 4:2:0 (every
/// chroma siting: `C420jpeg`, `C420`, `C420mpeg2`, `C420paldv`, and no `C` tag, the format's
/// default), 4:4:4 and mono at 8 bits are supported; interlacing is ignored.
pub fn parse(bytes: &[u8]) -> Result<(Y4mHeader, Frames<'_>), Y4mError> {
    if !bytes.starts_with(b"YUV4MPEG2 ") {
        return Err(Y4mError::NotY4m);
    }
    let end = bytes
        .iter()
        .position(|&b| b == b'\n')
        .ok_or_else(|| Y4mError::Header("no end of line".into()))?;
    let line =
        std::str::from_utf8(&bytes[10..end]).map_err(|_| Y4mError::Header("not ASCII".into()))?;
    let (mut width, mut height, mut fps, mut chroma) = (None, None, 30.0, Chroma::Half);
    for field in line.split_ascii_whitespace() {
        let (tag, value) = field.split_at(1);
        let number = |v: &str| {
            v.parse::<usize>()
                .ok()
                .filter(|n| (1..=16_384).contains(n))
                .ok_or_else(|| Y4mError::Header(format!("bad {tag} field {field:?}")))
        };
        match tag {
            "W" => width = Some(number(value)?),
            "H" => height = Some(number(value)?),
            "F" => {
                let rate = value.split_once(':').and_then(|(n, d)| {
                    let (n, d) = (n.parse::<f64>().ok()?, d.parse::<f64>().ok()?);
                    (n > 0.0 && d > 0.0).then_some(n / d)
                });
                fps = rate.ok_or_else(|| Y4mError::Header(format!("bad frame rate {field:?}")))?;
            }
            "C" => {
                chroma = match value {
                    "420jpeg" | "420" | "420mpeg2" | "420paldv" => Chroma::Half,
                    "444" => Chroma::Full,
                    "mono" => Chroma::Mono,
                    other => {
                        return Err(Y4mError::Header(format!(
                            "colour space C{other} is not supported (8-bit 4:2:0, 4:4:4 or mono \
                             are; ffmpeg -pix_fmt yuv420p converts)"
                        )));
                    }
                }
            }
            _ => {}
        }
    }
    let missing = |what: &str| Y4mError::Header(format!("no {what} field"));
    let header = Y4mHeader {
        width: width.ok_or_else(|| missing("width (W)"))?,
        height: height.ok_or_else(|| missing("height (H)"))?,
        fps,
        chroma,
    };
    Ok((
        header,
        Frames {
            header,
            rest: &bytes[end + 1..],
            index: 0,
        },
    ))
}

/// The frames of a stream, in order, each as planar RGB in `[0, 1]` (`[R…, G…, B…]`, the
/// layout of [`crate::detect::PlanarRgb::from_planar`]).
#[derive(Debug, Clone)]
pub struct Frames<'a> {
    header: Y4mHeader,
    rest: &'a [u8],
    index: usize,
}

impl Iterator for Frames<'_> {
    type Item = Result<Vec<f32>, Y4mError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() {
            return None;
        }
        let index = self.index;
        self.index += 1;
        let fail = |reason: &str| {
            Some(Err(Y4mError::Frame {
                index,
                reason: reason.into(),
            }))
        };
        if !self.rest.starts_with(b"FRAME") {
            self.rest = &[];
            return fail("does not start with FRAME");
        }
        let Some(end) = self.rest.iter().position(|&b| b == b'\n') else {
            self.rest = &[];
            return fail("its FRAME line has no end");
        };
        let len = self.header.planes_len();
        let planes = &self.rest[end + 1..];
        if planes.len() < len {
            self.rest = &[];
            return fail(&format!("{} of its {len} bytes are there", planes.len()));
        }
        self.rest = &planes[len..];
        Some(Ok(to_rgb(&planes[..len], &self.header)))
    }
}

/// A frame's planes to planar RGB: the inverse of [`frame`]'s conversion, each chroma sample
/// spread over the pixels it was the mean of.
fn to_rgb(planes: &[u8], header: &Y4mHeader) -> Vec<f32> {
    let (w, h) = (header.width, header.height);
    let n = w * h;
    let (luma, chroma) = planes.split_at(n);
    let (cw, ch) = match header.chroma {
        Chroma::Half => (w.div_ceil(2), h.div_ceil(2)),
        Chroma::Full | Chroma::Mono => (w, h),
    };
    let mut rgb = vec![0.0f32; 3 * n];
    for y in 0..h {
        for x in 0..w {
            let l = f32::from(luma[y * w + x]) / 255.0;
            let k = match header.chroma {
                Chroma::Half => Some((y / 2) * cw + x / 2),
                Chroma::Full => Some(y * w + x),
                Chroma::Mono => None,
            };
            let (u, v) = k.map_or((0.0, 0.0), |k| {
                (
                    f32::from(chroma[k]) / 255.0 - MID,
                    f32::from(chroma[cw * ch + k]) / 255.0 - MID,
                )
            });
            let b = l + u / U_SCALE;
            let r = l + v / V_SCALE;
            let g = (l - LUMA[0] * r - LUMA[2] * b) / LUMA[1];
            let i = y * w + x;
            rgb[i] = r.clamp(0.0, 1.0);
            rgb[n + i] = g.clamp(0.0, 1.0);
            rgb[2 * n + i] = b.clamp(0.0, 1.0);
        }
    }
    rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_planes_of_known_colours() {
        assert_eq!(header(4, 2, 15), "YUV4MPEG2 W4 H2 F15:1 Ip A1:1 C420jpeg\n");
        // Left 2×2 block white, right 2×2 block pure red: Y 255 and 0.299·255 = 76; U of white
        // 128, of red 128 + 0.564·(0 − 76.2) = 85; V of red 128 + 0.713·(255 − 76.2) = 255.
        let white = [1.0f32; 3];
        let red = [1.0f32, 0.0, 0.0];
        let rgb = [white, white, red, red, white, white, red, red];
        let f = frame(&rgb, 4, 2);
        assert_eq!(&f[..6], b"FRAME\n");
        assert_eq!(&f[6..14], &[255, 255, 76, 76, 255, 255, 76, 76]);
        assert_eq!(&f[14..16], &[128, 85]);
        assert_eq!(&f[16..18], &[128, 255]);
        assert_eq!(f.len(), 6 + 8 + 2 + 2);
    }

    #[test]
    fn frames_read_back_what_was_written() {
        // Two 4×2 frames of flat 2×2 colour blocks (so 4:2:0 loses nothing but rounding):
        // each read back within a byte's rounding, amplified at most ~2× by the inverse.
        let colours = [[0.9f32, 0.2, 0.1], [0.1, 0.6, 0.8]];
        let block = |k: usize| {
            (0..8)
                .map(|i| colours[((i % 4) / 2 + k) % 2])
                .collect::<Vec<_>>()
        };
        let mut video = header(4, 2, 25).into_bytes();
        video.extend(frame(&block(0), 4, 2));
        video.extend(frame(&block(1), 4, 2));
        let (h, frames) = parse(&video).unwrap();
        assert_eq!(
            (h.width, h.height, h.fps, h.chroma),
            (4, 2, 25.0, Chroma::Half)
        );
        let frames: Vec<Vec<f32>> = frames.map(Result::unwrap).collect();
        assert_eq!(frames.len(), 2);
        for (k, planar) in frames.iter().enumerate() {
            for (i, want) in block(k).iter().enumerate() {
                for c in 0..3 {
                    let got = planar[c * 8 + i];
                    assert!(
                        (got - want[c]).abs() < 0.012,
                        "frame {k} pixel {i}: {got} vs {want:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn bad_streams_are_refused_with_a_reason() {
        assert_eq!(parse(b"P6 4 2 255\n").unwrap_err(), Y4mError::NotY4m);
        let no_width = parse(b"YUV4MPEG2 H2 F25:1\n").unwrap_err();
        assert!(no_width.to_string().contains("width"), "{no_width}");
        let ten_bit = parse(b"YUV4MPEG2 W4 H2 C420p10\n").unwrap_err();
        assert!(ten_bit.to_string().contains("yuv420p"), "{ten_bit}");
        assert!(parse(b"YUV4MPEG2 W4 H2 F0:1\n").is_err());
        // A frame cut short: the first is whole, the second is not.
        let mut video = header(4, 2, 25).into_bytes();
        video.extend(frame(&[[0.5f32; 3]; 8], 4, 2));
        video.extend(b"FRAME\n\x10\x10");
        let frames: Vec<_> = parse(&video).unwrap().1.collect();
        assert!(frames[0].is_ok());
        let cut = frames[1].clone().unwrap_err();
        assert!(cut.to_string().contains("frame 1"), "{cut}");
        assert_eq!(frames.len(), 2);
    }
}
