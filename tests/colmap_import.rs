//! `m2depth import-colmap` with the real COLMAP: the README's "Run on your own photos" commands, taken from the
//! README itself and run as written (COLMAP's CPU SfM, undistortion, import, `infer`, `fuse`) on the images of a
//! synthetic scene, whose exact cameras, depths and pairs then judge the import:
//!
//! - cameras: after the similarity transform COLMAP cannot know (Umeyama on the camera centres), every rotation
//!   within 1° and every centre within 1 % of the scene size (the largest distance between two true centres);
//! - depth ranges: each view's range, scaled by the same similarity, brackets ≥ 99 % of its true depths;
//! - pairs: each view's first source is among the three best of the generator's own pair file (MVSNet's score on
//!   the exact geometry);
//! - the binary model and its text form by COLMAP's own `model_converter` read to the same model and import to the
//!   same files.
//!
//! Needs `colmap` on the PATH (Debian's `colmap` package; `.ci/run` installs it when it can); without it the test
//! prints a line starting with `SKIPPED:` and passes, except under `M2DEPTH_REQUIRE_TOOLS=1` (which `.ci/run` sets),
//! where it fails (`common::test_tools`). The second test needs no COLMAP: it writes the generator's exact cameras
//! and sampled surface points as a COLMAP text model, and checks that `import-colmap` gives back the exact cameras
//! and that `infer` and `fuse` run on the result.

use std::path::{Path, PathBuf};
use std::process::Command;

use burn::config::Config;
use common::test_tools::{Tool, skip_or_fail};
use data::formats::colmap::{self, ModelFormat};
use data::formats::{cam, pair, pfm};
use data::synth::{SynthConfig, SynthLayout, generate};
use geometry::Camera;
use model::M2DepthConfig;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

mod support;
use support::TempDir;

const BIN: &str = env!("CARGO_BIN_EXE_m2depth");
/// The synthetic scene COLMAP reconstructs: views and stored size (about 15 s of CPU SfM on 2 cores).
const VIEWS: usize = 10;
const SIZE: [usize; 2] = [192, 256];
/// The scene name the README's commands use.
const SCENE: &str = "myscene";

fn colmap_available() -> bool {
    Command::new("colmap").arg("help").output().is_ok_and(|o| o.status.success())
}

/// The README's own-photos commands: the `sh` block after the marker comment, with `cargo run … m2depth --`
/// replaced by this build's binary.
fn readme_commands() -> String {
    let readme = std::fs::read_to_string(support::manifest_dir().join("../../README.md")).unwrap();
    let marker = "<!-- own-photos commands: run as written by tests/colmap_import.rs -->";
    let after = &readme[readme.find(marker).expect("the README marks its own-photos commands") + marker.len()..];
    let start = after.find("```sh\n").expect("a sh block after the marker") + "```sh\n".len();
    let block = &after[start..start + after[start..].find("```").expect("the block ends")];
    assert!(block.contains("import-colmap") && block.contains("colmap mapper"), "{block}");
    block.replace("cargo run --release -p eval --bin m2depth --", "\"$M2DEPTH\"")
}

/// A network with random weights and a small DFM (so that the default `--mono-prior dfm` runs fast), exported as
/// `trainer export` writes one.
fn export_checkpoint(dir: &Path) -> PathBuf {
    let fixtures = support::dav2_fixtures();
    let small = model::dfm::DepthAnythingConfig::load(fixtures.join("small_model_config.json")).unwrap();
    support::export_checkpoint(dir, &M2DepthConfig::new().with_side_view_attention(None).with_dfm(Some(small)))
}

/// Umeyama (1991): s, R, t minimising Σ |s·R·aᵢ + t − bᵢ|².
fn umeyama(a: &[Point3<f64>], b: &[Point3<f64>]) -> (f64, Matrix3<f64>, Vector3<f64>) {
    let n = a.len() as f64;
    let ma = a.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mb = b.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let var_a = a.iter().map(|p| (p.coords - ma).norm_squared()).sum::<f64>() / n;
    let cov = a.iter().zip(b).map(|(p, q)| (q.coords - mb) * (p.coords - ma).transpose()).sum::<Matrix3<f64>>() / n;
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u.unwrap(), svd.v_t.unwrap());
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * v_t;
    let s = (svd.singular_values.component_mul(&d.diagonal())).sum() / var_a;
    (s, r, mb - s * r * ma)
}

fn rotation_deg(r: &Matrix3<f64>) -> f64 {
    ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn camera(path: &Path) -> Camera {
    cam::read(path).unwrap().camera(path).unwrap()
}

#[test]
fn readme_own_photos_commands_run_through_real_colmap_and_recover_the_synthetic_cameras() {
    if !colmap_available() {
        skip_or_fail(Tool::Colmap, "colmap_import", "`colmap` is not on the PATH, or `colmap help` failed");
        return;
    }
    let tmp = TempDir::new("colmap");
    let synth = tmp.path().join("synth");
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, VIEWS, SIZE, 3), &synth).unwrap();
    let gt = synth.join("scan1");
    let work = tmp.path().join("work");
    std::fs::create_dir_all(&work).unwrap();
    let model = export_checkpoint(tmp.path());

    let script = readme_commands();
    let out = Command::new("bash")
        .args(["-euo", "pipefail", "-c", &script])
        .env("PHOTOS", gt.join("images"))
        .env("WORK", &work)
        .env("MODEL", &model)
        .env("M2DEPTH", BIN)
        .current_dir(tmp.path())
        .output()
        .unwrap();
    let log = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the README's commands failed:\n{script}\n{log}");

    // fuse wrote a PLY that reads back.
    let ply = eval::ply::read_ply(&work.join(format!("{SCENE}.ply"))).unwrap();
    assert!(ply.colors.is_some(), "a coloured cloud");
    let scene = work.join("scenes").join(SCENE);
    let infer_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(work.join("pred/infer.json")).unwrap()).unwrap();
    assert_eq!(infer_json["views"].as_u64(), Some(VIEWS as u64), "every view a reference: {infer_json}");
    eprintln!("infer: {} s for {VIEWS} views; the cloud has {} points", infer_json["seconds_total"], ply.points.len());

    // Our ids → the generator's (COLMAP's image names are the generator's files, {id:08}.jpg).
    let names = std::fs::read_to_string(scene.join("names.txt")).unwrap();
    let gt_id: Vec<usize> =
        names.lines().map(|l| l.split_once(' ').unwrap().1.trim_end_matches(".jpg").parse().unwrap()).collect();
    assert_eq!(gt_id.len(), VIEWS, "COLMAP registered every view:\n{log}");
    let ours: Vec<Camera> = (0..VIEWS).map(|v| camera(&scene.join(format!("cams/{v:08}_cam.txt")))).collect();
    let truth: Vec<Camera> = gt_id.iter().map(|g| camera(&gt.join(format!("cams/{g:08}_cam.txt")))).collect();

    // Cameras after the similarity transform.
    let (c_ours, c_true): (Vec<_>, Vec<_>) = ours.iter().zip(&truth).map(|(a, b)| (a.center(), b.center())).unzip();
    let (s, r, t) = umeyama(&c_ours, &c_true);
    let size = c_true.iter().flat_map(|a| c_true.iter().map(move |b| (a - b).norm())).fold(0.0, f64::max);
    for v in 0..VIEWS {
        let r_ours = ours[v].extrinsics.fixed_view::<3, 3>(0, 0) * r.transpose();
        let r_true = truth[v].extrinsics.fixed_view::<3, 3>(0, 0).into_owned();
        let angle = rotation_deg(&(r_true.transpose() * r_ours));
        let centre_err = (s * r * c_ours[v].coords + t - c_true[v].coords).norm() / size;
        eprintln!("view {v}: rotation error {angle:.4}°, centre error {:.4} % of {size:.1} mm", 100.0 * centre_err);
        assert!(angle < 1.0, "view {v}: rotation error {angle}°");
        assert!(centre_err < 0.01, "view {v}: centre error {} % of the scene size", 100.0 * centre_err);
    }

    // COLMAP's pixel convention, seen on the mapper's own camera (before undistortion): its principal point is
    // the image centre W/2, H/2 (not refined by default), which is the generator's (W − 1)/2, (H − 1)/2 in ours.
    let mapped = colmap::read_model(&work.join("sparse/0")).unwrap();
    let c = mapped.cameras.values().next().unwrap();
    assert_eq!((c.model.name(), c.params[1] - 0.5, c.params[2] - 0.5), ("SIMPLE_RADIAL", truth[0].cx(), truth[0].cy()));

    // Depth ranges, in the generator's units (× s), bracket the true depths.
    for v in 0..VIEWS {
        let line = cam::read(&scene.join(format!("cams/{v:08}_cam.txt"))).unwrap().depth_line;
        let (lo, hi) = (line[0] * s, line[3] * s);
        let depth = pfm::read_depth(&gt.join(format!("depths/{:08}.pfm", gt_id[v]))).unwrap();
        let valid: Vec<f64> = depth.data.iter().filter(|d| **d > 0.0).map(|&d| f64::from(d)).collect();
        let inside = valid.iter().filter(|&&d| lo <= d && d <= hi).count() as f64 / valid.len() as f64;
        eprintln!("view {v}: range {lo:.1} … {hi:.1} mm holds {:.2} % of the true depths", 100.0 * inside);
        assert!(inside >= 0.99, "view {v}: {lo} … {hi} holds {} % of the true depths", 100.0 * inside);
    }

    // Pairs. (1) Against MVSNet's score evaluated here on the true geometry: the true centres, COLMAP's points
    // moved into the true frame by the similarity, two views sharing a point when its track (points3D, not the
    // images' observations the importer reads) holds both. Each view's first source is among the three best.
    let sparse = work.join("dense/sparse");
    let bin = colmap::read_model_as(&sparse, ModelFormat::Binary).unwrap();
    let colmap_id: Vec<u32> = names
        .lines()
        .map(|l| {
            let name = l.split_once(' ').unwrap().1;
            bin.images.values().find(|im| im.name == name).unwrap().id
        })
        .collect();
    let weight = |theta: f64| {
        let sigma: f64 = if theta <= 5.0 { 1.0 } else { 10.0 };
        (-(theta - 5.0).powi(2) / (2.0 * sigma * sigma)).exp()
    };
    let mut true_scores = vec![vec![0.0; VIEWS]; VIEWS];
    for p in bin.points.values() {
        let x = s * r * Vector3::from(p.xyz) + t;
        let seen: Vec<usize> = (0..VIEWS).filter(|&v| p.track.iter().any(|&(im, _)| im == colmap_id[v])).collect();
        for &i in &seen {
            for &j in seen.iter().filter(|&&j| j != i) {
                let (a, b) = (c_true[i].coords - x, c_true[j].coords - x);
                true_scores[i][j] += weight((a.dot(&b) / (a.norm() * b.norm())).clamp(-1.0, 1.0).acos().to_degrees());
            }
        }
    }
    let ours_pairs = pair::read(&scene.join("pair.txt")).unwrap();
    let generator_pairs = pair::read(&gt.join("pair.txt")).unwrap();
    for e in &ours_pairs.entries {
        let (v, first) = (e.ref_view, e.sources[0].0);
        let mut ranked: Vec<usize> = (0..VIEWS).filter(|&j| j != v).collect();
        ranked.sort_by(|&a, &b| true_scores[v][b].total_cmp(&true_scores[v][a]));
        assert!(
            ranked[..3].contains(&first),
            "view {v}: first source {first}, best three on the true geometry {:?}",
            &ranked[..3]
        );
        // (2) Against the generator's own pair file (MVSNet's score over samples of the exact depth maps, which
        // weighs the textureless and the cross-row overlaps more than SIFT's points do): the generator scores our
        // first source within 20 % of its best.
        let g = generator_pairs.entries.iter().find(|g| g.ref_view == gt_id[v]).unwrap();
        let of_first = g.sources.iter().find(|s| s.0 == gt_id[first]).map_or(0.0, |s| s.1);
        eprintln!(
            "view {v}: first source {first} (true-geometry best three {:?}; generator's best {:?}, ours ({}) scored \
             {of_first} of {})",
            &ranked[..3],
            g.sources.iter().take(3).map(|s| s.0).collect::<Vec<_>>(),
            gt_id[first],
            g.sources[0].1
        );
        assert!(
            of_first >= 0.8 * g.sources[0].1,
            "view {v}: the generator scores our first source {of_first}, its best {}",
            g.sources[0].1
        );
    }

    // COLMAP's own text form of the same model: the same model, the same import.
    let txt = tmp.path().join("txt");
    std::fs::create_dir_all(&txt).unwrap();
    let conv = Command::new("colmap")
        .args(["model_converter", "--input_path", sparse.to_str().unwrap(), "--output_path", txt.to_str().unwrap()])
        .args(["--output_type", "TXT"])
        .output()
        .unwrap();
    assert!(conv.status.success(), "{}", String::from_utf8_lossy(&conv.stderr));
    let text = colmap::read_model(&txt).unwrap();
    assert_eq!(colmap::detect_format(&txt).unwrap(), ModelFormat::Text);
    assert_eq!((bin.images.len(), bin.points.len()), (text.images.len(), text.points.len()));
    assert_eq!(bin, text, "COLMAP writes 17 significant digits: the text form is exact");
    let from_text = tmp.path().join("scenes2").join(SCENE);
    let images = work.join("dense/images");
    let opts = colmap::import::ImportOptions::default();
    colmap::import::import(&txt, &images, &from_text, &opts).unwrap();
    for f in ["pair.txt", "names.txt", "cams/00000000_cam.txt", &format!("cams/{:08}_cam.txt", VIEWS - 1)] {
        assert_eq!(std::fs::read(scene.join(f)).unwrap(), std::fs::read(from_text.join(f)).unwrap(), "{f}");
    }
}

fn m2depth(args: &[&str]) -> String {
    let out = Command::new(BIN).args(args).output().expect("run m2depth");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "m2depth {args:?} failed:\n{stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The generator's scene `gt` as a COLMAP text model in `dir`: its exact cameras (COLMAP's pixel centres at
/// +0.5), its images named `{id:08}.jpg`, and surface points sampled from each view's exact depth every `stride`
/// pixels, observed by every view where the point is visible (inside the image, depth agreeing to 1 %).
fn write_exact_model(gt: &Path, views: usize, stride: usize, dir: &Path) {
    let cams: Vec<Camera> = (0..views).map(|v| camera(&gt.join(format!("cams/{v:08}_cam.txt")))).collect();
    let depths: Vec<_> = (0..views).map(|v| pfm::read_depth(&gt.join(format!("depths/{v:08}.pfm"))).unwrap()).collect();
    let (w, h) = (depths[0].width, depths[0].height);
    let mut points = String::new();
    let mut observations: Vec<Vec<String>> = vec![Vec::new(); views];
    let mut id = 0;
    for v in 0..views {
        for y in (stride / 2..h).step_by(stride) {
            for x in (stride / 2..w).step_by(stride) {
                let d = f64::from(depths[v].at(x, y));
                if d <= 0.0 {
                    continue;
                }
                let p = cams[v].unproject(x as f64, y as f64, d);
                let mut track = String::new();
                for j in 0..views {
                    let Some((uv, z)) = cams[j].project(&p) else { continue };
                    let (px, py) = (uv.x.round(), uv.y.round());
                    if px < 0.0 || py < 0.0 || px >= w as f64 || py >= h as f64 {
                        continue;
                    }
                    let dj = f64::from(depths[j].at(px as usize, py as usize));
                    if ((dj - z) / z).abs() < 0.01 {
                        track += &format!(" {} {}", j + 1, observations[j].len());
                        observations[j].push(format!("{} {} {id}", uv.x + 0.5, uv.y + 0.5));
                    }
                }
                points += &format!("{id} {} {} {} 128 128 128 0.5{track}\n", p.x, p.y, p.z);
                id += 1;
            }
        }
    }
    let k = cams[0].intrinsics;
    std::fs::create_dir_all(dir).unwrap();
    let cameras = format!("1 PINHOLE {w} {h} {} {} {} {}\n", k[(0, 0)], k[(1, 1)], k[(0, 2)] + 0.5, k[(1, 2)] + 0.5);
    std::fs::write(dir.join("cameras.txt"), cameras).unwrap();
    let mut images = String::from("# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
    for (v, c) in cams.iter().enumerate() {
        let r = Rotation3::from_matrix_unchecked(c.extrinsics.fixed_view::<3, 3>(0, 0).into_owned());
        let q = UnitQuaternion::from_rotation_matrix(&r);
        let t = c.extrinsics.fixed_view::<3, 1>(0, 3);
        images += &format!("{} {} {} {} {} {} {} {} 1 {v:08}.jpg\n", v + 1, q.w, q.i, q.j, q.k, t[0], t[1], t[2]);
        images += &(observations[v].join(" ") + "\n");
    }
    std::fs::write(dir.join("images.txt"), images).unwrap();
    std::fs::write(dir.join("points3D.txt"), points).unwrap();
}

#[test]
fn import_colmap_of_an_exact_model_gives_back_the_exact_cameras_and_feeds_infer_and_fuse() {
    const N: usize = 4;
    let tmp = TempDir::new("colmap-exact");
    let synth = tmp.path().join("synth");
    generate(&SynthConfig::new(SynthLayout::DtuTest, 1, N, [64, 128], 9), &synth).unwrap();
    let gt = synth.join("scan1");
    let sparse = tmp.path().join("sparse");
    write_exact_model(&gt, N, 8, &sparse);
    let root = tmp.path().join("scenes");
    let scene = root.join("exact");
    let stdout = m2depth(&[
        "import-colmap",
        "--sparse",
        sparse.to_str().unwrap(),
        "--images",
        gt.join("images").to_str().unwrap(),
        "--out",
        scene.to_str().unwrap(),
    ]);
    assert!(stdout.starts_with(&format!("imported {N} of {N} registered images (text model")), "{stdout}");
    for v in 0..N {
        let (ours, truth) =
            (camera(&scene.join(format!("cams/{v:08}_cam.txt"))), camera(&gt.join(format!("cams/{v:08}_cam.txt"))));
        assert!((ours.extrinsics - truth.extrinsics).abs().max() < 1e-9, "view {v}: {ours:?} vs {truth:?}");
        assert_eq!(ours.intrinsics, truth.intrinsics, "view {v}: K back in our pixel convention");
        // The sampled points are on the surface: the range brackets every exact depth but a few at the edges.
        let line = cam::read(&scene.join(format!("cams/{v:08}_cam.txt"))).unwrap().depth_line;
        let depth = pfm::read_depth(&gt.join(format!("depths/{v:08}.pfm"))).unwrap();
        let valid: Vec<f32> = depth.data.iter().copied().filter(|d| *d > 0.0).collect();
        let inside = valid.iter().filter(|&&d| line[0] <= f64::from(d) && f64::from(d) <= line[3]).count();
        assert!(inside as f64 >= 0.99 * valid.len() as f64, "view {v}: {line:?}");
        assert_eq!(
            std::fs::read(scene.join(format!("images/{v:08}.jpg"))).unwrap(),
            std::fs::read(gt.join(format!("images/{v:08}.jpg"))).unwrap()
        );
    }
    let pairs = pair::read(&scene.join("pair.txt")).unwrap();
    assert!(pairs.entries.iter().all(|e| e.sources.len() == N - 1), "{pairs:?}");

    // `--dataset scene` feeds infer and fuse.
    let model = export_checkpoint(tmp.path());
    let pred = tmp.path().join("pred");
    let (m, r, p) = (model.to_str().unwrap(), root.to_str().unwrap(), pred.to_str().unwrap());
    let stdout = m2depth(&[
        "infer",
        "--checkpoint",
        m,
        "--dataset",
        "scene",
        "--root",
        r,
        "--out",
        p,
        "--views",
        "3",
        "--iters",
        "1,1,1,1",
        "--max-views",
        "2",
        "--no-png",
    ]);
    assert!(stdout.starts_with("input 64x128 (stored 64x128, scale 1.000"), "{stdout}");
    let ply = tmp.path().join("exact.ply");
    let depths = pred.join("exact");
    m2depth(&[
        "fuse",
        "--depths",
        depths.to_str().unwrap(),
        "--dataset",
        "scene",
        "--root",
        r,
        "--out",
        ply.to_str().unwrap(),
        "--conf",
        "0",
        "--method",
        "geometric",
        "--min-views",
        "0",
    ]);
    let cloud = eval::ply::read_ply(&ply).unwrap();
    assert!(!cloud.points.is_empty(), "with every check off, every predicted pixel is a point");
}
