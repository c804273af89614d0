//! The readers on a small hand-written model, in text and hand-encoded binary; the importer on the same model
//! against hand-worked cams, ranges and pair scores (the scores from an independent float64 evaluation of MVSNet's
//! formula in Python, quoted below), read back through the scene loader.

use std::path::Path;

use approx::assert_relative_eq;
use nalgebra::{Matrix3, Matrix4};
use proptest::prelude::*;

use super::import::{DepthRangeChoice, ImportOptions, evenly_spaced, import, robust_depth_range};
use super::*;
use crate::datasets::{DatasetConfig, DatasetKind, MvsDataset};
use crate::formats::cam::{self, DepthRangeRule};
use crate::raster::ImageF32;
use crate::test_support::{TempDir, fixture};

const CAMERAS_TXT: &str = "\
# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 2
1 PINHOLE 8 6 10 12 4 3
2 SIMPLE_PINHOLE 8 6 9 4 3
";

// Three images whose COLMAP ids are not in name order; image 3 has an unnormalised quaternion (2, 0, 0, 0) = I.
// Centres: a.jpg (0, 0, 0), c.jpg (1, 0, 0), sub/b.png (4, 0, 0); all look down +z.
const IMAGES_TXT: &str = "\
# Image list with two lines of data per image:
#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME
#   POINTS2D[] as (X, Y, POINT3D_ID)
1 1 0 0 0 -1 0 0 1 c.jpg
1.5 2.5 1 2.5 3.5 2 3.5 1.5 3
2 1 0 0 0 0 0 0 1 a.jpg
0.5 0.5 -1 1.5 2.5 1 2.5 3.5 2 4.5 1.5 4
3 2 0 0 0 -4 0 0 2 sub/b.png
1.5 2.5 2 2.5 3.5 3
";

const POINTS_TXT: &str = "\
# 3D point list with one line of data per point:
#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)
1 0.5 0 10 255 0 0 0.25 2 1 1 0
2 2 0 8 0 255 0 0.5 2 2 1 1 3 0
3 3 1 6 0 0 255 1 1 2 3 1
4 -1 0 2 10 20 30 0.125 2 3
";

/// Little-endian byte writer for hand-encoding the binary files field by field.
#[derive(Default)]
struct Bytes(Vec<u8>);

impl Bytes {
    fn u64(mut self, v: u64) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u32(mut self, v: u32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn i32(mut self, v: i32) -> Self {
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
    fn u8(mut self, v: u8) -> Self {
        self.0.push(v);
        self
    }
    fn f64s(mut self, vs: &[f64]) -> Self {
        for v in vs {
            self.0.extend_from_slice(&v.to_le_bytes());
        }
        self
    }
    fn name(mut self, s: &str) -> Self {
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
        self
    }
}

const NONE: u64 = u64::MAX;

fn cameras_bin() -> Vec<u8> {
    Bytes::default()
        .u64(2)
        .u32(1)
        .i32(1) // PINHOLE
        .u64(8)
        .u64(6)
        .f64s(&[10.0, 12.0, 4.0, 3.0])
        .u32(2)
        .i32(0) // SIMPLE_PINHOLE
        .u64(8)
        .u64(6)
        .f64s(&[9.0, 4.0, 3.0])
        .0
}

fn images_bin() -> Vec<u8> {
    let mut b = Bytes::default().u64(3);
    b = b.u32(1).f64s(&[1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0]).u32(1).name("c.jpg").u64(3);
    b = b.f64s(&[1.5, 2.5]).u64(1).f64s(&[2.5, 3.5]).u64(2).f64s(&[3.5, 1.5]).u64(3);
    b = b.u32(2).f64s(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).u32(1).name("a.jpg").u64(4);
    b = b.f64s(&[0.5, 0.5]).u64(NONE).f64s(&[1.5, 2.5]).u64(1).f64s(&[2.5, 3.5]).u64(2).f64s(&[4.5, 1.5]).u64(4);
    b = b.u32(3).f64s(&[2.0, 0.0, 0.0, 0.0, -4.0, 0.0, 0.0]).u32(2).name("sub/b.png").u64(2);
    b = b.f64s(&[1.5, 2.5]).u64(2).f64s(&[2.5, 3.5]).u64(3);
    b.0
}

fn points3d_bin() -> Vec<u8> {
    let mut b = Bytes::default().u64(4);
    b = b.u64(1).f64s(&[0.5, 0.0, 10.0]).u8(255).u8(0).u8(0).f64s(&[0.25]).u64(2).u32(2).u32(1).u32(1).u32(0);
    b = b.u64(2).f64s(&[2.0, 0.0, 8.0]).u8(0).u8(255).u8(0).f64s(&[0.5]).u64(3);
    b = b.u32(2).u32(2).u32(1).u32(1).u32(3).u32(0);
    b = b.u64(3).f64s(&[3.0, 1.0, 6.0]).u8(0).u8(0).u8(255).f64s(&[1.0]).u64(2).u32(1).u32(2).u32(3).u32(1);
    b = b.u64(4).f64s(&[-1.0, 0.0, 2.0]).u8(10).u8(20).u8(30).f64s(&[0.125]).u64(1).u32(2).u32(3);
    b.0
}

fn write_text_model(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("cameras.txt"), CAMERAS_TXT).unwrap();
    std::fs::write(dir.join("images.txt"), IMAGES_TXT).unwrap();
    std::fs::write(dir.join("points3D.txt"), POINTS_TXT).unwrap();
}

fn write_binary_model(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("cameras.bin"), cameras_bin()).unwrap();
    std::fs::write(dir.join("images.bin"), images_bin()).unwrap();
    std::fs::write(dir.join("points3D.bin"), points3d_bin()).unwrap();
}

/// The hand-written values, checked field by field.
fn assert_hand_model(m: &Model) {
    assert_eq!(m.cameras.len(), 2);
    let c1 = &m.cameras[&1];
    assert_eq!(
        (c1.model, c1.width, c1.height, c1.params.as_slice()),
        (CameraModel::Pinhole, 8, 6, &[10.0, 12.0, 4.0, 3.0][..])
    );
    let c2 = &m.cameras[&2];
    assert_eq!((c2.model, c2.params.as_slice()), (CameraModel::SimplePinhole, &[9.0, 4.0, 3.0][..]));
    // COLMAP's (cx, cy) = (4, 3) is our (3.5, 2.5).
    assert_eq!(c1.intrinsics().unwrap(), Matrix3::new(10.0, 0.0, 3.5, 0.0, 12.0, 2.5, 0.0, 0.0, 1.0));
    assert_eq!(c2.intrinsics().unwrap(), Matrix3::new(9.0, 0.0, 3.5, 0.0, 9.0, 2.5, 0.0, 0.0, 1.0));

    assert_eq!(m.images.len(), 3);
    let a = &m.images[&2];
    assert_eq!((a.name.as_str(), a.camera_id, a.qvec, a.tvec), ("a.jpg", 1, [1.0, 0.0, 0.0, 0.0], [0.0; 3]));
    assert_eq!(a.points2d.len(), 4);
    assert_eq!(a.points2d[0], Point2D { xy: [0.5, 0.5], point3d_id: None });
    assert_eq!(a.points2d[3], Point2D { xy: [4.5, 1.5], point3d_id: Some(4) });
    assert_eq!(a.observed_points(), vec![1, 2, 4]);
    let b = &m.images[&3];
    assert_eq!((b.name.as_str(), b.camera_id, b.qvec[0]), ("sub/b.png", 2, 2.0));
    // (2, 0, 0, 0) normalises to the identity; E = [I | t].
    let mut e = Matrix4::identity();
    e[(0, 3)] = -4.0;
    assert_eq!(b.extrinsics().unwrap(), e);

    assert_eq!(m.points.len(), 4);
    let p2 = &m.points[&2];
    assert_eq!((p2.xyz, p2.rgb, p2.error), ([2.0, 0.0, 8.0], [0, 255, 0], 0.5));
    assert_eq!(p2.track, vec![(2, 2), (1, 1), (3, 0)]);
    assert_eq!(m.points[&4].rgb, [10, 20, 30]);
}

#[test]
fn text_and_binary_readers_give_the_hand_written_model() {
    let tmp = TempDir::new("colmap-read");
    let (t, b) = (tmp.path().join("txt"), tmp.path().join("bin"));
    write_text_model(&t);
    write_binary_model(&b);
    assert_eq!(detect_format(&t).unwrap(), ModelFormat::Text);
    assert_eq!(detect_format(&b).unwrap(), ModelFormat::Binary);
    let (mt, mb) = (read_model(&t).unwrap(), read_model(&b).unwrap());
    assert_hand_model(&mt);
    assert_hand_model(&mb);
    assert_eq!(mt, mb);
    // Both formats in one folder: binary is read (COLMAP's own preference).
    write_binary_model(&t);
    std::fs::write(t.join("cameras.bin"), Bytes::default().u64(0).0).unwrap();
    assert!(read_model(&t).unwrap_err().to_string().contains("uses camera 1, which the cameras file does not have"));
}

#[test]
fn a_real_colmap_model_reads_the_same_from_its_binary_and_its_text_form() {
    // Written by COLMAP 3.8 (tests/fixtures/README.md): the .bin files and model_converter's .txt of them.
    let dir = fixture("colmap/synthetic-4view");
    let (b, t) = (read_model(&dir.join("bin")).unwrap(), read_model(&dir.join("txt")).unwrap());
    assert_eq!(b, t);
    // Facts read off the text files (their 17-digit decimals, parsed).
    let num = |s: &str| s.parse::<f64>().unwrap();
    let c = &b.cameras[&1];
    assert_eq!((c.model, c.width, c.height), (CameraModel::Pinhole, 162, 128));
    assert_eq!(c.params, vec![232.61796783995342, 232.61796783995342, 81.0, 64.0]);
    assert_eq!((b.images.len(), b.points.len()), (4, 153));
    assert_eq!((b.images[&1].name.as_str(), b.images[&1].qvec[0]), ("00000000.jpg", num("0.98343116649694806")));
    let p = &b.points[&101];
    let xyz = ["15.968300090325565", "15.430390281884971", "54.310619765216359"].map(num);
    assert_eq!((p.xyz, p.rgb), (xyz, [89, 184, 137]));
    assert_eq!(p.track, vec![(3, 178), (2, 68), (4, 264)]);
    // 4 × 126.5 observations = 153 × 3.30719 track elements = 506, and each track element is the image's 2-D
    // point that names this 3-D point.
    let observations: usize =
        b.images.values().map(|im| im.points2d.iter().filter(|p| p.point3d_id.is_some()).count()).sum();
    assert_eq!(observations, 506);
    assert_eq!(b.points.values().map(|p| p.track.len()).sum::<usize>(), 506);
    for p in b.points.values() {
        for &(im, idx) in &p.track {
            assert_eq!(b.images[&im].points2d[idx as usize].point3d_id, Some(p.id));
        }
    }
}

#[test]
fn rotations_follow_colmaps_quaternion_convention() {
    // 90° about y: q = (cos 45°, 0, sin 45°, 0), R = [[0, 0, 1], [0, 1, 0], [−1, 0, 0]] (x_cam = R·X + t).
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let im = Image {
        id: 1,
        qvec: [s, 0.0, s, 0.0],
        tvec: [1.0, 0.0, 2.0],
        camera_id: 1,
        name: "x".into(),
        points2d: vec![],
    };
    let e = im.extrinsics().unwrap();
    let want = Matrix4::new(0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0);
    assert_relative_eq!(e, want, epsilon = 1e-15);
    let cam = geometry::Camera::new(Matrix3::identity(), e).unwrap();
    // Centre −Rᵀt = (2, 0, −1).
    assert_relative_eq!(cam.center().coords, nalgebra::Vector3::new(2.0, 0.0, -1.0), epsilon = 1e-15);
    let zero = Image { qvec: [0.0; 4], ..im };
    assert!(zero.extrinsics().is_none());
}

#[test]
fn text_details_comments_empty_point_lines_and_names_with_spaces() {
    let p = Path::new("images.txt");
    let text = "# c\n\n7 1 0 0 0 0 0 0 1 my photo 01.jpg\n\n8 1 0 0 0 0 0 0 1 b.jpg\r\n1 2 -1\r\n";
    let m = text::parse_images(text, p).unwrap();
    assert_eq!(m[&7].name, "my photo 01.jpg");
    assert!(m[&7].points2d.is_empty(), "the empty line is image 7's points, not skipped");
    assert_eq!(m[&8].points2d, vec![Point2D { xy: [1.0, 2.0], point3d_id: None }]);
}

#[test]
fn malformed_text_names_file_line_and_field() {
    /// Which reader: cameras, images or points3D.
    fn parse(which: char, text: &str, path: &Path) -> Result<()> {
        match which {
            'c' => text::parse_cameras(text, path).map(drop),
            'i' => text::parse_images(text, path).map(drop),
            _ => text::parse_points3d(text, path).map(drop),
        }
    }
    let cases = [
        ('c', "1 PINHOLE 8 6 10 12 4\n", "line 1: camera 1: PINHOLE takes 4 parameters, found 3"),
        ('c', "# x\n1 FISHY 8 6 1\n", "line 2: camera 1: unknown camera model \"FISHY\""),
        ('c', "1 PINHOLE -8 6 1 1 1 1\n", "line 1: WIDTH \"-8\" is not a non-negative whole number"),
        ('c', "1 SIMPLE_PINHOLE 8 6 1 nan 1\n", "line 1: parameter 1 \"nan\" is not a finite number"),
        ('i', "1 1 0 0 0 0 0 0 1 a.jpg\n1 2 3 4\n", "line 2: image 1's 2-D points: 4 values, not a multiple of 3"),
        ('i', "1 1 0 0 0 0 0 0 1 a.jpg\n", "line 1: image 1 (a.jpg): the file ends before its line of 2-D points"),
        ('i', "1 1 0 0 0 0 0 0 1\n\n", "line 1: image 1: NAME is missing"),
        ('i', "1 1 0 0 0 0 0 0 1 a.jpg\n1 2 x\n", "line 2: 2-D point 0's POINT3D_ID \"x\""),
        ('p', "1 0 0 0 1 2 300 0.5\n", "line 1: B \"300\" is not a non-negative whole number (a u8)"),
        ('p', "1 0 0 0 1 2 3 0.5 1\n", "line 1: 3-D point 1's track: 1 values, not pairs"),
        ('c', "1 SIMPLE_PINHOLE 8 6 1 1 1\n1 SIMPLE_PINHOLE 8 6 1 1 1\n", "line 2: camera id 1 appears twice"),
    ];
    for (which, text, want) in cases {
        let msg = parse(which, text, Path::new("sparse/f.txt")).unwrap_err().to_string();
        assert!(msg.starts_with("sparse/f.txt: ") && msg.contains(want), "{msg} (wanted {want})");
    }
}

#[test]
fn malformed_binary_names_file_and_byte_offset() {
    let p = Path::new("sparse/cameras.bin");
    let msg = |bytes: &[u8]| binary::parse_cameras(bytes, p).unwrap_err().to_string();
    // Camera 1's model id sits at byte 12 (8 for the count, 4 for the id).
    let mut bad_model = cameras_bin();
    bad_model[12..16].copy_from_slice(&99i32.to_le_bytes());
    assert!(msg(&bad_model).contains("byte 12: camera 1: unknown camera model id 99"), "{}", msg(&bad_model));
    let mut nan = cameras_bin();
    nan[32..40].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(msg(&nan).contains("byte 32: camera 1's parameter 0 (PINHOLE) is NaN"), "{}", msg(&nan));
    let mut extra = cameras_bin();
    extra.push(7);
    assert!(msg(&extra).contains("byte 112: 1 bytes follow the last declared entry"), "{}", msg(&extra));
    // A count the rest of the file cannot hold is refused before anything is allocated for it.
    assert!(msg(&Bytes::default().u64(u64::MAX).0).contains("byte 0: the number of cameras is 18446744073709551615"));
    // Camera 2 starts at byte 64, its parameters at 88: a cut at 108 is inside the third.
    assert!(msg(&cameras_bin()[..108]).contains("byte 104: the file ends inside camera 2's parameter 2"));
    // A name without its NUL (the image record's name starts at 8 + 4 + 56 + 4 = 72).
    let mut im = Bytes::default().u64(1).u32(1).f64s(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).u32(1).0;
    im.extend_from_slice(&[b'a'; 20]);
    let cut = binary::parse_images(&im, Path::new("images.bin")).unwrap_err().to_string();
    assert!(cut.contains("byte 72: the file ends inside image 1's name (no terminating NUL"), "{cut}");
    // Every truncation of every file is an error, never a panic or a silently shorter model.
    for (bytes, parse) in [
        (cameras_bin(), (|b, p| binary::parse_cameras(b, p).map(drop)) as fn(&[u8], &Path) -> Result<()>),
        (images_bin(), |b, p| binary::parse_images(b, p).map(drop)),
        (points3d_bin(), |b, p| binary::parse_points3d(b, p).map(drop)),
    ] {
        parse(&bytes, p).unwrap();
        for cut in 0..bytes.len() {
            assert!(parse(&bytes[..cut], p).is_err(), "cut at {cut}");
        }
    }
}

#[test]
fn folder_detection_explains_what_is_missing() {
    let tmp = TempDir::new("colmap-detect");
    let msg = |d: &Path| detect_format(d).unwrap_err().to_string();
    assert!(msg(&tmp.path().join("nope")).contains("not found"));
    assert!(msg(tmp.path()).contains("holds no COLMAP model"));
    write_text_model(&tmp.path().join("0"));
    let m = msg(tmp.path());
    assert!(m.contains("sub-folders 0 do") && m.contains("pass one of them"), "{m}");
    let partial = tmp.path().join("partial");
    std::fs::create_dir_all(&partial).unwrap();
    std::fs::write(partial.join("cameras.bin"), b"").unwrap();
    std::fs::write(partial.join("images.txt"), b"").unwrap();
    let m = msg(&partial);
    assert!(m.contains("has cameras.bin, images.txt but not all three"), "{m}");
}

fn write_images(dir: &Path) {
    for name in ["a.jpg", "c.jpg", "sub/b.png"] {
        let mut img = ImageF32::new(3, 6, 8, 0.0);
        img.set(0, 1, 2, 1.0);
        crate::formats::image::write_rgb(&dir.join(name), &img).unwrap();
    }
}

#[test]
fn import_writes_the_scene_layout_the_loader_reads_back() {
    let tmp = TempDir::new("colmap-import");
    let (sparse, images, out) = (tmp.path().join("sparse"), tmp.path().join("images"), tmp.path().join("scenes/s1"));
    write_binary_model(&sparse);
    write_images(&images);
    let summary = import(&sparse, &images, &out, &ImportOptions::default()).unwrap();
    assert_eq!((summary.registered, summary.views.len(), summary.points, summary.format), (3, 3, 4, "binary"));
    assert!(summary.without_points.is_empty() && summary.without_sources.is_empty());

    // Ids by name: a.jpg 0, c.jpg 1, sub/b.png 2; images copied as they are.
    assert_eq!(
        std::fs::read_to_string(out.join("names.txt")).unwrap(),
        "00000000 a.jpg\n00000001 c.jpg\n00000002 sub/b.png\n"
    );
    assert_eq!(
        std::fs::read(out.join("images/00000002.png")).unwrap(),
        std::fs::read(images.join("sub/b.png")).unwrap()
    );
    assert_eq!(std::fs::read(out.join("images/00000000.jpg")).unwrap(), std::fs::read(images.join("a.jpg")).unwrap());

    // Depths of the observed points: view 0 (centre 0) sees z 10, 8, 2 → [1.5, 12.5]; view 1 (centre x = 1) sees
    // 10, 8, 6 → [4.5, 12.5]; view 2 (x = 4) sees 8, 6 → [4.5, 10] (0.75 · z at index ⌊0.01 n⌋, 1.25 · z at ⌊0.99 n⌋).
    let want_ranges = [(1.5, 12.5), (4.5, 12.5), (4.5, 10.0)];
    for (v, &(lo, hi)) in want_ranges.iter().enumerate() {
        let c = cam::read(&out.join(format!("cams/{v:08}_cam.txt"))).unwrap();
        assert_eq!(c.depth_line, vec![lo, (hi - lo) / 191.0, 192.0, hi], "view {v}");
    }
    let c2 = cam::read(&out.join("cams/00000002_cam.txt")).unwrap();
    assert_eq!(c2.intrinsics, Matrix3::new(9.0, 0.0, 3.5, 0.0, 9.0, 2.5, 0.0, 0.0, 1.0));
    let mut e2 = Matrix4::identity();
    e2[(0, 3)] = -4.0;
    assert_eq!(c2.extrinsics, e2);

    // Scores by MVSNet's formula in float64 (Python, independent of geometry::view_selection): 0–1 over points
    // 1, 2: 1.97928; 0–2 over point 2: 0.06983; 1–2 over points 2, 3: 0.34983. Two decimals, as written.
    let pair = std::fs::read_to_string(out.join("pair.txt")).unwrap();
    assert_eq!(pair, "3\n0\n2 1 1.98 2 0.07\n1\n2 0 1.98 2 0.35\n2\n2 1 0.35 0 0.07\n");

    // `--dataset scene` reads it back: the same cameras and ranges, the pair file's order.
    let mut cfg = DatasetConfig::new(DatasetKind::Scene, tmp.path().join("scenes"));
    cfg.views = 3;
    let ds = MvsDataset::open(cfg).unwrap();
    assert_eq!(ds.scans().iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["s1"]);
    for (i, e) in ds.entries().iter().enumerate() {
        let d = ds.describe(i).unwrap();
        let (lo, hi) = want_ranges[e.ref_view];
        assert_eq!((d.depth_min, d.depth_max, d.num_hypotheses), (lo, hi, Some(192)));
        assert_eq!(d.image_size, [8, 6]);
        let written = cam::read(&out.join(format!("cams/{:08}_cam.txt", e.ref_view))).unwrap();
        let range = written.depth_range(&DepthRangeRule::default(), Path::new("x")).unwrap();
        assert_eq!((range.min, range.max), (lo, hi));
    }
    assert_eq!(
        ds.entries().iter().map(|e| e.sources.clone()).collect::<Vec<_>>(),
        [vec![1, 2], vec![0, 2], vec![1, 0]]
    );
    // The stored 8×6 is no multiple of 8: a sample at 8×8 (cover-resized) loads.
    let mut cfg = DatasetConfig::new(DatasetKind::Scene, tmp.path().join("scenes"));
    cfg.views = 3;
    cfg.size = Some([8, 8]);
    let sample = MvsDataset::open(cfg).unwrap().load(0).unwrap();
    assert_eq!((sample.depth_min, sample.depth_max), (1.5, 12.5));
}

#[test]
fn import_options_views_ranges_and_refusals() {
    let tmp = TempDir::new("colmap-import-opts");
    let (sparse, images) = (tmp.path().join("sparse"), tmp.path().join("images"));
    write_text_model(&sparse);
    write_images(&images);
    let out = tmp.path().join("root/s");
    // Fixed range, other hypothesis count and interval scale; two views: the first and the last by name.
    let opts =
        ImportOptions { max_views: Some(2), depth_range: "1,21".parse().unwrap(), num_depths: 11, interval_scale: 2.0 };
    let s = import(&sparse, &images, &out, &opts).unwrap();
    assert_eq!(s.format, "text");
    assert_eq!(s.views.iter().map(|v| v.name.as_str()).collect::<Vec<_>>(), ["a.jpg", "sub/b.png"]);
    let c = cam::read(&out.join("cams/00000001_cam.txt")).unwrap();
    assert_eq!(c.depth_line, vec![1.0, 1.0, 11.0, 21.0]);
    assert!(!out.join("cams/00000002_cam.txt").exists());

    // Re-importing replaces an earlier import; any other folder is refused and left alone.
    import(&sparse, &images, &out, &ImportOptions::default()).unwrap();
    assert!(out.join("cams/00000002_cam.txt").is_file());
    let precious = tmp.path().join("root/photos");
    std::fs::create_dir_all(&precious).unwrap();
    std::fs::write(precious.join("keep.txt"), "x").unwrap();
    let err = import(&sparse, &images, &precious, &ImportOptions::default()).unwrap_err().to_string();
    assert!(err.contains("is not an earlier import"), "{err}");
    assert!(precious.join("keep.txt").is_file());
    let leftovers: Vec<_> =
        std::fs::read_dir(tmp.path().join("root")).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(leftovers.len(), 2, "no temporary folder left behind: {leftovers:?}");

    // A camera with distortion: the message says to undistort.
    std::fs::write(sparse.join("cameras.txt"), "1 SIMPLE_RADIAL 8 6 10 4 3 0.01\n2 SIMPLE_PINHOLE 8 6 9 4 3\n")
        .unwrap();
    let err = import(&sparse, &images, &tmp.path().join("root/t"), &ImportOptions::default()).unwrap_err().to_string();
    assert!(err.contains("SIMPLE_RADIAL") && err.contains("colmap image_undistorter"), "{err}");
    write_text_model(&sparse);
    // Images of another size than the model's cameras.
    crate::formats::image::write_rgb(&images.join("c.jpg"), &ImageF32::new(3, 7, 8, 0.0)).unwrap();
    let err = import(&sparse, &images, &tmp.path().join("root/t"), &ImportOptions::default()).unwrap_err().to_string();
    assert!(err.contains("c.jpg: size 8×7") && err.contains("8×6, the size of camera 1"), "{err}");
    std::fs::remove_file(images.join("c.jpg")).unwrap();
    let err = import(&sparse, &images, &tmp.path().join("root/t"), &ImportOptions::default()).unwrap_err().to_string();
    assert!(err.contains("c.jpg not found") && err.contains("--images must be the folder"), "{err}");
    assert!(!tmp.path().join("root/t").exists());

    for (bad, want) in [("0,1", "0 < MIN < MAX"), ("3,2", "MIN,MAX"), ("a", "auto")] {
        assert!(bad.parse::<DepthRangeChoice>().unwrap_err().to_string().contains(want));
    }
    let bad = |o: ImportOptions| import(&sparse, &images, &tmp.path().join("root/u"), &o).unwrap_err().to_string();
    assert!(bad(ImportOptions { num_depths: 1, ..Default::default() }).contains("--num-depths 1"));
    assert!(bad(ImportOptions { max_views: Some(1), ..Default::default() }).contains("at least 2 views"));
    assert!(bad(ImportOptions { interval_scale: 0.0, ..Default::default() }).contains("--interval-scale"));
}

#[test]
fn the_depth_rule_and_view_spacing_by_hand() {
    // 200 depths 1 … 200: index ⌊2⌋ = 3 and ⌊198⌋ = 199 → 0.75 · 3, 1.25 · 199.
    let z: Vec<f64> = (1..=200).rev().map(f64::from).collect();
    assert_eq!(robust_depth_range(&z), Some((2.25, 248.75)));
    assert_eq!(robust_depth_range(&[4.0]), Some((3.0, 5.0)));
    assert_eq!(robust_depth_range(&[-1.0, 0.0]), None);
    assert_eq!(evenly_spaced(10, 4), vec![0, 3, 6, 9]);
    assert_eq!(evenly_spaced(5, 2), vec![0, 4]);
    assert_eq!(evenly_spaced(3, 10), vec![0, 1, 2]);
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
        let p = Path::new("x");
        let _ = binary::parse_cameras(&bytes, p);
        let _ = binary::parse_images(&bytes, p);
        let _ = binary::parse_points3d(&bytes, p);
        let text = String::from_utf8_lossy(&bytes);
        let _ = text::parse_cameras(&text, p);
        let _ = text::parse_images(&text, p);
        let _ = text::parse_points3d(&text, p);
    }

    #[test]
    fn flipped_bytes_of_a_valid_file_never_panic(at in 0usize..400, byte in any::<u8>()) {
        let p = Path::new("x");
        for mut b in [cameras_bin(), images_bin(), points3d_bin()] {
            let i = at % b.len();
            b[i] = byte;
            let _ = binary::parse_cameras(&b, p);
            let _ = binary::parse_images(&b, p);
            let _ = binary::parse_points3d(&b, p);
        }
    }
}
