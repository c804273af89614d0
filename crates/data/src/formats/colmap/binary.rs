//! COLMAP's binary model files (little-endian; layout in the parent module's documentation). Errors name the byte
//! offset at which the record that failed starts or the file ends.

use std::collections::BTreeMap;
use std::path::Path;

use super::{Camera, CameraModel, Image, Point2D, Point3D};
use crate::error::{DataError, Result, read_bytes};

/// COLMAP's "no 3-D point" id in `images.bin` (`kInvalidPoint3DId`, the largest u64).
const INVALID_POINT3D: u64 = u64::MAX;

/// A cursor over a file's bytes that names the file and the offset in its errors.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8], path: &'a Path) -> Self {
        Self { bytes, pos: 0, path }
    }

    fn error(&self, at: usize, what: impl std::fmt::Display) -> DataError {
        DataError::malformed(self.path, format!("byte {at}: {what}"))
    }

    fn take(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<&'a [u8]> {
        let left = self.bytes.len() - self.pos;
        if n > left {
            return Err(
                self.error(self.pos, format!("the file ends inside {} ({n} bytes needed, {left} left)", what()))
            );
        }
        let out = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }

    fn u8(&mut self, what: &dyn Fn() -> String) -> Result<u8> {
        Ok(self.array::<1>(what)?[0])
    }
    fn u32(&mut self, what: &dyn Fn() -> String) -> Result<u32> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    fn i32(&mut self, what: &dyn Fn() -> String) -> Result<i32> {
        Ok(i32::from_le_bytes(self.array(what)?))
    }
    fn u64(&mut self, what: &dyn Fn() -> String) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }

    /// A finite f64.
    /// `N` finite f64s; `what(i)` names the i-th.
    fn f64s<const N: usize>(&mut self, what: &dyn Fn(usize) -> String) -> Result<[f64; N]> {
        let mut out = [0.0; N];
        for (i, v) in out.iter_mut().enumerate() {
            *v = self.f64(&|| what(i))?;
        }
        Ok(out)
    }

    fn f64(&mut self, what: &dyn Fn() -> String) -> Result<f64> {
        let at = self.pos;
        let v = f64::from_le_bytes(self.array(what)?);
        if !v.is_finite() {
            return Err(self.error(at, format!("{} is {v}, not a finite number", what())));
        }
        Ok(v)
    }

    /// A count of records of at least `min_size` bytes each: refused when the rest of the file cannot hold them
    /// (so a corrupt count never makes us allocate for it).
    fn count(&mut self, min_size: usize, what: &dyn Fn() -> String) -> Result<usize> {
        let at = self.pos;
        let n = self.u64(what)?;
        let left = (self.bytes.len() - self.pos) as u64;
        if n.saturating_mul(min_size as u64) > left {
            return Err(self.error(
                at,
                format!("{} is {n}, but only {left} bytes follow ({min_size} or more needed per entry)", what()),
            ));
        }
        Ok(n as usize)
    }

    /// A NUL-terminated UTF-8 string.
    fn cstring(&mut self, what: &dyn Fn() -> String) -> Result<String> {
        let at = self.pos;
        let rest = &self.bytes[self.pos..];
        let len = rest
            .iter()
            .position(|&b| b == 0)
            .ok_or_else(|| self.error(at, format!("the file ends inside {} (no terminating NUL byte)", what())))?;
        let s = std::str::from_utf8(&rest[..len])
            .map_err(|e| self.error(at, format!("{} is not UTF-8 ({e})", what())))?
            .to_string();
        self.pos += len + 1;
        Ok(s)
    }

    fn finish(&self) -> Result<()> {
        if self.pos != self.bytes.len() {
            return Err(
                self.error(self.pos, format!("{} bytes follow the last declared entry", self.bytes.len() - self.pos))
            );
        }
        Ok(())
    }
}

fn duplicate<K: std::fmt::Display>(r: &Reader<'_>, at: usize, kind: &str, id: K) -> DataError {
    r.error(at, format!("{kind} id {id} appears twice"))
}

pub(super) fn cameras(path: &Path) -> Result<BTreeMap<u32, Camera>> {
    let bytes = read_bytes(path)?;
    parse_cameras(&bytes, path)
}

pub(super) fn parse_cameras(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, Camera>> {
    let mut r = Reader::new(bytes, path);
    // id, model, width, height and at least three parameters.
    let n = r.count(4 + 4 + 8 + 8 + 3 * 8, &|| "the number of cameras".into())?;
    let mut out = BTreeMap::new();
    for k in 0..n {
        let at = r.pos;
        let id = r.u32(&|| format!("camera {k}'s id"))?;
        let model_at = r.pos;
        let model_id = r.i32(&|| format!("camera {id}'s model id"))?;
        let model = CameraModel::from_id(model_id).ok_or_else(|| {
            r.error(model_at, format!("camera {id}: unknown camera model id {model_id} (COLMAP's are 0 … 11)"))
        })?;
        let width = r.u64(&|| format!("camera {id}'s width"))?;
        let height = r.u64(&|| format!("camera {id}'s height"))?;
        let params = (0..model.num_params())
            .map(|p| r.f64(&|| format!("camera {id}'s parameter {p} ({})", model.name())))
            .collect::<Result<Vec<f64>>>()?;
        if out.insert(id, Camera { id, model, width, height, params }).is_some() {
            return Err(duplicate(&r, at, "camera", id));
        }
    }
    r.finish()?;
    Ok(out)
}

pub(super) fn images(path: &Path) -> Result<BTreeMap<u32, Image>> {
    let bytes = read_bytes(path)?;
    parse_images(&bytes, path)
}

pub(super) fn parse_images(bytes: &[u8], path: &Path) -> Result<BTreeMap<u32, Image>> {
    let mut r = Reader::new(bytes, path);
    // id, pose, camera id, an empty name's NUL and the point count.
    let n = r.count(4 + 7 * 8 + 4 + 1 + 8, &|| "the number of images".into())?;
    let mut out = BTreeMap::new();
    for k in 0..n {
        let at = r.pos;
        let id = r.u32(&|| format!("image {k}'s id"))?;
        let qvec = r.f64s(&|i| format!("image {id}'s quaternion component {i}"))?;
        let tvec = r.f64s(&|i| format!("image {id}'s translation component {i}"))?;
        let camera_id = r.u32(&|| format!("image {id}'s camera id"))?;
        let name = r.cstring(&|| format!("image {id}'s name"))?;
        let np = r.count(3 * 8, &|| format!("image {id}'s number of 2-D points"))?;
        let mut points2d = Vec::with_capacity(np);
        for _ in 0..np {
            let what = || format!("a 2-D point of image {id} ({name})");
            let x = r.f64(&what)?;
            let y = r.f64(&what)?;
            let p = r.u64(&what)?;
            points2d.push(Point2D { xy: [x, y], point3d_id: (p != INVALID_POINT3D).then_some(p) });
        }
        if out.insert(id, Image { id, qvec, tvec, camera_id, name, points2d }).is_some() {
            return Err(duplicate(&r, at, "image", id));
        }
    }
    r.finish()?;
    Ok(out)
}

pub(super) fn points3d(path: &Path) -> Result<BTreeMap<u64, Point3D>> {
    let bytes = read_bytes(path)?;
    parse_points3d(&bytes, path)
}

pub(super) fn parse_points3d(bytes: &[u8], path: &Path) -> Result<BTreeMap<u64, Point3D>> {
    let mut r = Reader::new(bytes, path);
    // id, position, colour, error, track length.
    let n = r.count(8 + 3 * 8 + 3 + 8 + 8, &|| "the number of 3-D points".into())?;
    let mut out = BTreeMap::new();
    for k in 0..n {
        let at = r.pos;
        let id = r.u64(&|| format!("3-D point {k}'s id"))?;
        let xyz = r.f64s(&|i| format!("3-D point {id}'s coordinate {i}"))?;
        let mut rgb = [0u8; 3];
        for c in &mut rgb {
            *c = r.u8(&|| format!("3-D point {id}'s colour"))?;
        }
        let error = r.f64(&|| format!("3-D point {id}'s error"))?;
        let nt = r.count(8, &|| format!("3-D point {id}'s track length"))?;
        let mut track = Vec::with_capacity(nt);
        for _ in 0..nt {
            let what = || format!("3-D point {id}'s track");
            track.push((r.u32(&what)?, r.u32(&what)?));
        }
        if out.insert(id, Point3D { id, xyz, rgb, error, track }).is_some() {
            return Err(duplicate(&r, at, "3-D point", id));
        }
    }
    r.finish()?;
    Ok(out)
}
