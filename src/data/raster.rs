//! A CPU rasteriser: z-buffer, perspective-correct interpolation, Lambert + ambient shading, an
//! object-id mask and camera depth per pixel.
//!
//! It samples at pixel centres — integer coordinates, tack's pixel convention — through
//! [`Camera`]'s own intrinsics and pose, so a rendered point lands exactly where
//! [`Camera::project`] puts it, and renders agree with triangulation by construction.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use super::mesh::{Appearance, Mesh};
use crate::geometry::Camera;

/// Geometry closer to the camera than this (metres) is clipped away.
const NEAR: f32 = 1e-3;

/// The lighting of a scene: ambient light, a key light and an optional fill light, both
/// directional, all of one colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// World direction from the surface towards the key light (need not be normalised).
    pub direction: Vector3<f64>,
    /// Light reaching every surface, as a fraction of its albedo.
    pub ambient: f32,
    /// Strength of the key light's Lambert term.
    pub diffuse: f32,
    /// World direction towards the fill light.
    pub fill_direction: Vector3<f64>,
    /// Strength of the fill light's Lambert term (0: no second light).
    pub fill: f32,
    /// Colour of the light, multiplying every channel's intensity (white: `[1, 1, 1]`).
    pub colour: [f32; 3],
}

impl Light {
    /// White ambient plus one white key light, no fill.
    pub fn key(direction: Vector3<f64>, ambient: f32, diffuse: f32) -> Self {
        Self {
            direction,
            ambient,
            diffuse,
            fill_direction: Vector3::z(),
            fill: 0.0,
            colour: [1.0; 3],
        }
    }
}

/// One rendered image: colour, per-pixel camera depth and object ids.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Display RGB in `[0, 1]`, row-major.
    pub rgb: Vec<[f32; 3]>,
    /// Camera-frame z of the nearest surface; `+∞` where nothing was drawn.
    pub depth: Vec<f32>,
    /// Id of the object seen at each pixel; 0 for the background.
    pub object: Vec<u8>,
}

/// Why a draw call was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// The camera's image size differs from the frame's.
    #[error("camera image is {camera_width}×{camera_height} but the frame is {width}×{height}")]
    SizeMismatch {
        /// Camera width.
        camera_width: u32,
        /// Camera height.
        camera_height: u32,
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
    },
    /// A background image of the wrong size.
    #[error("background has {got} pixels, the frame {width}×{height}")]
    BackgroundSize {
        /// Frame width.
        width: usize,
        /// Frame height.
        height: usize,
        /// Background pixels given.
        got: usize,
    },
    /// Object id 0 is the background.
    #[error("object id 0 is reserved for the background")]
    BackgroundId,
    /// The mesh is malformed.
    #[error(transparent)]
    Mesh(#[from] super::mesh::MeshError),
}

/// A vertex after transformation: camera-frame position and the values interpolated across
/// the triangle (colour or UV, then normal).
#[derive(Clone, Copy)]
struct Vertex {
    position: Vector3<f32>,
    varying: [f32; 6],
}

impl Frame {
    /// The colours as an 8-bit image (what a PNG or JPEG of the frame holds).
    pub fn picture(&self) -> image::RgbImage {
        image::RgbImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            let px = self.rgb[y as usize * self.width + x as usize];
            image::Rgb(px.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
        })
    }

    /// A frame filled with one background colour.
    pub fn new(width: usize, height: usize, background: [f32; 3]) -> Self {
        Self::over(width, height, vec![background; width * height])
    }

    /// A frame over a background image of `width · height` pixels.
    pub fn with_background(
        width: usize,
        height: usize,
        background: Vec<[f32; 3]>,
    ) -> Result<Self, RenderError> {
        if background.len() != width * height {
            return Err(RenderError::BackgroundSize {
                width,
                height,
                got: background.len(),
            });
        }
        Ok(Self::over(width, height, background))
    }

    fn over(width: usize, height: usize, background: Vec<[f32; 3]>) -> Self {
        Self {
            width,
            height,
            rgb: background,
            depth: vec![f32::INFINITY; width * height],
            object: vec![0; width * height],
        }
    }

    /// Draws `mesh`, placed in the world by `world_from_object`, as seen by `camera`, with
    /// object id `id` (1–255) in the mask. Both faces of every triangle are drawn and lit, so
    /// open shapes (sandals, openings) render correctly.
    pub fn draw(
        &mut self,
        mesh: &Mesh,
        world_from_object: &Isometry3<f64>,
        camera: &Camera,
        light: &Light,
        id: u8,
    ) -> Result<(), RenderError> {
        if camera.width as usize != self.width || camera.height as usize != self.height {
            return Err(RenderError::SizeMismatch {
                camera_width: camera.width,
                camera_height: camera.height,
                width: self.width,
                height: self.height,
            });
        }
        if id == 0 {
            return Err(RenderError::BackgroundId);
        }
        mesh.validate()?;
        let camera_from_object = camera.world_from_camera.inverse() * world_from_object;
        let rotation: Matrix3<f32> = camera_from_object
            .rotation
            .to_rotation_matrix()
            .matrix()
            .cast();
        let translation: Vector3<f32> = camera_from_object.translation.vector.cast();
        let in_camera = |direction: &Vector3<f64>| -> Vector3<f32> {
            (camera.world_from_camera.rotation.inverse() * direction)
                .try_normalize(1e-12)
                .unwrap_or(Vector3::z())
                .cast()
        };
        let (to_light, to_fill) = (
            in_camera(&light.direction),
            in_camera(&light.fill_direction),
        );
        let normals = mesh.vertex_normals();
        let vertices: Vec<Vertex> = mesh
            .positions
            .iter()
            .zip(&normals)
            .enumerate()
            .map(|(i, (p, n))| {
                let n = rotation * n;
                let surface = match &mesh.appearance {
                    Appearance::Flat(c) => *c,
                    Appearance::VertexColors(c) => c[i],
                    Appearance::Textured { uvs, .. } => [uvs[i][0], uvs[i][1], 0.0],
                };
                Vertex {
                    position: rotation * p.coords + translation,
                    varying: [surface[0], surface[1], surface[2], n.x, n.y, n.z],
                }
            })
            .collect();
        let shade = |varying: &[f32; 6], position: &Vector3<f32>| -> [f32; 3] {
            let albedo = match &mesh.appearance {
                Appearance::Textured { texture, .. } => texture.sample(varying[0], varying[1]),
                _ => [varying[0], varying[1], varying[2]],
            };
            let mut normal = Vector3::new(varying[3], varying[4], varying[5])
                .try_normalize(1e-12)
                .unwrap_or(Vector3::z());
            // Light the face the camera sees.
            if normal.dot(position) > 0.0 {
                normal = -normal;
            }
            let intensity = light.ambient
                + light.diffuse * normal.dot(&to_light).max(0.0)
                + light.fill * normal.dot(&to_fill).max(0.0);
            std::array::from_fn(|c| (albedo[c] * intensity * light.colour[c]).clamp(0.0, 1.0))
        };
        let k = camera.intrinsics;
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        for t in &mesh.triangles {
            let corners = t.map(|i| vertices[i as usize]);
            for triangle in clip_near(&corners) {
                let screen = triangle.map(|v| {
                    let z = v.position.z;
                    [fx * v.position.x / z + cx, fy * v.position.y / z + cy, z]
                });
                self.fill(&screen, &triangle, id, &shade);
            }
        }
        Ok(())
    }

    /// Scan-converts one projected triangle: every pixel centre inside it gets the
    /// perspective-correct depth and varyings, if nearer than what is there.
    fn fill(
        &mut self,
        screen: &[[f32; 3]; 3],
        triangle: &[Vertex; 3],
        id: u8,
        shade: &impl Fn(&[f32; 6], &Vector3<f32>) -> [f32; 3],
    ) {
        let [a, b, c] = *screen;
        let area = edge(a, b, c);
        if !area.is_finite() || area.abs() < 1e-12 {
            return;
        }
        let min_x = a[0].min(b[0]).min(c[0]).ceil().max(0.0);
        let max_x = a[0]
            .max(b[0])
            .max(c[0])
            .floor()
            .min(self.width as f32 - 1.0);
        let min_y = a[1].min(b[1]).min(c[1]).ceil().max(0.0);
        let max_y = a[1]
            .max(b[1])
            .max(c[1])
            .floor()
            .min(self.height as f32 - 1.0);
        if min_x > max_x || min_y > max_y {
            return;
        }
        let inv_z = [1.0 / a[2], 1.0 / b[2], 1.0 / c[2]];
        for y in min_y as usize..=max_y as usize {
            for x in min_x as usize..=max_x as usize {
                let p = [x as f32, y as f32, 0.0];
                let w = [
                    edge(b, c, p) / area,
                    edge(c, a, p) / area,
                    edge(a, b, p) / area,
                ];
                if w.iter().any(|&wi| wi < 0.0) {
                    continue;
                }
                // Perspective-correct weights: screen barycentrics divided by depth.
                let pw = [w[0] * inv_z[0], w[1] * inv_z[1], w[2] * inv_z[2]];
                let sum = pw[0] + pw[1] + pw[2];
                let depth = 1.0 / sum;
                let index = y * self.width + x;
                if depth.is_nan() || depth >= self.depth[index] {
                    continue;
                }
                let varying: [f32; 6] = std::array::from_fn(|k| {
                    (pw[0] * triangle[0].varying[k]
                        + pw[1] * triangle[1].varying[k]
                        + pw[2] * triangle[2].varying[k])
                        / sum
                });
                let position = (triangle[0].position * pw[0]
                    + triangle[1].position * pw[1]
                    + triangle[2].position * pw[2])
                    / sum;
                self.depth[index] = depth;
                self.object[index] = id;
                self.rgb[index] = shade(&varying, &position);
            }
        }
    }

    /// The mask of one object: 1 where it is the nearest surface, else 0.
    pub fn mask(&self, id: u8) -> Vec<f32> {
        self.object
            .iter()
            .map(|&o| f32::from(u8::from(o == id)))
            .collect()
    }

    /// Whether a world point is visible: not hidden behind the depth buffer at its pixel.
    /// `tolerance` (metres) absorbs the point lying on the surface itself.
    pub fn is_visible(&self, camera: &Camera, point: &Point3<f64>, tolerance: f32) -> bool {
        let Some(p) = camera.project(point) else {
            return false;
        };
        if p.is_behind() || !camera.contains(&p.pixel) {
            return false;
        }
        let x = (p.pixel.x.round() as usize).min(self.width - 1);
        let y = (p.pixel.y.round() as usize).min(self.height - 1);
        p.depth as f32 <= self.depth[y * self.width + x] + tolerance
    }
}

/// Twice the signed area of the triangle (a, b, p) in screen space.
fn edge(a: [f32; 3], b: [f32; 3], p: [f32; 3]) -> f32 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Clips a camera-frame triangle against the near plane `z = NEAR`: none, one or two triangles.
fn clip_near(triangle: &[Vertex; 3]) -> Vec<[Vertex; 3]> {
    let inside = |v: &Vertex| v.position.z >= NEAR;
    if triangle.iter().all(inside) {
        return vec![*triangle];
    }
    let mut polygon: Vec<Vertex> = Vec::with_capacity(4);
    for k in 0..3 {
        let (a, b) = (triangle[k], triangle[(k + 1) % 3]);
        if inside(&a) {
            polygon.push(a);
        }
        if inside(&a) != inside(&b) {
            let s = (NEAR - a.position.z) / (b.position.z - a.position.z);
            polygon.push(Vertex {
                position: a.position + (b.position - a.position) * s,
                varying: std::array::from_fn(|i| a.varying[i] + (b.varying[i] - a.varying[i]) * s),
            });
        }
    }
    (1..polygon.len().saturating_sub(1))
        .map(|i| [polygon[0], polygon[i], polygon[i + 1]])
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::mesh::Texture;
    use crate::geometry::Intrinsics;
    use nalgebra::Point2;

    fn camera() -> Camera {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 79.5,
            cy: 59.5,
        };
        Camera::new(k, 160, 120, Isometry3::identity()).unwrap()
    }

    fn unlit() -> Light {
        Light::key(Vector3::z(), 1.0, 0.0)
    }

    /// A square of side `s` at depth `z`, facing the camera, centred on (x, y).
    fn square(x: f32, y: f32, z: f32, s: f32, appearance: Appearance) -> Mesh {
        let h = s / 2.0;
        Mesh {
            positions: vec![
                Point3::new(x - h, y - h, z),
                Point3::new(x + h, y - h, z),
                Point3::new(x + h, y + h, z),
                Point3::new(x - h, y + h, z),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            appearance,
        }
    }

    #[test]
    fn rendered_square_is_centred_where_the_camera_projects_it() {
        let cam = camera();
        let mut frame = Frame::new(160, 120, [0.0; 3]);
        let centre = Point3::new(0.14, -0.06, 2.0);
        let mesh = square(0.14, -0.06, 2.0, 0.2, Appearance::Flat([1.0; 3]));
        frame
            .draw(&mesh, &Isometry3::identity(), &cam, &unlit(), 1)
            .unwrap();
        let mask = frame.mask(1);
        let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for (i, m) in mask.iter().enumerate() {
            n += m;
            sx += m * (i % 160) as f32;
            sy += m * (i / 160) as f32;
        }
        // 0.2 m at 2 m with f = 100: 10 px a side, edges between pixel centres (81.5 to 91.5,
        // 51.5 to 61.5) → 100 pixel centres.
        assert_eq!(n, 100.0);
        let p = cam.project(&centre).unwrap().pixel;
        assert!(
            (Point2::new(f64::from(sx / n), f64::from(sy / n)) - p).norm() < 0.5,
            "{p}"
        );
        // Depth is the plane's z wherever it was drawn; the rest stays empty.
        assert!(frame.depth.iter().zip(&mask).all(|(d, m)| if *m > 0.0 {
            (d - 2.0).abs() < 1e-5
        } else {
            d.is_infinite()
        }));
    }

    #[test]
    fn nearer_objects_hide_farther_ones() {
        let cam = camera();
        let mut frame = Frame::new(160, 120, [0.0; 3]);
        let far = square(0.0, 0.0, 3.0, 0.6, Appearance::Flat([0.0, 0.0, 1.0]));
        let near = square(0.0, 0.0, 1.0, 0.1, Appearance::Flat([1.0, 0.0, 0.0]));
        frame
            .draw(&near, &Isometry3::identity(), &cam, &unlit(), 2)
            .unwrap();
        frame
            .draw(&far, &Isometry3::identity(), &cam, &unlit(), 1)
            .unwrap();
        let centre = 60 * 160 + 80;
        assert_eq!(frame.object[centre], 2);
        assert_eq!(frame.rgb[centre], [1.0, 0.0, 0.0]);
        assert_eq!(frame.object[60 * 160 + 80 + 8], 1);
        assert!(!frame.is_visible(&cam, &Point3::new(0.0, 0.0, 3.0), 1e-3));
        assert!(frame.is_visible(&cam, &Point3::new(0.0, 0.0, 1.0), 1e-3));
        assert!(frame.is_visible(&cam, &Point3::new(0.2, 0.0, 3.0), 1e-3));
    }

    #[test]
    fn texture_mapping_is_perspective_correct() {
        // A plane tilted away from the camera, textured with a horizontal gradient whose value
        // is u. The colour at a pixel must be the u of the point where that pixel's ray meets
        // the plane, not the screen-space interpolation.
        let cam = camera();
        let n = 256;
        let texture = Texture {
            width: n,
            height: 1,
            texels: (0..n).map(|i| [(i as f32 + 0.5) / n as f32; 3]).collect(),
        };
        // Vertices: x from −1 to 1 with z from 1.5 to 4.5 (so z = 3 + 1.5x), y ±0.5.
        let mesh = Mesh {
            positions: vec![
                Point3::new(-1.0, -0.5, 1.5),
                Point3::new(1.0, -0.5, 4.5),
                Point3::new(1.0, 0.5, 4.5),
                Point3::new(-1.0, 0.5, 1.5),
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            appearance: Appearance::Textured {
                uvs: vec![[0.0, 0.5], [1.0, 0.5], [1.0, 0.5], [0.0, 0.5]],
                texture,
            },
        };
        let mut frame = Frame::new(160, 120, [0.0; 3]);
        frame
            .draw(&mesh, &Isometry3::identity(), &cam, &unlit(), 1)
            .unwrap();
        // The plane spans columns 12.8 (x = −1) to 101.7 (x = 1).
        for px in [20usize, 40, 60, 79, 100] {
            let ray = cam.ray(&Point2::new(px as f64, 59.0));
            // Ray (t·dx, t·dy, t·dz) meets z = 3 + 1.5x: t(dz − 1.5dx) = 3.
            let d = ray.direction;
            let t = 3.0 / (d.z - 1.5 * d.x);
            let u = (t * d.x + 1.0) / 2.0;
            let got = frame.rgb[59 * 160 + px][0];
            assert!(
                (f64::from(got) - u).abs() < 0.01,
                "pixel {px}: {got} vs {u}"
            );
        }
    }

    #[test]
    fn lambert_shading_follows_the_light() {
        let cam = camera();
        let mesh = square(0.0, 0.0, 2.0, 0.5, Appearance::Flat([1.0, 0.5, 0.25]));
        let mut frame = Frame::new(160, 120, [0.0; 3]);
        // Light from the camera's side at 60° from the normal: intensity 0.2 + 0.8·cos 60° = 0.6.
        let t = 60f64.to_radians();
        let light = Light::key(Vector3::new(t.sin(), 0.0, -t.cos()), 0.2, 0.8);
        frame
            .draw(&mesh, &Isometry3::identity(), &cam, &light, 1)
            .unwrap();
        let c = frame.rgb[60 * 160 + 80];
        assert!(
            (c[0] - 0.6).abs() < 1e-5 && (c[1] - 0.3).abs() < 1e-5 && (c[2] - 0.15).abs() < 1e-5,
            "{c:?}"
        );
        // A fill light head-on adds 0.3·cos 0° = 0.3 and a warm colour scales each channel:
        // albedo · 0.9 · (1, 0.8, 0.5).
        let warm = Light {
            fill_direction: -Vector3::z(),
            fill: 0.3,
            colour: [1.0, 0.8, 0.5],
            ..light
        };
        let mut frame = Frame::new(160, 120, [0.0; 3]);
        frame
            .draw(&mesh, &Isometry3::identity(), &cam, &warm, 1)
            .unwrap();
        let c = frame.rgb[60 * 160 + 80];
        let want = [0.9, 0.5 * 0.9 * 0.8, 0.25 * 0.9 * 0.5];
        assert!(
            c.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-5),
            "{c:?}"
        );
    }

    #[test]
    fn geometry_through_the_camera_plane_is_clipped_not_panicking() {
        let cam = camera();
        let mesh = Mesh {
            positions: vec![
                Point3::new(-1.0, 0.2, -1.0),
                Point3::new(1.0, 0.2, -1.0),
                Point3::new(0.0, 0.2, 3.0),
            ],
            triangles: vec![[0, 1, 2]],
            appearance: Appearance::Flat([1.0; 3]),
        };
        let mut frame = Frame::new(160, 120, [0.0; 3]);
        frame
            .draw(&mesh, &Isometry3::identity(), &cam, &unlit(), 1)
            .unwrap();
        // A floor 0.2 m below the camera fills the lower half only.
        assert!(frame.mask(1).iter().sum::<f32>() > 100.0);
        assert!(frame.object[..60 * 160].iter().all(|&o| o == 0));
        assert!(frame.depth.iter().all(|d| *d >= NEAR));
    }

    #[test]
    fn refuses_mismatched_cameras_and_bad_meshes() {
        let mut frame = Frame::new(80, 60, [0.0; 3]);
        let mesh = square(0.0, 0.0, 2.0, 0.5, Appearance::Flat([1.0; 3]));
        assert!(matches!(
            frame.draw(&mesh, &Isometry3::identity(), &camera(), &unlit(), 1),
            Err(RenderError::SizeMismatch { .. })
        ));
        let mut frame = Frame::new(160, 120, [0.0; 3]);
        assert_eq!(
            frame.draw(&mesh, &Isometry3::identity(), &camera(), &unlit(), 0),
            Err(RenderError::BackgroundId)
        );
        assert!(matches!(
            Frame::with_background(4, 4, vec![[0.0; 3]; 15]),
            Err(RenderError::BackgroundSize { got: 15, .. })
        ));
        let mut bad = mesh.clone();
        bad.triangles[0][0] = 7;
        assert!(matches!(
            frame.draw(&bad, &Isometry3::identity(), &camera(), &unlit(), 1),
            Err(RenderError::Mesh(_))
        ));
    }
}
