//! Portable Float Map: `PF` (3 channels) or `Pf` (1 channel), then `width height`, then a scale whose sign gives
//! the byte order (negative = little-endian), then one whitespace byte and `width·height·channels` f32 values with
//! rows stored **bottom to top**. [`Pfm::data`] holds rows top to bottom.

use std::path::Path;

use crate::error::{DataError, Result, read_bytes, write_bytes};
use crate::raster::DepthMap;

/// Byte order of a PFM's values (the sign of its scale line).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Endian {
    /// Negative scale: little-endian (what this project writes).
    Little,
    /// Positive scale: big-endian.
    Big,
}

/// A decoded PFM file.
#[derive(Clone, Debug, PartialEq)]
pub struct Pfm {
    /// Width, in pixels.
    pub width: usize,
    /// Height, in pixels.
    pub height: usize,
    /// 1 (`Pf`) or 3 (`PF`).
    pub channels: usize,
    /// `height · width · channels` values, rows top to bottom, channels interleaved.
    pub data: Vec<f32>,
}

/// What the header says, and where the pixel data starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PfmHeader {
    /// Width, in pixels.
    pub width: usize,
    /// Height, in pixels.
    pub height: usize,
    /// 1 (`Pf`) or 3 (`PF`).
    pub channels: usize,
    /// The values' byte order.
    pub endian: Endian,
    /// Byte offset of the first value.
    pub data_offset: usize,
}

impl PfmHeader {
    /// Bytes the pixel data must occupy.
    pub fn data_len(&self) -> Option<usize> {
        self.width.checked_mul(self.height)?.checked_mul(self.channels)?.checked_mul(4)
    }
}

/// Whitespace-separated header tokens.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn token(&mut self, path: &Path, what: &str) -> Result<&'a [u8]> {
        let b = self.bytes;
        while self.pos < b.len() && b[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let start = self.pos;
        while self.pos < b.len() && !b[self.pos].is_ascii_whitespace() && self.pos - start < 64 {
            self.pos += 1;
        }
        if start == self.pos {
            return Err(DataError::malformed(path, format!("PFM header ends before the {what}")));
        }
        Ok(&b[start..self.pos])
    }

    fn dimension(&mut self, path: &Path, what: &str) -> Result<usize> {
        let t = self.token(path, what)?;
        std::str::from_utf8(t).ok().and_then(|s| s.parse::<usize>().ok()).filter(|&v| v > 0).ok_or_else(|| {
            DataError::malformed(path, format!("PFM {what} {:?} is not a positive integer", String::from_utf8_lossy(t)))
        })
    }
}

/// Parses the header from the first bytes of a file.
pub fn decode_header(bytes: &[u8], path: &Path) -> Result<PfmHeader> {
    let mut cur = Cursor { bytes, pos: 0 };
    let channels = match cur.token(path, "magic")? {
        b"PF" => 3,
        b"Pf" => 1,
        other => {
            return Err(DataError::malformed(
                path,
                format!("not a PFM file: magic is {:?}, expected \"PF\" or \"Pf\"", String::from_utf8_lossy(other)),
            ));
        }
    };
    let width = cur.dimension(path, "width")?;
    let height = cur.dimension(path, "height")?;
    let t = cur.token(path, "scale")?;
    let scale = std::str::from_utf8(t).ok().and_then(|s| s.parse::<f64>().ok()).filter(|v| v.is_finite() && *v != 0.0);
    let scale = scale.ok_or_else(|| {
        DataError::malformed(path, format!("PFM scale {:?} is not a non-zero number", String::from_utf8_lossy(t)))
    })?;
    // Exactly one whitespace byte separates the header from the data.
    let pos = cur.pos;
    if pos >= bytes.len() || !bytes[pos].is_ascii_whitespace() {
        return Err(DataError::malformed(path, "PFM header is not followed by a whitespace byte"));
    }
    let header = PfmHeader {
        width,
        height,
        channels,
        endian: if scale < 0.0 { Endian::Little } else { Endian::Big },
        data_offset: pos + 1,
    };
    if header.data_len().is_none() {
        return Err(DataError::malformed(path, format!("PFM size {width}×{height} overflows")));
    }
    Ok(header)
}

/// Decodes a whole PFM file.
pub fn decode(bytes: &[u8], path: &Path) -> Result<Pfm> {
    let h = decode_header(bytes, path)?;
    let need = h.data_len().unwrap_or(usize::MAX);
    let have = bytes.len() - h.data_offset;
    if have != need {
        return Err(DataError::malformed(
            path,
            format!(
                "PFM {}×{}×{} needs {need} data bytes, the file has {have} ({})",
                h.width,
                h.height,
                h.channels,
                if have < need { "truncated" } else { "trailing bytes" }
            ),
        ));
    }
    let row = h.width * h.channels;
    let mut data = vec![0.0f32; row * h.height];
    for (i, chunk) in bytes[h.data_offset..].chunks_exact(4).enumerate() {
        let b = [chunk[0], chunk[1], chunk[2], chunk[3]];
        let v = match h.endian {
            Endian::Little => f32::from_le_bytes(b),
            Endian::Big => f32::from_be_bytes(b),
        };
        // File row r (bottom-up) is image row height-1-r.
        let (r, c) = (i / row, i % row);
        data[(h.height - 1 - r) * row + c] = v;
    }
    Ok(Pfm { width: h.width, height: h.height, channels: h.channels, data })
}

/// Encodes with the conventional header (`Pf\nW H\n-1.000000\n` for a little-endian depth map).
pub fn encode(pfm: &Pfm, endian: Endian) -> Vec<u8> {
    let magic = if pfm.channels == 3 { "PF" } else { "Pf" };
    let scale = if endian == Endian::Little { "-1.000000" } else { "1.000000" };
    let mut out = format!("{magic}\n{} {}\n{scale}\n", pfm.width, pfm.height).into_bytes();
    out.reserve(pfm.data.len() * 4);
    let row = pfm.width * pfm.channels;
    for r in (0..pfm.height).rev() {
        for &v in &pfm.data[r * row..(r + 1) * row] {
            out.extend_from_slice(&match endian {
                Endian::Little => v.to_le_bytes(),
                Endian::Big => v.to_be_bytes(),
            });
        }
    }
    out
}

/// Reads and decodes the PFM file at `path`.
pub fn read(path: &Path) -> Result<Pfm> {
    decode(&read_bytes(path)?, path)
}

/// Writes `pfm` to `path` with byte order `endian`, creating the parent folders.
pub fn write(path: &Path, pfm: &Pfm, endian: Endian) -> Result<()> {
    write_bytes(path, &encode(pfm, endian))
}

/// Reads and checks the header and the file length without reading the pixels.
pub fn read_header(path: &Path) -> Result<PfmHeader> {
    use std::io::Read;
    let mut head = Vec::with_capacity(256);
    let file = std::fs::File::open(path).map_err(|e| DataError::io(path, e))?;
    let len = file.metadata().map_err(|e| DataError::io(path, e))?.len() as usize;
    file.take(256).read_to_end(&mut head).map_err(|e| DataError::io(path, e))?;
    let h = decode_header(&head, path)?;
    let need = h.data_len().unwrap_or(usize::MAX);
    if len.saturating_sub(h.data_offset) != need {
        return Err(DataError::malformed(
            path,
            format!(
                "PFM {}×{}×{} needs {need} data bytes, the file has {}",
                h.width,
                h.height,
                h.channels,
                len - h.data_offset
            ),
        ));
    }
    Ok(h)
}

/// Reads a one-channel PFM as a depth map.
pub fn read_depth(path: &Path) -> Result<DepthMap> {
    let p = read(path)?;
    if p.channels != 1 {
        return Err(DataError::malformed(path, "expected a one-channel (Pf) depth map, found three channels (PF)"));
    }
    Ok(DepthMap { width: p.width, height: p.height, data: p.data })
}

/// Writes a depth map as a little-endian one-channel PFM (the MVSNet writers' choice).
pub fn write_depth(path: &Path, depth: &DepthMap) -> Result<()> {
    let pfm = Pfm { width: depth.width, height: depth.height, channels: 1, data: depth.data.clone() };
    write(path, &pfm, Endian::Little)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::fixture;
    use proptest::prelude::*;

    const P: &str = "test.pfm";

    #[test]
    fn dtu_fixture_facts() {
        let path = fixture("dtu/depth/depth_map_0000.pfm");
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(b"Pf\n160 128\n-1.000000\n"));
        let h = decode_header(&bytes, &path).unwrap();
        assert_eq!((h.width, h.height, h.channels, h.endian), (160, 128, 1, Endian::Little));
        assert_eq!(read_header(&path).unwrap(), h);
        let d = read_depth(&path).unwrap();
        let pos: Vec<f32> = d.data.iter().copied().filter(|v| *v > 0.0).collect();
        assert_eq!(pos.len(), 13_925);
        let min = pos.iter().copied().fold(f32::INFINITY, f32::min);
        let max = pos.iter().copied().fold(0.0, f32::max);
        let mean = pos.iter().map(|v| *v as f64).sum::<f64>() / pos.len() as f64;
        assert!((min - 508.93243).abs() < 1e-3, "min {min}");
        assert!((max - 760.027_1).abs() < 1e-3, "max {max}");
        assert!((mean - 630.57192).abs() < 1e-3, "mean {mean}");
        // Rows are stored bottom to top: after the flip, row 64, column 80 holds 649.65607.
        assert!((d.at(80, 64) - 649.65607).abs() < 1e-4, "{}", d.at(80, 64));
        // Re-encoding gives the same bytes.
        assert_eq!(encode(&read(&path).unwrap(), Endian::Little), bytes);
    }

    #[test]
    fn rows_are_bottom_to_top_in_the_file() {
        let pfm = Pfm { width: 1, height: 2, channels: 1, data: vec![1.0, 2.0] };
        let bytes = encode(&pfm, Endian::Big);
        assert_eq!(&bytes[bytes.len() - 8..], &[2.0f32.to_be_bytes(), 1.0f32.to_be_bytes()].concat()[..]);
    }

    #[test]
    fn both_endiannesses_and_three_channels_round_trip() {
        let pfm = Pfm { width: 3, height: 2, channels: 3, data: (0..18).map(|v| v as f32 * 0.5 - 2.0).collect() };
        for e in [Endian::Little, Endian::Big] {
            let bytes = encode(&pfm, e);
            assert_eq!(decode(&bytes, Path::new(P)).unwrap(), pfm);
            assert_eq!(decode_header(&bytes, Path::new(P)).unwrap().endian, e);
        }
    }

    #[test]
    fn bad_files_name_the_file_and_the_fault() {
        let good = encode(&Pfm { width: 2, height: 2, channels: 1, data: vec![1.0; 4] }, Endian::Little);
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (good[..good.len() - 3].to_vec(), "truncated"),
            ([good.clone(), vec![0]].concat(), "trailing"),
            (b"P6\n2 2\n255\n".to_vec(), "magic"),
            (b"Pf\n2 x\n-1\n".to_vec(), "height"),
            (b"Pf\n2 2\n0\n".to_vec(), "scale"),
            (b"Pf\n2".to_vec(), "height"),
            (b"".to_vec(), "magic"),
        ];
        for (bytes, want) in cases {
            let msg = decode(&bytes, Path::new("some/dir/depth.pfm")).unwrap_err().to_string();
            assert!(msg.starts_with("some/dir/depth.pfm: ") && msg.contains(want), "{msg}");
        }
        let three = encode(&Pfm { width: 1, height: 1, channels: 3, data: vec![0.0; 3] }, Endian::Little);
        let dir = crate::test_support::TempDir::new("pfm3");
        let path = dir.path().join("rgb.pfm");
        std::fs::write(&path, three).unwrap();
        assert!(read_depth(&path).unwrap_err().to_string().contains("one-channel"));
    }

    proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = decode(&bytes, Path::new(P));
        }

        #[test]
        fn arbitrary_headers_never_panic(w in 0usize..5, h in 0usize..5, tail in proptest::collection::vec(any::<u8>(), 0..80)) {
            let mut bytes = format!("Pf\n{w} {h}\n-1.0\n").into_bytes();
            bytes.extend(tail);
            let _ = decode(&bytes, Path::new(P));
        }

        #[test]
        fn write_then_read_is_identity(
            w in 1usize..6, h in 1usize..6, three in any::<bool>(), big in any::<bool>(),
            seed in proptest::collection::vec(any::<f32>(), 108),
        ) {
            let channels = if three { 3 } else { 1 };
            let data: Vec<f32> = seed[..w * h * channels].iter().map(|v| if v.is_nan() { 0.0 } else { *v }).collect();
            let pfm = Pfm { width: w, height: h, channels, data };
            let e = if big { Endian::Big } else { Endian::Little };
            prop_assert_eq!(decode(&encode(&pfm, e), Path::new(P)).unwrap(), pfm);
        }
    }
}
