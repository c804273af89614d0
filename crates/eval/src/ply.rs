//! Point clouds in PLY. The writer emits what MeshLab and Open3D read: `binary_little_endian 1.0`, one `vertex`
//! element with `float x y z`, optionally `float nx ny nz`, optionally `uchar red green blue`. The reader takes
//! ASCII and both binary byte orders with any scalar property types (the DTU `stl*_total.ply` and Tanks and
//! Temples ground-truth clouds among them) and skips the elements that follow the vertices (faces).

use std::path::Path;

use crate::error::EvalError;

/// A point cloud with optional per-point colour and normal.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// The points' coordinates (x, y, z), in the scene's units.
    pub points: Vec<[f32; 3]>,
    /// One RGB per point, when present.
    pub colors: Option<Vec<[u8; 3]>>,
    /// One unit normal per point, when present.
    pub normals: Option<Vec<[f32; 3]>>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud has no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// Writes `cloud` as a binary little-endian PLY.
pub fn write_ply(path: &Path, cloud: &PointCloud) -> Result<(), EvalError> {
    let n = cloud.points.len();
    for (what, len) in
        [("colors", cloud.colors.as_ref().map(Vec::len)), ("normals", cloud.normals.as_ref().map(Vec::len))]
    {
        if let Some(len) = len
            && len != n
        {
            return Err(EvalError::invalid(path.display().to_string(), format!("{len} {what} for {n} points")));
        }
    }
    if let Some(i) = cloud.points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(EvalError::invalid(
            path.display().to_string(),
            format!("not written: point {i} has a non-finite coordinate {:?}", cloud.points[i]),
        ));
    }
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by m2depth\nelement vertex {n}\n\
         property float x\nproperty float y\nproperty float z\n"
    );
    if cloud.normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if cloud.colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str("end_header\n");
    // Written under a temporary name and renamed: a failed write leaves no half cloud under `path`.
    common::atomic::write_with(path, |w| {
        w.write_all(header.as_bytes())?;
        let mut record = Vec::with_capacity(27);
        for i in 0..n {
            record.clear();
            record.extend(cloud.points[i].iter().flat_map(|v| v.to_le_bytes()));
            if let Some(normals) = &cloud.normals {
                record.extend(normals[i].iter().flat_map(|v| v.to_le_bytes()));
            }
            if let Some(colors) = &cloud.colors {
                record.extend_from_slice(&colors[i]);
            }
            w.write_all(&record)?;
        }
        Ok(())
    })
    .map_err(|e| EvalError::io(path, e))
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Format {
    Ascii,
    BinaryLe,
    BinaryBe,
}

#[derive(Clone, Copy, Debug, PartialEq)]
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
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn read(self, b: &[u8], little: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:expr) => {{
                let a: [u8; $n] = b[..$n].try_into().unwrap();
                (if little { <$t>::from_le_bytes(a) } else { <$t>::from_be_bytes(a) }) as f64
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => num!(i16, 2),
            Scalar::U16 => num!(u16, 2),
            Scalar::I32 => num!(i32, 4),
            Scalar::U32 => num!(u32, 4),
            Scalar::F32 => num!(f32, 4),
            Scalar::F64 => num!(f64, 8),
        }
    }
}

/// Reads the vertices of a PLY file: positions, and colours and normals when the file has them.
pub fn read_ply(path: &Path) -> Result<PointCloud, EvalError> {
    let bytes = std::fs::read(path).map_err(|e| EvalError::io(path, e))?;
    parse_ply(&bytes, path)
}

/// Parses PLY bytes; `path` names the source in errors.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<PointCloud, EvalError> {
    let header_err = header_error(path);
    let end = find(bytes, b"end_header").ok_or_else(|| header_err("no `end_header` line".into()))?;
    let body_start = body_start(bytes, end);
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| header_err("header is not text".into()))?;
    let header = parse_header(header, path)?;
    let layout = VertexLayout::of(&header.props, path)?;
    let n = header.count;
    let mut cloud = PointCloud {
        points: Vec::with_capacity(n),
        colors: layout.color.map(|_| Vec::with_capacity(n)),
        normals: layout.normal.map(|_| Vec::with_capacity(n)),
    };
    match header.format {
        Format::Ascii => read_ascii(&bytes[body_start..], &header, &layout, &mut cloud, path)?,
        Format::BinaryLe | Format::BinaryBe => read_binary(bytes, body_start, &header, &layout, &mut cloud, path)?,
    }
    Ok(cloud)
}

fn header_error(path: &Path) -> impl Fn(String) -> EvalError + '_ {
    move |reason| EvalError::PlyHeader { path: path.into(), reason }
}

fn data_error(path: &Path) -> impl Fn(String) -> EvalError + '_ {
    move |reason| EvalError::PlyData { path: path.into(), reason }
}

/// Where the body starts after the `end_header` at `end`: the header ends with "\n" (or "\r\n").
fn body_start(bytes: &[u8], end: usize) -> usize {
    let mut body_start = end + b"end_header".len();
    while body_start < bytes.len() && (bytes[body_start] == b'\r' || bytes[body_start] == b' ') {
        body_start += 1;
    }
    if bytes.get(body_start) == Some(&b'\n') {
        body_start += 1;
    }
    body_start
}

/// What a PLY header says about the vertices.
struct VertexHeader {
    format: Format,
    count: usize,
    /// The `vertex` element's scalar properties, in file order.
    props: Vec<(String, Scalar)>,
    /// The bytes of the fixed-size elements before the vertices (skipped by size).
    bytes_before: usize,
}

/// Reads the header's lines (the text before `end_header`).
fn parse_header(header: &str, path: &Path) -> Result<VertexHeader, EvalError> {
    let header_err = header_error(path);
    let mut lines = header.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return Err(header_err("first line is not `ply`".into()));
    }
    let mut format = None;
    // Elements before `vertex` are skipped by size, so only fixed-size ones are allowed there.
    let mut vertex_count = None;
    let mut vertex_props: Vec<(String, Scalar)> = Vec::new();
    let mut bytes_before_vertex = 0usize;
    let mut current: Option<(String, usize)> = None;
    let mut current_size = 0usize;
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", f, _version] => {
                format = Some(match *f {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLe,
                    "binary_big_endian" => Format::BinaryBe,
                    other => return Err(header_err(format!("unknown format `{other}`"))),
                });
            }
            ["element", name, count] => {
                if let Some((prev, n)) = current.take()
                    && vertex_count.is_none()
                    && prev != "vertex"
                {
                    bytes_before_vertex += n * current_size;
                }
                let n: usize = count.parse().map_err(|_| header_err(format!("element `{name}` count `{count}`")))?;
                if *name == "vertex" {
                    if vertex_count.is_some() {
                        return Err(header_err("two `vertex` elements".into()));
                    }
                    vertex_count = Some(n);
                }
                current = Some((name.to_string(), n));
                current_size = 0;
            }
            ["property", "list", ..] => {
                if let Some((name, n)) = &current {
                    if name == "vertex" {
                        return Err(header_err("list properties on `vertex` are not supported".into()));
                    }
                    if vertex_count.is_none() && *n > 0 {
                        return Err(header_err(format!("list element `{name}` before the vertices")));
                    }
                }
            }
            ["property", ty, name] => {
                let scalar = Scalar::parse(ty).ok_or_else(|| header_err(format!("property `{name}` type `{ty}`")))?;
                match &current {
                    Some((el, _)) if el == "vertex" => vertex_props.push((name.to_string(), scalar)),
                    Some(_) => current_size += scalar.size(),
                    None => return Err(header_err(format!("property `{name}` outside an element"))),
                }
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            _ => return Err(header_err(format!("unexpected line `{line}`"))),
        }
    }
    let format = format.ok_or_else(|| header_err("no `format` line".into()))?;
    let count = vertex_count.ok_or_else(|| header_err("no `vertex` element".into()))?;
    Ok(VertexHeader { format, count, props: vertex_props, bytes_before: bytes_before_vertex })
}

/// Where a vertex's position, and its colour and normal when it has them, sit among its properties.
struct VertexLayout {
    xyz: [usize; 3],
    color: Option<[usize; 3]>,
    normal: Option<[usize; 3]>,
}

impl VertexLayout {
    fn of(vertex_props: &[(String, Scalar)], path: &Path) -> Result<Self, EvalError> {
        let index = |name: &str| vertex_props.iter().position(|(p, _)| p == name);
        let (Some(ix), Some(iy), Some(iz)) = (index("x"), index("y"), index("z")) else {
            return Err(header_error(path)("vertex lacks one of the properties x, y, z".into()));
        };
        let color = match (index("red").or(index("r")), index("green").or(index("g")), index("blue").or(index("b"))) {
            (Some(r), Some(g), Some(b)) => Some([r, g, b]),
            _ => None,
        };
        let normal = match (index("nx"), index("ny"), index("nz")) {
            (Some(x), Some(y), Some(z)) => Some([x, y, z]),
            _ => None,
        };
        Ok(Self { xyz: [ix, iy, iz], color, normal })
    }

    /// Appends one vertex, its property values in file order, to `cloud`.
    fn push(&self, values: &[f64], cloud: &mut PointCloud) {
        cloud.points.push(self.xyz.map(|i| values[i] as f32));
        if let (Some(c), Some(colors)) = (self.color, cloud.colors.as_mut()) {
            colors.push(c.map(|i| values[i].clamp(0.0, 255.0) as u8));
        }
        if let (Some(nrm), Some(normals)) = (self.normal, cloud.normals.as_mut()) {
            normals.push(nrm.map(|i| values[i] as f32));
        }
    }
}

/// The vertices of an ASCII body, one line each.
fn read_ascii(
    body: &[u8],
    header: &VertexHeader,
    layout: &VertexLayout,
    cloud: &mut PointCloud,
    path: &Path,
) -> Result<(), EvalError> {
    let data_err = data_error(path);
    let n = header.count;
    let text = std::str::from_utf8(body).map_err(|_| data_err("body is not text".into()))?;
    // Only element lines after a fixed-size preceding element are unsupported in ASCII.
    if header.bytes_before > 0 {
        return Err(header_error(path)("ASCII files with elements before `vertex` are not supported".into()));
    }
    let mut values = vec![0f64; header.props.len()];
    let mut rows = text.lines().filter(|l| !l.trim().is_empty());
    for i in 0..n {
        let row = rows.next().ok_or_else(|| data_err(format!("{n} vertices declared, {i} found")))?;
        let mut it = row.split_whitespace();
        for (k, v) in values.iter_mut().enumerate() {
            let word = it.next().ok_or_else(|| data_err(format!("vertex {i} has fewer than {} values", k + 1)))?;
            *v = word.parse().map_err(|_| data_err(format!("vertex {i}: `{word}` is not a number")))?;
        }
        layout.push(&values, cloud);
    }
    Ok(())
}

/// The vertices of a binary body (either byte order), after the fixed-size elements before them.
fn read_binary(
    bytes: &[u8],
    body_start: usize,
    header: &VertexHeader,
    layout: &VertexLayout,
    cloud: &mut PointCloud,
    path: &Path,
) -> Result<(), EvalError> {
    let (n, props) = (header.count, &header.props);
    let little = header.format == Format::BinaryLe;
    let stride: usize = props.iter().map(|(_, s)| s.size()).sum();
    let start = body_start + header.bytes_before;
    let need = n.checked_mul(stride).and_then(|b| b.checked_add(start));
    if need.is_none_or(|need| need > bytes.len()) {
        return Err(data_error(path)(format!(
            "{n} vertices of {stride} bytes declared, {} bytes present",
            bytes.len().saturating_sub(start)
        )));
    }
    let mut values = vec![0f64; props.len()];
    for rec in bytes[start..start + n * stride].chunks_exact(stride) {
        let mut off = 0;
        for (v, (_, s)) in values.iter_mut().zip(props) {
            *v = s.read(&rec[off..], little);
            off += s.size();
        }
        layout.push(&values, cloud);
    }
    Ok(())
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("m2depth-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn binary_round_trip_with_colours_and_normals() {
        let cloud = PointCloud {
            points: vec![[1.0, -2.5, 3.25], [0.0, 1e-3, -7.0]],
            colors: Some(vec![[255, 0, 10], [1, 2, 3]]),
            normals: Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),
        };
        let path = tmp("rt.ply");
        write_ply(&path, &cloud).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let header_len = find(&bytes, b"end_header\n").unwrap() + 11;
        // 3 + 3 floats and 3 bytes per vertex, nothing else.
        assert_eq!(bytes.len() - header_len, 2 * 27);
        assert!(std::str::from_utf8(&bytes[..header_len]).unwrap().contains("property uchar red\n"));
        assert_eq!(read_ply(&path).unwrap(), cloud);
    }

    #[test]
    fn reads_ascii_and_big_endian_double_files_and_skips_faces() {
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n\
property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\n\
property list uchar int vertex_indices\nend_header\n1 2 3 10 20 30\n-1 0.5 4 0 0 255\n3 0 1 1\n";
        let c = parse_ply(ascii, Path::new("a.ply")).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [-1.0, 0.5, 4.0]]);
        assert_eq!(c.colors, Some(vec![[10, 20, 30], [0, 0, 255]]));
        assert_eq!(c.normals, None);

        let mut be = b"ply\r\nformat binary_big_endian 1.0\r\nelement vertex 1\r\nproperty double x\r\n\
property double y\r\nproperty double z\r\nproperty float confidence\r\nend_header\r\n"
            .to_vec();
        for v in [0.5f64, -1.0, 2.0] {
            be.extend_from_slice(&v.to_be_bytes());
        }
        be.extend_from_slice(&9f32.to_be_bytes());
        let c = parse_ply(&be, Path::new("b.ply")).unwrap();
        assert_eq!(c.points, vec![[0.5, -1.0, 2.0]]);
        assert!(c.colors.is_none());
    }

    #[test]
    fn truncated_and_malformed_files_name_the_problem() {
        let cloud = PointCloud { points: vec![[1.0, 2.0, 3.0]; 4], colors: None, normals: None };
        let path = tmp("cut.ply");
        write_ply(&path, &cloud).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        bytes.truncate(bytes.len() - 5);
        let msg = parse_ply(&bytes, &path).unwrap_err().to_string();
        assert!(msg.contains("cut.ply") && msg.contains("4 vertices"), "{msg}");
        let no_xyz = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n";
        assert!(parse_ply(no_xyz, Path::new("x.ply")).unwrap_err().to_string().contains("x, y, z"));
        assert!(parse_ply(b"PLY\nend_header\n", Path::new("y.ply")).is_err());
        let bad_colors = PointCloud { points: vec![[0.0; 3]], colors: Some(vec![]), normals: None };
        assert!(write_ply(&tmp("bad.ply"), &bad_colors).is_err());
    }
}
