//! YUV4MPEG2 (`.y4m`) video: the raw format Chromium's fake camera plays
//! (`--use-file-for-fake-video-capture`), so page tests can film a rendered clip.
//!
//! Frames are 4:2:0 (`C420jpeg`: chroma sited between the luma samples, each chroma sample the
//! mean of a 2×2 block) in full-range BT.601, the JPEG convention:
//! `Y = 0.299 R + 0.587 G + 0.114 B`, `U = 128 + 0.564 (B − Y)`, `V = 128 + 0.713 (R − Y)`.

/// Chroma's zero, 128 of 255.
const MID: f32 = 128.0 / 255.0;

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
    let luma = |[r, g, b]: [f32; 3]| 0.299 * r + 0.587 * g + 0.114 * b;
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
            u.push(byte(MID + 0.564 * (mean[2] - l)));
            v.push(byte(MID + 0.713 * (mean[0] - l)));
        }
    }
    out.extend(u);
    out.extend(v);
    out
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
}
