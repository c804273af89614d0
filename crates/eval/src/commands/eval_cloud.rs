//! `m2depth eval-cloud`: point-cloud scores by the DTU protocol or the Tanks and Temples F-score, as JSON and a
//! Markdown table (paper §IV-B; Tables I, II, IV–VII).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use serde::Serialize;

use data::formats::{cam, image};
use eval::metrics::cloud::cull::{dilate, inside_masks};
use eval::metrics::cloud::dtu::{DtuMetrics, DtuOptions, ObsMask, evaluate_dtu, read_plane};
use eval::metrics::cloud::tnt::{CropVolume, TntMetrics, evaluate_tnt, read_transform, scene_threshold};
use eval::ply::{PointCloud, read_ply};
use eval::report::{Table, fmt_opt, write_results};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Accuracy, completeness, overall (mm), DTU's MATLAB protocol.
    Dtu,
    /// Precision, recall, F-score (%) at a distance threshold τ.
    Tnt,
}

/// Score fused point clouds against ground truth.
#[derive(Args, Debug)]
pub struct EvalCloudArgs {
    /// Which protocol.
    #[arg(long, value_enum, default_value = "dtu")]
    pub protocol: Protocol,
    /// One reconstruction (PLY); scored against `--gt`.
    #[arg(long, conflicts_with = "clouds")]
    pub cloud: Option<PathBuf>,
    /// A folder of reconstructions `{scan}.ply` (as `fuse --out DIR/{scan}.ply` writes them); each is scored
    /// against the GT under `--dtu-root` / `--tnt-root` and a mean row is added.
    #[arg(long)]
    pub clouds: Option<PathBuf>,
    /// Scans of `--clouds` to score (comma-separated, e.g. scan1,scan4); default: every `*.ply` there.
    #[arg(long, value_delimiter = ',')]
    pub scans: Vec<String>,
    /// Ground-truth cloud for `--cloud`.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// DTU with `--cloud`: the official observation mask `ObsMask{N}_10.mat`.
    #[arg(long)]
    pub obs_mask: Option<PathBuf>,
    /// DTU with `--cloud`: the official ground plane `Plane{N}.mat`.
    #[arg(long)]
    pub plane: Option<PathBuf>,
    /// DTU with `--clouds`: the official evaluation folder (`Points/stl/stl{NNN}_total.ply`,
    /// `ObsMask/ObsMask{N}_10.mat`, `ObsMask/Plane{N}.mat`).
    #[arg(long)]
    pub dtu_root: Option<PathBuf>,
    /// DTU: thinning radius of the reconstruction, mm.
    #[arg(long, default_value_t = 0.2)]
    pub downsample: f32,
    /// DTU: distances at or above this are dropped, mm.
    #[arg(long, default_value_t = 20.0)]
    pub max_dist: f32,
    /// DTU with an observation mask: the reconstruction is cropped to BB_min − patch ≤ p < BB_max + 2·patch, mm.
    #[arg(long, default_value_t = 60.0)]
    pub patch: f32,
    /// TNT with `--clouds`: the training-set folder (`{scene}/{scene}.ply`, `{scene}.json`, `{scene}_trans.txt`).
    #[arg(long)]
    pub tnt_root: Option<PathBuf>,
    /// TNT: τ; default the scene's official value (needs `--scene` with `--cloud`).
    #[arg(long)]
    pub threshold: Option<f32>,
    /// TNT with `--cloud`: the scene name (for its official τ).
    #[arg(long)]
    pub scene: Option<String>,
    /// TNT with `--cloud`: crop volume JSON.
    #[arg(long)]
    pub crop: Option<PathBuf>,
    /// TNT with `--cloud`: 4×4 alignment of the reconstruction to the GT frame.
    #[arg(long)]
    pub transform: Option<PathBuf>,
    /// TNT: voxel size of the down-sampling; default τ/2, 0 turns it off.
    #[arg(long)]
    pub voxel: Option<f32>,
    /// Sparse-view culling (Table IV): the scene-layout root holding `{scan}/mask/{vid:03}.png` object masks.
    #[arg(long, requires = "cull_views")]
    pub cull_masks: Option<PathBuf>,
    /// Sparse-view culling: the scene-layout root with `{scan}/cams/{vid:08}_cam.txt` at the masks' resolution;
    /// default `--cull-masks`.
    #[arg(long)]
    pub cull_cams: Option<PathBuf>,
    /// Sparse-view culling: the input views whose masks decide (e.g. 22,25,28).
    #[arg(long, value_delimiter = ',')]
    pub cull_views: Vec<usize>,
    /// Sparse-view culling: mask dilation kernel, pixels.
    #[arg(long, default_value_t = 11)]
    pub cull_dilate: usize,
    /// Sparse-view culling: a point must lie inside this many views' masks.
    #[arg(long, default_value_t = 2)]
    pub cull_min_views: usize,
    /// Where the JSON goes (the Markdown table goes beside it as `.md`); the table is printed too.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Serialize)]
struct Row<M> {
    scan: String,
    #[serde(flatten)]
    metrics: M,
    /// Points removed by the sparse-view mask culling.
    culled: usize,
}

#[derive(Serialize)]
struct Report<M> {
    protocol: Protocol,
    scans: Vec<Row<M>>,
    mean: serde_json::Value,
}

pub fn run(args: &EvalCloudArgs) -> Result<()> {
    let jobs = jobs(args)?;
    let (table, json) = match args.protocol {
        Protocol::Dtu => dtu(args, &jobs)?,
        Protocol::Tnt => tnt(args, &jobs)?,
    };
    print!("{}", table.to_markdown());
    if let Some(out) = &args.out {
        let md = write_results(out, &json, &table)?;
        eprintln!("wrote {} and {}", out.display(), md.display());
    }
    Ok(())
}

/// (scan name, reconstruction path) pairs.
fn jobs(args: &EvalCloudArgs) -> Result<Vec<(String, PathBuf)>> {
    match (&args.cloud, &args.clouds) {
        (Some(cloud), None) => {
            let name = args.scene.clone().or_else(|| args.scans.first().cloned()).unwrap_or_else(|| stem(cloud));
            Ok(vec![(name, cloud.clone())])
        }
        (None, Some(dir)) => {
            let names = if args.scans.is_empty() {
                let mut names: Vec<String> = std::fs::read_dir(dir)
                    .with_context(|| format!("reading {}", dir.display()))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|e| e == "ply"))
                    .map(|p| stem(&p))
                    .collect();
                names.sort_by_key(|n| (scan_number(n).unwrap_or(u32::MAX), n.clone()));
                names
            } else {
                args.scans.clone()
            };
            if names.is_empty() {
                bail!("{}: no *.ply reconstruction found", dir.display());
            }
            Ok(names.into_iter().map(|n| (n.clone(), dir.join(format!("{n}.ply")))).collect())
        }
        _ => bail!("give either --cloud FILE (with --gt) or --clouds DIR (with --dtu-root / --tnt-root)"),
    }
}

fn stem(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// The number of a DTU scan name (`scan24` → 24).
fn scan_number(name: &str) -> Option<u32> {
    let digits: String =
        name.chars().rev().take_while(char::is_ascii_digit).collect::<Vec<_>>().into_iter().rev().collect();
    digits.parse().ok()
}

/// Applies the sparse-view mask culling when asked; returns the kept cloud and how many points went.
fn cull(args: &EvalCloudArgs, scan: &str, cloud: PointCloud) -> Result<(PointCloud, usize)> {
    let Some(mask_root) = &args.cull_masks else { return Ok((cloud, 0)) };
    let cam_root = args.cull_cams.as_ref().unwrap_or(mask_root);
    let mut views = Vec::new();
    for &v in &args.cull_views {
        let cam_path = cam_root.join(scan).join("cams").join(format!("{v:08}_cam.txt"));
        let camera = cam::read(&cam_path)?.camera(&cam_path)?;
        let mask = image::read_mask(&mask_root.join(scan).join("mask").join(format!("{v:03}.png")), 128)?;
        views.push((camera, dilate(&mask, args.cull_dilate)));
    }
    let keep = inside_masks(&cloud.points, &views, args.cull_min_views);
    let before = cloud.len();
    let points: Vec<[f32; 3]> = cloud.points.iter().zip(&keep).filter(|(_, k)| **k).map(|(p, _)| *p).collect();
    let removed = before - points.len();
    Ok((PointCloud { points, colors: None, normals: None }, removed))
}

fn dtu(args: &EvalCloudArgs, jobs: &[(String, PathBuf)]) -> Result<(Table, serde_json::Value)> {
    let opts = DtuOptions { downsample: args.downsample, max_dist: args.max_dist, patch: args.patch };
    let mut rows = Vec::new();
    for (scan, cloud_path) in jobs {
        let (gt, obs, plane) = if args.clouds.is_some() {
            let root = args.dtu_root.as_ref().context("--clouds with the DTU protocol needs --dtu-root")?;
            let n = scan_number(scan).with_context(|| format!("scan name `{scan}` has no number"))?;
            let gt = root.join("Points").join("stl").join(format!("stl{n:03}_total.ply"));
            let obs = root.join("ObsMask").join(format!("ObsMask{n}_10.mat"));
            let plane = root.join("ObsMask").join(format!("Plane{n}.mat"));
            (gt, Some(obs), Some(plane))
        } else {
            (args.gt.clone().context("--cloud needs --gt")?, args.obs_mask.clone(), args.plane.clone())
        };
        let (cloud, culled) = cull(args, scan, read_ply(cloud_path)?)?;
        let gt_cloud = read_ply(&gt)?;
        let obs = obs.map(|p| ObsMask::read(&p)).transpose()?;
        let plane = plane.map(|p| read_plane(&p)).transpose()?;
        let m = evaluate_dtu(&cloud.points, &gt_cloud.points, obs.as_ref(), plane, &opts)?;
        eprintln!("{scan}: overall {}", fmt_opt(m.overall, 4));
        rows.push(Row { scan: scan.clone(), metrics: m, culled });
    }
    let mean_of = |f: fn(&DtuMetrics) -> Option<f64>| -> Option<f64> {
        let v: Vec<f64> = rows.iter().filter_map(|r| f(&r.metrics)).collect();
        (v.len() == rows.len() && !v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let (acc, comp, overall) = (mean_of(|m| m.accuracy), mean_of(|m| m.completeness), mean_of(|m| m.overall));
    let mut table =
        Table::new(["scan", "acc. (mm)", "comp. (mm)", "overall (mm)", "points", "points in mask", "culled"]);
    for r in &rows {
        let m = &r.metrics;
        table.push([
            r.scan.clone(),
            fmt_opt(m.accuracy, 4),
            fmt_opt(m.completeness, 4),
            fmt_opt(m.overall, 4),
            m.points.to_string(),
            m.points_in_mask.to_string(),
            r.culled.to_string(),
        ]);
    }
    if rows.len() > 1 {
        table.push([
            "mean".into(),
            fmt_opt(acc, 4),
            fmt_opt(comp, 4),
            fmt_opt(overall, 4),
            String::new(),
            String::new(),
            String::new(),
        ]);
    }
    let mean = serde_json::json!({ "accuracy": acc, "completeness": comp, "overall": overall });
    let json = serde_json::to_value(Report { protocol: Protocol::Dtu, scans: rows, mean })?;
    Ok((table, json))
}

fn tnt(args: &EvalCloudArgs, jobs: &[(String, PathBuf)]) -> Result<(Table, serde_json::Value)> {
    let mut rows: Vec<Row<TntMetrics>> = Vec::new();
    for (scene, cloud_path) in jobs {
        let (gt, crop, transform) = if args.clouds.is_some() {
            let root = args.tnt_root.as_ref().context("--clouds with the TNT protocol needs --tnt-root")?;
            let dir = root.join(scene);
            let opt = |p: PathBuf| p.is_file().then_some(p);
            (
                dir.join(format!("{scene}.ply")),
                opt(dir.join(format!("{scene}.json"))),
                opt(dir.join(format!("{scene}_trans.txt"))),
            )
        } else {
            (args.gt.clone().context("--cloud needs --gt")?, args.crop.clone(), args.transform.clone())
        };
        let Some(tau) = args.threshold.or_else(|| scene_threshold(scene)) else {
            bail!("scene `{scene}` has no official τ: give --threshold")
        };
        let voxel = match args.voxel {
            Some(v) if v <= 0.0 => None,
            Some(v) => Some(v),
            None => Some(tau / 2.0),
        };
        let (cloud, culled) = cull(args, scene, read_ply(cloud_path)?)?;
        let gt_cloud = read_ply(&gt)?;
        let crop = crop.map(|p| CropVolume::read_json(&p)).transpose()?;
        let transform = transform.map(|p| read_transform(&p)).transpose()?;
        let m = evaluate_tnt(&cloud, &gt_cloud, tau, transform.as_ref(), crop.as_ref(), voxel)?;
        eprintln!("{scene}: F-score {:.2}", m.fscore);
        rows.push(Row { scan: scene.clone(), metrics: m, culled });
    }
    let n = rows.len() as f64;
    let mean = |f: fn(&TntMetrics) -> f64| rows.iter().map(|r| f(&r.metrics)).sum::<f64>() / n;
    let (p, r, f) = (mean(|m| m.precision), mean(|m| m.recall), mean(|m| m.fscore));
    let mut table = Table::new(["scene", "τ", "precision (%)", "recall (%)", "F-score (%)", "points", "GT points"]);
    for row in &rows {
        let m = &row.metrics;
        table.push([
            row.scan.clone(),
            format!("{}", m.threshold),
            format!("{:.2}", m.precision),
            format!("{:.2}", m.recall),
            format!("{:.2}", m.fscore),
            m.points.to_string(),
            m.gt_points.to_string(),
        ]);
    }
    if rows.len() > 1 {
        table.push([
            "mean".into(),
            String::new(),
            format!("{p:.2}"),
            format!("{r:.2}"),
            format!("{f:.2}"),
            String::new(),
            String::new(),
        ]);
    }
    let mean = serde_json::json!({ "precision": p, "recall": r, "fscore": f });
    let json = serde_json::to_value(Report { protocol: Protocol::Tnt, scans: rows, mean })?;
    Ok((table, json))
}
