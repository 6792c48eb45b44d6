//! Indexed triangle meshes and their PLY files.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// The crate's error type.
///
/// It lives here because meshes and their files were the first part of the crate that can
/// fail; each variant carries what a caller needs to find the problem (the file, the sizes).
#[derive(Debug, thiserror::Error)]
pub enum GeomError {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file is not a PLY file this crate reads (see [`read_ply`]).
    #[error("{}: not a readable PLY mesh: {reason}", path.display())]
    Ply { path: PathBuf, reason: String },
    /// A slice has the wrong length.
    #[error("{what}: expected length {expected}, got {actual}")]
    LengthMismatch {
        what: &'static str,
        expected: usize,
        actual: usize,
    },
    /// A parameter that makes no sense (not finite, not positive).
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter { name: &'static str, reason: String },
    /// A mesh whose triangles or colours do not match its vertices.
    #[error("invalid mesh: {0}")]
    InvalidMesh(String),
    /// More vertices than a 32-bit index (or PLY's signed `int` index) can address.
    #[error("{count} vertices do not fit a {limit}-vertex index")]
    TooManyVertices { count: usize, limit: usize },
}

/// An indexed triangle mesh in world coordinates.
///
/// Triangles are wound counter-clockwise seen from the side their normal points to (the
/// right-hand rule); [`marching_cubes`](crate::marching_cubes) documents which side that is.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriangleMesh {
    /// (V, 3) vertex positions.
    pub vertices: Vec<[f32; 3]>,
    /// (T, 3) indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
    /// Optional (V, 3) RGB colour per vertex.
    pub colors: Option<Vec<[u8; 3]>>,
}

/// How [`TriangleMesh::write_ply_as`] encodes the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyFormat {
    /// `binary_little_endian 1.0`: compact and fast; what every mesh viewer reads.
    #[default]
    BinaryLittleEndian,
    /// `ascii 1.0`: readable and diffable. Floats are written in Rust's shortest form that
    /// reads back to the same value, so an ASCII round trip is exact too.
    Ascii,
}

impl TriangleMesh {
    /// A mesh with no vertices.
    pub fn new() -> Self {
        Self::default()
    }

    /// Whether the mesh has no triangles.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Total surface area, in squared world units (f64 sums).
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].map(f64::from));
                let n = cross(sub(b, a), sub(c, a));
                0.5 * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt()
            })
            .sum()
    }

    /// The volume enclosed by a closed mesh, by the divergence theorem: positive when the
    /// normals point outwards. Meaningless for a mesh with holes.
    pub fn signed_volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].map(f64::from));
                dot(a, cross(b, c)) / 6.0
            })
            .sum()
    }

    /// Checks that every triangle index is in range and the colours, if any, match the
    /// vertices.
    pub fn validate(&self) -> Result<(), GeomError> {
        let n = self.vertices.len();
        if let Some(colors) = &self.colors
            && colors.len() != n
        {
            return Err(GeomError::LengthMismatch {
                what: "vertex colours",
                expected: n,
                actual: colors.len(),
            });
        }
        if let Some((k, t)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&i| i as usize >= n))
        {
            return Err(GeomError::InvalidMesh(format!(
                "triangle {k} {t:?} indexes past the {n} vertices"
            )));
        }
        Ok(())
    }

    /// Writes a binary little-endian PLY file (see [`write_ply_as`](Self::write_ply_as)).
    pub fn write_ply(&self, path: impl AsRef<Path>) -> Result<(), GeomError> {
        self.write_ply_as(path, PlyFormat::BinaryLittleEndian)
    }

    /// Writes a PLY file: `float x, y, z` (and `uchar red, green, blue` when the mesh has
    /// colours) per vertex, `list uchar int vertex_indices` per face.
    ///
    /// The file is written atomically: into a temporary file in the same directory, flushed
    /// to disk, then renamed over `path`, so a reader never sees half a mesh and a crash leaves
    /// any previous file intact.
    pub fn write_ply_as(&self, path: impl AsRef<Path>, format: PlyFormat) -> Result<(), GeomError> {
        let path = path.as_ref();
        self.validate()?;
        // PLY's `int` is signed; every reader we know of takes `int` indices, fewer take `uint`.
        let limit = i32::MAX as usize;
        if self.vertices.len() > limit {
            return Err(GeomError::TooManyVertices {
                count: self.vertices.len(),
                limit,
            });
        }
        let io = |source| GeomError::Io {
            path: path.to_path_buf(),
            source,
        };
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d,
            _ => Path::new("."),
        };
        let tmp = tempfile::Builder::new()
            .prefix(".lode-mesh-")
            .suffix(".ply.tmp")
            .tempfile_in(dir)
            .map_err(io)?;
        {
            let mut w = BufWriter::with_capacity(1 << 20, tmp.as_file());
            self.encode_ply(&mut w, format).map_err(io)?;
            w.flush().map_err(io)?;
        }
        tmp.as_file().sync_all().map_err(io)?;
        tmp.persist(path).map_err(|e| io(e.error))?;
        Ok(())
    }

    fn encode_ply(&self, w: &mut impl Write, format: PlyFormat) -> std::io::Result<()> {
        let format_line = match format {
            PlyFormat::BinaryLittleEndian => "binary_little_endian",
            PlyFormat::Ascii => "ascii",
        };
        writeln!(w, "ply\nformat {format_line} 1.0\ncomment written by lode-geom")?;
        writeln!(w, "element vertex {}", self.vertices.len())?;
        writeln!(w, "property float x\nproperty float y\nproperty float z")?;
        if self.colors.is_some() {
            writeln!(w, "property uchar red\nproperty uchar green\nproperty uchar blue")?;
        }
        writeln!(w, "element face {}", self.triangles.len())?;
        writeln!(w, "property list uchar int vertex_indices\nend_header")?;
        let colors = self.colors.as_deref();
        match format {
            PlyFormat::BinaryLittleEndian => {
                for (i, v) in self.vertices.iter().enumerate() {
                    for c in v {
                        w.write_all(&c.to_le_bytes())?;
                    }
                    if let Some(colors) = colors {
                        w.write_all(&colors[i])?;
                    }
                }
                for t in &self.triangles {
                    let mut face = [3u8; 13];
                    for (k, &i) in t.iter().enumerate() {
                        face[1 + 4 * k..5 + 4 * k].copy_from_slice(&i.to_le_bytes());
                    }
                    w.write_all(&face)?;
                }
            }
            PlyFormat::Ascii => {
                for (i, v) in self.vertices.iter().enumerate() {
                    write!(w, "{} {} {}", v[0], v[1], v[2])?;
                    if let Some(colors) = colors {
                        let [r, g, b] = colors[i];
                        write!(w, " {r} {g} {b}")?;
                    }
                    writeln!(w)?;
                }
                for t in &self.triangles {
                    writeln!(w, "3 {} {} {}", t[0], t[1], t[2])?;
                }
            }
        }
        Ok(())
    }
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// Decodes one little-endian value.
    fn decode(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            Self::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            Self::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            Self::F64 => f64::from_le_bytes(b[..8].try_into().expect("8 bytes")),
        }
    }
}

#[derive(Debug)]
enum Property {
    Scalar {
        name: String,
        ty: Scalar,
    },
    List {
        name: String,
        count: Scalar,
        item: Scalar,
    },
}

#[derive(Debug)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

/// Reads a triangle mesh from a PLY file: `ascii` or `binary_little_endian`, vertices with
/// `x`, `y`, `z` (any scalar type) and optionally `red`, `green`, `blue`, faces as a list
/// property (`vertex_indices` or `vertex_index`) of triangles. Other elements and properties
/// are skipped. This reads everything [`TriangleMesh::write_ply`] writes; it is not a general
/// PLY reader (no big-endian files, no polygons with more than three corners).
pub fn read_ply(path: impl AsRef<Path>) -> Result<TriangleMesh, GeomError> {
    let path = path.as_ref();
    let bad = |reason: String| GeomError::Ply {
        path: path.to_path_buf(),
        reason,
    };
    let io = |source| GeomError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut r = BufReader::with_capacity(1 << 20, File::open(path).map_err(io)?);

    // The header is ASCII lines up to `end_header`.
    let mut line = String::new();
    let mut next_line = |r: &mut BufReader<File>| -> Result<String, GeomError> {
        line.clear();
        if r.read_line(&mut line).map_err(io)? == 0 {
            return Err(bad("the header ends before end_header".into()));
        }
        Ok(line.trim_end_matches(['\n', '\r']).to_string())
    };
    if next_line(&mut r)? != "ply" {
        return Err(bad("the first line is not `ply`".into()));
    }
    let mut binary = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let l = next_line(&mut r)?;
        let words: Vec<&str> = l.split_whitespace().collect();
        match words.as_slice() {
            ["end_header"] => break,
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["format", f, "1.0"] => {
                binary = Some(match *f {
                    "ascii" => false,
                    "binary_little_endian" => true,
                    other => return Err(bad(format!("unsupported format {other}"))),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| bad(format!("bad element count in `{l}`")))?,
                properties: Vec::new(),
            }),
            ["property", rest @ ..] => {
                let unknown_type = || bad(format!("unknown type in `{l}`"));
                let property = match rest {
                    ["list", count, item, name] => {
                        let (Some(count), Some(item)) = (Scalar::parse(count), Scalar::parse(item)) else {
                            return Err(unknown_type());
                        };
                        Property::List {
                            name: name.to_string(),
                            count,
                            item,
                        }
                    }
                    [ty, name] => Property::Scalar {
                        name: name.to_string(),
                        ty: Scalar::parse(ty).ok_or_else(unknown_type)?,
                    },
                    _ => return Err(bad(format!("unexpected header line `{l}`"))),
                };
                elements
                    .last_mut()
                    .ok_or_else(|| bad(format!("`{l}` before any element")))?
                    .properties
                    .push(property);
            }
            _ => return Err(bad(format!("unexpected header line `{l}`"))),
        }
    }
    let binary = binary.ok_or_else(|| bad("no format line".into()))?;

    let mut body = Vec::new();
    r.read_to_end(&mut body).map_err(io)?;
    let mut src = Source {
        binary,
        body: &body,
        pos: 0,
    };

    let mut mesh = TriangleMesh::new();
    for element in &elements {
        let is_vertex = element.name == "vertex";
        let is_face = element.name == "face";
        let slot = |name: &str| {
            element
                .properties
                .iter()
                .position(|p| matches!(p, Property::Scalar { name: n, .. } if n == name))
        };
        let xyz = [slot("x"), slot("y"), slot("z")];
        let rgb = [slot("red"), slot("green"), slot("blue")];
        if is_vertex && xyz.iter().any(Option::is_none) {
            return Err(bad("the vertex element lacks x, y or z".into()));
        }
        let has_rgb = is_vertex && rgb.iter().all(Option::is_some);
        let face_list = element.properties.iter().position(|p| {
            matches!(p, Property::List { name, .. } if name == "vertex_indices" || name == "vertex_index")
        });
        if is_face && face_list.is_none() {
            return Err(bad("the face element lacks vertex_indices".into()));
        }
        if is_vertex {
            mesh.vertices.reserve(element.count);
        }
        let mut colors = Vec::new();
        let mut scalars = vec![0.0f64; element.properties.len()];
        for k in 0..element.count {
            for (p, prop) in element.properties.iter().enumerate() {
                match prop {
                    Property::Scalar { ty, .. } => {
                        scalars[p] = src.value(*ty).map_err(&bad)?;
                    }
                    Property::List { count, item, .. } => {
                        let n = src.value(*count).map_err(&bad)?;
                        if !(0.0..=255.0).contains(&n) || n.fract() != 0.0 {
                            return Err(bad(format!("{} {k}: bad list length {n}", element.name)));
                        }
                        let n = n as usize;
                        if Some(p) == face_list && is_face {
                            if n != 3 {
                                return Err(bad(format!(
                                    "face {k} has {n} corners; only triangles are supported"
                                )));
                            }
                            let mut t = [0u32; 3];
                            for c in &mut t {
                                let i = src.value(*item).map_err(&bad)?;
                                if !(0.0..=u32::MAX as f64).contains(&i) || i.fract() != 0.0 {
                                    return Err(bad(format!("face {k}: bad vertex index {i}")));
                                }
                                *c = i as u32;
                            }
                            mesh.triangles.push(t);
                        } else {
                            for _ in 0..n {
                                src.value(*item).map_err(&bad)?;
                            }
                        }
                    }
                }
            }
            if is_vertex {
                let [x, y, z] = xyz.map(|s| scalars[s.expect("checked")] as f32);
                mesh.vertices.push([x, y, z]);
                if has_rgb {
                    colors.push(rgb.map(|s| scalars[s.expect("checked")] as u8));
                }
            }
        }
        if has_rgb {
            mesh.colors = Some(colors);
        }
    }
    mesh.validate().map_err(|e| bad(e.to_string()))?;
    Ok(mesh)
}

/// The body of a PLY file: binary values or ASCII tokens.
struct Source<'a> {
    binary: bool,
    body: &'a [u8],
    pos: usize,
}

impl Source<'_> {
    fn value(&mut self, ty: Scalar) -> Result<f64, String> {
        if self.binary {
            let n = ty.size();
            let b = self
                .body
                .get(self.pos..self.pos + n)
                .ok_or_else(|| format!("the data ends early, at byte {} of the body", self.pos))?;
            self.pos += n;
            Ok(ty.decode(b))
        } else {
            let rest = &self.body[self.pos..];
            let start = rest
                .iter()
                .position(|c| !c.is_ascii_whitespace())
                .ok_or("the data ends early")?;
            let len = rest[start..]
                .iter()
                .position(|c| c.is_ascii_whitespace())
                .unwrap_or(rest.len() - start);
            let token = &rest[start..start + len];
            self.pos += start + len;
            let token = std::str::from_utf8(token).map_err(|_| "non-ASCII data".to_string())?;
            token
                .parse::<f64>()
                .map_err(|_| format!("`{token}` is not a number"))
        }
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron(colors: bool) -> TriangleMesh {
        TriangleMesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [0.0, 0.0, 1.0 / 3.0],
            ],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            colors: colors.then(|| vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [7, 8, 9]]),
        }
    }

    #[test]
    fn area_and_volume_of_a_tetrahedron() {
        let m = tetrahedron(false);
        assert!((m.signed_volume() - 1.0 / 18.0).abs() < 1e-7);
        let slanted = 0.5 * ((1.0f64 / 9.0) * 2.0 + 1.0).sqrt();
        let expected = 0.5 + 2.0 * 0.5 / 3.0 + slanted;
        assert!((m.area() - expected).abs() < 1e-6);
    }

    #[test]
    fn ply_round_trip_binary_and_ascii() {
        let dir = tempfile::tempdir().unwrap();
        for colors in [false, true] {
            let mut m = tetrahedron(colors);
            // Values that need every digit of an f32.
            m.vertices[1] = [0.1, -1e-7, std::f32::consts::PI];
            for format in [PlyFormat::BinaryLittleEndian, PlyFormat::Ascii] {
                let path = dir.path().join(format!("m-{colors}-{format:?}.ply"));
                m.write_ply_as(&path, format).unwrap();
                assert_eq!(read_ply(&path).unwrap(), m, "{format:?}, colours {colors}");
            }
        }
        // Only the two files per pass remain: no temporary files left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 4);
    }

    #[test]
    fn binary_layout_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.ply");
        let m = tetrahedron(false);
        m.write_ply(&path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let header = "ply\nformat binary_little_endian 1.0\ncomment written by lode-geom\n\
                      element vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
                      element face 4\nproperty list uchar int vertex_indices\nend_header\n";
        assert!(bytes.starts_with(header.as_bytes()));
        assert_eq!(bytes.len(), header.len() + 4 * 12 + 4 * 13);
    }

    #[test]
    fn overwrite_replaces_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.ply");
        tetrahedron(true).write_ply(&path).unwrap();
        let empty = TriangleMesh::new();
        empty.write_ply(&path).unwrap();
        assert_eq!(read_ply(&path).unwrap(), empty);
    }

    #[test]
    fn errors_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.ply");
        let e = read_ply(&missing).unwrap_err();
        assert!(matches!(e, GeomError::Io { .. }));
        assert!(e.to_string().contains("nope.ply"), "{e}");

        let garbage = dir.path().join("garbage.ply");
        std::fs::write(&garbage, "ply\nformat binary_big_endian 1.0\nend_header\n").unwrap();
        let e = read_ply(&garbage).unwrap_err();
        assert!(matches!(e, GeomError::Ply { .. }));
        assert!(e.to_string().contains("garbage.ply") && e.to_string().contains("big_endian"));

        let truncated = dir.path().join("truncated.ply");
        tetrahedron(false).write_ply(&truncated).unwrap();
        let bytes = std::fs::read(&truncated).unwrap();
        std::fs::write(&truncated, &bytes[..bytes.len() - 5]).unwrap();
        let e = read_ply(&truncated).unwrap_err();
        assert!(e.to_string().contains("truncated.ply") && e.to_string().contains("ends early"));

        let into_missing_dir = dir.path().join("no/such/dir/m.ply");
        let e = tetrahedron(false).write_ply(&into_missing_dir).unwrap_err();
        assert!(e.to_string().contains("m.ply"), "{e}");
    }

    /// Each malformed `property` header line gets the error that names what is wrong with it.
    #[test]
    fn bad_property_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("header.ply");
        let cases = [
            ("property float x", "`property float x` before any element"),
            (
                "element vertex 1\nproperty half x",
                "unknown type in `property half x`",
            ),
            (
                "element face 1\nproperty list uchar half vertex_indices",
                "unknown type in `property list uchar half vertex_indices`",
            ),
            (
                "element vertex 1\nproperty list uchar",
                "unknown type in `property list uchar`",
            ),
            (
                "element vertex 1\nproperty float x y",
                "unexpected header line `property float x y`",
            ),
            (
                "element vertex 1\nproperty x",
                "unexpected header line `property x`",
            ),
        ];
        for (lines, expected) in cases {
            std::fs::write(&path, format!("ply\nformat ascii 1.0\n{lines}\nend_header\n")).unwrap();
            let e = read_ply(&path).unwrap_err();
            assert!(e.to_string().contains(expected), "{lines:?}: {e}");
        }
    }

    #[test]
    fn invalid_meshes_are_refused() {
        let mut m = tetrahedron(false);
        m.triangles.push([0, 1, 4]);
        assert!(matches!(m.validate(), Err(GeomError::InvalidMesh(_))));
        let mut m = tetrahedron(true);
        m.colors.as_mut().unwrap().pop();
        assert!(matches!(m.validate(), Err(GeomError::LengthMismatch { .. })));
        let dir = tempfile::tempdir().unwrap();
        assert!(m.write_ply(dir.path().join("m.ply")).is_err());
    }
}
