//! MVSNet `cam.txt`:
//!
//! ```text
//! extrinsic
//! e00 e01 e02 e03        (world → camera, 4 rows of 4)
//! ...
//!
//! intrinsic
//! k00 k01 k02            (3 rows of 3, in pixels of the image the file belongs to)
//! ...
//!
//! depth_min depth_interval [num_depth [depth_max]]
//! ```
//!
//! The depth line is ambiguous in the wild when it holds two values (see `tests/fixtures/README.md`):
//! MVSNet's DTU cams write `425.0 2.5` = (min, interval) while the `cams_1` DTU set and some Tanks and Temples cams
//! write `425.0 935.0` = (min, max). [`DepthLine`] resolves it; the documented default rule is [`DepthLine::Auto`].

use std::path::Path;

use geometry::Camera;
use nalgebra::{Matrix3, Matrix4};
use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result, read_text, write_bytes};

/// How a two-value depth line is read.
///
/// **Auto** (default): the second value is a maximum when it exceeds the first, otherwise an interval. Sound
/// because an interval is always far below the minimum depth (a range of `ndepths` intervals that started below one
/// interval would span hundreds of times its own start), and a maximum is always above the minimum. Checked
/// against every fixture cam: the 64 DTU `cams_1` files (`425.0 935.0` → max), the Tanks and Temples Family cam
/// (`0.394995 0.874995` → max), MVSNet's DTU line `425.0 2.5` (→ interval); the Auditorium and BlendedMVS cams have
/// four values and need no rule. A dataset whose files break the rule sets `MinInterval` or `MinMax`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthLine {
    /// `min interval` when the second value is below the first, else `min max` (the rule above).
    #[default]
    Auto,
    /// Always `min interval` (MVSNet's DTU cams).
    MinInterval,
    /// Always `min max`.
    MinMax,
}

/// How a depth line becomes a range.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthRangeRule {
    /// Reading of two-value lines.
    pub line: DepthLine,
    /// Hypotheses an interval stands for: max = min + interval · interval_scale · ndepths (MVSNet: 192).
    pub ndepths: f64,
    /// MVSNet's interval scale (DTU: 1.06, so `425 2.5` spans 425 … 933.8 mm).
    pub interval_scale: f64,
}

impl Default for DepthRangeRule {
    fn default() -> Self {
        Self { line: DepthLine::Auto, ndepths: 192.0, interval_scale: 1.06 }
    }
}

/// A depth range as resolved from a cam file.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DepthRange {
    /// The nearest depth, in the file's units.
    pub min: f64,
    /// The farthest depth, in the file's units.
    pub max: f64,
    /// The number of hypotheses the file names (four- and three-value lines).
    pub num: Option<usize>,
}

/// The content of one cam file, as written.
#[derive(Clone, Debug, PartialEq)]
pub struct CamFile {
    /// E, world → camera.
    pub extrinsics: Matrix4<f64>,
    /// K, in pixels of the image the file belongs to.
    pub intrinsics: Matrix3<f64>,
    /// The depth line's 2 to 4 values.
    pub depth_line: Vec<f64>,
}

impl CamFile {
    /// The file's K and E as a [`Camera`] (refused, naming `path`, when singular or non-finite).
    pub fn camera(&self, path: &Path) -> Result<Camera> {
        Camera::new(self.intrinsics, self.extrinsics)
            .map_err(|source| DataError::Camera { path: path.to_path_buf(), source })
    }

    /// Resolves the depth line: four values (min, interval, num, max) and three (min, interval, num → max =
    /// min + interval·num, as both four-value fixtures satisfy) are unambiguous; two values follow `rule.line`.
    pub fn depth_range(&self, rule: &DepthRangeRule, path: &Path) -> Result<DepthRange> {
        let v = &self.depth_line;
        let (min, max, num) = match v.len() {
            4 => (v[0], v[3], Some(v[2])),
            3 => (v[0], v[0] + v[1] * v[2], Some(v[2])),
            _ => {
                let second_is_max = match rule.line {
                    DepthLine::Auto => v[1] > v[0],
                    DepthLine::MinMax => true,
                    DepthLine::MinInterval => false,
                };
                if second_is_max {
                    (v[0], v[1], None)
                } else {
                    (v[0], v[0] + v[1] * rule.interval_scale * rule.ndepths, None)
                }
            }
        };
        if !(min.is_finite() && max.is_finite() && min > 0.0 && max > min) {
            return Err(DataError::malformed(
                path,
                format!("depth line {v:?} gives the range {min} … {max}: needs 0 < min < max"),
            ));
        }
        let num = match num {
            Some(n) if n.is_finite() && n >= 1.0 && n.fract() == 0.0 => Some(n as usize),
            Some(n) => {
                return Err(DataError::malformed(
                    path,
                    format!("depth line: number of depths {n} is not a positive integer"),
                ));
            }
            None => None,
        };
        Ok(DepthRange { min, max, num })
    }
}

/// Non-empty lines with their 1-based numbers.
fn content_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty())
}

fn numbers(line: &str, lineno: usize, path: &Path) -> Result<Vec<f64>> {
    line.split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| DataError::malformed(path, format!("line {lineno}: {t:?} is not a finite number")))
        })
        .collect()
}

fn expect_word<'a>(lines: &mut impl Iterator<Item = (usize, &'a str)>, word: &str, path: &Path) -> Result<()> {
    match lines.next() {
        Some((_, l)) if l.eq_ignore_ascii_case(word) => Ok(()),
        Some((n, l)) => Err(DataError::malformed(path, format!("line {n}: expected \"{word}\", found {l:?}"))),
        None => Err(DataError::malformed(path, format!("ends before the \"{word}\" line"))),
    }
}

/// `rows` lines of `rows` numbers each (a square matrix).
fn matrix<'a>(
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
    name: &str,
    rows: usize,
    path: &Path,
) -> Result<Vec<f64>> {
    let mut out = Vec::with_capacity(rows * rows);
    for r in 1..=rows {
        let missing = |at: String| DataError::malformed(path, format!("{name} row {r} of {rows} missing ({at})"));
        let (n, l) = lines.next().ok_or_else(|| missing("end of file".into()))?;
        if l.starts_with(|c: char| c.is_ascii_alphabetic()) && l.parse::<f64>().is_err() {
            return Err(missing(format!("line {n} is {l:?}")));
        }
        let row = numbers(l, n, path)?;
        if row.len() != rows {
            return Err(DataError::malformed(
                path,
                format!("line {n}: {name} row {r} has {} values, expected {rows}", row.len()),
            ));
        }
        out.extend(row);
    }
    Ok(out)
}

/// Parses a cam file's text.
pub fn parse(text: &str, path: &Path) -> Result<CamFile> {
    let mut lines = content_lines(text);
    expect_word(&mut lines, "extrinsic", path)?;
    let e = matrix(&mut lines, "extrinsic", 4, path)?;
    expect_word(&mut lines, "intrinsic", path)?;
    let k = matrix(&mut lines, "intrinsic", 3, path)?;
    let (n, l) = lines.next().ok_or_else(|| DataError::malformed(path, "ends before the depth line"))?;
    let depth_line = numbers(l, n, path)?;
    if !(2..=4).contains(&depth_line.len()) {
        return Err(DataError::malformed(
            path,
            format!("line {n}: depth line has {} values, expected 2 to 4", depth_line.len()),
        ));
    }
    if let Some((n, l)) = lines.next() {
        return Err(DataError::malformed(path, format!("line {n}: unexpected content after the depth line: {l:?}")));
    }
    Ok(CamFile { extrinsics: Matrix4::from_row_slice(&e), intrinsics: Matrix3::from_row_slice(&k), depth_line })
}

/// Formats a cam file in the MVSNet layout (shortest round-trip number formatting).
pub fn format(cam: &CamFile) -> String {
    let mut s = String::from("extrinsic\n");
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| cam.extrinsics[(r, c)].to_string()).collect();
        s += &(row.join(" ") + "\n");
    }
    s += "\nintrinsic\n";
    for r in 0..3 {
        let row: Vec<String> = (0..3).map(|c| cam.intrinsics[(r, c)].to_string()).collect();
        s += &(row.join(" ") + "\n");
    }
    let d: Vec<String> = cam.depth_line.iter().map(ToString::to_string).collect();
    s += &format!("\n{}\n", d.join(" "));
    s
}

/// Reads and parses the cam file at `path`.
pub fn read(path: &Path) -> Result<CamFile> {
    parse(&read_text(path)?, path)
}

/// Writes `cam` to `path` in the MVSNet text form ([`format`]), creating the parent folders.
pub fn write(path: &Path, cam: &CamFile) -> Result<()> {
    write_bytes(path, format(cam).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::fixture;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    const P: &str = "x_cam.txt";

    #[test]
    fn dtu_cams_1_fixture_facts() {
        let path = fixture("dtu/test-cams/00000000_cam.txt");
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.lines().nth(1).unwrap().ends_with(' '), "matrix lines carry trailing spaces");
        let cam = read(&path).unwrap();
        let row0: Vec<f64> = (0..4).map(|c| cam.extrinsics[(0, c)]).collect();
        assert_eq!(row0, vec![0.970263, 0.00747983, 0.241939, -191.02]);
        let k = cam.intrinsics;
        assert_eq!((k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]), (2892.33, 2883.18, 823.205, 619.071));
        assert_eq!(cam.depth_line, vec![425.0, 935.0]);
        let r = cam.depth_range(&DepthRangeRule::default(), &path).unwrap();
        assert_eq!((r.min, r.max), (425.0, 935.0));
        cam.camera(&path).unwrap();
    }

    #[test]
    fn every_fixture_cam_parses_and_auto_reads_min_max() {
        let dir = fixture("dtu/test-cams");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if !path.to_string_lossy().ends_with("_cam.txt") {
                continue;
            }
            let cam = read(&path).unwrap();
            let r = cam.depth_range(&DepthRangeRule::default(), &path).unwrap();
            assert_eq!((r.min, r.max), (425.0, 935.0), "{}", path.display());
            n += 1;
        }
        assert_eq!(n, 64);
    }

    #[test]
    fn issue_cams_resolve() {
        let rule = DepthRangeRule::default();
        let fam = fixture("cams-from-issues/tnt_family_00000000_cam.txt");
        let r = read(&fam).unwrap().depth_range(&rule, &fam).unwrap();
        assert_eq!((r.min, r.max, r.num), (0.394995, 0.874995, None));

        for (name, min, interval, num, max) in [
            ("tnt_auditorium_00000000_cam.txt", 0.367867, 0.00391897, 730.0, 3.22871),
            ("blendedmvs_sample_cam.txt", 58.6333, 1.46043515625, 128.0, 245.569),
        ] {
            let path = fixture(&format!("cams-from-issues/{name}"));
            let cam = read(&path).unwrap();
            assert_eq!(cam.depth_line, vec![min, interval, num, max]);
            let r = cam.depth_range(&rule, &path).unwrap();
            assert_eq!((r.min, r.max, r.num), (min, max, Some(num as usize)));
            // max ≈ min + interval·(num−1) … min + interval·num.
            assert!(max >= min + interval * (num - 1.0) - 1e-4 && max <= min + interval * num + 1e-4, "{name}");
        }
        let bmvs = read(&fixture("cams-from-issues/blendedmvs_sample_cam.txt")).unwrap();
        assert_eq!(bmvs.intrinsics[(0, 2)], 384.0675);
    }

    #[test]
    fn two_value_rule_and_overrides() {
        let mut cam = read(&fixture("dtu/test-cams/00000000_cam.txt")).unwrap();
        let p = Path::new(P);
        cam.depth_line = vec![425.0, 2.5];
        let auto = cam.depth_range(&DepthRangeRule::default(), p).unwrap();
        assert_relative_eq!(auto.max, 425.0 + 2.5 * 1.06 * 192.0, epsilon = 1e-9);
        let plain = DepthRangeRule { interval_scale: 1.0, ..Default::default() };
        assert_relative_eq!(cam.depth_range(&plain, p).unwrap().max, 905.0, epsilon = 1e-9);
        // Forcing min-max on an interval line gives max < min: refused, not silently used.
        let forced = DepthRangeRule { line: DepthLine::MinMax, ..Default::default() };
        assert!(cam.depth_range(&forced, p).unwrap_err().to_string().contains("0 < min < max"));
        cam.depth_line = vec![425.0, 935.0];
        let forced = DepthRangeRule { line: DepthLine::MinInterval, ..Default::default() };
        assert_relative_eq!(cam.depth_range(&forced, p).unwrap().max, 425.0 + 935.0 * 1.06 * 192.0, epsilon = 1e-6);
    }

    #[test]
    fn crlf_and_blank_lines_are_tolerated() {
        let text = std::fs::read_to_string(fixture("dtu/test-cams/00000000_cam.txt")).unwrap();
        let crlf = text.replace('\n', "\r\n");
        assert_eq!(parse(&crlf, Path::new(P)).unwrap(), parse(&text, Path::new(P)).unwrap());
    }

    #[test]
    fn malformed_cams_name_file_line_and_fault() {
        let text = std::fs::read_to_string(fixture("dtu/test-cams/00000000_cam.txt")).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let without = |i: usize| -> String {
            lines.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, l)| format!("{l}\n")).collect()
        };
        let cases = vec![
            (without(3), "extrinsic row 4 of 4 missing (line 6 is \"intrinsic\")"),
            (without(8), "line 11: intrinsic row 3 has 2 values"),
            (without(11), "ends before the depth line"),
            (without(0), "expected \"extrinsic\""),
            (without(6), "expected \"intrinsic\""),
            (text.replace("2892.33", "2892,33"), "line 8: \"2892,33\" is not a finite number"),
            (text.replace("425.0 935.0", "425.0"), "depth line has 1 values"),
            (text.replace("425.0 935.0", "425.0 nan"), "not a finite number"),
            (format!("{text}\nextra\n"), "unexpected content"),
            (String::new(), "ends before the \"extrinsic\" line"),
        ];
        for (t, want) in cases {
            let msg = parse(&t, Path::new("scan1/cams/00000000_cam.txt")).unwrap_err().to_string();
            assert!(msg.starts_with("scan1/cams/00000000_cam.txt: ") && msg.contains(want), "{msg} (wanted {want})");
        }
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
            let _ = parse(&String::from_utf8_lossy(&bytes), Path::new(P));
        }

        #[test]
        fn arbitrary_number_lines_never_panic(vals in proptest::collection::vec(-1e3f64..1e3, 0..40), cut in 0usize..40) {
            let mut t = String::from("extrinsic\n");
            for (i, v) in vals.iter().enumerate() {
                t += &v.to_string();
                t += if i % (cut + 1) == 0 { "\n" } else { " " };
                if i == 16 { t += "intrinsic\n"; }
            }
            let _ = parse(&t, Path::new(P)).and_then(|c| c.depth_range(&DepthRangeRule::default(), Path::new(P)));
        }

        #[test]
        fn write_then_read_is_identity(
            e in proptest::collection::vec(-1e4f64..1e4, 16),
            k in proptest::collection::vec(-1e4f64..1e4, 9),
            d in proptest::collection::vec(1e-3f64..1e4, 2..=4),
        ) {
            let cam = CamFile { extrinsics: Matrix4::from_row_slice(&e), intrinsics: Matrix3::from_row_slice(&k), depth_line: d };
            prop_assert_eq!(parse(&format(&cam), Path::new(P)).unwrap(), cam);
        }
    }
}
