//! `m2depth fuse`: one scan's predicted depth maps → one coloured PLY (paper §IV-A, "Testing").

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use nalgebra::Vector3;

use common::progress::{next_phase, views_bar};
use data::formats::{cam, image, pfm};
use data::{DatasetConfig, DatasetKind, MvsDataset};
use eval::fusion::{FusionMethod, FusionOptions, FusionView, ViewFusionStats, fuse_with_progress};
use eval::ply::{PointCloud, write_ply};
use eval::predictions::{MapKind, PredictionDir, ScanRecord};
use indicatif::ProgressBar;

use super::args::{DatasetArgs, DepthsArgs};

/// Fuse a scan's depth maps (from `m2depth infer`) into a point cloud.
#[derive(Args, Debug)]
pub struct FuseArgs {
    #[command(flatten)]
    pub predictions: DepthsArgs,
    /// The dataset the predictions came from (its pair file, and the images that colour the points).
    #[command(flatten)]
    pub data: DatasetArgs,
    /// The PLY to write.
    #[arg(long)]
    pub out: PathBuf,
    /// The scan's name in the dataset; default the name of the `--depths` folder.
    #[arg(long)]
    pub scan: Option<String>,
    /// dynamic (D2HC-RMVSNet, the paper's) or geometric (MVSNet's fixed thresholds).
    #[arg(long, value_enum, default_value = "dynamic")]
    pub method: FusionMethod,
    /// Photometric mask: keep pixels with confidence above this.
    #[arg(long, default_value_t = 0.5)]
    pub conf: f32,
    /// Dynamic: pixel threshold per level (level i: dist < i · this).
    #[arg(long, default_value_t = 0.25)]
    pub pixel_step: f64,
    /// Dynamic: relative depth threshold per level (level i: rel < i · this).
    #[arg(long, default_value_t = 1.0 / 1300.0)]
    pub depth_step: f64,
    /// Dynamic: the loosest level.
    #[arg(long, default_value_t = 10)]
    pub max_level: usize,
    /// Geometric: pixel threshold.
    #[arg(long, default_value_t = 1.0)]
    pub geo_pixel: f64,
    /// Geometric: relative depth threshold.
    #[arg(long, default_value_t = 0.01)]
    pub geo_depth: f64,
    /// Geometric: consistent sources needed.
    #[arg(long, default_value_t = 3)]
    pub min_views: usize,
    /// Sources checked per reference (the pair file's best first); default all the pair file lists.
    #[arg(long)]
    pub sources: Option<usize>,
    /// Write points without colour (skips reading the images).
    #[arg(long)]
    pub no_color: bool,
}

/// A loaded view: camera at the depth map's grid, depth, confidence, colours.
struct Loaded {
    camera: geometry::Camera,
    width: usize,
    height: usize,
    depth: Vec<f32>,
    confidence: Option<Vec<f32>>,
    rgb: Option<Vec<[u8; 3]>>,
}

pub fn run(args: &FuseArgs) -> Result<()> {
    let started = Instant::now();
    let kind = args.data.dataset;
    if kind == DatasetKind::Dtu {
        bail!("fusion runs on test layouts (dtu-test, tnt, scene, blendedmvs), not on the DTU training layout");
    }
    let pred = PredictionDir::new(&args.predictions.depths);
    let record = pred.record()?;
    let scan = scan_name(args, record.as_ref())?;
    let views = pred.views()?;
    if views.is_empty() {
        bail!("{}: no depth maps", pred.map_dir(MapKind::Depth, None).display());
    }
    let (ds, entries) = open_scan(args, &scan)?;

    let bar = views_bar(views.len(), "reading");
    let mut loaded = read_views(&pred, &views, &bar)?;
    if loaded.values().all(|l| l.confidence.is_none()) {
        eprintln!("note: no confidence maps in {}: the photometric mask is off", args.predictions.depths.display());
    }
    let pairs = source_pairs(args, &scan, &views, record.as_ref(), &ds, &entries, &loaded)?;
    if !args.no_color {
        next_phase(&bar, views.len(), "colouring");
        colour_views(&views, &ds, &entries, &mut loaded, &bar)?;
    }

    let index: BTreeMap<usize, usize> = views.iter().enumerate().map(|(i, &v)| (v, i)).collect();
    let fusion_views: Vec<FusionView<'_>> = views
        .iter()
        .map(|v| {
            let l = &loaded[v];
            FusionView {
                camera: &l.camera,
                width: l.width,
                height: l.height,
                depth: &l.depth,
                confidence: l.confidence.as_deref(),
                rgb: l.rgb.as_deref(),
            }
        })
        .collect();
    let pair_indices: Vec<(usize, Vec<usize>)> =
        pairs.iter().map(|(r, s)| (index[r], s.iter().map(|v| index[v]).collect())).collect();
    let fuse_started = Instant::now();
    next_phase(&bar, pair_indices.len(), "fusing");
    let (cloud, stats) = fuse_with_progress(&fusion_views, &pair_indices, &fusion_options(args), &|| bar.inc(1))?;
    bar.finish_and_clear();
    let fuse_seconds = fuse_started.elapsed().as_secs_f64();
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    write_ply(&args.out, &cloud)?;
    report(args, &scan, views.len(), &cloud, &stats, fuse_seconds, started);
    Ok(())
}

/// The scan's name: `--scan`, else the one `m2depth infer` recorded, else the `--depths` folder's name.
fn scan_name(args: &FuseArgs, record: Option<&ScanRecord>) -> Result<String> {
    Ok(match (&args.scan, record) {
        (Some(s), _) => s.clone(),
        (None, Some(r)) => r.scan.clone(),
        (None, None) => args
            .predictions
            .depths
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .context("--depths has no folder name")?,
    })
}

/// The dataset, whose pair file gives each reference's sources (best first) and whose images colour the points,
/// and its entry index of each of the scan's reference views.
fn open_scan(args: &FuseArgs, scan: &str) -> Result<(MvsDataset, BTreeMap<usize, usize>)> {
    let mut cfg = DatasetConfig::new(args.data.dataset, &args.data.root);
    cfg.views = 2;
    let ds = MvsDataset::open(cfg)?;
    let scan_index = ds.scans().iter().position(|s| s.name == scan).with_context(|| {
        format!(
            "scan `{scan}` is not in {} (found {:?})",
            args.data.root.display(),
            ds.scans().iter().map(|s| &s.name).collect::<Vec<_>>()
        )
    })?;
    let entries: BTreeMap<usize, usize> =
        ds.entries().iter().enumerate().filter(|(_, e)| e.scan == scan_index).map(|(i, e)| (e.ref_view, i)).collect();
    Ok((ds, entries))
}

/// Each view's depth map, confidence map (when there is one, of the same size) and camera.
fn read_views(pred: &PredictionDir, views: &[usize], bar: &ProgressBar) -> Result<BTreeMap<usize, Loaded>> {
    let mut loaded: BTreeMap<usize, Loaded> = BTreeMap::new();
    for &v in views {
        bar.inc(1);
        let depth = pfm::read_depth(&pred.map(MapKind::Depth, None, v))?;
        let conf_path = pred.map(MapKind::Confidence, None, v);
        let confidence = if conf_path.is_file() {
            let c = pfm::read_depth(&conf_path)?;
            if (c.width, c.height) != (depth.width, depth.height) {
                bail!(
                    "{}: {}×{}, the depth map is {}×{}",
                    conf_path.display(),
                    c.width,
                    c.height,
                    depth.width,
                    depth.height
                );
            }
            Some(c.data)
        } else {
            None
        };
        let cam_path = pred.cam(v);
        let camera = cam::read(&cam_path)?.camera(&cam_path)?;
        loaded.insert(
            v,
            Loaded { camera, width: depth.width, height: depth.height, depth: depth.data, confidence, rgb: None },
        );
    }
    Ok(loaded)
}

/// Reference → sources: the explicit view set of `--view-ids` runs, otherwise the pair file; only views with a
/// depth map, at most `--sources` of them.
fn source_pairs(
    args: &FuseArgs,
    scan: &str,
    views: &[usize],
    record: Option<&ScanRecord>,
    ds: &MvsDataset,
    entries: &BTreeMap<usize, usize>,
    loaded: &BTreeMap<usize, Loaded>,
) -> Result<Vec<(usize, Vec<usize>)>> {
    let mut pairs: Vec<(usize, Vec<usize>)> = Vec::new();
    for &v in views {
        let mut srcs: Vec<usize> = match record.and_then(|r| r.view_ids.as_ref()) {
            Some(ids) => ids.iter().copied().filter(|&s| s != v).collect(),
            None => match entries.get(&v) {
                Some(&i) => ds.entries()[i].sources.clone(),
                None => bail!("view {v} has a depth map but is no reference in {}'s pair file", scan),
            },
        };
        srcs.retain(|s| loaded.contains_key(s));
        if let Some(n) = args.sources {
            srcs.truncate(n);
        }
        pairs.push((v, srcs));
    }
    Ok(pairs)
}

/// Each view's colours at its depth map's pixels, read bilinearly from the dataset's image of that view.
fn colour_views(
    views: &[usize],
    ds: &MvsDataset,
    entries: &BTreeMap<usize, usize>,
    loaded: &mut BTreeMap<usize, Loaded>,
    bar: &ProgressBar,
) -> Result<()> {
    for &v in views {
        bar.inc(1);
        let &i = entries.get(&v).with_context(|| format!("view {v}: no image entry in the dataset to colour it"))?;
        let desc = ds.describe(i)?;
        let img = image::read_rgb(&desc.image_paths[0])?;
        let k_img = nalgebra::Matrix3::from_fn(|r, c| desc.intrinsics[r][c]);
        let l = loaded.get_mut(&v).expect("loaded above");
        // Same view, two pixel grids: p_img = K_img · K_pred⁻¹ · p_pred.
        let map = k_img * l.camera.intrinsics.try_inverse().context("singular K in the predicted cam")?;
        let mut rgb = Vec::with_capacity(l.width * l.height);
        for y in 0..l.height {
            for x in 0..l.width {
                let p = map * Vector3::new(x as f64, y as f64, 1.0);
                let (u, w) = (p.x / p.z, p.y / p.z);
                rgb.push([0, 1, 2].map(|c| (img.bilinear(c, u, w) * 255.0).round().clamp(0.0, 255.0) as u8));
            }
        }
        l.rgb = Some(rgb);
    }
    Ok(())
}

/// The fusion's settings from the command line.
fn fusion_options(args: &FuseArgs) -> FusionOptions {
    FusionOptions {
        method: args.method,
        confidence_threshold: args.conf,
        dynamic_pixel_step: args.pixel_step,
        dynamic_depth_step: args.depth_step,
        dynamic_max_level: args.max_level,
        geometric_pixel: args.geo_pixel,
        geometric_depth: args.geo_depth,
        geometric_min_views: args.min_views,
    }
}

/// The closing lines: what was kept, and when almost nothing was, which filter removed it.
fn report(
    args: &FuseArgs,
    scan: &str,
    views: usize,
    cloud: &PointCloud,
    stats: &[ViewFusionStats],
    fuse_seconds: f64,
    started: Instant,
) {
    let with_depth: usize = stats.iter().map(|s| s.with_depth).sum();
    eprintln!(
        "{scan}: {} views, {} of {} pixels with depth kept ({:.1} %) → {}; fusion {:.2} s, total {:.2} s",
        views,
        cloud.len(),
        with_depth,
        100.0 * cloud.len() as f64 / with_depth.max(1) as f64,
        args.out.display(),
        fuse_seconds,
        started.elapsed().as_secs_f64()
    );
    let photometric: usize = stats.iter().map(|s| s.photometric).sum();
    if cloud.len() * 100 < with_depth {
        // Almost nothing survived: say which filter removed it, so the user knows which threshold to look at.
        eprintln!(
            "note: {photometric} of {with_depth} pixels pass the confidence mask (--conf {}) and {} of those the \
             consistency check; an undertrained model needs looser thresholds (--conf, --method geometric with \
             --geo-pixel / --geo-depth)",
            args.conf,
            cloud.len()
        );
    }
}
