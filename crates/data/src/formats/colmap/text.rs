//! COLMAP's text model files (layout in the parent module's documentation). Errors name the 1-based line.
//! As COLMAP's own reader: lines are trimmed, blank and `#` lines are skipped, except that the line after an
//! image's line is always that image's 2-D points (empty when it has none). An image name runs to the end of its
//! line, so names with spaces survive.

use std::collections::BTreeMap;
use std::path::Path;
use std::str::FromStr;

use super::{Camera, CameraModel, Image, Point2D, Point3D};
use crate::error::{DataError, Result, read_text};

fn bad(path: &Path, line: usize, what: impl std::fmt::Display) -> DataError {
    DataError::malformed(path, format!("line {line}: {what}"))
}

/// Parses one token as an unsigned integer type, naming the field on failure.
fn field<T: FromStr>(tok: Option<&str>, what: &str, path: &Path, line: usize) -> Result<T> {
    let tok = tok.ok_or_else(|| bad(path, line, format!("{what} is missing")))?;
    tok.parse::<T>().map_err(|_| {
        bad(path, line, format!("{what} {tok:?} is not a non-negative whole number (a {})", std::any::type_name::<T>()))
    })
}

/// Parses one token as a finite f64, naming the field on failure.
fn finite(tok: Option<&str>, what: &str, path: &Path, line: usize) -> Result<f64> {
    let tok = tok.ok_or_else(|| bad(path, line, format!("{what} is missing")))?;
    tok.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| bad(path, line, format!("{what} {tok:?} is not a finite number")))
}

/// The content lines: (1-based number, trimmed text), comments and blank lines skipped.
fn records(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

pub(super) fn cameras(path: &Path) -> Result<BTreeMap<u32, Camera>> {
    parse_cameras(&read_text(path)?, path)
}

pub(super) fn parse_cameras(text: &str, path: &Path) -> Result<BTreeMap<u32, Camera>> {
    let mut out = BTreeMap::new();
    for (n, line) in records(text) {
        let mut t = line.split_whitespace();
        let id: u32 = field(t.next(), "CAMERA_ID", path, n)?;
        let name = t.next().ok_or_else(|| bad(path, n, "MODEL is missing"))?;
        let model = CameraModel::from_name(name)
            .ok_or_else(|| bad(path, n, format!("camera {id}: unknown camera model {name:?}")))?;
        let width: u64 = field(t.next(), "WIDTH", path, n)?;
        let height: u64 = field(t.next(), "HEIGHT", path, n)?;
        let params: Vec<f64> = t
            .enumerate()
            .map(|(i, tok)| finite(Some(tok), &format!("parameter {i}"), path, n))
            .collect::<Result<_>>()?;
        if params.len() != model.num_params() {
            return Err(bad(
                path,
                n,
                format!("camera {id}: {} takes {} parameters, found {}", name, model.num_params(), params.len()),
            ));
        }
        if out.insert(id, Camera { id, model, width, height, params }).is_some() {
            return Err(bad(path, n, format!("camera id {id} appears twice")));
        }
    }
    Ok(out)
}

pub(super) fn images(path: &Path) -> Result<BTreeMap<u32, Image>> {
    parse_images(&read_text(path)?, path)
}

pub(super) fn parse_images(text: &str, path: &Path) -> Result<BTreeMap<u32, Image>> {
    let mut out = BTreeMap::new();
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
    while let Some((n, line)) = lines.next() {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut t = line.split_whitespace();
        let id: u32 = field(t.next(), "IMAGE_ID", path, n)?;
        let mut qvec = [0.0; 4];
        for (q, what) in qvec.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
            *q = finite(t.next(), what, path, n)?;
        }
        let mut tvec = [0.0; 3];
        for (v, what) in tvec.iter_mut().zip(["TX", "TY", "TZ"]) {
            *v = finite(t.next(), what, path, n)?;
        }
        let camera_id: u32 = field(t.next(), "CAMERA_ID", path, n)?;
        // The name is the rest of the line after the ninth field.
        let name = rest_after_fields(line, 9).ok_or_else(|| bad(path, n, format!("image {id}: NAME is missing")))?;
        let (pn, pline) = lines
            .next()
            .ok_or_else(|| bad(path, n, format!("image {id} ({name}): the file ends before its line of 2-D points")))?;
        let toks: Vec<&str> = pline.split_whitespace().collect();
        if !toks.len().is_multiple_of(3) {
            return Err(bad(
                path,
                pn,
                format!("image {id}'s 2-D points: {} values, not a multiple of 3 (X Y POINT3D_ID)", toks.len()),
            ));
        }
        let mut points2d = Vec::with_capacity(toks.len() / 3);
        for (k, p) in toks.chunks_exact(3).enumerate() {
            let x = finite(Some(p[0]), &format!("2-D point {k}'s X"), path, pn)?;
            let y = finite(Some(p[1]), &format!("2-D point {k}'s Y"), path, pn)?;
            let point3d_id = match p[2] {
                "-1" => None,
                id => Some(field(Some(id), &format!("2-D point {k}'s POINT3D_ID"), path, pn)?),
            };
            points2d.push(Point2D { xy: [x, y], point3d_id });
        }
        if out.insert(id, Image { id, qvec, tvec, camera_id, name: name.to_string(), points2d }).is_some() {
            return Err(bad(path, n, format!("image id {id} appears twice")));
        }
    }
    Ok(out)
}

/// The text after the first `k` whitespace-separated fields of `line`, trimmed; `None` when empty.
fn rest_after_fields(line: &str, k: usize) -> Option<&str> {
    let mut rest = line.trim_start();
    for _ in 0..k {
        let end = rest.find(char::is_whitespace)?;
        rest = rest[end..].trim_start();
    }
    let rest = rest.trim();
    (!rest.is_empty()).then_some(rest)
}

pub(super) fn points3d(path: &Path) -> Result<BTreeMap<u64, Point3D>> {
    parse_points3d(&read_text(path)?, path)
}

pub(super) fn parse_points3d(text: &str, path: &Path) -> Result<BTreeMap<u64, Point3D>> {
    let mut out = BTreeMap::new();
    for (n, line) in records(text) {
        let mut t = line.split_whitespace();
        let id: u64 = field(t.next(), "POINT3D_ID", path, n)?;
        let mut xyz = [0.0; 3];
        for (v, what) in xyz.iter_mut().zip(["X", "Y", "Z"]) {
            *v = finite(t.next(), what, path, n)?;
        }
        let mut rgb = [0u8; 3];
        for (c, what) in rgb.iter_mut().zip(["R", "G", "B"]) {
            *c = field(t.next(), what, path, n)?;
        }
        let error = finite(t.next(), "ERROR", path, n)?;
        let rest: Vec<&str> = t.collect();
        if !rest.len().is_multiple_of(2) {
            return Err(bad(
                path,
                n,
                format!("3-D point {id}'s track: {} values, not pairs of IMAGE_ID POINT2D_IDX", rest.len()),
            ));
        }
        let track = rest
            .chunks_exact(2)
            .map(|p| Ok((field(Some(p[0]), "IMAGE_ID", path, n)?, field(Some(p[1]), "POINT2D_IDX", path, n)?)))
            .collect::<Result<Vec<(u32, u32)>>>()?;
        if out.insert(id, Point3D { id, xyz, rgb, error, track }).is_some() {
            return Err(bad(path, n, format!("3-D point id {id} appears twice")));
        }
    }
    Ok(out)
}
