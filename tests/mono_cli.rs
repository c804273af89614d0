//! `m2depth mono` end to end through the real binary: the small random-weight Depth Anything V2 of
//! `tests/fixtures/dav2/` on a 40×57 PNG must reproduce the official `infer_image` output
//! (`infer_depth.pfm`, written by `tools/dav2_parity.py` from the PyTorch code), and bad inputs must fail clearly.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod support;

fn fixtures() -> PathBuf {
    support::dav2_fixtures()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("m2depth-mono-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn mono(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_m2depth")).arg("mono").args(args).output().unwrap()
}

/// A one-channel PFM as (width, height, rows top to bottom).
fn read_pfm(path: &Path) -> (usize, usize, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap();
    let mut lines = bytes.splitn(4, |&b| b == b'\n');
    assert_eq!(lines.next().unwrap(), b"Pf");
    let dims = String::from_utf8(lines.next().unwrap().to_vec()).unwrap();
    let (w, h) = dims.split_once(' ').unwrap();
    let (w, h): (usize, usize) = (w.parse().unwrap(), h.parse().unwrap());
    let scale: f32 = String::from_utf8(lines.next().unwrap().to_vec()).unwrap().trim().parse().unwrap();
    assert!(scale < 0.0, "little-endian");
    let data: Vec<f32> =
        lines.next().unwrap().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
    assert_eq!(data.len(), w * h);
    let rows: Vec<f32> = data.chunks_exact(w).rev().flatten().copied().collect();
    (w, h, rows)
}

fn path_str(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn mono_reproduces_the_official_infer_image() {
    let dir = scratch("ok");
    let (out, png) = (dir.join("depth.pfm"), dir.join("depth.png"));
    let config = fixtures().join("small_model_config.json");
    for (weights, backend) in [("small.pth", "flex"), ("small_hf.safetensors", "ndarray")] {
        let weights = fixtures().join(weights);
        let image = fixtures().join("infer_raw.png");
        let o = mono(&[
            "--weights",
            path_str(&weights),
            "--image",
            path_str(&image),
            "--out",
            path_str(&out),
            "--png",
            path_str(&png),
            "--backend",
            backend,
            "--model-config",
            path_str(&config),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains("57×40"));
        let (w, h, got) = read_pfm(&out);
        let (_, _, want) = read_pfm(&fixtures().join("infer_depth.pfm"));
        assert_eq!((w, h), (57, 40));
        let num: f64 = got.iter().zip(&want).map(|(g, w)| ((g - w) as f64).powi(2)).sum();
        let den: f64 = want.iter().map(|w| (*w as f64).powi(2)).sum();
        let rel = (num / den).sqrt();
        assert!(rel <= 1e-4, "{backend}: relative L2 {rel:e} against the official infer_image");
        let picture = image::open(&png).unwrap().to_rgb8();
        assert_eq!(picture.dimensions(), (57, 40));
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn mono_fails_clearly_on_bad_inputs() {
    let dir = scratch("bad");
    let out = dir.join("depth.pfm");
    let image = fixtures().join("infer_raw.png");
    let weights = fixtures().join("small.pth");
    let config = fixtures().join("small_model_config.json");

    let missing = dir.join("nothing.pth");
    let o = mono(&["--weights", path_str(&missing), "--image", path_str(&image), "--out", path_str(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("nothing.pth") && err.contains("no such file"), "{err}");

    let corrupt = dir.join("corrupt.safetensors");
    std::fs::write(&corrupt, b"\x08\x00\x00\x00\x00\x00\x00\x00{bad json").unwrap();
    let o = mono(&["--weights", path_str(&corrupt), "--image", path_str(&image), "--out", path_str(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("corrupt.safetensors") && err.contains("cannot read"), "{err}");

    // The small checkpoint into the default vits architecture: a shape mismatch naming the tensor.
    let o = mono(&["--weights", path_str(&weights), "--image", path_str(&image), "--out", path_str(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("shape") && err.contains("small.pth"), "{err}");

    let bad_image = dir.join("broken.png");
    std::fs::write(&bad_image, b"not a png").unwrap();
    let o = mono(&[
        "--weights",
        path_str(&weights),
        "--image",
        path_str(&bad_image),
        "--out",
        path_str(&out),
        "--model-config",
        path_str(&config),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("broken.png"), "{err}");
    assert!(!out.exists(), "no output on failure");
    std::fs::remove_dir_all(&dir).ok();
}
