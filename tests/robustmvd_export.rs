//! Table III's input: `tools/export_robustmvd.py` writes RobustMVD test samples in the scene layout, and
//! `m2depth eval-depth` on them gives RobustMVD's numbers.
//!
//! Always (a Python with NumPy: `M2DEPTH_PYTHON`, then `tools/.venv/bin/python`, then `python3`; without one the
//! tests print `SKIPPED:`, or fail under `M2DEPTH_REQUIRE_TOOLS=1`, since `.ci/run` installs NumPy): three
//! fabricated samples in rmvd's sample-dict format go through the exporter's `export_samples` (no rmvd needed,
//! `tools/robustmvd_reference.py synthetic`); the written cams, pair files, depth maps and images are checked
//! against values computed here by hand, the scene loader reads them back, eval-depth's abs-rel and τ on a
//! perturbed prediction equal RobustMVD's formulas in NumPy, and broken samples and foreign folders are refused.
//!
//! With RobustMVD (`M2DEPTH_ROBUSTMVD` = a checkout of github.com/lmb-freiburg/robustmvd, and a Python that imports
//! it: `M2DEPTH_ROBUSTMVD_PYTHON`, else the one above): for KITTI, DTU and Tanks and Temples, small files are
//! fabricated at the paths rmvd's own sample lists name, the exporter's command line reads them through rmvd's
//! dataset classes, and eval-depth's abs-rel and τ equal `rmvd.eval.metrics` on the same prediction. Without it
//! that test prints `SKIPPED:` with the reason, even under `M2DEPTH_REQUIRE_TOOLS=1` (`.ci/run` does not install
//! RobustMVD: `common::test_tools::Tool::RobustMvd`).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::test_tools::{Tool, skip_or_fail};
use data::formats::{cam, pair, pfm};
use data::{DatasetConfig, DatasetKind, MvsDataset};

mod support;
use support::TempDir;

const BIN: &str = env!("CARGO_BIN_EXE_m2depth");
/// The synthetic export's scale (rmvd's metres to millimetres).
const SCALE: f64 = 1000.0;

fn python_with(modules: &str, first: Option<PathBuf>) -> Option<PathBuf> {
    let mut candidates: Vec<PathBuf> = first.into_iter().collect();
    if let Some(p) = std::env::var_os("M2DEPTH_PYTHON").filter(|p| !p.is_empty()) {
        candidates.push(PathBuf::from(p));
    }
    candidates.push(support::repo_root().join("tools/.venv/bin/python"));
    candidates.push(PathBuf::from("python3"));
    candidates.into_iter().find(|py| {
        Command::new(py).args(["-c", &format!("import {modules}")]).output().is_ok_and(|o| o.status.success())
    })
}

fn numpy_python(test: &str) -> Option<PathBuf> {
    let py = python_with("numpy", None);
    if py.is_none() {
        skip_or_fail(
            Tool::PythonNumpy,
            &format!("robustmvd_export::{test}"),
            "no Python with numpy (set M2DEPTH_PYTHON)",
        );
    }
    py
}

fn tool(name: &str) -> String {
    support::repo_root().join("tools").join(name).to_str().unwrap().to_string()
}

fn output(program: &Path, args: &[&str]) -> Output {
    Command::new(program).args(args).output().unwrap_or_else(|e| panic!("run {}: {e}", program.display()))
}

fn run(program: &Path, args: &[&str]) -> String {
    let out = output(program, args);
    assert!(
        out.status.success(),
        "{} {args:?} failed:\n{}{}",
        program.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn concat<'a>(parts: &[&[&'a str]]) -> Vec<&'a str> {
    parts.concat()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `synthetic` export into `dir/root`, predictions into `dir/pred`, RobustMVD's numbers into `dir/expected.json`.
fn synthetic(py: &Path, dir: &Path, extra: &[&str]) -> Output {
    let (root, pred, exp) = (dir.join("root"), dir.join("pred"), dir.join("expected.json"));
    let mut args = vec![tool("robustmvd_reference.py"), "synthetic".into()];
    for (flag, p) in [("--root", &root), ("--pred", &pred), ("--expected", &exp)] {
        args.push(flag.into());
        args.push(s(p).into());
    }
    args.extend(extra.iter().map(ToString::to_string));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    output(py, &args)
}

fn close(got: f64, want: f64, tol: f64, what: &str) {
    assert!((got - want).abs() <= tol, "{what}: {got}, expected {want} (±{tol})");
}

/// The fabricated samples of `robustmvd_reference.py` (scene name, views, key view, H, W), computed again here.
const SAMPLES: [(&str, usize, usize, usize, usize); 3] =
    [("scanA_key000002", 5, 2, 48, 64), ("kittiB_key11", 3, 1, 40, 56), ("sample0002", 2, 0, 48, 64)];

fn hand_depth(x: usize, y: usize) -> f64 {
    let invalid = (x + 2 * y).is_multiple_of(11) || [(5, 0), (7, 1), (9, 2)].contains(&(x, y));
    if invalid { 0.0 } else { 1.0 + 0.05 * x as f64 + 0.03 * y as f64 }
}

#[test]
fn exported_scenes_hold_the_samples_cameras_pairs_depth_and_images() {
    let Some(py) = numpy_python("exported_scenes_hold_the_samples_cameras_pairs_depth_and_images") else { return };
    let tmp = TempDir::new("rmvd-files");
    let out = synthetic(&py, tmp.path(), &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let root = tmp.path().join("root");
    assert_eq!(
        std::fs::read_to_string(root.join("scenes.txt")).unwrap(),
        "scanA_key000002\nkittiB_key11\nsample0002\n"
    );
    let export = json(&root.join("robustmvd_export.json"));
    assert_eq!(export["scale"].as_f64(), Some(SCALE), "{export}");
    for (scene, views, key, h, w) in SAMPLES {
        let dir = root.join(scene);
        // Pair file: the key view is the one reference, the others follow by |index − key|, ties to the lower.
        let pairs = pair::read(&dir.join("pair.txt")).unwrap();
        assert_eq!(pairs.entries.len(), 1, "{scene}");
        assert_eq!(pairs.entries[0].ref_view, key, "{scene}");
        let mut want: Vec<usize> = (0..views).filter(|&v| v != key).collect();
        want.sort_by_key(|&v| v.abs_diff(key));
        assert_eq!(pairs.entries[0].sources_without_self(), want, "{scene}");
        if scene == "scanA_key000002" {
            assert_eq!(want, [1, 3, 0, 4]);
        }
        // Depth range: given (0.9, 5.0) m, or rmvd's min and max of the valid ground truth (1.03 at (0, 1), 4.92
        // at (55, 39)), times the scale; every view's cam carries it.
        let (lo, hi) = match scene {
            "scanA_key000002" => (0.9, 5.0),
            "kittiB_key11" => (1.03, 4.92),
            _ => (0.5, 6.0),
        };
        for v in 0..views {
            let path = dir.join("cams").join(format!("{v:08}_cam.txt"));
            let c = cam::read(&path).unwrap();
            // E = the pose: rotation about y by 0.1 (v − key), t = (0.1 (v − key), 0.01 v, −0.02 v) m, scaled.
            let a = 0.1 * (v as f64 - key as f64);
            let (sn, cs) = a.sin_cos();
            let e = [
                [cs, 0.0, sn, 0.1 * (v as f64 - key as f64) * SCALE],
                [0.0, 1.0, 0.0, 0.01 * v as f64 * SCALE],
                [-sn, 0.0, cs, -0.02 * v as f64 * SCALE],
                [0.0, 0.0, 0.0, 1.0],
            ];
            for r in 0..4 {
                for col in 0..4 {
                    // float32 samples: 1e-7 relative on the rotation, ~1e-6 m · 1000 on the translation.
                    let tol = if col == 3 { 1e-4 } else { 1e-7 };
                    close(c.extrinsics[(r, col)], e[r][col], tol, &format!("{} E[{r},{col}]", path.display()));
                }
            }
            let k = [[60.0 + v as f64, 0.0, 31.5], [0.0, 61.0 + v as f64, 23.5], [0.0, 0.0, 1.0]];
            for r in 0..3 {
                for col in 0..3 {
                    assert_eq!(c.intrinsics[(r, col)], k[r][col], "{} K[{r},{col}]", path.display());
                }
            }
            assert_eq!(c.depth_line.len(), 2, "{}", path.display());
            close(c.depth_line[0], lo * SCALE, 1e-4, &format!("{} depth min", path.display()));
            close(c.depth_line[1], hi * SCALE, 1e-3, &format!("{} depth max", path.display()));
            // Image: round((7x + 5y + 40c + v) mod 256 + 0.3).
            let img = image::open(dir.join("images").join(format!("{v:08}.png"))).unwrap().to_rgb8();
            assert_eq!((img.width() as usize, img.height() as usize), (w, h));
            for (x, y, px) in img.enumerate_pixels() {
                for c in 0..3 {
                    let want = ((7 * x + 5 * y + 40 * c as u32 + v as u32) % 256) as u8;
                    assert_eq!(px.0[c], want, "{scene} view {v} ({x}, {y}) channel {c}");
                }
            }
        }
        // Ground truth of the key view only, scaled, 0 where rmvd has none (0, NaN, −3, inf in the sample).
        let d = pfm::read_depth(&dir.join("depths").join(format!("{key:08}.pfm"))).unwrap();
        assert_eq!((d.width, d.height), (w, h));
        let files: Vec<_> = std::fs::read_dir(dir.join("depths")).unwrap().collect();
        assert_eq!(files.len(), 1, "{scene}: one ground-truth map");
        for y in 0..h {
            for x in 0..w {
                let want = hand_depth(x, y) * SCALE;
                close(d.data[y * w + x] as f64, want, 1e-6 * want.max(1.0), &format!("{scene} depth ({x}, {y})"));
            }
        }
        let info = json(&dir.join("robustmvd.json"));
        assert_eq!(info["key_view"].as_u64(), Some(key as u64), "{info}");
    }
    // The scene loader reads the export as meant: one sample per scene, the key view as the reference with the
    // pair file's sources, the range as (min, max), the ground truth at the stored size.
    let mut cfg = DatasetConfig::new(DatasetKind::Scene, &root);
    cfg.views = 2;
    let ds = MvsDataset::open(cfg).unwrap();
    assert_eq!(ds.entries().len(), 3);
    for (scene, views, key, h, w) in SAMPLES {
        let i = ds.entries().iter().position(|e| ds.scans()[e.scan].name == scene).expect("the scene is a sample");
        let entry = &ds.entries()[i];
        let mut want: Vec<usize> = (0..views).filter(|&v| v != key).collect();
        want.sort_by_key(|&v| v.abs_diff(key));
        assert_eq!((entry.ref_view, &entry.sources), (key, &want), "{scene}");
        let sample = ds.load(i).unwrap();
        assert_eq!((sample.src_views.len(), sample.depth_scale), (1, 1.0));
        let gt = &sample.depth_gt.as_ref().expect("ground truth")[3];
        assert_eq!((gt.width, gt.height), (w, h));
        let (lo, hi) = match scene {
            "scanA_key000002" => (900.0, 5000.0),
            "kittiB_key11" => (1030.0, 4920.0),
            _ => (500.0, 6000.0),
        };
        close(sample.depth_min as f64, lo, 1e-3, &format!("{scene} depth_min"));
        close(sample.depth_max as f64, hi, 1e-3, &format!("{scene} depth_max"));
    }
}

fn eval_depth(depths: &Path, root: &Path, out: &Path) -> serde_json::Value {
    run(
        Path::new(BIN),
        &["eval-depth", "--depths", s(depths), "--dataset", "scene", "--root", s(root), "--out", s(out)],
    );
    json(out)
}

/// eval-depth's `final` row against the oracle's (`mean` over scenes, or one scene's numbers).
fn compare(ours: &serde_json::Value, rmvd: &serde_json::Value, views: u64, what: &str) {
    let m = &ours["metrics"]["final"];
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{what}: no `{k}` in {v}"));
    println!(
        "{what}: m2depth absrel {:.8} inlier_1.03 {:.8}; RobustMVD m_rel_ae {:.8} thresh_inliers(1.03) {:.8}",
        f(m, "absrel"),
        f(m, "inlier_1.03"),
        f(rmvd, "absrel"),
        f(rmvd, "inliers103")
    );
    // f32 maps in both; the two sides divide by the scale in a different order: ~1e-7 of the values.
    close(f(m, "absrel"), f(rmvd, "absrel"), 1e-5, &format!("{what}: absrel"));
    close(f(m, "inlier_1.03"), f(rmvd, "inliers103"), 1e-5, &format!("{what}: inlier_1.03"));
    assert_eq!(ours["views"]["final"].as_u64(), Some(views), "{what}: {ours}");
}

#[test]
fn eval_depth_on_an_export_equals_robustmvds_formulas() {
    let Some(py) = numpy_python("eval_depth_on_an_export_equals_robustmvds_formulas") else { return };
    let tmp = TempDir::new("rmvd-metrics");
    let out = synthetic(&py, tmp.path(), &[]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (root, pred) = (tmp.path().join("root"), tmp.path().join("pred"));
    let expected = json(&tmp.path().join("expected.json"));
    let ours = eval_depth(&pred, &root, &tmp.path().join("all.json"));
    compare(&ours, &expected["mean"], 3, "synthetic, mean of 3 scenes");
    for (scene, ..) in SAMPLES {
        let ours = eval_depth(&pred.join(scene), &root, &tmp.path().join(format!("{scene}.json")));
        compare(&ours, &expected["scenes"][scene], 1, scene);
    }
    // The prediction is a real test: neither exact nor hopeless, and the scenes differ.
    let a = expected["mean"]["absrel"].as_f64().unwrap();
    assert!(a > 1.0 && a < 10.0, "{expected}");
}

#[test]
fn broken_samples_and_foreign_folders_are_refused() {
    let Some(py) = numpy_python("broken_samples_and_foreign_folders_are_refused") else { return };
    let tmp = TempDir::new("rmvd-refusals");
    let sample = "synthetic.robustmvd.mvd sample 0 (scanA/key000002)";
    for (case, says) in [
        ("depth-shape", "depth of shape (1, 40, 64) does not match key view 2's image (1, 48, 64)"),
        ("key-out-of-range", "keyview_idx 5 is not a view index 0..4"),
        ("pose-not-rigid", "view 3: pose's 3 x 3 block is not a rotation"),
        ("images-0-1", "view 0: image values 0.00117647 .. 1.00118 look like 0 .. 1"),
        ("range-inverted", "depth range 5.0 .. 0.9: needs 0 < min < max"),
        ("one-view", "1 view(s): multi-view stereo needs the key view and at least one source"),
        ("missing-poses", "no `poses`"),
    ] {
        let dir = tmp.path().join(case);
        let out = synthetic(&py, &dir, &["--case", case]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{case}: {stderr}");
        assert!(stderr.contains(sample) && stderr.contains(says), "{case}: {stderr}");
        // Nothing half-written: the root holds neither a scene nor a partial folder.
        let left: Vec<String> = std::fs::read_dir(dir.join("root"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(left.is_empty(), "{case}: left {left:?}");
    }
    // A non-empty folder that is not an export of the tool is left as it is.
    let foreign = tmp.path().join("foreign");
    std::fs::create_dir_all(foreign.join("root")).unwrap();
    std::fs::write(foreign.join("root/notes.txt"), "mine").unwrap();
    let out = synthetic(&py, &foreign, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("not an export of this tool"), "{stderr}");
    assert_eq!(std::fs::read_dir(foreign.join("root")).unwrap().count(), 1);
    assert_eq!(std::fs::read_to_string(foreign.join("root/notes.txt")).unwrap(), "mine");
    // An earlier export: its scenes are replaced only with --overwrite; a folder of the same name that is not one
    // of ours never.
    let own = tmp.path().join("own");
    assert!(synthetic(&py, &own, &[]).status.success());
    let out = synthetic(&py, &own, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("scanA_key000002: exists (an earlier export); --overwrite replaces it"), "{stderr}");
    let out = synthetic(&py, &own, &["--overwrite"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_file(own.join("root/kittiB_key11/robustmvd.json")).unwrap();
    let out = synthetic(&py, &own, &["--overwrite"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("kittiB_key11: exists and is not a scene of this tool"), "{stderr}");
    assert!(own.join("root/kittiB_key11/pair.txt").is_file());
    let partial =
        std::fs::read_dir(own.join("root")).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().starts_with('.'));
    assert!(!partial, "a partial folder was left");
}

#[test]
fn with_robustmvd_eval_depth_equals_its_metrics_on_kitti_dtu_and_tanks_and_temples() {
    const TEST: &str =
        "robustmvd_export::with_robustmvd_eval_depth_equals_its_metrics_on_kitti_dtu_and_tanks_and_temples";
    let Some(rmvd) = std::env::var_os("M2DEPTH_ROBUSTMVD").filter(|p| !p.is_empty()).map(PathBuf::from) else {
        skip_or_fail(
            Tool::RobustMvd,
            TEST,
            "M2DEPTH_ROBUSTMVD is not set (a checkout of github.com/lmb-freiburg/robustmvd)",
        );
        return;
    };
    let first = std::env::var_os("M2DEPTH_ROBUSTMVD_PYTHON").filter(|p| !p.is_empty()).map(PathBuf::from);
    let Some(py) = python_with("numpy", first) else {
        skip_or_fail(Tool::RobustMvd, TEST, "no Python with numpy (M2DEPTH_ROBUSTMVD_PYTHON)");
        return;
    };
    let probe = output(&py, &[&tool("robustmvd_reference.py"), "rmvd-probe", "--rmvd", s(&rmvd)]);
    if !probe.status.success() {
        let why = format!(
            "{} cannot import rmvd from {}: {}",
            py.display(),
            rmvd.display(),
            String::from_utf8_lossy(&probe.stdout).trim()
        );
        skip_or_fail(Tool::RobustMvd, TEST, &why);
        return;
    }
    let tmp = TempDir::new("rmvd-real");
    let reference = tool("robustmvd_reference.py");
    for (name, samples, scale, key, first_sources) in [
        ("kitti.robustmvd.mvd", "0,1,2", 1.0, 10, [9, 11, 8, 12]),
        ("dtu.robustmvd.mvd", "0,1,5", 1000.0, 0, [1, 2, 3, 4]),
        ("tanks_and_temples.robustmvd.mvd", "0,1,2", 1.0, 0, [1, 2, 3, 4]),
    ] {
        let dir = tmp.path().join(name);
        let (data, root, pred, exp) = (dir.join("data"), dir.join("root"), dir.join("pred"), dir.join("expected.json"));
        let common = ["--rmvd", s(&rmvd), "--dataset", name, "--data-root", s(&data)];
        run(&py, &concat(&[&[&reference, "rmvd-fabricate"], &common, &["--samples", samples]]));
        let scale_s = scale.to_string();
        let exporter = tool("export_robustmvd.py");
        let export_args = ["--samples", samples, "--scale", &scale_s, "--out", s(&root)];
        run(&py, &concat(&[&[&exporter], &common, &export_args]));
        let score_args = ["--export", s(&root), "--pred", s(&pred), "--expected", s(&exp)];
        run(&py, &concat(&[&[&reference, "rmvd-score"], &common, &score_args]));
        let expected = json(&exp);
        // The export against rmvd's own sample: poses and intrinsics as written (shortest round trip), depth and
        // range times the scale in f32, images rounded.
        let check = &expected["export_check"];
        for (k, tol) in [("pose", 1e-9 * scale), ("intrinsics", 0.0), ("depth", 1e-6), ("range", 1e-12), ("image", 0.0)]
        {
            let v = check[k].as_f64().unwrap();
            assert!(v <= tol, "{name}: exported {k} differs from rmvd's by {v}: {check}");
        }
        for (scene, o) in expected["orders"].as_object().unwrap() {
            assert_eq!(o["ref"].as_u64(), Some(key), "{name} {scene}: {o}");
            assert_eq!(o["key"].as_u64(), Some(key), "{name} {scene}: {o}");
            let src: Vec<u64> = o["sources"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
            assert_eq!(&src[..4], &first_sources, "{name} {scene}: {o}");
            assert_eq!(src.len(), if name.starts_with("kitti") { 20 } else { 10 }, "{name} {scene}: {o}");
        }
        let ours = eval_depth(&pred, &root, &dir.join("ours.json"));
        let n = expected["count"].as_u64().unwrap();
        assert_eq!(n, 3, "{expected}");
        compare(&ours, &expected["mean"], n, name);
    }
}
