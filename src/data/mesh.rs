//! Triangle meshes with colour: the shoes the renderer draws.

use nalgebra::{Point3, Vector3};

/// An RGB texture, display values in `[0, 1]`, row-major, row 0 at the top (v = 1).
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    /// Width in texels.
    pub width: usize,
    /// Height in texels.
    pub height: usize,
    /// `width · height` texels.
    pub texels: Vec<[f32; 3]>,
}

impl Texture {
    /// Bilinear sample with wrap-around at `(u, v)`, `v = 0` at the bottom row (OBJ/glTF flip
    /// conventions are resolved on loading).
    pub fn sample(&self, u: f32, v: f32) -> [f32; 3] {
        let x = u.rem_euclid(1.0) * self.width as f32 - 0.5;
        let y = (1.0 - v.rem_euclid(1.0)) * self.height as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let wrap = |i: f32, n: usize| (i as i64).rem_euclid(n as i64) as usize;
        let at =
            |i: f32, j: f32| self.texels[wrap(j, self.height) * self.width + wrap(i, self.width)];
        let (a, b, c, d) = (
            at(x0, y0),
            at(x0 + 1.0, y0),
            at(x0, y0 + 1.0),
            at(x0 + 1.0, y0 + 1.0),
        );
        std::array::from_fn(|k| {
            let top = a[k] * (1.0 - fx) + b[k] * fx;
            let bottom = c[k] * (1.0 - fx) + d[k] * fx;
            top * (1.0 - fy) + bottom * fy
        })
    }
}

/// How a mesh is coloured.
#[derive(Debug, Clone, PartialEq)]
pub enum Appearance {
    /// One colour for the whole mesh.
    Flat([f32; 3]),
    /// A colour per vertex, interpolated.
    VertexColors(Vec<[f32; 3]>),
    /// A texture addressed by per-vertex UVs.
    Textured {
        /// One UV per vertex.
        uvs: Vec<[f32; 2]>,
        /// The image.
        texture: Texture,
    },
}

/// A triangle mesh in its object frame (metres).
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<Point3<f32>>,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Colour.
    pub appearance: Appearance,
}

/// Why a mesh is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshError {
    /// No triangles, or no vertices.
    #[error("mesh is empty ({vertices} vertices, {triangles} triangles)")]
    Empty {
        /// Vertex count.
        vertices: usize,
        /// Triangle count.
        triangles: usize,
    },
    /// A vertex has a NaN or infinite coordinate.
    #[error("vertex {index} is not finite")]
    NonFinite {
        /// Vertex index.
        index: usize,
    },
    /// A triangle refers to a vertex that does not exist.
    #[error("triangle {triangle} refers to vertex {vertex}, but there are only {vertices}")]
    IndexOutOfRange {
        /// Triangle index.
        triangle: usize,
        /// The bad vertex index.
        vertex: u32,
        /// Vertex count.
        vertices: usize,
    },
    /// Per-vertex colours or UVs do not match the vertex count.
    #[error("{what} has {got} entries for {vertices} vertices")]
    AttributeCount {
        /// `"vertex colours"` or `"UVs"`.
        what: &'static str,
        /// Entries given.
        got: usize,
        /// Vertex count.
        vertices: usize,
    },
    /// A texture's texel buffer does not match its size.
    #[error("texture of {width}×{height} has {got} texels")]
    TextureSize {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Texels given.
        got: usize,
    },
}

impl Mesh {
    /// Checks the invariants the renderer relies on.
    pub fn validate(&self) -> Result<(), MeshError> {
        let vertices = self.positions.len();
        if vertices == 0 || self.triangles.is_empty() {
            return Err(MeshError::Empty {
                vertices,
                triangles: self.triangles.len(),
            });
        }
        if let Some(index) = self
            .positions
            .iter()
            .position(|p| !p.coords.iter().all(|v| v.is_finite()))
        {
            return Err(MeshError::NonFinite { index });
        }
        for (triangle, t) in self.triangles.iter().enumerate() {
            if let Some(&vertex) = t.iter().find(|&&v| v as usize >= vertices) {
                return Err(MeshError::IndexOutOfRange {
                    triangle,
                    vertex,
                    vertices,
                });
            }
        }
        match &self.appearance {
            Appearance::Flat(_) => {}
            Appearance::VertexColors(c) if c.len() != vertices => {
                return Err(MeshError::AttributeCount {
                    what: "vertex colours",
                    got: c.len(),
                    vertices,
                });
            }
            Appearance::VertexColors(_) => {}
            Appearance::Textured { uvs, texture } => {
                if uvs.len() != vertices {
                    return Err(MeshError::AttributeCount {
                        what: "UVs",
                        got: uvs.len(),
                        vertices,
                    });
                }
                if texture.width == 0
                    || texture.height == 0
                    || texture.texels.len() != texture.width * texture.height
                {
                    return Err(MeshError::TextureSize {
                        width: texture.width,
                        height: texture.height,
                        got: texture.texels.len(),
                    });
                }
            }
        }
        Ok(())
    }

    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> (Point3<f32>, Point3<f32>) {
        let mut lo = Point3::from([f32::INFINITY; 3]);
        let mut hi = Point3::from([f32::NEG_INFINITY; 3]);
        for p in &self.positions {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }

    /// Area-weighted vertex normals, for smooth shading.
    pub fn vertex_normals(&self) -> Vec<Vector3<f32>> {
        let mut normals = vec![Vector3::zeros(); self.positions.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            // The cross product's length is twice the area: larger faces weigh more.
            let n = (b - a).cross(&(c - a));
            for &i in t {
                normals[i as usize] += n;
            }
        }
        normals
            .into_iter()
            .map(|n| n.try_normalize(1e-20).unwrap_or(Vector3::z()))
            .collect()
    }

    /// Whether every edge is shared by exactly two triangles with opposite orientation: a closed,
    /// consistently oriented (watertight) surface. Vertices at the same position count as one,
    /// so texture seams (duplicated vertices with different UVs) are not holes.
    pub fn is_watertight(&self) -> bool {
        let mut ids = std::collections::HashMap::new();
        let canonical: Vec<u32> = self
            .positions
            .iter()
            .map(|p| {
                let key = p.coords.map(f32::to_bits);
                let next = ids.len() as u32;
                *ids.entry((key.x, key.y, key.z)).or_insert(next)
            })
            .collect();
        let mut edges = std::collections::HashMap::new();
        for t in &self.triangles {
            let t = t.map(|i| canonical[i as usize]);
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0u32) += 1;
            }
        }
        edges
            .iter()
            .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit tetrahedron, outward-facing.
    pub(crate) fn tetrahedron() -> Mesh {
        Mesh {
            positions: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
                Point3::new(0.0, 0.0, 1.0),
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            appearance: Appearance::Flat([0.8, 0.2, 0.1]),
        }
    }

    #[test]
    fn tetrahedron_is_valid_and_watertight() {
        let m = tetrahedron();
        assert_eq!(m.validate(), Ok(()));
        assert!(m.is_watertight());
        assert_eq!(
            m.bounds(),
            (Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 1.0, 1.0))
        );
        let mut open = m.clone();
        open.triangles.pop();
        assert!(!open.is_watertight());
        let mut flipped = m.clone();
        flipped.triangles[0] = [0, 1, 2];
        assert!(!flipped.is_watertight());
        // A seam: vertex 3 duplicated (as a texture seam would) is still closed.
        let mut seam = m.clone();
        seam.positions.push(seam.positions[3]);
        seam.triangles[3] = [1, 2, 4];
        assert!(seam.is_watertight());
    }

    #[test]
    fn malformed_meshes_are_named() {
        let mut m = tetrahedron();
        m.positions[2].y = f32::NAN;
        assert_eq!(m.validate(), Err(MeshError::NonFinite { index: 2 }));
        let mut m = tetrahedron();
        m.triangles[3][1] = 9;
        assert_eq!(
            m.validate(),
            Err(MeshError::IndexOutOfRange {
                triangle: 3,
                vertex: 9,
                vertices: 4
            })
        );
        let mut m = tetrahedron();
        m.triangles.clear();
        assert!(matches!(m.validate(), Err(MeshError::Empty { .. })));
        let mut m = tetrahedron();
        m.appearance = Appearance::VertexColors(vec![[0.0; 3]; 3]);
        assert!(matches!(
            m.validate(),
            Err(MeshError::AttributeCount { got: 3, .. })
        ));
    }

    #[test]
    fn texture_sampling_interpolates_and_wraps() {
        // 2×1 texture: left black, right white. At u = ½ (between texel centres) → grey.
        let t = Texture {
            width: 2,
            height: 1,
            texels: vec![[0.0; 3], [1.0; 3]],
        };
        assert!((t.sample(0.5, 0.5)[0] - 0.5).abs() < 1e-6);
        assert!((t.sample(0.25, 0.5)[0] - 0.0).abs() < 1e-6);
        assert!((t.sample(0.75, 0.5)[0] - 1.0).abs() < 1e-6);
        assert!((t.sample(1.75, 0.5)[0] - 1.0).abs() < 1e-6);
    }
}
