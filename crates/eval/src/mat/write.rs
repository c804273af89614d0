//! The writer: numeric (as double) and logical variables in a little-endian level-5 file, each element plain or
//! zlib-compressed. Tests write the DTU evaluation files with it; users can write masks for their own scenes.

use std::io::Write;
use std::path::Path;

use super::{
    FLAG_LOGICAL, MI_COMPRESSED, MI_DOUBLE, MI_INT8, MI_INT32, MI_MATRIX, MI_UINT8, MI_UINT32, MatArray, MatData,
    MatFile,
};
use crate::error::EvalError;

impl MatFile {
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
                reason: reason.to_string(),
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

/// Why a variable cannot be written.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
enum EncodeError {
    #[error("needs at least two dimensions, has {0:?}")]
    TooFewDims(Vec<usize>),
    #[error("only numeric and logical variables can be written")]
    Unsupported,
    #[error("value count does not match the dimensions {0:?}")]
    Count(Vec<usize>),
}

/// The `miMATRIX` element of one numeric or logical variable.
fn encode_matrix(a: &MatArray) -> Result<Vec<u8>, EncodeError> {
    if a.dims.len() < 2 {
        return Err(EncodeError::TooFewDims(a.dims.clone()));
    }
    let (class_id, flags, values): (u32, u32, Vec<u8>) = match &a.data {
        MatData::Numeric(v) if v.len() == a.len() => (6, 0, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        MatData::Logical(v) if v.len() == a.len() => (9, FLAG_LOGICAL, v.iter().map(|&x| x as u8).collect()),
        MatData::Unsupported => return Err(EncodeError::Unsupported),
        _ => return Err(EncodeError::Count(a.dims.clone())),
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
