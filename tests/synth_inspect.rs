//! End-to-end: `trainer synth` writes each layout, `trainer inspect --json` reads it back; inspect on the real
//! fixture cams; bad input makes both commands exit non-zero with the offending file named.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

mod support;
use support::scratch;

fn trainer(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer")).args(args).output().expect("run trainer")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn fixtures() -> PathBuf {
    support::manifest_dir().join("../../tests/fixtures")
}

fn json_lines(o: &Output) -> Vec<Value> {
    assert!(o.status.success(), "stderr: {}", stderr(o));
    stdout(o).lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn synth(layout: &str, out: &Path, views: &str, size: &str) {
    let o = trainer(&[
        "synth",
        "--layout",
        layout,
        "--out",
        out.to_str().unwrap(),
        "--scenes",
        "2",
        "--views",
        views,
        "--size",
        size,
        "--seed",
        "3",
    ]);
    assert!(o.status.success(), "synth {layout}: {}", stderr(&o));
    assert!(stdout(&o).contains("wrote 2 scene(s)"), "{}", stdout(&o));
}

#[test]
fn synthetic_dtu_training_layout_inspects() {
    let dir = scratch("dtu");
    synth("dtu", &dir, "5", "64x80");
    for f in [
        "Cameras/pair.txt",
        "Cameras/train/00000004_cam.txt",
        "Cameras/00000004_cam.txt",
        "Rectified/scan2_train/rect_005_6_r5000.png",
        "Depths/scan1_train/depth_map_0004.pfm",
        "Depths_raw/scan2/depth_map_0004.pfm",
        "Depths_raw/scan2/depth_visual_0004.png",
        "mono_priors/scan1/00000004.pfm",
        "scans.txt",
        "synth.json",
    ] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let o = trainer(&[
        "inspect",
        "--dataset",
        "dtu",
        "--root",
        dir.to_str().unwrap(),
        "--list",
        dir.join("scans.txt").to_str().unwrap(),
        "--views",
        "3",
        "--json",
    ]);
    let samples = json_lines(&o);
    assert_eq!(samples.len(), 2 * 5 * 7, "2 scans × 5 references × 7 lights");
    let s = &samples[0];
    assert_eq!((s["scan"].as_str(), s["ref_view"].as_u64(), s["light"].as_u64()), (Some("scan1"), Some(0), Some(0)));
    assert_eq!(s["src_views"].as_array().unwrap().len(), 2);
    // Intrinsics as in the file: the training cams are at 1/4 of the 80×64 images.
    let cam = std::fs::read_to_string(dir.join("Cameras/train/00000000_cam.txt")).unwrap();
    let fx: f64 = cam.lines().nth(7).unwrap().split_whitespace().next().unwrap().parse().unwrap();
    assert_eq!(s["intrinsics"][0][0].as_f64(), Some(fx));
    assert!(fx * 4.0 > 80.0 && fx < 80.0);
    assert_eq!(s["image_size"], serde_json::json!([80, 64]));
    assert!(s["depth_min"].as_f64().unwrap() > 0.0 && s["depth_max"].as_f64() > s["depth_min"].as_f64());
    assert!(s["depth_path"].as_str().unwrap().ends_with("Depths_raw/scan1/depth_map_0000.pfm"));
    assert!(s["image_paths"][0].as_str().unwrap().ends_with("Rectified/scan1_train/rect_001_0_r5000.png"));
    assert_eq!(s["extrinsics"][3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn synthetic_scene_and_blendedmvs_layouts_inspect() {
    let dir = scratch("scene");
    synth("dtu-test", &dir.join("dtu-test"), "4", "48x64");
    synth("blendedmvs", &dir.join("bmvs"), "4", "48x64");
    for (kind, root) in [("dtu-test", "dtu-test"), ("tnt", "dtu-test"), ("scene", "dtu-test"), ("blendedmvs", "bmvs")] {
        let root = dir.join(root);
        let o = trainer(&["inspect", "--dataset", kind, "--root", root.to_str().unwrap(), "--views", "3", "--json"]);
        let samples = json_lines(&o);
        assert_eq!(samples.len(), 2 * 4, "{kind}");
        assert!(samples.iter().all(|s| s["light"].is_null() && s["depth_path"].is_string()));
        if kind == "blendedmvs" {
            // Four-value depth lines; the per-scan factor makes the first reference's depth_min 100.
            let s = &samples[0];
            assert!((s["depth_min"].as_f64().unwrap() * s["depth_scale"].as_f64().unwrap() - 100.0).abs() < 1e-6);
            assert!(s["num_hypotheses"].as_u64() == Some(128));
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The real DTU `cams_1` fixture cameras in the scene layout, with small stand-in images.
fn fixture_scene(dir: &Path) -> PathBuf {
    let scan = dir.join("scan1");
    std::fs::create_dir_all(scan.join("cams")).unwrap();
    std::fs::create_dir_all(scan.join("images")).unwrap();
    let src = fixtures().join("dtu/test-cams");
    for v in 0..49 {
        let name = format!("{v:08}_cam.txt");
        std::fs::copy(src.join(&name), scan.join("cams").join(&name)).unwrap();
        image::RgbImage::new(16, 12).save(scan.join("images").join(format!("{v:08}.png"))).unwrap();
    }
    std::fs::copy(src.join("pair.txt"), scan.join("pair.txt")).unwrap();
    scan
}

#[test]
fn inspect_reads_the_real_dtu_cams() {
    let dir = scratch("fixture");
    fixture_scene(&dir);
    let o = trainer(&["inspect", "--dataset", "dtu-test", "--root", dir.to_str().unwrap(), "--json"]);
    let samples = json_lines(&o);
    assert_eq!(samples.len(), 49);
    let s = &samples[0];
    assert_eq!(s["src_views"], serde_json::json!([10, 1, 9, 12]));
    assert_eq!(s["extrinsics"][0], serde_json::json!([0.970263, 0.00747983, 0.241939, -191.02]));
    assert_eq!((s["intrinsics"][0][0].as_f64(), s["intrinsics"][1][1].as_f64()), (Some(2892.33), Some(2883.18)));
    assert_eq!((s["intrinsics"][0][2].as_f64(), s["intrinsics"][1][2].as_f64()), (Some(823.205), Some(619.071)));
    assert_eq!((s["depth_min"].as_f64(), s["depth_max"].as_f64()), (Some(425.0), Some(935.0)));
    assert!(s["depth_path"].is_null());
    // The per-dataset override: reading the same line as (min, interval).
    let o = trainer(&[
        "inspect",
        "--dataset",
        "dtu-test",
        "--root",
        dir.to_str().unwrap(),
        "--json",
        "--depth-line",
        "min-interval",
    ]);
    let max = json_lines(&o)[0]["depth_max"].as_f64().unwrap();
    assert!((max - (425.0 + 935.0 * 1.06 * 192.0)).abs() < 1e-6, "{max}");
    // Human-readable listing.
    let o = trainer(&["inspect", "--dataset", "dtu-test", "--root", dir.to_str().unwrap()]);
    assert!(o.status.success() && stdout(&o).starts_with("scan1 ref    0 src [10, 1, 9, 12]"), "{}", stdout(&o));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_exits_non_zero_naming_the_file() {
    let dir = scratch("bad");
    let scan = fixture_scene(&dir);
    let root = dir.to_str().unwrap();
    let inspect = |extra: &[&str]| {
        let mut args = vec!["inspect", "--dataset", "dtu-test", "--root", root, "--json"];
        args.extend_from_slice(extra);
        trainer(&args)
    };
    let fails_naming = |o: Output, what: &str| {
        assert!(!o.status.success(), "expected failure naming {what}");
        assert!(stderr(&o).contains(what), "stderr lacks {what}: {}", stderr(&o));
    };

    let cam = scan.join("cams/00000012_cam.txt");
    let good = std::fs::read_to_string(&cam).unwrap();
    std::fs::write(&cam, good.replace("0.0 0.0 1.0", "0.0 zero 1.0")).unwrap();
    fails_naming(inspect(&[]), "00000012_cam.txt: line");
    std::fs::write(&cam, good.lines().take(6).collect::<Vec<_>>().join("\n")).unwrap();
    fails_naming(inspect(&[]), "00000012_cam.txt: ends before the \"intrinsic\" line");
    std::fs::write(&cam, &good).unwrap();

    let img = scan.join("images/00000009.png");
    std::fs::write(&img, b"\x89PNG\r\n\x1a\ngarbage").unwrap();
    fails_naming(inspect(&[]), "00000009.png");
    // A truncated PNG: its header is intact, its pixel data is not.
    let mut noisy = image::RgbImage::new(16, 12);
    for (i, p) in noisy.pixels_mut().enumerate() {
        *p = image::Rgb([(i * 37 % 256) as u8, (i * 91 % 256) as u8, (i * 13 % 256) as u8]);
    }
    noisy.save(&img).unwrap();
    assert!(inspect(&[]).status.success(), "the intact image inspects");
    let bytes = std::fs::read(&img).unwrap();
    std::fs::write(&img, &bytes[..bytes.len() / 2]).unwrap();
    fails_naming(inspect(&[]), "00000009.png");
    std::fs::remove_file(&img).unwrap();
    fails_naming(inspect(&[]), "scan1/pair.txt: view 9 is listed but");
    image::RgbImage::new(16, 12).save(&img).unwrap();

    let pair = scan.join("pair.txt");
    let good_pair = std::fs::read_to_string(&pair).unwrap();
    std::fs::write(&pair, good_pair.replacen("49", "50", 1)).unwrap();
    fails_naming(inspect(&[]), "pair.txt: declares 50 reference views but ends after 49");
    std::fs::write(&pair, &good_pair).unwrap();

    let list = dir.join("empty.txt");
    std::fs::write(&list, "").unwrap();
    fails_naming(inspect(&["--list", list.to_str().unwrap()]), "empty.txt: the list is empty");
    fails_naming(inspect(&["--list", dir.join("absent.txt").to_str().unwrap()]), "absent.txt");

    let depth = scan.join("depths/00000000.pfm");
    std::fs::create_dir_all(depth.parent().unwrap()).unwrap();
    std::fs::write(&depth, b"Pf\n16 12\n-1.0\n\0\0").unwrap();
    fails_naming(inspect(&[]), "00000000.pfm");
    std::fs::remove_file(&depth).unwrap();

    // The DTU training layout without Depths_raw.
    let o = trainer(&["inspect", "--dataset", "dtu", "--root", root]);
    fails_naming(o, "Depths_raw");
    // Bad synth arguments.
    let o = trainer(&["synth", "--layout", "dtu", "--out", root, "--size", "60x80"]);
    fails_naming(o, "multiples of 8");
    let o = trainer(&["synth", "--layout", "kitti", "--out", root]);
    fails_naming(o, "unknown layout");
    assert!(inspect(&[]).status.success(), "the repaired scene inspects again");
    std::fs::remove_dir_all(&dir).ok();
}
