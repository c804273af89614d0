//! Loading Depth Anything V2 weights (paper §III): the official `depth_anything_v2_vits.pth` layout and the
//! Hugging Face `depth-anything/Depth-Anything-V2-Small-hf` `model.safetensors` layout, from either container.
//!
//! The model's parameter paths map 1:1 onto the official keys (`official_key`), so loading is: read every
//! tensor, rename HF keys to official ones (fusing HF's separate q/k/v into the official qkv), transpose Linear
//! weights (PyTorch `[out, in]` → burn `[in, out]`), apply. Every tensor is accounted for: file tensors the
//! model has no place for are `unused`, model tensors the file lacks are `missing`, and a shape mismatch is an
//! error naming the key and both shapes.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::{ApplyError, ModuleSnapshot, ModuleStore, PytorchStore, SafetensorsStore, bridge};
use burn::tensor::{DType, Tensor, TensorData};

use super::depth_anything::DepthAnything;
use super::error::DfmError;

/// The naming scheme of a weight file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightsLayout {
    /// The official repository's state dict (`pretrained.*`, `depth_head.*`).
    Official,
    /// Hugging Face transformers' `DepthAnythingForDepthEstimation` (`backbone.*`, `neck.*`, `head.*`).
    HuggingFace,
}

/// What a load did with every tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadReport {
    /// The file's layout.
    pub layout: WeightsLayout,
    /// Model tensors written.
    pub applied: usize,
    /// Model tensors (official names) the file does not provide; they keep their initial values.
    pub missing: Vec<String>,
    /// File tensors (file names) the model has no place for.
    pub unused: Vec<String>,
}

impl LoadReport {
    /// Err unless every model tensor was loaded.
    pub fn require_complete(&self, path: &Path) -> Result<(), DfmError> {
        if self.missing.is_empty() {
            Ok(())
        } else {
            Err(DfmError::Incomplete {
                path: path.to_path_buf(),
                missing: self.missing.clone(),
                unused: self.unused.clone(),
            })
        }
    }
}

/// The official checkpoint key of a model parameter path (the inverse is built from the model's own paths).
pub fn official_key(path: &str) -> String {
    let mut key = path
        .replace(".res_conf_unit1.", ".resConfUnit1.")
        .replace(".res_conf_unit2.", ".resConfUnit2.")
        .replace("resize_layers.up4.", "resize_layers.0.")
        .replace("resize_layers.up2.", "resize_layers.1.")
        .replace("resize_layers.down2.", "resize_layers.3.")
        .replace("output_conv2.conv3x3.", "output_conv2.0.")
        .replace("output_conv2.conv1x1.", "output_conv2.2.");
    // burn's LayerNorm names its affine parameters gamma/beta; LayerScale's own `gamma` stays.
    if is_layer_norm(path) {
        if let Some(stem) = key.strip_suffix(".gamma") {
            key = format!("{stem}.weight");
        } else if let Some(stem) = key.strip_suffix(".beta") {
            key = format!("{stem}.bias");
        }
    }
    key
}

fn is_layer_norm(path: &str) -> bool {
    path.starts_with("pretrained.norm.") || path.contains(".norm1.") || path.contains(".norm2.")
}

/// Linear weights are `[out, in]` in PyTorch files and `[in, out]` in burn.
fn is_linear_weight(path: &str) -> bool {
    path.ends_with(".weight") && ["attn.qkv.", "attn.proj.", "mlp.fc1.", "mlp.fc2."].iter().any(|m| path.contains(m))
}

/// Where an HF tensor goes in the official layout.
#[derive(Debug, PartialEq)]
enum HfTarget {
    /// A plain rename.
    Key(String),
    /// Part `part` (0 = q, 1 = k, 2 = v) of the official fused `…attn.qkv.{weight,bias}`.
    Qkv { key: String, part: usize },
}

/// HF name → official name. Accepts both the hub's names (`attention.attention.query`, `attention.output.dense`)
/// and transformers ≥ 5 (`attention.q_proj`, `attention.o_proj`). HF numbers its fusion stages coarse to fine
/// (`fusion_stage.layers.0` = `refinenet4`).
fn hf_to_official(key: &str) -> Option<HfTarget> {
    let parts: Vec<&str> = key.split('.').collect();
    let plain = |s: String| Some(HfTarget::Key(s));
    match parts.as_slice() {
        ["backbone", "embeddings", "cls_token"] => plain("pretrained.cls_token".into()),
        ["backbone", "embeddings", "mask_token"] => plain("pretrained.mask_token".into()),
        ["backbone", "embeddings", "position_embeddings"] => plain("pretrained.pos_embed".into()),
        ["backbone", "embeddings", "patch_embeddings", "projection", p] => {
            plain(format!("pretrained.patch_embed.proj.{p}"))
        }
        ["backbone", "layernorm", p] => plain(format!("pretrained.norm.{p}")),
        ["backbone", "encoder", "layer", i, rest @ ..] => {
            let pre = format!("pretrained.blocks.{i}");
            let qkv = |part: usize, p: &str| Some(HfTarget::Qkv { key: format!("{pre}.attn.qkv.{p}"), part });
            match rest {
                ["attention", "attention", "query", p] | ["attention", "q_proj", p] => qkv(0, p),
                ["attention", "attention", "key", p] | ["attention", "k_proj", p] => qkv(1, p),
                ["attention", "attention", "value", p] | ["attention", "v_proj", p] => qkv(2, p),
                ["attention", "output", "dense", p] | ["attention", "o_proj", p] => {
                    plain(format!("{pre}.attn.proj.{p}"))
                }
                ["layer_scale1", "lambda1"] => plain(format!("{pre}.ls1.gamma")),
                ["layer_scale2", "lambda1"] => plain(format!("{pre}.ls2.gamma")),
                [n @ ("norm1" | "norm2"), p] => plain(format!("{pre}.{n}.{p}")),
                ["mlp", fc @ ("fc1" | "fc2"), p] => plain(format!("{pre}.mlp.{fc}.{p}")),
                _ => None,
            }
        }
        ["neck", "reassemble_stage", "layers", i, "projection", p] => plain(format!("depth_head.projects.{i}.{p}")),
        ["neck", "reassemble_stage", "layers", i, "resize", p] => plain(format!("depth_head.resize_layers.{i}.{p}")),
        ["neck", "convs", i, "weight"] => {
            let level = i.parse::<usize>().ok()? + 1;
            plain(format!("depth_head.scratch.layer{level}_rn.weight"))
        }
        ["neck", "fusion_stage", "layers", j, rest @ ..] => {
            let j = j.parse::<usize>().ok()?;
            let pre = format!("depth_head.scratch.refinenet{}", 4usize.checked_sub(j)?);
            match rest {
                ["projection", p] => plain(format!("{pre}.out_conv.{p}")),
                [unit @ ("residual_layer1" | "residual_layer2"), conv @ ("convolution1" | "convolution2"), p] => {
                    let unit = if *unit == "residual_layer1" { "resConfUnit1" } else { "resConfUnit2" };
                    let conv = if *conv == "convolution1" { "conv1" } else { "conv2" };
                    plain(format!("{pre}.{unit}.{conv}.{p}"))
                }
                _ => None,
            }
        }
        ["head", "conv1", p] => plain(format!("depth_head.scratch.output_conv1.{p}")),
        ["head", "conv2", p] => plain(format!("depth_head.scratch.output_conv2.0.{p}")),
        ["head", "conv3", p] => plain(format!("depth_head.scratch.output_conv2.2.{p}")),
        _ => None,
    }
}

/// Every tensor of a `.pth`/`.pt` or `.safetensors` file, by its name in the file.
fn read_tensors(path: &Path) -> Result<BTreeMap<String, TensorData>, DfmError> {
    if !path.is_file() {
        return Err(DfmError::WeightsNotFound { path: path.to_path_buf() });
    }
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let (format, tensors) = match ext.as_str() {
        "pth" | "pt" => {
            let mut store = PytorchStore::from_file(path).map_indices_contiguous(false);
            ("a PyTorch checkpoint", store.get_all_tensors().cloned().map_err(|e| e.to_string()))
        }
        "safetensors" => {
            let mut store = SafetensorsStore::from_file(path).map_indices_contiguous(false);
            ("safetensors", store.get_all_tensors().cloned().map_err(|e| e.to_string()))
        }
        _ => return Err(DfmError::WeightsFormat { path: path.to_path_buf() }),
    };
    let read_err = |reason: String| DfmError::WeightsRead { path: path.to_path_buf(), format, reason };
    let tensors = tensors.map_err(read_err)?;
    tensors
        .into_iter()
        .map(|(name, t)| {
            let data = bridge::into_data(t).map_err(|e| read_err(format!("tensor `{name}`: {e}")))?;
            Ok((name, data))
        })
        .collect()
}

fn layout_of(keys: &[&String]) -> Option<WeightsLayout> {
    let official = keys.iter().filter(|k| k.starts_with("pretrained.") || k.starts_with("depth_head.")).count();
    let hf =
        keys.iter().filter(|k| k.starts_with("backbone.") || k.starts_with("neck.") || k.starts_with("head.")).count();
    match (official, hf) {
        (0, 0) => None,
        (o, h) if o >= h => Some(WeightsLayout::Official),
        _ => Some(WeightsLayout::HuggingFace),
    }
}

fn to_f32(path: &Path, key: &str, data: TensorData) -> Result<TensorData, DfmError> {
    if data.dtype() == DType::F32 {
        return Ok(data);
    }
    if !data.dtype().is_float() {
        return Err(DfmError::TensorData {
            path: path.to_path_buf(),
            key: key.to_string(),
            reason: format!("dtype {:?} is not a float type", data.dtype()),
        });
    }
    Ok(data.convert_dtype(DType::F32))
}

/// A host tensor `[out, in]` → `[in, out]`.
fn transpose(data: TensorData) -> TensorData {
    let [rows, cols] = [data.shape()[0], data.shape()[1]];
    let v: Vec<f32> = data.try_to_vec().expect("f32 data");
    let mut t = vec![0f32; v.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = v[r * cols + c];
        }
    }
    TensorData::new(t, [cols, rows])
}

/// Path and shape of every float parameter, without initialising lazy ones (unlike `collect`).
struct ParamPaths {
    stack: Vec<String>,
    found: Vec<(String, Vec<usize>)>,
}

impl ModuleVisitor for ParamPaths {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.stack.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.stack.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.found.push((self.stack.join("."), param.lazy_shape().to_vec()));
    }
}

/// Every float parameter of the model as (burn path, shape).
pub fn parameter_paths(model: &DepthAnything) -> Vec<(String, Vec<usize>)> {
    let mut visitor = ParamPaths { stack: Vec::new(), found: Vec::new() };
    model.visit(&mut visitor);
    visitor.found
}

/// Loads a weight file of either layout into `model` (any size whose key layout matches: `vits` or a small
/// config). Shape mismatches are errors; missing and unused tensors are reported (see
/// `LoadReport::require_complete`).
pub fn load_weights(mut model: DepthAnything, path: impl AsRef<Path>) -> Result<(DepthAnything, LoadReport), DfmError> {
    let path = path.as_ref();
    let file = read_tensors(path)?;
    let keys: Vec<&String> = file.keys().collect();
    let layout = layout_of(&keys).ok_or_else(|| DfmError::WeightsLayout {
        path: path.to_path_buf(),
        sample: keys.iter().take(5).map(ToString::to_string).collect(),
    })?;

    // Official key → (file key(s) it came from, data in the official layout).
    let mut unused = Vec::new();
    let mut official: BTreeMap<String, (String, TensorData)> = BTreeMap::new();
    let mut qkv_parts: BTreeMap<String, [Option<(String, TensorData)>; 3]> = BTreeMap::new();
    for (key, data) in file {
        match layout {
            WeightsLayout::Official => {
                official.insert(key.clone(), (key, data));
            }
            WeightsLayout::HuggingFace => match hf_to_official(&key) {
                Some(HfTarget::Key(k)) => {
                    official.insert(k, (key, data));
                }
                Some(HfTarget::Qkv { key: k, part }) => {
                    qkv_parts.entry(k).or_default()[part] = Some((key, data));
                }
                None => unused.push(key),
            },
        }
    }
    for (k, parts) in qkv_parts {
        if parts.iter().all(Option::is_some) {
            let parts = parts.map(Option::unwrap);
            let query_key = parts[0].0.clone();
            official.insert(k, (query_key, fuse_qkv(path, parts)?));
        } else {
            unused.extend(parts.into_iter().flatten().map(|(name, _)| name));
        }
    }

    // The model's own parameter paths, by official key.
    let params: HashMap<String, (String, Vec<usize>)> =
        parameter_paths(&model).into_iter().map(|(name, shape)| (official_key(&name), (name, shape))).collect();

    let mut tensors = Vec::new();
    let mut file_key_of: HashMap<String, (String, bool)> = HashMap::new();
    for (key, (file_key, data)) in official {
        let Some((param, expected)) = params.get(&key) else {
            unused.push(file_key);
            continue;
        };
        let data = to_f32(path, &file_key, data)?;
        let linear = is_linear_weight(param);
        let file_expected: Vec<usize> =
            if linear { expected.iter().rev().copied().collect() } else { expected.clone() };
        if data.shape().to_vec() != file_expected {
            return Err(DfmError::ShapeMismatch {
                path: path.to_path_buf(),
                key: file_key,
                found: data.shape().to_vec(),
                expected: file_expected,
            });
        }
        let data = if linear { transpose(data) } else { data };
        file_key_of.insert(param.clone(), (file_key, linear));
        tensors.push(bridge::from_data(data, param.clone(), None));
    }

    let result = model.apply(tensors, None, None, false);
    if let Some(err) = result.errors.first() {
        // Shapes were checked above; anything left is a dtype or load failure.
        let (param, reason) = match err {
            ApplyError::ShapeMismatch { path: p, expected, found } => {
                (p.clone(), format!("shape {:?}, expected {:?}", found.to_vec(), expected.to_vec()))
            }
            ApplyError::DTypeMismatch { path: p, expected, found } => {
                (p.clone(), format!("dtype {found:?}, expected {expected:?}"))
            }
            ApplyError::AdapterError { path: p, message } | ApplyError::LoadError { path: p, message } => {
                (p.clone(), message.clone())
            }
        };
        let key = file_key_of.get(&param).map(|(k, _)| k.clone()).unwrap_or(param);
        return Err(DfmError::TensorData { path: path.to_path_buf(), key, reason });
    }
    let mut missing: Vec<String> = result.missing.iter().map(|(p, _)| official_key(p)).collect();
    missing.sort();
    unused.sort();
    let report = LoadReport { layout, applied: result.applied.len(), missing, unused };
    Ok((model, report))
}

/// HF q, k, v (`[D, D]` weights or `[D]` biases) → the official fused qkv (`[3D, D]` / `[3D]`, q first).
fn fuse_qkv(path: &Path, parts: [(String, TensorData); 3]) -> Result<TensorData, DfmError> {
    let shape = parts[0].1.shape().to_vec();
    let mut values = Vec::new();
    for (key, data) in parts {
        if data.shape().to_vec() != shape {
            let found = data.shape().to_vec();
            return Err(DfmError::ShapeMismatch { path: path.to_path_buf(), key, found, expected: shape });
        }
        values.extend(to_f32(path, &key, data)?.try_to_vec::<f32>().expect("f32 data"));
    }
    let mut fused = shape;
    fused[0] *= 3;
    Ok(TensorData::new(values, fused))
}
