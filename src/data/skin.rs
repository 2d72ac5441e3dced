//! Skins: a texture worn over a painted shoe's upper, so that its parts look like something.
//!
//! The procedural shoes are painted in a few flat colours, so nearly every part of one looks
//! like its neighbours to the trunk's features, and a detector trained on them learns a shape
//! prior and little appearance. Real shoes are textured: knit, prints, panels, logos. A skin
//! wraps a texture (a photograph's crop or a pattern) round the shoe along its length and
//! round its cross-section, **mirror-symmetric across the shoe's length** as a real shoe's two
//! sides nearly are, so the other side's mirror image is what the annotated side looks like,
//! and toe and heel look different. The sole keeps its paint.

use super::mesh::{Appearance, Mesh, Texture};

/// The lowest share of the shoe's height that counts as sole and keeps its paint.
const SOLE_SHARE: f32 = 0.12;

/// Where on `texture` the skin of a vertex at `position` lies, as texel `(column, row)`: the
/// column from the vertex's place along the mesh's length (x, `lo.x` … `hi.x`), the row from
/// its angle round the length axis, measured from straight up at the cross-section's centre,
/// with the distance across (|y|) folded so that both sides read the same row.
pub fn texel_of(
    position: [f32; 3],
    lo: [f32; 3],
    hi: [f32; 3],
    texture: (usize, usize),
) -> (usize, usize) {
    let half = |k: usize| (0.5 * (hi[k] - lo[k])).max(f32::EPSILON);
    let centre = |k: usize| 0.5 * (hi[k] + lo[k]);
    let along = ((position[0] - lo[0]) / (hi[0] - lo[0]).max(f32::EPSILON)).clamp(0.0, 1.0);
    let across = ((position[1] - centre(1)) / half(1)).abs();
    let up = (position[2] - centre(2)) / half(2);
    let round = across.atan2(up) / std::f32::consts::PI;
    let (w, h) = texture;
    let pick = |t: f32, n: usize| ((t * n as f32) as usize).min(n.saturating_sub(1));
    (pick(along, w), pick(round, h))
}

/// `mesh` wearing `texture` over its upper (its row 0 at the top of the shoe's cross-section,
/// the instep, its last row at the sole; its columns from heel, the mesh's lowest x, to toe): each vertex's colour mixed towards its texel
/// ([`texel_of`]) by `opacity` (0 keeps the paint, 1 shows the texture alone); vertices in the
/// lowest 12 % of the height keep theirs. A flat colour becomes per-vertex colours first; a
/// mesh with a texture of its own already looks like something and is returned unchanged.
pub fn wear(mesh: &Mesh, texture: &Texture, opacity: f32) -> Mesh {
    let paint: Vec<[f32; 3]> = match &mesh.appearance {
        Appearance::Flat(c) => vec![*c; mesh.positions.len()],
        Appearance::VertexColors(colors) => colors.clone(),
        Appearance::Textured { .. } => return mesh.clone(),
    };
    let (lo, hi) = mesh.bounds();
    let (lo, hi) = ([lo.x, lo.y, lo.z], [hi.x, hi.y, hi.z]);
    let sole_top = lo[2] + SOLE_SHARE * (hi[2] - lo[2]);
    let a = opacity.clamp(0.0, 1.0);
    let colors = mesh
        .positions
        .iter()
        .zip(paint)
        .map(|(p, c)| {
            if p.z < sole_top {
                return c;
            }
            let (col, row) = texel_of([p.x, p.y, p.z], lo, hi, (texture.width, texture.height));
            let t = texture.texels[row * texture.width + col];
            std::array::from_fn(|k| (1.0 - a) * c[k] + a * t[k])
        })
        .collect();
    Mesh {
        positions: mesh.positions.clone(),
        triangles: mesh.triangles.clone(),
        appearance: Appearance::VertexColors(colors),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shoe::{ShoeDetail, Split};

    /// A texture whose every texel says where it is: red the column, green the row.
    fn ramp(w: usize, h: usize) -> Vec<[f32; 3]> {
        (0..w * h)
            .map(|i| [(i % w) as f32 / w as f32, (i / w) as f32 / h as f32, 0.5])
            .collect()
    }

    #[test]
    fn the_texel_runs_heel_to_toe_and_top_to_sole_the_same_on_both_sides() {
        let (lo, hi) = ([-0.15, -0.05, 0.0], [0.15, 0.05, 0.1]);
        let at = |p| texel_of(p, lo, hi, (10, 8));
        // Straight up at the heel end, straight down at the toe end.
        assert_eq!(at([-0.15, 0.0, 0.1]), (0, 0));
        assert_eq!(at([0.15, 0.0, 0.0]), (9, 7));
        // The middle of either side wall: the angle is a right angle, half way down the rows.
        assert_eq!(at([0.0, 0.05, 0.05]), (5, 4));
        assert_eq!(at([0.0, -0.05, 0.05]), (5, 4));
        // 45° up the side: a quarter of the way down, on both sides.
        assert_eq!(at([0.0, 0.05, 0.1]), (5, 2));
        assert_eq!(at([0.0, -0.05, 0.1]), (5, 2));
        // Outside the box is clamped into the texture, never out of it.
        assert_eq!(at([9.0, 0.0, -9.0]), (9, 7));
    }

    #[test]
    fn a_worn_skin_is_mirror_symmetric_keeps_the_sole_and_mixes_by_opacity() {
        let (_, shoe) = Split::Train.shoe_with(3, ShoeDetail::Sided);
        let Appearance::VertexColors(paint) = &shoe.appearance else {
            panic!("procedural shoes are vertex-coloured");
        };
        let texels = ramp(16, 12);
        let texture = Texture {
            width: 16,
            height: 12,
            texels,
        };
        assert_eq!(wear(&shoe, &texture, 0.0), shoe);
        let skinned = wear(&shoe, &texture, 1.0);
        assert_eq!(skinned.positions, shoe.positions);
        assert_eq!(skinned.triangles, shoe.triangles);
        let Appearance::VertexColors(worn) = &skinned.appearance else {
            panic!("a skin is per-vertex colours");
        };
        let half = wear(&shoe, &texture, 0.5);
        let Appearance::VertexColors(halfway) = &half.appearance else {
            panic!("a skin is per-vertex colours");
        };
        let (lo, hi) = shoe.bounds();
        let sole_top = lo.z + SOLE_SHARE * (hi.z - lo.z);
        let centre_y = 0.5 * (lo.y + hi.y);
        let (mut mirrored_pairs, mut alike) = (0, 0);
        for (i, p) in shoe.positions.iter().enumerate() {
            if p.z < sole_top {
                assert_eq!(worn[i], paint[i], "the sole keeps its paint");
                continue;
            }
            assert_ne!(worn[i], paint[i]);
            for k in 0..3 {
                assert!((halfway[i][k] - 0.5 * (paint[i][k] + worn[i][k])).abs() < 1e-6);
            }
            // The vertex mirrored across the length, where the mesh has one, wears the same.
            let mirror = shoe.positions.iter().position(|q| {
                (q.x - p.x).abs() < 1e-6
                    && (q.z - p.z).abs() < 1e-6
                    && ((q.y - centre_y) + (p.y - centre_y)).abs() < 1e-6
            });
            if let Some(j) = mirror {
                // Rounding may put the two on either side of a texel's edge, rarely.
                mirrored_pairs += 1;
                alike += usize::from(worn[j] == worn[i]);
            }
        }
        assert!(mirrored_pairs > 100, "{mirrored_pairs} mirrored vertices");
        assert!(
            alike * 100 >= 98 * mirrored_pairs,
            "{alike} of {mirrored_pairs} alike"
        );
        // The heel and the toe wear different ends of the texture.
        let end = |toe: bool| {
            let (i, _) = shoe
                .positions
                .iter()
                .enumerate()
                .filter(|(_, p)| p.z >= sole_top)
                .max_by(|a, b| {
                    let (x, y) = (a.1.x, b.1.x);
                    if toe {
                        x.total_cmp(&y)
                    } else {
                        y.total_cmp(&x)
                    }
                })
                .unwrap();
            worn[i][0]
        };
        assert!(
            end(true) > 0.8 && end(false) < 0.2,
            "{} {}",
            end(true),
            end(false)
        );
    }

    #[test]
    fn a_textured_mesh_keeps_its_own_texture_and_a_flat_one_gets_vertex_colours() {
        let (_, shoe) = Split::Train.shoe(0);
        let texels = ramp(4, 4);
        let texture = Texture {
            width: 4,
            height: 4,
            texels,
        };
        let flat = Mesh {
            appearance: Appearance::Flat([0.2, 0.3, 0.4]),
            ..shoe.clone()
        };
        let worn = wear(&flat, &texture, 1.0);
        assert!(
            matches!(&worn.appearance, Appearance::VertexColors(c) if c.len() == shoe.positions.len())
        );
        let textured = Mesh {
            appearance: Appearance::Textured {
                uvs: vec![[0.0, 0.0]; shoe.positions.len()],
                texture: Texture {
                    width: 1,
                    height: 1,
                    texels: vec![[1.0, 0.0, 0.0]],
                },
            },
            ..shoe
        };
        assert_eq!(wear(&textured, &texture, 1.0), textured);
    }
}
