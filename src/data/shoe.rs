//! Procedural shoes: watertight, coloured meshes with the variety of a shoe shelf, deterministic
//! from a seed.
//!
//! A shoe is a star-shaped solid over its footprint, meshed like a UV sphere whose poles are the
//! centres of the sole and of the top: latitude rows run from the sole's centre out to the
//! footprint outline, up the side wall, and in across the top to its centre. Every row is a
//! closed loop and the two poles close the ends, so the mesh is watertight by construction.
//! The top is a height field over the footprint: a toe box, an instep dome, and a collar opening
//! that dips to the insole (a boot's shaft raises the wall around it).
//!
//! Axes in the object frame: x from heel (−) to toe (+), y to the left, z up; the sole rests on
//! z = 0 under the forefoot; metres.

use nalgebra::Point3;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};

use super::mesh::{Appearance, Mesh};

/// Samples around the footprint.
const AROUND: usize = 96;
/// Rings from a pole out to the outline, on each cap.
const CAP_RINGS: usize = 14;
/// Rows up the side wall.
const WALL_ROWS: usize = 12;

/// The broad kinds of shoe the generator makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// Low-cut lace-up with a thick sole.
    Sneaker,
    /// Sneaker with a thicker, rockered sole and a lower toe.
    Runner,
    /// High shaft around the ankle.
    Boot,
    /// Thin sole, very low sides, wide opening.
    Flat,
    /// Raised heel, pointed toe, low sides.
    Heel,
    /// Thin upper over a thick sole with a very large opening.
    Sandal,
}

/// Every parameter of one shoe.
#[derive(Debug, Clone, PartialEq)]
pub struct ShoeParams {
    /// Kind of shoe.
    pub style: Style,
    /// Heel-to-toe length, metres (0.25–0.33).
    pub length: f32,
    /// Widest width as a fraction of the length.
    pub width_ratio: f32,
    /// Toe shape: superellipse exponent (2 round, 1.4 pointed, 3.5 square).
    pub toe_exponent: f32,
    /// Sole thickness, metres.
    pub sole: f32,
    /// Height of the heel above the forefoot's sole, metres.
    pub heel_lift: f32,
    /// Height of the side wall at the toe, metres.
    pub toe_height: f32,
    /// Height of the wall around the collar (the shaft for boots), metres.
    pub collar_height: f32,
    /// Extra height of the instep dome above the wall, metres.
    pub instep: f32,
    /// Where the opening starts, as a fraction of the length from the heel.
    pub opening_end: f32,
    /// Half-width of the opening as a fraction of the local half-width.
    pub opening_width: f32,
    /// Mirror image (a left shoe instead of a right one).
    pub left: bool,
    /// Upper colour.
    pub upper: [f32; 3],
    /// Secondary colour: stripes, heel tab, toe cap.
    pub accent: [f32; 3],
    /// Sole colour.
    pub sole_color: [f32; 3],
    /// Lace colour (also eyelet rows on flats and boots).
    pub lace: [f32; 3],
    /// Number of side stripes (0–3).
    pub stripes: u32,
    /// Draw laces across the instep.
    pub laces: bool,
    /// A round logo decal on the outer side.
    pub logo: bool,
    /// Strength of the mottled texture on the upper (0 = plain).
    pub mottle: f32,
    /// How much the paint tells the shoe's parts and sides apart.
    pub detail: ShoeDetail,
}

/// How much a procedural shoe's paint tells its parts apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(not(target_arch = "wasm32"), derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum ShoeDetail {
    /// Toe cap, heel tab, laces; stripes on both sides and the logo on one.
    #[default]
    Classic,
    /// Also sides and ends that differ: stripes and logo on the outer side only, a plain
    /// overlay and a coloured arch on the inner side, a heel counter, a toe bumper and a dark
    /// heel rubber, so toe from heel and inner from outer side can be told apart.
    Sided,
}

impl ShoeParams {
    /// Draws a random shoe from `seed`: the same seed always gives the same shoe.
    pub fn random(seed: u64) -> Self {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x5A0E_5A0E_5A0E_5A0E);
        let style = match rng.random_range(0..12) {
            0..=3 => Style::Sneaker,
            4..=5 => Style::Runner,
            6..=7 => Style::Boot,
            8 => Style::Flat,
            9..=10 => Style::Heel,
            _ => Style::Sandal,
        };
        let length = rng.random_range(0.25..0.33);
        let mut p = ShoeParams {
            style,
            length,
            width_ratio: rng.random_range(0.33..0.42),
            toe_exponent: rng.random_range(1.8..2.8),
            sole: rng.random_range(0.02..0.035),
            heel_lift: rng.random_range(0.005..0.02),
            toe_height: rng.random_range(0.045..0.065),
            collar_height: rng.random_range(0.075..0.1),
            instep: rng.random_range(0.015..0.035),
            opening_end: rng.random_range(0.42..0.52),
            opening_width: rng.random_range(0.55..0.75),
            left: rng.random_bool(0.5),
            upper: color(&mut rng),
            accent: color(&mut rng),
            sole_color: if rng.random_bool(0.6) {
                grey(&mut rng, 0.8..0.97)
            } else {
                grey(&mut rng, 0.08..0.3)
            },
            lace: if rng.random_bool(0.5) {
                grey(&mut rng, 0.85..1.0)
            } else {
                color(&mut rng)
            },
            stripes: rng.random_range(0..=3),
            laces: true,
            logo: rng.random_bool(0.5),
            mottle: if rng.random_bool(0.4) {
                rng.random_range(0.05..0.2)
            } else {
                0.0
            },
            detail: ShoeDetail::Classic,
        };
        match style {
            Style::Sneaker => {}
            Style::Runner => {
                p.sole = rng.random_range(0.03..0.045);
                p.heel_lift = rng.random_range(0.01..0.025);
                p.toe_height = rng.random_range(0.04..0.055);
            }
            Style::Boot => {
                p.collar_height = rng.random_range(0.15..0.22);
                p.opening_end = rng.random_range(0.3..0.38);
                p.stripes = 0;
                p.toe_exponent = rng.random_range(2.0..3.2);
            }
            Style::Flat => {
                p.sole = rng.random_range(0.008..0.014);
                p.heel_lift = 0.0;
                p.toe_height = rng.random_range(0.035..0.05);
                p.collar_height = rng.random_range(0.04..0.055);
                p.instep = rng.random_range(0.0..0.01);
                p.opening_end = rng.random_range(0.62..0.72);
                p.opening_width = rng.random_range(0.8..0.9);
                p.laces = false;
                p.stripes = 0;
            }
            Style::Heel => {
                p.sole = rng.random_range(0.008..0.012);
                p.heel_lift = rng.random_range(0.05..0.09);
                p.toe_exponent = rng.random_range(1.3..1.7);
                p.toe_height = rng.random_range(0.03..0.045);
                p.collar_height = rng.random_range(0.04..0.06);
                p.instep = 0.0;
                p.opening_end = rng.random_range(0.62..0.7);
                p.opening_width = rng.random_range(0.8..0.9);
                p.laces = false;
                p.stripes = 0;
                p.logo = false;
            }
            Style::Sandal => {
                p.sole = rng.random_range(0.02..0.035);
                p.toe_height = rng.random_range(0.035..0.045);
                p.collar_height = rng.random_range(0.045..0.06);
                p.opening_end = rng.random_range(0.75..0.82);
                p.opening_width = rng.random_range(0.85..0.92);
                p.laces = false;
                p.stripes = rng.random_range(0..=1);
            }
        }
        p
    }
}

fn color(rng: &mut Xoshiro256PlusPlus) -> [f32; 3] {
    // HSV with moderate saturation, like dyed leather and textiles.
    let h = rng.random_range(0.0f32..6.0);
    let s = rng.random_range(0.2f32..0.9);
    let v = rng.random_range(0.25f32..0.95);
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

fn grey(rng: &mut Xoshiro256PlusPlus, range: std::ops::Range<f32>) -> [f32; 3] {
    let v = rng.random_range(range);
    [v, v, v * 0.97]
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    std::array::from_fn(|k| a[k] * (1.0 - t) + b[k] * t)
}

/// A cheap deterministic hash noise in [0, 1] for mottled textures.
fn hash_noise(a: f32, b: f32, seed: u32) -> f32 {
    let mut h = (a * 1000.0) as i32 as u32 ^ ((b * 1000.0) as i32 as u32).rotate_left(16) ^ seed;
    h = h.wrapping_mul(0x9E37_79B1);
    h ^= h >> 15;
    h = h.wrapping_mul(0x85EB_CA77);
    h ^= h >> 13;
    (h & 0xFFFF) as f32 / 65535.0
}

impl ShoeParams {
    /// Footprint outline at heel-to-toe position `u ∈ [0, 1]`: the half-width, as a fraction of
    /// the maximum. Narrow heel, widest at the ball (u ≈ 0.7), closing at the toe with the toe
    /// superellipse.
    fn half_width(&self, u: f32) -> f32 {
        let heel = 0.72 + 0.28 * smoothstep(0.0, 0.6, u);
        let back = (1.0 - (1.0 - (u / 0.12).min(1.0)).powi(2)).sqrt();
        let toe_t = ((u - 0.7) / 0.3).clamp(0.0, 1.0);
        let toe = (1.0 - toe_t.powf(self.toe_exponent))
            .max(0.0)
            .powf(1.0 / self.toe_exponent);
        heel * back * toe
    }

    /// Height of the foot's bed above the ground at `u`, minus the sole: the heel raised.
    fn lift(&self, u: f32) -> f32 {
        self.heel_lift * (1.0 - smoothstep(0.3, 0.66, u))
    }

    /// Height of the sole's underside at `u`. A heel shoe stands on a heel block under the back
    /// (u < 0.2) with its arch raised; other shoes rest on a wedge that follows the foot.
    fn bottom(&self, u: f32) -> f32 {
        match self.style {
            Style::Heel => self.lift(u) * smoothstep(0.15, 0.24, u),
            _ => self.lift(u),
        }
    }

    /// Height of the insole (the top of the sole) at `u`.
    fn insole(&self, u: f32) -> f32 {
        self.lift(u) + self.sole
    }

    /// Height of the rim where the side wall meets the top, at `u`: the toe box at the front,
    /// rising to the collar (a boot's shaft) at the back.
    fn rim(&self, u: f32) -> f32 {
        let reach = if self.style == Style::Boot { 0.22 } else { 0.1 };
        let collar = 1.0 - smoothstep(self.opening_end - 0.1, self.opening_end + reach, u);
        self.insole(u) + self.toe_height + (self.collar_height - self.toe_height) * collar
    }

    /// How far the side wall leans in at fraction `s` of its height: tall shafts narrow more.
    fn taper(&self, u: f32, s: f32) -> f32 {
        let tall = smoothstep(0.08, 0.2, self.rim(u) - self.bottom(u));
        1.0 - (0.12 + 0.22 * tall) * s * s
    }

    /// Height of the top surface at `u` and `across` (0 on the centre line, 1 at the rim): a
    /// crowned toe box and instep, dipping to the insole inside the opening. Also says whether
    /// the point is inside the opening.
    fn top(&self, u: f32, across: f32) -> (f32, bool) {
        let crown = 0.012 * smoothstep(0.6, 0.8, u) * (1.0 - smoothstep(0.93, 1.0, u))
            + self.instep * smoothstep(0.3, 0.6, u) * (1.0 - smoothstep(0.7, 0.95, u));
        let z = self.rim(u) + crown * (1.0 - across * across).max(0.0).sqrt();
        let mut opening = (1.0 - smoothstep(self.opening_end - 0.05, self.opening_end + 0.02, u))
            * (1.0 - smoothstep(self.opening_width - 0.1, self.opening_width, across))
            * smoothstep(0.03, 0.09, u);
        if self.style == Style::Sandal {
            // Straps across the foot: the top stays up in two bands and around the heel.
            let band = |c: f32| 1.0 - smoothstep(0.025, 0.04, (u - c).abs());
            opening *= 1.0 - band(self.opening_end - 0.12).max(band(self.opening_end - 0.4));
        }
        (z + (self.insole(u) - z) * opening, opening > 0.5)
    }

    /// Builds the mesh.
    pub fn mesh(&self, seed: u32) -> Mesh {
        let l = self.length;
        let half_max = 0.5 * self.width_ratio * l;
        // Ring rows: the underside (ρ = 1/C … 1), the wall, the top (ρ = (C−1)/C … 1/C); then the pole.
        let rows = 2 * CAP_RINGS + WALL_ROWS;
        // Outline samples: u along the foot, y to the side.
        let outline: Vec<(f32, f32)> = (0..AROUND)
            .map(|k| {
                // Cosine spacing in u puts more samples at heel and toe, where the outline bends.
                let a = k as f32 / AROUND as f32 * std::f32::consts::TAU;
                let u = 0.5 - 0.5 * a.cos();
                let side = if a < std::f32::consts::PI { 1.0 } else { -1.0 };
                (u, side * self.half_width(u) * half_max)
            })
            .collect();
        let centre_u = 0.5;
        let mut positions = Vec::with_capacity(rows * AROUND + 2);
        let mut colors = Vec::with_capacity(positions.capacity());
        let x_of = |u: f32| (u - 0.5) * l;
        // Bottom pole.
        positions.push(Point3::new(x_of(centre_u), 0.0, self.bottom(centre_u)));
        colors.push(self.sole_color);
        for row in 1..rows {
            for &(u0, y0) in &outline {
                let (u, y, z, region) = if row <= CAP_RINGS {
                    // Underside: rings from the centre outwards.
                    let rho = row as f32 / CAP_RINGS as f32;
                    let u = centre_u + rho * (u0 - centre_u);
                    (u, rho * y0, self.bottom(u), Region::Sole)
                } else if row <= CAP_RINGS + WALL_ROWS {
                    // Side wall from the ground to the rim.
                    let s = (row - CAP_RINGS) as f32 / WALL_ROWS as f32;
                    let z = self.bottom(u0) + s * (self.rim(u0) - self.bottom(u0));
                    let region = if z < self.insole(u0) {
                        Region::Sole
                    } else {
                        Region::Side
                    };
                    (u0, y0 * self.taper(u0, s), z, region)
                } else {
                    // Top: rings inwards to the centre.
                    let rho = 1.0 - (row - CAP_RINGS - WALL_ROWS) as f32 / CAP_RINGS as f32;
                    let u = centre_u + rho * (u0 - centre_u);
                    let y = rho * y0 * self.taper(u0, 1.0);
                    let half = self.half_width(u).max(1e-3) * half_max * self.taper(u, 1.0);
                    let (z, inside) = self.top(u, (y.abs() / half).min(1.0));
                    (u, y, z, if inside { Region::Inside } else { Region::Top })
                };
                positions.push(Point3::new(x_of(u), y, z));
                colors.push(self.paint(u, y / half_max, z - self.bottom(u), region, seed));
            }
        }
        // Top pole.
        let (z, inside) = self.top(centre_u, 0.0);
        positions.push(Point3::new(x_of(centre_u), 0.0, z));
        colors.push(if inside {
            self.paint(centre_u, 0.0, z, Region::Inside, seed)
        } else {
            self.upper
        });
        let top = (positions.len() - 1) as u32;

        let ring = |row: usize, k: usize| (1 + (row - 1) * AROUND + k % AROUND) as u32;
        let mut triangles = Vec::with_capacity(2 * rows * AROUND);
        for k in 0..AROUND {
            // The outline runs clockwise seen from above, so (centre, k, k+1) winds clockwise
            // there: the sole's normal points down, out of the shoe.
            triangles.push([0, ring(1, k), ring(1, k + 1)]);
        }
        for row in 1..rows - 1 {
            for k in 0..AROUND {
                let (a, b) = (ring(row, k), ring(row, k + 1));
                let (c, d) = (ring(row + 1, k), ring(row + 1, k + 1));
                triangles.push([a, d, b]);
                triangles.push([a, c, d]);
            }
        }
        for k in 0..AROUND {
            triangles.push([top, ring(rows - 1, k + 1), ring(rows - 1, k)]);
        }
        if self.left {
            for p in &mut positions {
                p.y = -p.y;
            }
            for t in &mut triangles {
                t.swap(1, 2);
            }
        }
        Mesh {
            positions,
            triangles,
            appearance: Appearance::VertexColors(colors),
        }
    }

    /// Colour of a surface point: `u` heel-to-toe, `v` across (−1 right … 1 left, of the widest
    /// half-width), `h` height above the sole's bottom.
    fn paint(&self, u: f32, v: f32, h: f32, region: Region, seed: u32) -> [f32; 3] {
        if self.detail == ShoeDetail::Sided {
            return self.paint_sided(u, v, h, region, seed);
        }
        let base = match region {
            // The lowest third of a thick sole is the darker, treaded outsole.
            Region::Sole if h < 0.35 * self.sole && self.sole > 0.02 => {
                return mix(self.sole_color, [0.08, 0.08, 0.08], 0.6);
            }
            Region::Sole => return self.sole_color,
            // Open shoes show a light footbed, closed ones a dark lining.
            Region::Inside if matches!(self.style, Style::Sandal | Style::Flat | Style::Heel) => {
                return mix(self.sole_color, [0.75, 0.6, 0.45], 0.6);
            }
            Region::Inside => return mix(self.upper, [0.05, 0.05, 0.05], 0.7),
            Region::Side | Region::Top => self.upper,
        };
        let mut c = base;
        if self.mottle > 0.0 {
            let n = hash_noise(u * 7.0, v * 3.0 + h * 40.0, seed);
            c = c.map(|x| (x * (1.0 - self.mottle + 2.0 * self.mottle * n)).clamp(0.0, 1.0));
        }
        // Toe cap and heel tab in the accent colour.
        if u > 0.9 || (u < 0.08 && h > self.sole) {
            c = mix(c, self.accent, 0.85);
        }
        if region == Region::Side && self.stripes > 0 {
            // Diagonal stripes on both sides, between the sole and the collar.
            let s = (u - 0.28) * 6.0 + h * 25.0;
            let band = s.rem_euclid(1.0);
            let n = s.floor();
            if (0.0..self.stripes as f32).contains(&n) && band < 0.45 && (0.25..0.75).contains(&u) {
                c = self.accent;
            }
        }
        if region == Region::Side && self.logo {
            let (du, dh) = ((u - 0.55) * 8.0, (h - self.sole - 0.02) * 60.0);
            if du * du + dh * dh < 1.0 && v > 0.0 {
                c = self.accent.map(|x| 1.0 - x);
            }
        }
        if region == Region::Top && self.laces {
            // Cross laces: bands across the instep between the opening and the toe box.
            let lace_zone =
                (self.opening_end..self.opening_end + 0.28).contains(&u) && v.abs() < 0.45;
            if lace_zone && ((u - self.opening_end) * 40.0).rem_euclid(1.0) < 0.45 {
                c = self.lace;
            }
        }
        c
    }

    /// [`ShoeDetail::Sided`]'s paint. The outer side is `v < 0` before mirroring (a right
    /// shoe's right side), so a left shoe's mirror image keeps it outside.
    fn paint_sided(&self, u: f32, v: f32, h: f32, region: Region, seed: u32) -> [f32; 3] {
        let (outer, inner) = (v < 0.0, v > 0.0);
        let dark_accent = self.accent.map(|x| x * 0.55);
        let above_sole = h - self.sole;
        match region {
            Region::Sole => {
                if u < 0.12 {
                    // Heel rubber.
                    return [0.1, 0.1, 0.1];
                }
                if u > 0.92 {
                    // Toe bumper.
                    return mix(self.sole_color, self.accent, 0.6);
                }
                if inner && (0.35..0.6).contains(&u) {
                    // The arch, cut away under the inner side.
                    return mix(self.sole_color, dark_accent, 0.7);
                }
                return self.classic().paint(u, v, h, region, seed);
            }
            Region::Inside => return self.classic().paint(u, v, h, region, seed),
            Region::Side | Region::Top => {}
        }
        let mut c = self.classic().paint(u, v, h, region, seed);
        if region != Region::Side {
            return c;
        }
        if u < 0.18 && above_sole < 0.05 {
            // Heel counter, both sides.
            c = mix(c, dark_accent, 0.8);
        }
        if outer && self.stripes > 0 {
            let s = (u - 0.28) * 6.0 + h * 25.0;
            let n = s.floor();
            if (0.0..self.stripes as f32).contains(&n)
                && s.rem_euclid(1.0) < 0.45
                && (0.25..0.75).contains(&u)
            {
                c = self.accent;
            }
        }
        if outer {
            let (du, dh) = ((u - 0.55) * 8.0, (above_sole - 0.02) * 60.0);
            if du * du + dh * dh < 1.0 {
                c = self.accent.map(|x| 1.0 - x);
            }
        }
        if inner && (0.3..0.65).contains(&u) && above_sole < 0.035 {
            // A plain overlay along the inner midfoot.
            c = mix(self.upper, [0.92, 0.92, 0.9], 0.6);
        }
        c
    }

    /// The same shoe with [`ShoeDetail::Classic`] paint and no stripes or logo, the base the
    /// sided paint draws over.
    fn classic(&self) -> Self {
        Self {
            detail: ShoeDetail::Classic,
            stripes: 0,
            logo: false,
            ..self.clone()
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Region {
    Sole,
    Side,
    Top,
    Inside,
}

/// Number of shoes in the training split (the paper has 56 scanned shoes; more is welcome).
pub const TRAIN_SHOES: u64 = 256;
/// Number of held-out evaluation shoes (the paper's 8).
pub const EVAL_SHOES: u64 = 8;

/// The fixed train/eval split of procedural shoes (`"train"`, `"eval"` in JSON and on the
/// command line).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(not(target_arch = "wasm32"), derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Shoes for training.
    Train,
    /// Held-out shoes for evaluation; disjoint from `Train` by seed.
    Eval,
}

impl Split {
    /// Its name: `"train"` or `"eval"`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Eval => "eval",
        }
    }

    /// How many shoes the split has.
    pub fn len(self) -> u64 {
        match self {
            Split::Train => TRAIN_SHOES,
            Split::Eval => EVAL_SHOES,
        }
    }

    /// Whether the split is empty (never).
    pub fn is_empty(self) -> bool {
        false
    }

    /// The seed of shoe `index` of this split: train shoes use seeds 0…, eval shoes a disjoint
    /// range far above.
    pub fn seed(self, index: u64) -> u64 {
        match self {
            Split::Train => index,
            Split::Eval => 1_000_000 + index,
        }
    }

    /// Shoe `index` of this split, with the classic paint.
    pub fn shoe(self, index: u64) -> (ShoeParams, Mesh) {
        self.shoe_with(index, ShoeDetail::Classic)
    }

    /// Shoe `index` of this split with the paint of `detail`: the same shape and colours.
    pub fn shoe_with(self, index: u64, detail: ShoeDetail) -> (ShoeParams, Mesh) {
        let seed = self.seed(index % self.len());
        let params = ShoeParams {
            detail,
            ..ShoeParams::random(seed)
        };
        let mesh = params.mesh(seed as u32);
        (params, mesh)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shoes_are_watertight_with_sane_bounds() {
        for split in [Split::Train, Split::Eval] {
            for i in 0..24 {
                let (p, mesh) = split.shoe(i);
                assert_eq!(mesh.validate(), Ok(()));
                assert!(mesh.is_watertight(), "{split:?} {i} {:?}", p.style);
                let (lo, hi) = mesh.bounds();
                let size = hi - lo;
                assert!((0.24..0.34).contains(&size.x), "length {}", size.x);
                assert!((0.06..0.16).contains(&size.y), "width {}", size.y);
                assert!(
                    (0.04..0.3).contains(&size.z),
                    "height {} ({:?})",
                    size.z,
                    p.style
                );
                assert!(lo.z >= -1e-6, "sole below the ground: {}", lo.z);
                // Outward orientation: the signed volume Σ a·(b×c)/6 is positive.
                let volume: f32 = mesh
                    .triangles
                    .iter()
                    .map(|t| {
                        let [a, b, c] = t.map(|i| mesh.positions[i as usize].coords);
                        a.dot(&b.cross(&c)) / 6.0
                    })
                    .sum();
                assert!(volume > 1e-4, "volume {volume} ({:?})", p.style);
            }
        }
    }

    #[test]
    fn sided_paint_keeps_the_shape_and_tells_the_sides_apart() {
        use super::super::mesh::Appearance;
        let colours = |mesh: &Mesh| match &mesh.appearance {
            Appearance::VertexColors(c) => c.clone(),
            other => panic!("{other:?}"),
        };
        // Mean colour of the side-wall vertices on one side (y > 0 or y < 0), mirrored shoes
        // included: the sides differ in sided paint.
        let mut differing = 0;
        for i in 0..12 {
            let (_, classic) = Split::Train.shoe(i);
            let (p, sided) = Split::Train.shoe_with(i, ShoeDetail::Sided);
            assert_eq!(classic.positions, sided.positions);
            assert_eq!(classic.triangles, sided.triangles);
            assert_eq!(p.detail, ShoeDetail::Sided);
            let c = colours(&sided);
            let side_mean = |sign: f32| {
                let picked: Vec<[f32; 3]> = sided
                    .positions
                    .iter()
                    .zip(&c)
                    .filter(|(q, _)| q.y * sign > 0.02 && q.z > 0.03)
                    .map(|(_, c)| *c)
                    .collect();
                let n = picked.len() as f32;
                [0, 1, 2].map(|k| picked.iter().map(|c| c[k]).sum::<f32>() / n)
            };
            let (a, b) = (side_mean(1.0), side_mean(-1.0));
            differing += usize::from((0..3).any(|k| (a[k] - b[k]).abs() > 0.01));
        }
        assert!(differing >= 10, "{differing} of 12 shoes");
    }

    #[test]
    fn seeds_are_deterministic_and_splits_disjoint() {
        assert_eq!(Split::Train.shoe(3), Split::Train.shoe(3));
        assert_ne!(Split::Train.shoe(3).1, Split::Train.shoe(4).1);
        let train: std::collections::HashSet<u64> =
            (0..TRAIN_SHOES).map(|i| Split::Train.seed(i)).collect();
        assert!((0..EVAL_SHOES).all(|i| !train.contains(&Split::Eval.seed(i))));
        assert_eq!(serde_json::to_string(&Split::Eval).unwrap(), "\"eval\"");
        assert_eq!(
            serde_json::from_str::<Split>("\"train\"").unwrap(),
            Split::Train
        );
        assert!(serde_json::from_str::<Split>("\"test\"").is_err());
    }

    #[test]
    fn the_shelf_has_every_style() {
        let styles: std::collections::HashSet<_> = (0..64)
            .map(|s| format!("{:?}", ShoeParams::random(s).style))
            .collect();
        assert_eq!(styles.len(), 6, "{styles:?}");
    }
}
