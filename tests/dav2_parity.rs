//! Parity of the burn Depth Anything V2 with the official PyTorch code (paper §III), on the fixtures that
//! `tools/dav2_parity.py` makes with the official implementation and random weights:
//! `tests/fixtures/dav2/` (small config, committed) and `tools/out/` (full `vits`, generated on demand).
//! Acceptance bar: relative L2 error ≤ 1e-4 for the depth map and each intermediate block output.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use burn::config::Config;
use burn::module::Module;
use burn::store::{ModuleStore, PytorchStore};
use burn::tensor::{Device, Tensor, TensorData};
use common::test_tools::Tool;
use model::dfm::preprocess::{infer_image, resize_cubic_cv2};
use model::dfm::weights::{official_key, parameter_paths};
use model::dfm::{DepthAnything, DepthAnythingConfig, DfmError, WeightsLayout, load_weights};
use safetensors::{Dtype, SafeTensors};

const TOLERANCE: f64 = 1e-4;

mod support;

fn fixtures() -> PathBuf {
    support::dav2_fixtures()
}

fn devices() -> Vec<Device> {
    support::cpu_devices()
}

/// The small config of `tools/dav2_parity.py`: embed 24, 12 blocks, 2 heads, DPT features 16,
/// out_channels [8, 16, 24, 32], read from the JSON the script writes (the format `m2depth mono` takes).
fn small_config() -> DepthAnythingConfig {
    let config = DepthAnythingConfig::load(fixtures().join("small_model_config.json")).unwrap();
    assert_eq!(config.encoder.embed_dim, 24);
    assert_eq!(config.head.out_channels, [8, 16, 24, 32]);
    config
}

/// Tensors of a safetensors file as (shape, f64 values).
struct Io(Vec<u8>);

impl Io {
    fn open(path: &Path) -> Self {
        Io(std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
    }

    fn get(&self, name: &str) -> (Vec<usize>, Vec<f64>) {
        let st = SafeTensors::deserialize(&self.0).unwrap();
        let t = st.tensor(name).unwrap_or_else(|e| panic!("fixture tensor {name}: {e}"));
        let vals = match t.dtype() {
            Dtype::F32 => t.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap()) as f64).collect(),
            Dtype::F64 => t.data().chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect(),
            other => panic!("fixture tensor {name}: dtype {other:?}"),
        };
        (t.shape().to_vec(), vals)
    }

    fn tensor<const D: usize>(&self, name: &str, device: &Device) -> Tensor<D> {
        let (shape, vals) = self.get(name);
        let vals: Vec<f32> = vals.into_iter().map(|v| v as f32).collect();
        Tensor::from_data(TensorData::new(vals, shape), device)
    }
}

fn rel_l2(got: &[f32], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "length");
    let num: f64 = got.iter().zip(want).map(|(g, w)| (*g as f64 - w).powi(2)).sum();
    let den: f64 = want.iter().map(|w| w * w).sum();
    (num / den).sqrt()
}

fn assert_close<const D: usize>(what: &str, got: Tensor<D>, want: &(Vec<usize>, Vec<f64>)) {
    let dims: Vec<usize> = got.dims().into_iter().filter(|&d| d != 1).collect();
    let want_dims: Vec<usize> = want.0.iter().copied().filter(|&d| d != 1).collect();
    assert_eq!(dims, want_dims, "{what}: shape");
    let got: Vec<f32> = got.to_data().convert::<f32>().try_to_vec().unwrap();
    let err = rel_l2(&got, &want.1);
    assert!(err <= TOLERANCE, "{what}: relative L2 error {err:.3e} > {TOLERANCE:e}");
    eprintln!("{what}: relative L2 {err:.2e}");
}

fn load_small(file: &str, device: &Device) -> DepthAnything {
    let path = fixtures().join(file);
    let (model, report) = load_weights(small_config().init(device), &path).unwrap();
    assert!(report.missing.is_empty(), "missing: {:?}", report.missing);
    assert!(report.unused.is_empty(), "unused: {:?}", report.unused);
    assert_eq!(report.applied, 239);
    model
}

fn check_cases(model: &DepthAnything, io: &Io, cases: &[&str], device: &Device, label: &str) {
    for case in cases {
        let x = io.tensor::<4>(&format!("{case}.input"), device);
        let (tokens, depth) = model.forward_with_tokens(x);
        assert_eq!(tokens.layers.len(), 4);
        for (i, layer) in tokens.layers.into_iter().enumerate() {
            assert_close(&format!("{label} {case}.layer{i}"), layer, &io.get(&format!("{case}.layer{i}")));
        }
        assert_close(&format!("{label} {case}.depth"), depth, &io.get(&format!("{case}.depth")));
    }
}

#[test]
fn small_official_checkpoint_matches_pytorch() {
    let io = Io::open(&fixtures().join("small_io.safetensors"));
    for device in devices() {
        let model = load_small("small.pth", &device);
        check_cases(&model, &io, &["a", "b"], &device, &format!("official {device:?}"));
    }
}

#[test]
fn small_hugging_face_checkpoint_matches_pytorch() {
    let io = Io::open(&fixtures().join("small_io.safetensors"));
    for device in devices() {
        let path = fixtures().join("small_hf.safetensors");
        let (_, report) = load_weights(small_config().init(&device), &path).unwrap();
        assert_eq!(report.layout, WeightsLayout::HuggingFace);
        let model = load_small("small_hf.safetensors", &device);
        check_cases(&model, &io, &["a", "b"], &device, &format!("HF {device:?}"));
    }
}

#[test]
fn official_infer_image_path_matches_pytorch() {
    // `infer_image(raw, 518)` on a 40×57 image: cv2 cubic resize to 518×742, normalise, predict, resize back.
    let io = Io::open(&fixtures().join("small_io.safetensors"));
    let (shape, bgr) = io.get("infer.raw");
    let (h, w) = (shape[0], shape[1]);
    let rgb: Vec<u8> = bgr.chunks_exact(3).flat_map(|p| [p[2] as u8, p[1] as u8, p[0] as u8]).collect();
    for device in devices() {
        let model = load_small("small.pth", &device);
        let depth = infer_image(&model, &rgb, h, w, 518).unwrap();
        assert_close(&format!("infer_image {device:?}"), depth, &io.get("infer.depth"));
    }
}

#[test]
fn cubic_resize_matches_opencv() {
    let io = Io::open(&fixtures().join("small_io.safetensors"));
    for k in 0..3 {
        let (s, src) = io.get(&format!("cubic{k}.src"));
        let (d, want) = io.get(&format!("cubic{k}.dst"));
        let got = resize_cubic_cv2(&src, s[0], s[1], s[2], d[0], d[1]);
        let max_err = got.iter().zip(&want).map(|(g, w)| (g - w).abs()).fold(0.0, f64::max);
        assert!(max_err < 1e-6, "cubic case {k} ({:?} → {:?}): max abs error {max_err:e}", s, d);
    }
}

#[test]
fn vits_preset_has_the_official_parameter_count_and_key_names() {
    let model = DepthAnythingConfig::vits().init(&Device::flex());
    assert_eq!(model.num_params(), 24_785_089);
    // The official checkpoint's 239 names: the small fixture was saved from the official class with the same
    // key layout as `vits` (only the widths differ).
    let mut store = PytorchStore::from_file(fixtures().join("small.pth")).map_indices_contiguous(false);
    let official: BTreeSet<String> = store.keys().unwrap().into_iter().collect();
    let ours: BTreeSet<String> = parameter_paths(&model).iter().map(|(name, _)| official_key(name)).collect();
    assert_eq!(official.len(), 239);
    assert_eq!(ours, official);
}

#[test]
fn full_vits_matches_pytorch_when_generated() {
    let dir = support::repo_root().join("tools/out");
    let (weights, io) = (dir.join("vits.pth"), dir.join("vits_io.safetensors"));
    if !weights.is_file() || !io.is_file() {
        // Not one `.ci/run` makes (it needs PyTorch and the official code): skips even under M2DEPTH_REQUIRE_TOOLS.
        let why = format!("{} or {} not found", weights.display(), io.display());
        common::test_tools::skip_or_fail(
            Tool::Dav2VitsFixture,
            "dav2_parity::full_vits_matches_pytorch_when_generated",
            &why,
        );
        return;
    }
    let io = Io::open(&io);
    for device in devices() {
        let (model, report) = load_weights(DepthAnythingConfig::vits().init(&device), &weights).unwrap();
        report.require_complete(&weights).unwrap();
        assert!(report.unused.is_empty() && report.applied == 239, "{report:?}");
        check_cases(&model, &io, &["a"], &device, &format!("vits {device:?}"));
    }
}

#[test]
fn weight_file_errors_name_the_file_and_tensor() {
    let device = Device::flex();
    let missing = fixtures().join("no_such_weights.pth");
    assert_eq!(
        load_weights(small_config().init(&device), &missing).unwrap_err(),
        DfmError::WeightsNotFound { path: missing }
    );

    let dir = std::env::temp_dir().join(format!("dav2-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let corrupt = dir.join("corrupt.pth");
    std::fs::write(&corrupt, b"this is not a zip archive").unwrap();
    let err = load_weights(small_config().init(&device), &corrupt).unwrap_err();
    assert!(matches!(err, DfmError::WeightsRead { .. }), "{err:?}");
    let corrupt_st = dir.join("corrupt.safetensors");
    std::fs::write(&corrupt_st, [0xffu8; 16]).unwrap();
    let err = load_weights(small_config().init(&device), &corrupt_st).unwrap_err();
    assert!(matches!(err, DfmError::WeightsRead { .. }), "{err:?}");
    let txt = dir.join("weights.txt");
    std::fs::write(&txt, b"x").unwrap();
    assert!(matches!(load_weights(small_config().init(&device), &txt), Err(DfmError::WeightsFormat { .. })));

    // The small checkpoint into a model with other widths: the first mismatching tensor, with both shapes.
    let other = DepthAnythingConfig::small(24, 2, 8, [8, 16, 24, 32]).init(&device);
    let err = load_weights(other, fixtures().join("small.pth")).unwrap_err();
    let msg = err.to_string();
    match err {
        DfmError::ShapeMismatch { key, found, expected, .. } => {
            assert!(key.starts_with("depth_head.scratch."), "{key}");
            assert_ne!(found, expected);
            for part in [key, format!("{found:?}"), format!("{expected:?}"), "small.pth".into()] {
                assert!(msg.contains(&part), "`{msg}` does not name {part}");
            }
        }
        other => panic!("expected a shape mismatch, got {other:?}"),
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn missing_and_unused_tensors_are_reported() {
    // The HF fixture without `head.conv3.bias` and one of the q/k/v of block 4, plus a stray tensor.
    let bytes = std::fs::read(fixtures().join("small_hf.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let drop = ["head.conv3.bias", "backbone.encoder.layer.4.attention.attention.key.weight"];
    let mut kept: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        st.tensors().into_iter().filter(|(n, _)| !drop.contains(&n.as_str())).collect();
    let junk = [0u8; 8];
    kept.push(("junk.weight".into(), safetensors::tensor::TensorView::new(Dtype::F32, vec![2], &junk).unwrap()));
    let dir = std::env::temp_dir().join(format!("dav2-partial-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("partial.safetensors");
    std::fs::write(&path, safetensors::serialize(kept, None).unwrap()).unwrap();

    let (_, report) = load_weights(small_config().init(&Device::flex()), &path).unwrap();
    assert_eq!(report.layout, WeightsLayout::HuggingFace);
    assert_eq!(
        report.missing,
        vec!["depth_head.scratch.output_conv2.2.bias".to_string(), "pretrained.blocks.4.attn.qkv.weight".to_string()]
    );
    assert_eq!(
        report.unused,
        vec![
            "backbone.encoder.layer.4.attention.attention.query.weight".to_string(),
            "backbone.encoder.layer.4.attention.attention.value.weight".to_string(),
            "junk.weight".to_string(),
        ]
    );
    let err = report.require_complete(&path).unwrap_err();
    assert!(err.to_string().contains("output_conv2.2.bias"), "{err}");
    // What the file holds instead is named too (a file of another network shows at once).
    assert!(err.to_string().contains("lacks 2 tensor(s) of the network"), "{err}");
    assert!(err.to_string().contains("instead it holds 3 tensor(s) the network has no place for"), "{err}");
    assert!(err.to_string().contains("`junk.weight`"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
