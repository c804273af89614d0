//! One reference view's network outputs, brought to the host in the dataset's file units and written in the
//! layout of [`crate::predictions`]: PFM maps, the camera of the H × W grid, colourised PNGs.

use geometry::Camera;
use image::{ImageEncoder, RgbImage};

use data::DepthMap;
use data::formats::cam::{self, CamFile};
use data::formats::pfm;

use crate::error::EvalError;
use crate::predictions::{MapKind, PredictionDir};
use common::colormap::turbo_u8;

/// One view's maps on the host, depths in file units; moved to [`runtime::network`], where
/// [`runtime::Network::infer`] returns them, and re-exported here under its old path.
pub use runtime::network::ViewMaps;

/// What to write besides the final depth, confidence and camera.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WriteOptions {
    /// Per-stage depth and confidence PFMs.
    pub stages: bool,
    /// Colourised PNGs.
    pub pngs: bool,
}

/// Writes `maps` of reference `view`; `camera` is the H × W grid's camera in file units, (d_min, d_max) the
/// reference's depth range in file units (the colour scale of the depth pictures).
pub fn write_view(
    pred: &PredictionDir,
    view: usize,
    maps: &ViewMaps,
    camera: &Camera,
    depth_range: (f64, f64),
    opts: WriteOptions,
) -> Result<(), EvalError> {
    write_map(&pred.map(MapKind::Depth, None, view), &maps.depth)?;
    write_map(&pred.map(MapKind::Confidence, None, view), &maps.confidence)?;
    if let Some(m) = &maps.mono_before {
        write_map(&pred.map(MapKind::MonoBefore, None, view), m)?;
    }
    if let Some(m) = &maps.mono_after {
        write_map(&pred.map(MapKind::MonoAfter, None, view), m)?;
    }
    if opts.stages {
        for (l, (d, c)) in maps.stages.iter().enumerate() {
            write_map(&pred.map(MapKind::Depth, Some(l + 1), view), d)?;
            write_map(&pred.map(MapKind::Confidence, Some(l + 1), view), c)?;
        }
    }
    let cam_file = CamFile {
        extrinsics: camera.extrinsics,
        intrinsics: camera.intrinsics,
        depth_line: vec![depth_range.0, depth_range.1],
    };
    let cam_path = pred.cam(view);
    common::atomic::write_file(&cam_path, cam::format(&cam_file).as_bytes())
        .map_err(|e| EvalError::io(&cam_path, e))?;
    if opts.pngs {
        let (lo, hi) = (depth_range.0 as f32, depth_range.1 as f32);
        write_png(&pred.vis(view, "depth"), &maps.depth, lo, hi)?;
        write_png(&pred.vis(view, "confidence"), &maps.confidence, 0.0, 1.0)?;
        if let Some(m) = &maps.mono_before {
            write_png(&pred.vis(view, "mono_before"), m, lo, hi)?;
        }
        if let Some(m) = &maps.mono_after {
            write_png(&pred.vis(view, "mono_after"), m, lo, hi)?;
        }
    }
    Ok(())
}

/// A map as a little-endian one-channel PFM, written atomically ([`crate::atomic`]). A non-finite value (a
/// network that diverged) is refused with the file named rather than written: no NaN reaches a prediction file.
pub fn write_map(path: &std::path::Path, map: &DepthMap) -> Result<(), EvalError> {
    if let Some(i) = map.data.iter().position(|v| !v.is_finite()) {
        return Err(EvalError::invalid(
            path.display().to_string(),
            format!(
                "not written: the map holds a non-finite value ({} at x {}, y {}); the network's output diverged",
                map.data[i],
                i % map.width.max(1),
                i / map.width.max(1)
            ),
        ));
    }
    let pfm = pfm::Pfm { width: map.width, height: map.height, channels: 1, data: map.data.clone() };
    common::atomic::write_file(path, &pfm::encode(&pfm, pfm::Endian::Little)).map_err(|e| EvalError::io(path, e))
}

/// Turbo over [lo, hi] (near = blue, far = red); non-positive or non-finite values black.
pub fn write_png(path: &std::path::Path, map: &DepthMap, lo: f32, hi: f32) -> Result<(), EvalError> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| EvalError::io(parent, e))?;
    }
    let range = (hi - lo).max(f32::MIN_POSITIVE);
    let mut img = RgbImage::new(map.width as u32, map.height as u32);
    for (x, y, p) in img.enumerate_pixels_mut() {
        let v = map.at(x as usize, y as usize);
        p.0 = if v.is_finite() && (v > 0.0 || lo == 0.0) { turbo_u8((v - lo) / range) } else { [0, 0, 0] };
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8)
        .map_err(|e| EvalError::invalid(path.display().to_string(), format!("cannot encode PNG: {e}")))?;
    common::atomic::write_file(path, &png).map_err(|e| EvalError::io(path, e))
}

/// Peak resident memory of this process so far (`VmHWM` of `/proc/self/status`), in bytes; `None` off Linux.
pub fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, Tensor, TensorData};
    use model::outputs::{CascadeOutput, StageOutput};

    fn t3(device: &Device, b: usize, h: usize, w: usize, f: impl Fn(usize) -> f32) -> Tensor<3> {
        let data: Vec<f32> = (0..b * h * w).map(f).collect();
        Tensor::from_data(TensorData::new(data, [b, h, w]), device)
    }

    /// A two-item batch of outputs at 16 × 24 whose values encode (item, pixel).
    fn fake_output(device: &Device) -> CascadeOutput {
        let (h, w) = (16, 24);
        let stage = |l: usize| {
            let (hl, wl) = (h >> (3 - l), w >> (3 - l));
            let map = |base: f32| t3(device, 2, hl, wl, move |i| base + i as f32);
            let cv = Tensor::<5>::zeros([2, 1, 1, hl, wl], device);
            StageOutput {
                hypotheses: Tensor::zeros([2, 1, hl, wl], device),
                cost_volume_raw: cv.clone(),
                cost_volume_reg: cv,
                logits: Tensor::zeros([2, 1, hl, wl], device),
                probability_volume: Tensor::ones([2, 1, hl, wl], device),
                depth_readout: map(500.0),
                confidence_readout: map(0.0),
                mdr: None,
                depth: map(600.0 + l as f32),
                confidence: t3(device, 2, hl, wl, |_| 0.25),
                mono: Some(map(700.0)),
            }
        };
        let stages: Vec<StageOutput> = (0..4).map(stage).collect();
        CascadeOutput {
            depth: stages[3].depth.clone(),
            confidence: t3(device, 2, h, w, |i| (i % 7) as f32 / 7.0),
            mono_prior: Some(t3(device, 2, h / 8, w / 8, |i| 800.0 + i as f32)),
            stages,
        }
    }

    #[test]
    fn maps_pick_the_item_and_divide_the_depth_scale() {
        for device in [runtime::ndarray_device(), Device::flex()] {
            let out = fake_output(&device);
            let maps = ViewMaps::from_output(&out, 1, 2.0).unwrap();
            assert_eq!((maps.depth.width, maps.depth.height), (24, 16));
            // Item 1 starts after 16·24 values of item 0: (603 + 384) / 2.
            assert_eq!(maps.depth.data[0], (603.0 + 384.0) / 2.0);
            // Confidence is not a depth: not scaled.
            assert_eq!(maps.confidence.data[0], ((384 % 7) as f32) / 7.0);
            let mb = maps.mono_before.as_ref().unwrap();
            assert_eq!((mb.width, mb.height, mb.data[0]), (3, 2, (800.0 + 6.0) / 2.0));
            assert_eq!(maps.stages.len(), 4);
            assert_eq!((maps.stages[0].0.width, maps.stages[0].0.height), (3, 2));
        }
    }

    #[test]
    fn written_files_read_back() {
        let device = Device::flex();
        let maps = ViewMaps::from_output(&fake_output(&device), 0, 1.0).unwrap();
        let dir = std::env::temp_dir().join(format!("m2depth-writer-{}", std::process::id()));
        let pred = PredictionDir::new(dir.join("scan9"));
        let k = nalgebra::Matrix3::new(20.0, 0.0, 11.5, 0.0, 20.0, 7.5, 0.0, 0.0, 1.0);
        let camera = Camera::new(k, nalgebra::Matrix4::identity()).unwrap();
        write_view(&pred, 3, &maps, &camera, (500.0, 900.0), WriteOptions { stages: true, pngs: true }).unwrap();
        assert_eq!(pfm::read_depth(&pred.map(MapKind::Depth, None, 3)).unwrap(), maps.depth);
        assert_eq!(pfm::read_depth(&pred.map(MapKind::Depth, Some(2), 3)).unwrap(), maps.stages[1].0);
        assert_eq!(
            pfm::read_depth(&pred.map(MapKind::MonoAfter, None, 3)).unwrap(),
            *maps.mono_after.as_ref().unwrap()
        );
        let cam_back = cam::read(&pred.cam(3)).unwrap();
        assert_eq!(cam_back.intrinsics, k);
        assert_eq!(cam_back.depth_line, vec![500.0, 900.0]);
        let png = image::open(pred.vis(3, "depth")).unwrap().into_rgb8();
        assert_eq!(png.dimensions(), (24, 16));
        // 603 of [500, 900] → t ≈ 0.26: blue-green, not black.
        assert_eq!(png.get_pixel(0, 0).0, turbo_u8((603.0 - 500.0) / 400.0));
        assert!(pred.vis(3, "mono_before").is_file() && pred.vis(3, "confidence").is_file());
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(peak_memory_bytes().is_some_and(|b| b > 1 << 20));
    }

    #[test]
    fn a_map_with_a_nan_is_refused_and_not_written() {
        let dir = std::env::temp_dir().join(format!("m2depth-writer-nan-{}", std::process::id()));
        let path = dir.join("depth.pfm");
        let mut map = DepthMap::new(4, 3, 2.0);
        write_map(&path, &map).unwrap();
        assert_eq!(pfm::read_depth(&path).unwrap(), map);
        map.set(2, 1, f32::NAN);
        let err = write_map(&path, &map).unwrap_err().to_string();
        assert!(err.contains("depth.pfm") && err.contains("non-finite") && err.contains("x 2, y 1"), "{err}");
        assert!(pfm::read_depth(&path).unwrap().data.iter().all(|v| *v == 2.0), "the previous file is untouched");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
