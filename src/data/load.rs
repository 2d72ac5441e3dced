//! Real meshes: Wavefront OBJ with MTL and texture (`tobj`), glTF 2.0 / GLB (`gltf`) and PLY
//! (`ply-rs-bw`), including the Google Scanned Objects layout (`NAME/meshes/model.obj`,
//! `NAME/materials/textures/texture.png`).
//!
//! Parsing works on bytes, with a callback for the files a mesh refers to (its MTL, its
//! textures), so the browser can load meshes too; [`load_mesh`] (native) adds the file system.
//! A missing or unreadable texture falls back to the material's colour, the vertex colours or
//! grey, with a warning. Every mesh is centred on its bounding box and, unless its longest side
//! is already shoe-sized (0.25–0.35 m), scaled so that side is 0.3 m.

use std::io::{BufReader, Cursor};

use nalgebra::{Matrix4, Point3};

use super::mesh::{Appearance, Mesh, MeshError, Texture};

/// Longest side a mesh is scaled to when it is not shoe-sized already, metres.
const SHOE_LENGTH: f32 = 0.3;
/// Longest sides accepted as they are, metres.
const SHOE_RANGE: std::ops::RangeInclusive<f32> = 0.25..=0.35;
/// Colour of a mesh with no colour information.
const GREY: [f32; 3] = [0.6, 0.6, 0.6];

/// A loaded mesh and what was noticed while loading it.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedMesh {
    /// The normalised mesh.
    pub mesh: Mesh,
    /// Things that did not stop loading (missing texture, rescaling), one sentence each.
    pub warnings: Vec<String>,
}

/// The mesh formats tack reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// Wavefront OBJ (+ MTL).
    Obj,
    /// glTF 2.0, JSON or binary (GLB).
    Gltf,
    /// Stanford PLY, ASCII or binary.
    Ply,
}

impl MeshFormat {
    /// The format of a file name, by extension.
    pub fn from_name(name: &str) -> Option<Self> {
        let ext = name.rsplit('.').next()?.to_ascii_lowercase();
        match ext.as_str() {
            "obj" => Some(Self::Obj),
            "gltf" | "glb" => Some(Self::Gltf),
            "ply" => Some(Self::Ply),
            _ => None,
        }
    }
}

/// A mesh file that could not be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MeshLoadError {
    /// Reading failed.
    #[error("{file}: {message}")]
    Io {
        /// File or folder.
        file: String,
        /// What went wrong.
        message: String,
    },
    /// The file is malformed (truncated, not this format, bad numbers).
    #[error("{file}: not a readable {format:?} mesh: {message}")]
    Parse {
        /// File name.
        file: String,
        /// Format it was read as.
        format: MeshFormat,
        /// The parser's description.
        message: String,
    },
    /// The file parsed but its mesh is unusable.
    #[error("{file}: {source}")]
    Invalid {
        /// File name.
        file: String,
        /// What is wrong with the mesh.
        source: MeshError,
    },
}

/// Gathers triangles from several parts (OBJ models, glTF primitives) into one mesh.
#[derive(Default)]
struct Builder {
    positions: Vec<Point3<f32>>,
    triangles: Vec<[u32; 3]>,
    colors: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    texture: Option<Texture>,
    has_vertex_colors: bool,
    warnings: Vec<String>,
}

impl Builder {
    fn finish(self, file: &str) -> Result<LoadedMesh, MeshLoadError> {
        let appearance = match self.texture {
            Some(texture) => Appearance::Textured {
                uvs: self.uvs,
                texture,
            },
            None if self.has_vertex_colors => Appearance::VertexColors(self.colors),
            None => Appearance::Flat(GREY),
        };
        let mut mesh = Mesh {
            positions: self.positions,
            triangles: self.triangles,
            appearance,
        };
        mesh.validate().map_err(|source| MeshLoadError::Invalid {
            file: file.into(),
            source,
        })?;
        let mut warnings = self.warnings;
        if let Some(w) = normalise(&mut mesh) {
            warnings.push(format!("{file}: {w}"));
        }
        Ok(LoadedMesh { mesh, warnings })
    }
}

/// Centres a mesh on its bounding box and scales it to shoe size if it is not; says what it
/// scaled.
pub fn normalise(mesh: &mut Mesh) -> Option<String> {
    let (lo, hi) = mesh.bounds();
    let centre = (lo.coords + hi.coords) / 2.0;
    let longest = (hi - lo).max();
    let scale = if SHOE_RANGE.contains(&longest) || longest <= 0.0 {
        1.0
    } else {
        SHOE_LENGTH / longest
    };
    for p in &mut mesh.positions {
        *p = Point3::from((p.coords - centre) * scale);
    }
    (scale != 1.0).then(|| {
        format!("scaled by {scale:.4} (longest side was {longest:.4} m, a shoe is 0.25–0.35 m)")
    })
}

/// Decodes an image file into a texture; `None` (with the reason) when it cannot be read.
fn decode_texture(bytes: &[u8]) -> Result<Texture, String> {
    let img = image::load_from_memory(bytes)
        .map_err(|e| e.to_string())?
        .to_rgb8();
    let (width, height) = (img.width() as usize, img.height() as usize);
    let texels = img
        .pixels()
        .map(|p| p.0.map(|c| f32::from(c) / 255.0))
        .collect();
    Ok(Texture {
        width,
        height,
        texels,
    })
}

/// Parses a mesh from bytes. `resolve(path)` returns the bytes of a file the mesh refers to
/// (an MTL, a texture), with `path` as written in the referring file.
pub fn parse_mesh(
    file: &str,
    bytes: &[u8],
    format: MeshFormat,
    resolve: &dyn Fn(&str) -> Option<Vec<u8>>,
) -> Result<LoadedMesh, MeshLoadError> {
    let parse_error = |message: String| MeshLoadError::Parse {
        file: file.into(),
        format,
        message,
    };
    let builder = match format {
        MeshFormat::Obj => parse_obj(file, bytes, resolve).map_err(parse_error)?,
        MeshFormat::Gltf => parse_gltf(file, bytes).map_err(parse_error)?,
        MeshFormat::Ply => parse_ply(file, bytes, resolve).map_err(parse_error)?,
    };
    builder.finish(file)
}

fn parse_obj(
    file: &str,
    bytes: &[u8],
    resolve: &dyn Fn(&str) -> Option<Vec<u8>>,
) -> Result<Builder, String> {
    let options = tobj::LoadOptions {
        single_index: true,
        triangulate: true,
        ignore_points: true,
        ignore_lines: true,
    };
    let missing_mtl = std::cell::RefCell::new(Vec::new());
    let (models, materials) = contained("the OBJ reader (tobj)", || {
        tobj::load_obj_buf(&mut BufReader::new(Cursor::new(bytes)), &options, |path| {
            let name = path.to_string_lossy();
            match resolve(&name) {
                // tobj unwraps a colour with fewer than three numbers: refuse it first.
                Some(mtl) if !colours_complete(&mtl) => Err(tobj::LoadError::MaterialParseError),
                Some(mtl) => tobj::load_mtl_buf(&mut BufReader::new(Cursor::new(mtl))),
                None => {
                    missing_mtl.borrow_mut().push(name.into_owned());
                    Err(tobj::LoadError::OpenFileFailed)
                }
            }
        })
        .map_err(|e| e.to_string())
    })?;
    let mut b = Builder::default();
    let missing = missing_mtl.into_inner();
    for name in &missing {
        b.warnings.push(format!(
            "{file}: material library {name:?} not found; using grey"
        ));
    }
    let materials = match materials {
        Ok(materials) => materials,
        Err(e) => {
            if missing.is_empty() {
                b.warnings.push(format!(
                    "{file}: material library unreadable ({e}); using grey"
                ));
            }
            Vec::new()
        }
    };
    // The first material with a diffuse texture provides the texture.
    for m in &materials {
        if let Some(tex) = &m.diffuse_texture {
            match resolve(tex)
                .ok_or_else(|| "not found".to_string())
                .and_then(|bytes| decode_texture(&bytes))
            {
                Ok(t) => {
                    b.texture = Some(t);
                    break;
                }
                Err(e) => b.warnings.push(format!(
                    "{file}: texture {tex:?}: {e}; using the material colour"
                )),
            }
        }
    }
    for model in &models {
        let mesh = &model.mesh;
        let base = b.positions.len() as u32;
        let count = mesh.positions.len() / 3;
        let diffuse = mesh
            .material_id
            .and_then(|i| materials.get(i))
            .and_then(|m| m.diffuse)
            .unwrap_or(GREY);
        for v in 0..count {
            b.positions.push(Point3::new(
                mesh.positions[3 * v],
                mesh.positions[3 * v + 1],
                mesh.positions[3 * v + 2],
            ));
            b.uvs.push(if mesh.texcoords.len() >= 2 * count {
                [mesh.texcoords[2 * v], mesh.texcoords[2 * v + 1]]
            } else {
                [0.0, 0.0]
            });
            b.colors.push(if mesh.vertex_color.len() >= 3 * count {
                [
                    mesh.vertex_color[3 * v],
                    mesh.vertex_color[3 * v + 1],
                    mesh.vertex_color[3 * v + 2],
                ]
            } else {
                diffuse
            });
        }
        b.has_vertex_colors |= !mesh.vertex_color.is_empty() || mesh.material_id.is_some();
        for t in mesh.indices.chunks_exact(3) {
            b.triangles.push([base + t[0], base + t[1], base + t[2]]);
        }
    }
    Ok(b)
}

/// A self-contained glTF (GLB, or JSON with data URIs); files with external buffers or images go
/// through [`load_mesh`], which lets `gltf` resolve them on disk.
fn parse_gltf(file: &str, bytes: &[u8]) -> Result<Builder, String> {
    positions_in_range(bytes)?;
    contained("the glTF reader (gltf)", || {
        let (document, buffers, images) = gltf::import_slice(bytes).map_err(|e| e.to_string())?;
        gltf_builder(file, &document, &buffers, &images)
    })
}

/// Checks that every primitive's POSITION names an existing accessor: gltf-json's validation
/// indexes the accessors with it before checking it (a panic, found by fuzzing).
fn positions_in_range(bytes: &[u8]) -> Result<(), String> {
    // gltf subtracts the header's size from a GLB's stated length before comparing them.
    if let Some(stated) = bytes
        .strip_prefix(b"glTF")
        .and_then(|rest| rest.get(4..8))
        .map(|l| u32::from_le_bytes([l[0], l[1], l[2], l[3]]))
        && stated < 12
    {
        return Err(format!(
            "GLB header states a length of {stated} bytes, less than the header's 12"
        ));
    }
    let Ok(Ok(unchecked)) =
        std::panic::catch_unwind(|| gltf::Gltf::from_slice_without_validation(bytes))
    else {
        return Ok(()); // not even well-formed: the real import says why
    };
    let root = unchecked.document.as_json();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let position = primitive
                .attributes
                .get(&gltf::json::validation::Checked::Valid(
                    gltf::json::mesh::Semantic::Positions,
                ));
            let Some(index) = position else { continue };
            let Some(accessor) = root.accessors.get(index.value()) else {
                return Err(format!(
                    "meshes[{m}].primitives[{p}]: POSITION is accessor {}, but there are {}",
                    index.value(),
                    root.accessors.len()
                ));
            };
            // The spec's only POSITION type; gltf's reader asserts it (a panic, found by fuzzing).
            use gltf::json::accessor::{ComponentType, GenericComponentType, Type};
            use gltf::json::validation::Checked::Valid;
            if !matches!(accessor.type_, Valid(Type::Vec3))
                || !matches!(
                    accessor.component_type,
                    Valid(GenericComponentType(ComponentType::F32))
                )
            {
                return Err(format!(
                    "meshes[{m}].primitives[{p}]: POSITION (accessor {}) is not float VEC3",
                    index.value()
                ));
            }
            // gltf's reader subtracts one from the count (an overflow, found by fuzzing).
            if accessor.count.0 == 0 {
                return Err(format!(
                    "meshes[{m}].primitives[{p}]: POSITION (accessor {}) has no vertices",
                    index.value()
                ));
            }
        }
    }
    Ok(())
}

/// Whether every colour line of an MTL file (`Ka`, `Kd`, `Ks`, `Ke`) has its three numbers.
fn colours_complete(mtl: &[u8]) -> bool {
    String::from_utf8_lossy(mtl).lines().all(|line| {
        let mut words = line.split_whitespace();
        !matches!(words.next(), Some("Ka" | "Kd" | "Ks" | "Ke")) || words.count() >= 3
    })
}

/// Runs a third-party parser, turning a panic inside it into an error: tobj and gltf-json unwrap
/// and index on some malformed files (the fuzz targets of `fuzz/` found two, now checked for
/// first), and a bad mesh file must give a message, never end the program.
fn contained<T>(parser: &str, parse: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(parse)).unwrap_or_else(|panic| {
        let message = panic
            .downcast_ref::<&str>()
            .map(|s| (*s).to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        Err(format!("{parser} failed on this file: {message}"))
    })
}

fn gltf_builder(
    file: &str,
    document: &gltf::Document,
    buffers: &[gltf::buffer::Data],
    images: &[gltf::image::Data],
) -> Result<Builder, String> {
    let mut b = Builder::default();
    let scene = document
        .default_scene()
        .or_else(|| document.scenes().next());
    let mut stack: Vec<(gltf::Node, Matrix4<f32>)> = match &scene {
        Some(s) => s.nodes().map(|n| (n, Matrix4::identity())).collect(),
        None => Vec::new(),
    };
    while let Some((node, parent)) = stack.pop() {
        let local = Matrix4::from(node.transform().matrix());
        let world = parent * local;
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(mesh) = node.mesh() else { continue };
        for primitive in mesh.primitives() {
            if primitive.mode() != gltf::mesh::Mode::Triangles {
                b.warnings
                    .push(format!("{file}: skipped a non-triangle primitive"));
                continue;
            }
            let reader = primitive.reader(|buffer| buffers.get(buffer.index()).map(|d| &d.0[..]));
            let Some(positions) = reader.read_positions() else {
                continue;
            };
            let base = b.positions.len() as u32;
            let positions: Vec<Point3<f32>> = positions
                .map(|p| world.transform_point(&Point3::from(p)))
                .collect();
            let count = positions.len();
            let pbr = primitive.material().pbr_metallic_roughness();
            let factor = pbr.base_color_factor();
            if b.texture.is_none()
                && let Some(info) = pbr.base_color_texture()
            {
                let index = info.texture().source().index();
                match images.get(index).map(gltf_texture) {
                    Some(Ok(t)) => b.texture = Some(t),
                    Some(Err(e)) => b.warnings.push(format!("{file}: texture {index}: {e}")),
                    None => b.warnings.push(format!("{file}: texture {index} missing")),
                }
            }
            let uvs: Vec<[f32; 2]> = match reader.read_tex_coords(0) {
                // glTF puts v = 0 at the top of the image; tack's textures at the bottom.
                Some(t) => t.into_f32().map(|[u, v]| [u, 1.0 - v]).collect(),
                None => vec![[0.0, 0.0]; count],
            };
            let colors: Vec<[f32; 3]> = match reader.read_colors(0) {
                Some(c) => {
                    b.has_vertex_colors = true;
                    c.into_rgb_f32()
                        .map(|c| std::array::from_fn(|k| c[k] * factor[k]))
                        .collect()
                }
                None => vec![[factor[0], factor[1], factor[2]]; count],
            };
            if uvs.len() != count || colors.len() != count {
                return Err("attribute counts differ from the position count".into());
            }
            b.has_vertex_colors |= factor[..3] != [1.0, 1.0, 1.0];
            let indices: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..count as u32).collect(),
            };
            b.positions.extend(positions);
            b.uvs.extend(uvs);
            b.colors.extend(colors);
            for t in indices.chunks_exact(3) {
                b.triangles.push([base + t[0], base + t[1], base + t[2]]);
            }
        }
    }
    Ok(b)
}

fn gltf_texture(data: &gltf::image::Data) -> Result<Texture, String> {
    use gltf::image::Format;
    let channels = match data.format {
        Format::R8G8B8 => 3,
        Format::R8G8B8A8 => 4,
        other => return Err(format!("pixel format {other:?} is not supported")),
    };
    let (width, height) = (data.width as usize, data.height as usize);
    if data.pixels.len() != width * height * channels {
        return Err("image data is truncated".into());
    }
    let texels = data
        .pixels
        .chunks_exact(channels)
        .map(|p| [p[0], p[1], p[2]].map(|c| f32::from(c) / 255.0))
        .collect();
    Ok(Texture {
        width,
        height,
        texels,
    })
}

fn parse_ply(
    file: &str,
    bytes: &[u8],
    resolve: &dyn Fn(&str) -> Option<Vec<u8>>,
) -> Result<Builder, String> {
    use ply_rs_bw::ply::{DefaultElement, Property};
    let parser = ply_rs_bw::parser::Parser::<DefaultElement>::new();
    let ply = parser
        .read_ply(&mut Cursor::new(bytes))
        .map_err(|e| e.to_string())?;
    let scalar = |p: &Property| -> Option<f32> {
        Some(match *p {
            Property::Char(v) => f32::from(v),
            Property::UChar(v) => f32::from(v),
            Property::Short(v) => f32::from(v),
            Property::UShort(v) => f32::from(v),
            Property::Int(v) => v as f32,
            Property::UInt(v) => v as f32,
            Property::Float(v) => v,
            Property::Double(v) => v as f32,
            _ => return None,
        })
    };
    let list = |p: &Property| -> Option<Vec<i64>> {
        Some(match p {
            Property::ListChar(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListUChar(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListShort(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListUShort(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListInt(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListUInt(v) => v.iter().map(|&x| i64::from(x)).collect(),
            _ => return None,
        })
    };
    let mut b = Builder::default();
    let vertices = ply.payload.get("vertex").ok_or("no \"vertex\" element")?;
    for (i, v) in vertices.iter().enumerate() {
        let get = |k: &str| v.get(k).and_then(scalar);
        let (Some(x), Some(y), Some(z)) = (get("x"), get("y"), get("z")) else {
            return Err(format!("vertex {i} lacks x, y or z"));
        };
        b.positions.push(Point3::new(x, y, z));
        if let (Some(r), Some(g), Some(bl)) = (get("red"), get("green"), get("blue")) {
            // 8-bit colours are 0–255; float colours 0–1.
            let s = if matches!(v.get("red"), Some(Property::UChar(_))) {
                255.0
            } else {
                1.0
            };
            b.colors.push([r / s, g / s, bl / s]);
            b.has_vertex_colors = true;
        } else {
            b.colors.push(GREY);
        }
        let uv = (get("s").zip(get("t")))
            .or(get("u").zip(get("v")))
            .or(get("texture_u").zip(get("texture_v")));
        b.uvs.push(uv.map_or([0.0, 0.0], |(u, v)| [u, v]));
    }
    let faces = ply.payload.get("face").ok_or("no \"face\" element")?;
    for (i, f) in faces.iter().enumerate() {
        let indices = f
            .get("vertex_indices")
            .or_else(|| f.get("vertex_index"))
            .and_then(list)
            .ok_or_else(|| format!("face {i} has no vertex_indices list"))?;
        if indices.iter().any(|&k| k < 0 || k > u32::MAX as i64) {
            return Err(format!("face {i} has a negative or huge vertex index"));
        }
        for k in 1..indices.len().saturating_sub(1) {
            b.triangles
                .push([indices[0] as u32, indices[k] as u32, indices[k + 1] as u32]);
        }
    }
    // Scanned PLYs name their texture in a header comment: "comment TextureFile name.png".
    let texture_name = ply.header.comments.iter().find_map(|c| {
        c.trim()
            .strip_prefix("TextureFile")
            .map(|s| s.trim().to_string())
    });
    if let Some(name) = texture_name {
        match resolve(&name)
            .ok_or_else(|| "not found".to_string())
            .and_then(|bytes| decode_texture(&bytes))
        {
            Ok(t) => b.texture = Some(t),
            Err(e) => b.warnings.push(format!(
                "{file}: texture {name:?}: {e}; using vertex colours"
            )),
        }
    }
    Ok(b)
}

/// Loads a mesh from a file (`.obj`, `.gltf`, `.glb`, `.ply`) or a folder holding one, such as
/// a Google Scanned Objects model (`meshes/model.obj` is preferred there).
#[cfg(not(target_arch = "wasm32"))]
pub fn load_mesh(path: &std::path::Path) -> Result<LoadedMesh, MeshLoadError> {
    let file = find_mesh_file(path)?;
    let shown = file.display().to_string();
    let format = MeshFormat::from_name(&shown).expect("find_mesh_file returns known formats");
    let bytes = std::fs::read(&file).map_err(|e| MeshLoadError::Io {
        file: shown.clone(),
        message: e.to_string(),
    })?;
    let dir = file
        .parent()
        .map(std::path::Path::to_path_buf)
        .unwrap_or_default();
    if format == MeshFormat::Gltf {
        // External buffers and images live beside the file: let gltf resolve them on disk.
        let parse_error = |message: String| MeshLoadError::Parse {
            file: shown.clone(),
            format,
            message,
        };
        positions_in_range(&bytes).map_err(parse_error)?;
        return contained("the glTF reader (gltf)", || {
            let (document, buffers, images) = gltf::import(&file).map_err(|e| e.to_string())?;
            gltf_builder(&shown, &document, &buffers, &images)
        })
        .map_err(parse_error)?
        .finish(&shown);
    }
    let resolve = move |name: &str| -> Option<Vec<u8>> {
        let direct = dir.join(name);
        let basename = std::path::Path::new(name).file_name()?;
        // Google Scanned Objects keeps textures in ../materials/textures/ beside meshes/.
        let gso = dir
            .join("..")
            .join("materials")
            .join("textures")
            .join(basename);
        std::fs::read(&direct)
            .or_else(|_| std::fs::read(dir.join(basename)))
            .or_else(|_| std::fs::read(gso))
            .ok()
    };
    parse_mesh(&shown, &bytes, format, &resolve)
}

/// Loads every object of a folder: each sub-folder (any layout, e.g. Google Scanned Objects) or
/// mesh file directly inside it is one object, in name order. Returns each object's name with
/// its mesh.
#[cfg(not(target_arch = "wasm32"))]
pub fn load_mesh_dir(dir: &std::path::Path) -> Result<Vec<(String, LoadedMesh)>, MeshLoadError> {
    let shown = dir.display().to_string();
    let entries = std::fs::read_dir(dir).map_err(|e| MeshLoadError::Io {
        file: shown.clone(),
        message: e.to_string(),
    })?;
    let mut objects: Vec<std::path::PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir() || MeshFormat::from_name(&p.display().to_string()).is_some())
        .collect();
    objects.sort();
    if objects.is_empty() {
        return Err(MeshLoadError::Io {
            file: shown,
            message: "no object folders or mesh files inside".into(),
        });
    }
    objects
        .iter()
        .map(|p| {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            load_mesh(p).map(|m| (name, m))
        })
        .collect()
}

/// Loads the images of a folder (PNG, JPEG, WebP) as backgrounds, shrunk to at most 640 pixels
/// wide to keep memory small.
#[cfg(not(target_arch = "wasm32"))]
pub fn load_background_images(
    dir: &std::path::Path,
) -> Result<Vec<super::task::BackgroundImage>, MeshLoadError> {
    let io = |file: &std::path::Path, message: String| MeshLoadError::Io {
        file: file.display().to_string(),
        message,
    };
    let mut paths: Vec<std::path::PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| io(dir, e.to_string()))?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let ext = p
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase());
            matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg" | "webp"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(io(dir, "no PNG, JPEG or WebP images inside".into()));
    }
    paths
        .iter()
        .map(|p| {
            let img = image::open(p).map_err(|e| io(p, e.to_string()))?;
            let img = if img.width() > 640 {
                img.resize(
                    640,
                    640 * img.height() / img.width(),
                    image::imageops::FilterType::Triangle,
                )
            } else {
                img
            };
            let rgb = img.to_rgb8();
            Ok(super::task::BackgroundImage {
                width: rgb.width() as usize,
                height: rgb.height() as usize,
                pixels: rgb
                    .pixels()
                    .map(|px| px.0.map(|c| f32::from(c) / 255.0))
                    .collect(),
            })
        })
        .collect()
}

/// The mesh file a path names: the path itself, or the best candidate inside a folder.
#[cfg(not(target_arch = "wasm32"))]
fn find_mesh_file(path: &std::path::Path) -> Result<std::path::PathBuf, MeshLoadError> {
    let shown = path.display().to_string();
    if path.is_file() {
        return match MeshFormat::from_name(&shown) {
            Some(_) => Ok(path.to_path_buf()),
            None => Err(MeshLoadError::Io {
                file: shown,
                message: "not a mesh file (.obj, .gltf, .glb or .ply)".into(),
            }),
        };
    }
    let gso = path.join("meshes").join("model.obj");
    if gso.is_file() {
        return Ok(gso);
    }
    let mut found = Vec::new();
    let mut stack = vec![path.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let entries = std::fs::read_dir(&dir).map_err(|e| MeshLoadError::Io {
            file: dir.display().to_string(),
            message: e.to_string(),
        })?;
        for entry in entries.flatten() {
            let p = entry.path();
            if p.is_dir() {
                stack.push(p);
            } else if MeshFormat::from_name(&p.display().to_string()).is_some() {
                found.push(p);
            }
        }
    }
    found.sort();
    found.into_iter().next().ok_or(MeshLoadError::Io {
        file: shown,
        message: "no .obj, .gltf, .glb or .ply file inside".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE_OBJ: &str = "mtllib cube.mtl\nusemtl skin\n\
        v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n\
        vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
        f 1/1 4/4 3/3 2/2\nf 5/1 6/2 7/3 8/4\nf 1/1 2/2 6/3 5/4\nf 2/1 3/2 7/3 6/4\nf 3/1 4/2 8/3 7/4\nf 4/1 1/2 5/3 8/4\n";

    fn png(w: u32, h: u32, rgb: [u8; 3]) -> Vec<u8> {
        let img = image::RgbImage::from_pixel(w, h, image::Rgb(rgb));
        let mut out = Vec::new();
        img.write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png)
            .unwrap();
        out
    }

    #[test]
    fn obj_with_mtl_and_texture_loads_normalised() {
        let mtl = "newmtl skin\nKd 0.5 0.2 0.1\nmap_Kd texture.png\n"
            .as_bytes()
            .to_vec();
        let tex = png(4, 4, [255, 0, 0]);
        let resolve = |name: &str| match name {
            "cube.mtl" => Some(mtl.clone()),
            "texture.png" => Some(tex.clone()),
            _ => None,
        };
        let loaded =
            parse_mesh("cube.obj", CUBE_OBJ.as_bytes(), MeshFormat::Obj, &resolve).unwrap();
        let m = &loaded.mesh;
        assert_eq!(m.triangles.len(), 12);
        assert!(m.is_watertight());
        let (lo, hi) = m.bounds();
        // A 1 m cube is scaled to 0.3 m and centred.
        assert!((hi.x - lo.x - 0.3).abs() < 1e-6 && (hi.x + lo.x).abs() < 1e-6);
        assert!(
            matches!(&m.appearance, Appearance::Textured { texture, .. } if texture.texels[0] == [1.0, 0.0, 0.0])
        );
        assert_eq!(loaded.warnings.len(), 1, "{:?}", loaded.warnings);
        assert!(loaded.warnings[0].contains("scaled by 0.3000"));
    }

    #[test]
    fn missing_texture_falls_back_to_the_material_colour() {
        let mtl = "newmtl skin\nKd 0.5 0.2 0.1\nmap_Kd gone.png\n"
            .as_bytes()
            .to_vec();
        let resolve = |name: &str| (name == "cube.mtl").then(|| mtl.clone());
        let loaded =
            parse_mesh("cube.obj", CUBE_OBJ.as_bytes(), MeshFormat::Obj, &resolve).unwrap();
        assert!(
            matches!(&loaded.mesh.appearance, Appearance::VertexColors(c) if c[0] == [0.5, 0.2, 0.1])
        );
        assert!(
            loaded
                .warnings
                .iter()
                .any(|w| w.contains("gone.png") && w.contains("not found"))
        );
        let no_mtl =
            parse_mesh("cube.obj", CUBE_OBJ.as_bytes(), MeshFormat::Obj, &|_| None).unwrap();
        assert!(no_mtl.warnings.iter().any(|w| w.contains("cube.mtl")));
    }

    #[test]
    fn ply_ascii_with_colours_loads() {
        let ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
            property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n\
            0 0 0 255 0 0\n0.3 0 0 0 255 0\n0 0.3 0 0 0 255\n0 0 0.3 255 255 255\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
        let loaded = parse_mesh("t.ply", ply.as_bytes(), MeshFormat::Ply, &|_| None).unwrap();
        assert!(loaded.mesh.is_watertight());
        assert!(
            matches!(&loaded.mesh.appearance, Appearance::VertexColors(c) if c[1] == [0.0, 1.0, 0.0])
        );
        assert!(loaded.warnings.is_empty(), "{:?}", loaded.warnings);
    }

    #[test]
    fn gltf_with_embedded_buffer_loads() {
        // One triangle, positions as a base64 data URI (3 × vec3 f32 = 36 bytes).
        let floats: [f32; 9] = [0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.3, 0.0];
        let bytes: Vec<u8> = floats.iter().flat_map(|f| f.to_le_bytes()).collect();
        let b64 = base64_encode(&bytes);
        let json = format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0,"translation":[1,2,3]}}],
            "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[0.3,0.3,0]}}],
            "bufferViews":[{{"buffer":0,"byteLength":36}}],
            "buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{b64}"}}]}}"#
        );
        let loaded = parse_mesh("t.gltf", json.as_bytes(), MeshFormat::Gltf, &|_| None).unwrap();
        assert_eq!(loaded.mesh.triangles, vec![[0, 1, 2]]);
        assert_eq!(loaded.mesh.appearance, Appearance::Flat(GREY));
    }

    fn base64_encode(bytes: &[u8]) -> String {
        const T: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut out = String::new();
        for chunk in bytes.chunks(3) {
            let n = chunk
                .iter()
                .enumerate()
                .fold(0u32, |n, (i, &b)| n | u32::from(b) << (16 - 8 * i));
            for i in 0..4 {
                out.push(if i <= chunk.len() {
                    T[(n >> (18 - 6 * i) & 63) as usize] as char
                } else {
                    '='
                });
            }
        }
        out
    }

    #[test]
    fn malformed_meshes_are_clear_errors() {
        let cases: Vec<(&str, Vec<u8>, MeshFormat, &str)> = vec![
            ("empty.obj", b"".to_vec(), MeshFormat::Obj, "empty"),
            ("nan.obj", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".to_vec(), MeshFormat::Obj, "not finite"),
            ("range.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n".to_vec(), MeshFormat::Obj, "range.obj"),
            ("cut.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0".to_vec(), MeshFormat::Ply, "cut.ply"),
            ("bad.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n".to_vec(), MeshFormat::Ply, "refers to vertex 7"),
            ("cut.glb", b"glTF\x02\x00\x00\x00\xff".to_vec(), MeshFormat::Gltf, "cut.glb"),
            ("junk.gltf", b"{not json".to_vec(), MeshFormat::Gltf, "not a readable"),
            // Found by fuzz/ (gltf target): gltf-json's validation indexed the accessors with
            // POSITION before checking it.
            // Found by fuzz/ (gltf target, with overflow checks): a GLB stating a length shorter
            // than its header.
            (
                "short.glb",
                b"glTF\x02\x00\x00\x00\x05\x00\x00\x00".to_vec(),
                MeshFormat::Gltf,
                "states a length of 5 bytes",
            ),
            // Found by fuzz/ (gltf target, with debug assertions): gltf's reader asserts that
            // POSITION is float VEC3.
            (
                "byte-positions.gltf",
                br#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],"accessors":[{"componentType":5121,"count":3,"type":"VEC3"}]}"#.to_vec(),
                MeshFormat::Gltf,
                "POSITION (accessor 0) is not float VEC3",
            ),
            (
                "no-vertices.gltf",
                br#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],"accessors":[{"componentType":5126,"count":0,"type":"VEC3"}]}"#.to_vec(),
                MeshFormat::Gltf,
                "POSITION (accessor 0) has no vertices",
            ),
            (
                "no-accessor.gltf",
                br#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}]}"#.to_vec(),
                MeshFormat::Gltf,
                "POSITION is accessor 0, but there are 0",
            ),
        ];
        for (name, bytes, format, expected) in cases {
            let e = parse_mesh(name, &bytes, format, &|_| None)
                .unwrap_err()
                .to_string();
            assert!(e.contains(expected) && e.starts_with(name), "{name}: {e}");
        }
        assert_eq!(
            MeshFormat::from_name("a/b/Model.GLB"),
            Some(MeshFormat::Gltf)
        );
        assert_eq!(MeshFormat::from_name("x.stl"), None);
    }

    #[test]
    fn a_colour_with_too_few_numbers_leaves_the_material_out_with_a_warning() {
        // Found by fuzz/ (obj target): tobj unwrapped `Kd 0.8` and panicked.
        let mtl = b"newmtl skin\nKd 0.8\n".to_vec();
        let loaded = parse_mesh("cube.obj", CUBE_OBJ.as_bytes(), MeshFormat::Obj, &|_| {
            Some(mtl.clone())
        })
        .unwrap();
        assert!(
            loaded
                .warnings
                .iter()
                .any(|w| w.contains("material library unreadable")),
            "{:?}",
            loaded.warnings
        );
        assert!(colours_complete(b"Kd 1 0.5 0\nKs 0 0 0\nNs 10\n"));
        assert!(!colours_complete(b"Ka 1 1\n"));
    }

    #[test]
    fn a_panicking_parser_is_an_error() {
        let e = contained("a reader", || -> Result<(), String> {
            panic!("index 3 of 0")
        })
        .unwrap_err();
        assert_eq!(e, "a reader failed on this file: index 3 of 0");
    }

    #[test]
    fn google_scanned_objects_layout_loads_from_its_folder() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("Shoe_A");
        std::fs::create_dir_all(root.join("meshes")).unwrap();
        std::fs::create_dir_all(root.join("materials/textures")).unwrap();
        std::fs::write(
            root.join("meshes/model.obj"),
            CUBE_OBJ.replace("cube.mtl", "model.mtl"),
        )
        .unwrap();
        std::fs::write(
            root.join("meshes/model.mtl"),
            "newmtl skin\nmap_Kd texture.png\n",
        )
        .unwrap();
        std::fs::write(
            root.join("materials/textures/texture.png"),
            png(2, 2, [0, 255, 0]),
        )
        .unwrap();
        let loaded = load_mesh(&root).unwrap();
        assert!(
            matches!(&loaded.mesh.appearance, Appearance::Textured { texture, .. } if texture.texels[0] == [0.0, 1.0, 0.0])
        );
        assert!(load_mesh(&dir.path().join("nothing")).is_err());
    }
}
