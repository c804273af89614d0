//! `m2depth eval-cloud --protocol dtu` against an independent implementation of the DTU protocol
//! (`tools/dtu_eval_reference.py`, NumPy and SciPy's `cKDTree`), on a synthetic scan in the official folder layout
//! that the same script writes: a bumpy sphere on a ground patch (both in the STL cloud, the ground below the
//! plane), an observation mask with an unobserved slab, and a reconstruction with noise, a hole, outliers near and
//! far, points outside the bounding box's patch, and reconstructed ground.
//!
//! The Python needs numpy and scipy: `M2DEPTH_PYTHON` first, then `tools/.venv/bin/python`, then `python3`; without
//! any, the test prints a line starting with `SKIPPED:` and passes, and fails under `M2DEPTH_REQUIRE_TOOLS=1`
//! (`.ci/run` installs NumPy and SciPy: `common::test_tools`).

use std::path::{Path, PathBuf};
use std::process::Command;

use common::test_tools::{Tool, skip_or_fail};

mod support;
use support::TempDir;

const BIN: &str = env!("CARGO_BIN_EXE_m2depth");

fn workspace_root() -> PathBuf {
    support::manifest_dir().join("../..")
}

/// The first of the candidate interpreters that imports numpy and scipy.
fn find_python() -> Option<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(p) = std::env::var_os("M2DEPTH_PYTHON").filter(|p| !p.is_empty()) {
        candidates.push(PathBuf::from(p));
    }
    candidates.push(workspace_root().join("tools/.venv/bin/python"));
    candidates.push(PathBuf::from("python3"));
    candidates
        .into_iter()
        .find(|py| Command::new(py).args(["-c", "import numpy, scipy"]).output().is_ok_and(|out| out.status.success()))
}

fn run(program: &Path, args: &[&str]) -> String {
    let out = Command::new(program).args(args).output().unwrap_or_else(|e| panic!("run {}: {e}", program.display()));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{} {args:?} failed:\n{stderr}", program.display());
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn eval_cloud_agrees_with_the_reference_implementation() {
    let Some(python) = find_python() else {
        let why = "no Python with numpy and scipy (set M2DEPTH_PYTHON)";
        skip_or_fail(Tool::PythonNumpyScipy, "dtu_protocol_crosscheck", why);
        return;
    };
    let script = workspace_root().join("tools/dtu_eval_reference.py");
    let script = script.to_str().unwrap();
    let tmp = TempDir::new("dtu-crosscheck");
    let root = tmp.path().join("dtu");
    let root_s = root.to_str().unwrap();
    run(&python, &[script, "make-scan", "--out", root_s, "--seed", "7"]);
    let clouds = root.join("clouds");
    let reference_path = tmp.path().join("reference.json");
    run(
        &python,
        &[
            script,
            "score",
            "--dtu-root",
            root_s,
            "--cloud",
            clouds.join("scan1.ply").to_str().unwrap(),
            "--json",
            reference_path.to_str().unwrap(),
        ],
    );
    let ours_path = tmp.path().join("ours.json");
    run(
        Path::new(BIN),
        &[
            "eval-cloud",
            "--protocol",
            "dtu",
            "--clouds",
            clouds.to_str().unwrap(),
            "--dtu-root",
            root_s,
            "--out",
            ours_path.to_str().unwrap(),
        ],
    );
    let reference = json(&reference_path);
    let ours_report = json(&ours_path);
    let ours = &ours_report["scans"][0];
    assert_eq!(ours["scan"].as_str(), Some("scan1"));
    let f = |v: &serde_json::Value, key: &str| v[key].as_f64().unwrap_or_else(|| panic!("no `{key}` in {v}"));
    let n = |v: &serde_json::Value, key: &str| v[key].as_u64().unwrap_or_else(|| panic!("no `{key}` in {v}"));
    for key in ["accuracy", "completeness", "overall"] {
        let (a, b) = (f(ours, key), f(&reference, key));
        println!("{key}: m2depth {a:.6} mm, reference {b:.6} mm");
        assert!(
            (a - b).abs() <= 0.01 * b.abs(),
            "{key}: m2depth {a}, reference {b}\nours: {ours}\nreference: {reference}"
        );
    }
    // The point counts of each step: the same files, the same selections (the thinning could differ on a pair at
    // exactly 0.2 mm, as f32 and f64 distances may round it differently: allow 0.1 %).
    for key in ["points", "gt_points", "gt_points_total"] {
        assert_eq!(n(ours, key), n(&reference, key), "{key}\nours: {ours}\nreference: {reference}");
    }
    for key in ["points_downsampled", "points_in_bbox", "points_in_mask"] {
        let (a, b) = (n(ours, key) as f64, n(&reference, key) as f64);
        assert!((a - b).abs() <= 1e-3 * b, "{key}: m2depth {a}, reference {b}");
    }
    // The scan exercises every step: thinning, the crop, the mask and the plane each remove points.
    assert!(n(&reference, "points_downsampled") < n(&reference, "points"), "{reference}");
    assert!(n(&reference, "points_in_bbox") < n(&reference, "points_downsampled"), "{reference}");
    assert!(n(&reference, "points_in_mask") < n(&reference, "points_in_bbox"), "{reference}");
    assert!(n(&reference, "gt_points") < n(&reference, "gt_points_total"), "{reference}");
    // And it tells the protocol from the old error (accuracy against the STL points above the plane only): the
    // reconstructed ground is accurate against the whole STL cloud and far from the sphere above the plane.
    let (acc, old) = (f(&reference, "accuracy"), f(&reference, "accuracy_above_plane_gt"));
    println!("accuracy against the STL above the plane only (the old error): {old:.6} mm");
    assert!((old - acc).abs() > 0.2 * acc, "accuracy {acc}, against the STL above the plane {old}");
}
