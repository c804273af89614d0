//! MATLAB level-5 MAT-file reader (and a small writer), enough for the DTU evaluation files:
//! `ObsMask{N}_10.mat` (a 3-D `logical` `ObsMask`, a 2×3 double `BB`, a scalar `Res`) and `Plane{N}.mat` (a 4×1
//! double `P`). Real numeric and logical arrays of any dimension, stored in any element type, plain or
//! zlib-compressed (`miCOMPRESSED`), either byte order. Cell, struct, char, sparse and complex variables are listed
//! with their class but carry no values. MAT v7.3 files are HDF5 and are refused.
//!
//! Layout (MathWorks, "MAT-File Format", level 5): a 128-byte header (116 bytes of text, 8 bytes subsystem
//! offset, version 0x0100, endian indicator `IM`/`MI`), then data elements, each an 8-byte tag (type, byte count)
//! or a 4-byte "small element" tag with up to 4 bytes of data, padded to 8 bytes.

use std::io::{Read, Write};
use std::path::Path;

use crate::error::EvalError;

// Data types of data elements (MAT-file format, table 1-1).
const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;

// Array-flag bits (in the first u32 of the array-flags subelement).
const FLAG_COMPLEX: u32 = 0x0800;
const FLAG_LOGICAL: u32 = 0x0200;

/// MATLAB array classes (mxCLASS ids).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatClass {
    Cell,
    Struct,
    Object,
    Char,
    Sparse,
    Double,
    Single,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    Other(u8),
}

impl MatClass {
    fn from_id(id: u8) -> Self {
        use MatClass::*;
        match id {
            1 => Cell,
            2 => Struct,
            3 => Object,
            4 => Char,
            5 => Sparse,
            6 => Double,
            7 => Single,
            8 => Int8,
            9 => UInt8,
            10 => Int16,
            11 => UInt16,
            12 => Int32,
            13 => UInt32,
            14 => Int64,
            15 => UInt64,
            other => Other(other),
        }
    }

    fn is_numeric(self) -> bool {
        use MatClass::*;
        matches!(self, Double | Single | Int8 | UInt8 | Int16 | UInt16 | Int32 | UInt32 | Int64 | UInt64)
    }
}

/// The values of one variable, column-major (MATLAB order: the first index runs fastest).
#[derive(Clone, Debug, PartialEq)]
pub enum MatData {
    /// A real numeric array of any class, converted to f64.
    Numeric(Vec<f64>),
    /// A `logical` array.
    Logical(Vec<bool>),
    /// A variable of a class this reader does not decode (cell, struct, char, sparse, complex).
    Unsupported,
}

/// One named variable.
#[derive(Clone, Debug, PartialEq)]
pub struct MatArray {
    pub name: String,
    /// Dimensions as MATLAB reports them (`size(x)`), at least two.
    pub dims: Vec<usize>,
    pub class: MatClass,
    pub data: MatData,
}

impl MatArray {
    /// A real double array (for writing test files).
    pub fn numeric(name: &str, dims: Vec<usize>, values: Vec<f64>) -> Self {
        Self { name: name.into(), dims, class: MatClass::Double, data: MatData::Numeric(values) }
    }

    /// A logical array (for writing test files).
    pub fn logical(name: &str, dims: Vec<usize>, values: Vec<bool>) -> Self {
        Self { name: name.into(), dims, class: MatClass::UInt8, data: MatData::Logical(values) }
    }

    /// Number of elements, the product of the dimensions.
    pub fn len(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The variables of a MAT file, in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MatFile {
    pub arrays: Vec<MatArray>,
}

impl MatFile {
    /// Reads and parses a level-5 MAT file.
    pub fn read(path: &Path) -> Result<Self, EvalError> {
        let bytes = std::fs::read(path).map_err(|e| EvalError::io(path, e))?;
        Self::parse(&bytes, path)
    }

    /// Parses the bytes of a level-5 MAT file; `path` names it in errors.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<Self, EvalError> {
        let header_err = |reason: &str| EvalError::MatHeader { path: path.into(), reason: reason.into() };
        if bytes.len() < 128 {
            return Err(header_err("shorter than the 128-byte header"));
        }
        if bytes.starts_with(b"MATLAB 7.3") || bytes[..116].windows(4).any(|w| w == b"HDF5") {
            return Err(header_err("MAT v7.3 (HDF5) files are not supported; re-save with `save -v7`"));
        }
        let little = match &bytes[126..128] {
            b"IM" => true,
            b"MI" => false,
            _ => return Err(header_err("no endian indicator `IM`/`MI` at bytes 126..128")),
        };
        let version = if little {
            u16::from_le_bytes([bytes[124], bytes[125]])
        } else {
            u16::from_be_bytes([bytes[124], bytes[125]])
        };
        if version != 0x0100 {
            return Err(header_err(&format!("version 0x{version:04x}, expected 0x0100 (level 5)")));
        }
        let mut arrays = Vec::new();
        let mut cur = Cursor { bytes, pos: 128, little, path };
        while cur.remaining() >= 8 {
            let (ty, body) = cur.element()?;
            match ty {
                MI_MATRIX => arrays.push(parse_matrix(body, little, path)?),
                MI_COMPRESSED => {
                    let mut inflated = Vec::new();
                    flate2::read::ZlibDecoder::new(body)
                        .read_to_end(&mut inflated)
                        .map_err(|e| header_err(&format!("corrupt compressed element: {e}")))?;
                    let mut inner = Cursor { bytes: &inflated, pos: 0, little, path };
                    while inner.remaining() >= 8 {
                        let (ty, body) = inner.element()?;
                        if ty == MI_MATRIX {
                            arrays.push(parse_matrix(body, little, path)?);
                        }
                    }
                }
                // Other top-level elements (e.g. a subsystem blob) hold no variables we read.
                _ => {}
            }
        }
        Ok(Self { arrays })
    }

    /// The variable called `name`.
    pub fn get(&self, name: &str) -> Option<&MatArray> {
        self.arrays.iter().find(|a| a.name == name)
    }

    /// Writes a little-endian level-5 MAT file, each variable zlib-compressed when `compress` is set
    /// (as MATLAB's default `save -v7` does). Only numeric (as double) and logical variables are written.
    pub fn write(&self, path: &Path, compress: bool) -> Result<(), EvalError> {
        let mut out = Vec::new();
        let mut text = b"MATLAB 5.0 MAT-file, written by m2depth".to_vec();
        text.resize(116, b' ');
        out.extend_from_slice(&text);
        out.extend_from_slice(&[0u8; 8]);
        out.extend_from_slice(&0x0100u16.to_le_bytes());
        out.extend_from_slice(b"IM");
        for array in &self.arrays {
            let matrix = encode_matrix(array).map_err(|reason| EvalError::MatVariable {
                path: path.into(),
                name: array.name.clone(),
                reason,
            })?;
            if compress {
                let mut enc = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
                enc.write_all(&matrix).and_then(|_| enc.flush()).map_err(|e| EvalError::io(path, e))?;
                let z = enc.finish().map_err(|e| EvalError::io(path, e))?;
                push_tag(&mut out, MI_COMPRESSED, z.len());
                out.extend_from_slice(&z);
            } else {
                out.extend_from_slice(&matrix);
            }
        }
        std::fs::write(path, out).map_err(|e| EvalError::io(path, e))
    }
}

/// A read position in a byte buffer of known byte order.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    little: bool,
    path: &'a Path,
}

impl<'a> Cursor<'a> {
    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    fn u32_at(&self, at: usize) -> u32 {
        let b = [self.bytes[at], self.bytes[at + 1], self.bytes[at + 2], self.bytes[at + 3]];
        if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) }
    }

    /// The next data element: its type and its data bytes; the cursor moves past the 8-byte padding.
    fn element(&mut self) -> Result<(u32, &'a [u8]), EvalError> {
        if self.remaining() < 8 {
            return Err(self.err("data element tag cut short"));
        }
        let word = self.u32_at(self.pos);
        if word >> 16 != 0 {
            // Small data element: byte count in the upper half, type in the lower, data in the next 4 bytes.
            let (ty, n) = (word & 0xffff, (word >> 16) as usize);
            if n > 4 {
                return Err(self.err("small data element longer than 4 bytes"));
            }
            let data = &self.bytes[self.pos + 4..self.pos + 4 + n];
            self.pos += 8;
            return Ok((ty, data));
        }
        let n = self.u32_at(self.pos + 4) as usize;
        let start = self.pos + 8;
        if n > self.bytes.len() - start {
            return Err(self.err(&format!("data element of {n} bytes runs past the end")));
        }
        let data = &self.bytes[start..start + n];
        // Compressed elements are not padded; everything else is aligned to 8 bytes.
        let padded = if word == MI_COMPRESSED { n } else { n.div_ceil(8) * 8 };
        self.pos = (start + padded).min(self.bytes.len());
        Ok((word, data))
    }

    fn err(&self, reason: &str) -> EvalError {
        EvalError::MatHeader { path: self.path.into(), reason: format!("at byte {}: {reason}", self.pos) }
    }
}

/// Decodes the subelements of an `miMATRIX` element.
fn parse_matrix(body: &[u8], little: bool, path: &Path) -> Result<MatArray, EvalError> {
    let mut cur = Cursor { bytes: body, pos: 0, little, path };
    if body.is_empty() {
        // An empty matrix element (only inside cells); nothing to name it by.
        return Ok(MatArray { name: String::new(), dims: vec![0, 0], class: MatClass::Double, data: MatData::Unsupported });
    }
    let (_, flags) = cur.element()?;
    if flags.len() < 8 {
        return Err(cur.err("array flags shorter than 8 bytes"));
    }
    let flag_word = Cursor { bytes: flags, pos: 0, little, path }.u32_at(0);
    let class = MatClass::from_id((flag_word & 0xff) as u8);
    let (dims_ty, dims_bytes) = cur.element()?;
    let dims: Vec<usize> = decode_values(dims_ty, dims_bytes, little)
        .ok_or_else(|| cur.err("dimensions are not an integer array"))?
        .into_iter()
        .map(|d| d.max(0.0) as usize)
        .collect();
    let (_, name_bytes) = cur.element()?;
    let name = String::from_utf8_lossy(name_bytes).trim_end_matches('\0').to_string();
    let var_err = |reason: String| EvalError::MatVariable { path: path.into(), name: name.clone(), reason };
    if !class.is_numeric() || flag_word & FLAG_COMPLEX != 0 {
        return Ok(MatArray { name, dims, class, data: MatData::Unsupported });
    }
    let (ty, real) = cur.element()?;
    let values = decode_values(ty, real, little).ok_or_else(|| var_err(format!("unknown element type {ty}")))?;
    let expected: usize = dims.iter().product();
    if values.len() != expected {
        return Err(var_err(format!("holds {} values, its dimensions {dims:?} need {expected}", values.len())));
    }
    let data = if flag_word & FLAG_LOGICAL != 0 {
        MatData::Logical(values.iter().map(|&v| v != 0.0).collect())
    } else {
        MatData::Numeric(values)
    };
    Ok(MatArray { name, dims, class, data })
}

/// Element values of a numeric data type as f64 (MATLAB stores doubles in the smallest type that holds them).
fn decode_values(ty: u32, b: &[u8], little: bool) -> Option<Vec<f64>> {
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            b.chunks_exact($n)
                .map(|c| {
                    let a: [u8; $n] = c.try_into().unwrap();
                    (if little { <$t>::from_le_bytes(a) } else { <$t>::from_be_bytes(a) }) as f64
                })
                .collect()
        };
    }
    Some(match ty {
        MI_INT8 => b.iter().map(|&v| v as i8 as f64).collect(),
        MI_UINT8 => b.iter().map(|&v| v as f64).collect(),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        MI_UINT64 => conv!(u64, 8),
        _ => return None,
    })
}

fn push_tag(out: &mut Vec<u8>, ty: u32, n: usize) {
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(n as u32).to_le_bytes());
}

/// A full-format subelement, padded to 8 bytes.
fn push_element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    push_tag(out, ty, data.len());
    out.extend_from_slice(data);
    out.resize(out.len().div_ceil(8) * 8, 0);
}

/// The `miMATRIX` element of one numeric or logical variable.
fn encode_matrix(a: &MatArray) -> Result<Vec<u8>, String> {
    if a.dims.len() < 2 {
        return Err(format!("needs at least two dimensions, has {:?}", a.dims));
    }
    let (class_id, flags, values): (u32, u32, Vec<u8>) = match &a.data {
        MatData::Numeric(v) if v.len() == a.len() => (6, 0, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        MatData::Logical(v) if v.len() == a.len() => (9, FLAG_LOGICAL, v.iter().map(|&x| x as u8).collect()),
        MatData::Unsupported => return Err("only numeric and logical variables can be written".into()),
        _ => return Err(format!("value count does not match the dimensions {:?}", a.dims)),
    };
    let mut body = Vec::new();
    let flag_bytes: Vec<u8> = [class_id | flags, 0].iter().flat_map(|w: &u32| w.to_le_bytes()).collect();
    push_element(&mut body, MI_UINT32, &flag_bytes);
    let dims: Vec<u8> = a.dims.iter().flat_map(|&d| (d as i32).to_le_bytes()).collect();
    push_element(&mut body, MI_INT32, &dims);
    push_element(&mut body, MI_INT8, a.name.as_bytes());
    push_element(&mut body, if flags & FLAG_LOGICAL != 0 { MI_UINT8 } else { MI_DOUBLE }, &values);
    let mut out = Vec::with_capacity(body.len() + 8);
    push_tag(&mut out, MI_MATRIX, body.len());
    out.extend_from_slice(&body);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand-assembled little-endian file as MATLAB writes it without compression: the scalar `Res = 0.5` whose
    /// name uses the small-element format, and a 1×3 double `P = [1 2 3]` stored compactly as miUINT8.
    fn hand_written_file() -> Vec<u8> {
        let mut f = vec![b' '; 116];
        f.extend_from_slice(&[0; 8]);
        f.extend_from_slice(&[0x00, 0x01, b'I', b'M']);
        // Res: flags, dims [1 1], small-element name "Res", one double.
        let mut m = Vec::new();
        m.extend_from_slice(&[6, 0, 0, 0, 8, 0, 0, 0, 6, 0, 0, 0, 0, 0, 0, 0]);
        m.extend_from_slice(&[5, 0, 0, 0, 8, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]);
        m.extend_from_slice(&[1, 0, 3, 0, b'R', b'e', b's', 0]);
        m.extend_from_slice(&[9, 0, 0, 0, 8, 0, 0, 0]);
        m.extend_from_slice(&0.5f64.to_le_bytes());
        f.extend_from_slice(&[14, 0, 0, 0, m.len() as u8, 0, 0, 0]);
        f.extend_from_slice(&m);
        // P: flags, dims [1 3], name "P", values as miUINT8 in the small-element format.
        let mut m = Vec::new();
        m.extend_from_slice(&[6, 0, 0, 0, 8, 0, 0, 0, 6, 0, 0, 0, 0, 0, 0, 0]);
        m.extend_from_slice(&[5, 0, 0, 0, 8, 0, 0, 0, 1, 0, 0, 0, 3, 0, 0, 0]);
        m.extend_from_slice(&[1, 0, 1, 0, b'P', 0, 0, 0]);
        m.extend_from_slice(&[2, 0, 3, 0, 1, 2, 3, 0]);
        f.extend_from_slice(&[14, 0, 0, 0, m.len() as u8, 0, 0, 0]);
        f.extend_from_slice(&m);
        f
    }

    #[test]
    fn reads_a_hand_assembled_file() {
        let mat = MatFile::parse(&hand_written_file(), Path::new("hand.mat")).unwrap();
        let res = mat.get("Res").unwrap();
        assert_eq!(res.dims, vec![1, 1]);
        assert_eq!(res.data, MatData::Numeric(vec![0.5]));
        let p = mat.get("P").unwrap();
        assert_eq!(p.dims, vec![1, 3]);
        assert_eq!(p.class, MatClass::Double);
        assert_eq!(p.data, MatData::Numeric(vec![1.0, 2.0, 3.0]));
    }

    #[test]
    fn big_endian_files_read_the_same() {
        // The first variable (bytes 128..192) in big-endian order: every tag word and i32 swapped, the
        // small-element tag swapped as one u32, the double swapped whole; byte strings stay.
        let mut be = hand_written_file();
        be.truncate(192);
        be[124..128].copy_from_slice(&[0x01, 0x00, b'M', b'I']);
        for at in [128, 132, 136, 140, 144, 148, 152, 156, 160, 164, 168, 176, 180] {
            be[at..at + 4].reverse();
        }
        be[184..192].reverse();
        let mat = MatFile::parse(&be, Path::new("be.mat")).unwrap();
        assert_eq!(mat.arrays.len(), 1);
        assert_eq!(mat.get("Res").unwrap().data, MatData::Numeric(vec![0.5]));
    }

    #[test]
    fn compressed_and_plain_round_trip_with_column_major_3d_logicals() {
        let dir = std::env::temp_dir().join(format!("m2depth-mat-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mask: Vec<bool> = (0..2 * 3 * 4).map(|i| i % 3 == 0 || i == 7).collect();
        let file = MatFile {
            arrays: vec![
                MatArray::logical("ObsMask", vec![2, 3, 4], mask.clone()),
                MatArray::numeric("BB", vec![2, 3], vec![-10.0, 5.0, 0.25, 7.0, 100.0, 300.5]),
                MatArray::numeric("Res", vec![1, 1], vec![0.2]),
            ],
        };
        for compress in [false, true] {
            let path = dir.join(format!("obs-{compress}.mat"));
            file.write(&path, compress).unwrap();
            let back = MatFile::read(&path).unwrap();
            assert_eq!(back.get("ObsMask").unwrap().dims, vec![2, 3, 4]);
            assert_eq!(back.get("ObsMask").unwrap().data, MatData::Logical(mask.clone()));
            assert_eq!(back.get("BB").unwrap().data, file.arrays[1].data);
            assert_eq!(back.get("Res").unwrap().data, MatData::Numeric(vec![0.2]));
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn fixture(name: &str) -> MatFile {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/mat").join(name);
        MatFile::read(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    fn numeric<'a>(file: &'a MatFile, name: &str) -> (&'a [usize], &'a [f64]) {
        let a = file.get(name).unwrap_or_else(|| panic!("no `{name}` in {:?}", file.arrays));
        match &a.data {
            MatData::Numeric(v) => (&a.dims, v),
            other => panic!("`{name}` is {other:?}"),
        }
    }

    #[test]
    fn reads_files_written_by_matlab() {
        // MATLAB's reshape(1:24, [2 3 4]), big-endian plain (6.1, Solaris) and compressed (7.4, Linux).
        for name in ["test3dmatrix_6.1_SOL2.mat", "test3dmatrix_7.4_GLNX86.mat"] {
            let file = fixture(name);
            let (dims, values) = numeric(&file, "test3dmatrix");
            assert_eq!(dims, [2, 3, 4], "{name}");
            assert_eq!(values, (1..=24).map(f64::from).collect::<Vec<_>>(), "{name}");
        }
        let bools = fixture("testbool_8_WIN64.mat");
        let b = bools.get("testbools").unwrap();
        assert_eq!((b.dims.as_slice(), &b.data), ([2usize, 1].as_slice(), &MatData::Logical(vec![true, false])));
        let theta: Vec<f64> = (0..9).map(|k| std::f64::consts::FRAC_PI_4 * k as f64).collect();
        let doubles = fixture("testdouble_7.4_GLNX86.mat");
        assert_eq!(numeric(&doubles, "testdouble"), ([1usize, 9].as_slice(), theta.as_slice()));
        // 3×5, first row 1:5 and first column 1:3, column-major.
        let a = [1.0, 2.0, 3.0, 2.0, 0.0, 0.0, 3.0, 0.0, 0.0, 4.0, 0.0, 0.0, 5.0, 0.0, 0.0];
        let matrix = fixture("testmatrix_6.1_SOL2.mat");
        assert_eq!(numeric(&matrix, "testmatrix"), ([3usize, 5].as_slice(), a.as_slice()));
        let multi = fixture("testmulti_7.4_GLNX86.mat");
        assert_eq!(numeric(&multi, "a").1, a.as_slice());
        assert_eq!(numeric(&multi, "theta").1, theta.as_slice());
        for name in ["big_endian.mat", "little_endian.mat"] {
            let file = fixture(name);
            assert_eq!(numeric(&file, "floats"), ([2usize, 2].as_slice(), [2.0, 3.0, 3.0, 4.0].as_slice()), "{name}");
            let strings = file.get("strings").unwrap();
            assert_eq!((strings.class, &strings.data), (MatClass::Cell, &MatData::Unsupported), "{name}");
        }
        // A cell array is listed without values; a v7.3 (HDF5) file is refused by name.
        let cell = fixture("testcell_7.4_GLNX86.mat");
        assert!(cell.arrays.iter().any(|a| a.class == MatClass::Cell && a.data == MatData::Unsupported));
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/mat/testhdf5_7.4_GLNX86.mat");
        assert!(MatFile::read(&path).unwrap_err().to_string().contains("HDF5"));
    }

    #[test]
    fn refuses_truncated_and_foreign_files() {
        let mut f = hand_written_file();
        f.truncate(180);
        assert!(MatFile::parse(&f, Path::new("cut.mat")).is_err());
        let mut g = hand_written_file();
        g[126..128].copy_from_slice(b"XX");
        let msg = MatFile::parse(&g, Path::new("odd.mat")).unwrap_err().to_string();
        assert!(msg.contains("odd.mat") && msg.contains("endian"), "{msg}");
        assert!(MatFile::parse(b"short", Path::new("s.mat")).is_err());
    }
}
