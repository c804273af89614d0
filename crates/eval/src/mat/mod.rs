//! MATLAB level-5 MAT-file reader (and a small writer), enough for the DTU evaluation files:
//! `ObsMask{N}_10.mat` (a 3-D `logical` `ObsMask`, a 2×3 double `BB`, a scalar `Res`) and `Plane{N}.mat` (a 4×1
//! double `P`). Real numeric and logical arrays of any dimension, stored in any element type, plain or
//! zlib-compressed (`miCOMPRESSED`), either byte order. Cell, struct, char, sparse and complex variables are listed
//! with their class but carry no values. MAT v7.3 files are HDF5 and are refused.
//!
//! Layout (MathWorks, "MAT-File Format", level 5): a 128-byte header (116 bytes of text, 8 bytes subsystem
//! offset, version 0x0100, endian indicator `IM`/`MI`), then data elements, each an 8-byte tag (type, byte count)
//! or a 4-byte "small element" tag with up to 4 bytes of data, padded to 8 bytes.

use std::io::Read;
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
    /// `mxCELL_CLASS` (1).
    Cell,
    /// `mxSTRUCT_CLASS` (2).
    Struct,
    /// `mxOBJECT_CLASS` (3).
    Object,
    /// `mxCHAR_CLASS` (4).
    Char,
    /// `mxSPARSE_CLASS` (5).
    Sparse,
    /// `mxDOUBLE_CLASS` (6): f64.
    Double,
    /// `mxSINGLE_CLASS` (7): f32.
    Single,
    /// `mxINT8_CLASS` (8).
    Int8,
    /// `mxUINT8_CLASS` (9); also MATLAB's `logical` arrays, with the logical flag.
    UInt8,
    /// `mxINT16_CLASS` (10).
    Int16,
    /// `mxUINT16_CLASS` (11).
    UInt16,
    /// `mxINT32_CLASS` (12).
    Int32,
    /// `mxUINT32_CLASS` (13).
    UInt32,
    /// `mxINT64_CLASS` (14).
    Int64,
    /// `mxUINT64_CLASS` (15).
    UInt64,
    /// Any other class id, as found.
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
    /// The variable's name.
    pub name: String,
    /// Dimensions as MATLAB reports them (`size(x)`), at least two.
    pub dims: Vec<usize>,
    /// Its class as stored.
    pub class: MatClass,
    /// Its values.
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

    /// Whether some dimension is 0.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The variables of a MAT file, in file order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MatFile {
    /// The variables, in file order.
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
        return Ok(MatArray {
            name: String::new(),
            dims: vec![0, 0],
            class: MatClass::Double,
            data: MatData::Unsupported,
        });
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

mod write;

#[cfg(test)]
mod tests;
