//! COLMAP sparse models: `cameras`, `images` and `points3D`, in COLMAP's binary (`.bin`) and text (`.txt`) forms,
//! read into one typed [`Model`]; and [`import`], which turns a model into our scene layout (`m2depth
//! import-colmap`).
//!
//! The files are those COLMAP's `mapper`, `image_undistorter --output_type COLMAP` and `model_converter` write
//! (COLMAP 3.x's `src/base/reconstruction.cc`; checked against COLMAP 3.8's own output in
//! `tests/fixtures/colmap/` and, where COLMAP is installed, in `tests/colmap_import.rs`):
//!
//! ```text
//! cameras.txt   CAMERA_ID MODEL WIDTH HEIGHT PARAMS…                         one line per camera
//! images.txt    IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME                 two lines per image: this one,
//!               X Y POINT3D_ID  X Y POINT3D_ID …                              then its 2-D points (may be empty)
//! points3D.txt  POINT3D_ID X Y Z R G B ERROR IMAGE_ID POINT2D_IDX …          one line per point
//! ```
//!
//! Lines starting with `#` are comments. The binary files are little-endian: `cameras.bin` = u64 count, then per
//! camera u32 id, i32 model id, u64 width, u64 height, f64 × (the model's parameter count); `images.bin` = u64
//! count, then per image u32 id, f64 × 4 quaternion (w, x, y, z), f64 × 3 translation, u32 camera id, the name
//! NUL-terminated, u64 number of 2-D points, then per point f64 x, f64 y, u64 point id (`u64::MAX` = none);
//! `points3D.bin` = u64 count, then per point u64 id, f64 × 3 position, u8 × 3 colour, f64 error, u64 track
//! length, then per element u32 image id, u32 index of the 2-D point.
//!
//! Conventions: the quaternion and translation map world to camera (x_cam = R·X + t), which is our extrinsic E
//! as it is. COLMAP's pixel coordinates put the centre of the top-left pixel at (0.5, 0.5); ours at (0, 0)
//! (DESIGN.md "Camera conventions"), so [`Camera::intrinsics`] subtracts 0.5 from the principal point.
//!
//! Errors name the file and the byte offset (binary) or line (text) where the content stops making sense; nothing
//! in a file makes the readers panic (property-tested).

mod binary;
pub mod import;
mod text;

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion};

use crate::error::{DataError, Result};

/// COLMAP's camera models: name, numeric id (binary files) and number of parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraModel {
    /// `SIMPLE_PINHOLE`: f, cx, cy.
    SimplePinhole,
    /// `PINHOLE`: fx, fy, cx, cy.
    Pinhole,
    /// `SIMPLE_RADIAL`: f, cx, cy, k.
    SimpleRadial,
    /// `RADIAL`: f, cx, cy, k1, k2.
    Radial,
    /// `OPENCV`: fx, fy, cx, cy, k1, k2, p1, p2.
    OpenCv,
    /// `OPENCV_FISHEYE`: fx, fy, cx, cy, k1, k2, k3, k4.
    OpenCvFisheye,
    /// `FULL_OPENCV`: fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6.
    FullOpenCv,
    /// `FOV`: fx, fy, cx, cy, ω.
    Fov,
    /// `SIMPLE_RADIAL_FISHEYE`: f, cx, cy, k.
    SimpleRadialFisheye,
    /// `RADIAL_FISHEYE`: f, cx, cy, k1, k2.
    RadialFisheye,
    /// `THIN_PRISM_FISHEYE`: fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, sx1, sy1.
    ThinPrismFisheye,
    /// `RAD_TAN_THIN_PRISM_FISHEYE`: fx, fy, cx, cy and 12 distortion parameters.
    RadTanThinPrismFisheye,
}

impl CameraModel {
    const ALL: [CameraModel; 12] = [
        Self::SimplePinhole,
        Self::Pinhole,
        Self::SimpleRadial,
        Self::Radial,
        Self::OpenCv,
        Self::OpenCvFisheye,
        Self::FullOpenCv,
        Self::Fov,
        Self::SimpleRadialFisheye,
        Self::RadialFisheye,
        Self::ThinPrismFisheye,
        Self::RadTanThinPrismFisheye,
    ];

    /// The model's id in the binary files (its position in COLMAP's list).
    pub fn id(self) -> i32 {
        Self::ALL.iter().position(|&m| m == self).map_or(-1, |i| i as i32)
    }

    /// The model of binary-file id `id`; `None` for an id COLMAP does not define.
    pub fn from_id(id: i32) -> Option<Self> {
        usize::try_from(id).ok().and_then(|i| Self::ALL.get(i).copied())
    }

    /// The name COLMAP writes in `cameras.txt`.
    pub fn name(self) -> &'static str {
        match self {
            Self::SimplePinhole => "SIMPLE_PINHOLE",
            Self::Pinhole => "PINHOLE",
            Self::SimpleRadial => "SIMPLE_RADIAL",
            Self::Radial => "RADIAL",
            Self::OpenCv => "OPENCV",
            Self::OpenCvFisheye => "OPENCV_FISHEYE",
            Self::FullOpenCv => "FULL_OPENCV",
            Self::Fov => "FOV",
            Self::SimpleRadialFisheye => "SIMPLE_RADIAL_FISHEYE",
            Self::RadialFisheye => "RADIAL_FISHEYE",
            Self::ThinPrismFisheye => "THIN_PRISM_FISHEYE",
            Self::RadTanThinPrismFisheye => "RAD_TAN_THIN_PRISM_FISHEYE",
        }
    }

    /// The model named `name` in `cameras.txt` (e.g. `PINHOLE`); `None` for another name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|m| m.name() == name)
    }

    /// Number of parameters (f, cx, cy, distortion …) COLMAP stores for the model.
    pub fn num_params(self) -> usize {
        match self {
            Self::SimplePinhole => 3,
            Self::Pinhole | Self::SimpleRadial | Self::SimpleRadialFisheye => 4,
            Self::Radial | Self::Fov | Self::RadialFisheye => 5,
            Self::OpenCv | Self::OpenCvFisheye => 8,
            Self::FullOpenCv | Self::ThinPrismFisheye => 12,
            Self::RadTanThinPrismFisheye => 16,
        }
    }
}

/// One camera (intrinsics), as COLMAP stores it.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// COLMAP's camera id (images refer to it).
    pub id: u32,
    /// The camera model, which fixes the meaning of `params`.
    pub model: CameraModel,
    /// Image width, in pixels.
    pub width: u64,
    /// Image height, in pixels.
    pub height: u64,
    /// The model's parameters in COLMAP's order (PINHOLE: fx, fy, cx, cy; SIMPLE_PINHOLE: f, cx, cy).
    pub params: Vec<f64>,
}

impl Camera {
    /// K in our pixel convention (pixel centres at integers: COLMAP's cx, cy − 0.5), for the two distortion-free
    /// models; `None` for the others.
    pub fn intrinsics(&self) -> Option<Matrix3<f64>> {
        let (fx, fy, cx, cy) = match (self.model, self.params.as_slice()) {
            (CameraModel::Pinhole, &[fx, fy, cx, cy]) => (fx, fy, cx, cy),
            (CameraModel::SimplePinhole, &[f, cx, cy]) => (f, f, cx, cy),
            _ => return None,
        };
        Some(Matrix3::new(fx, 0.0, cx - 0.5, 0.0, fy, cy - 0.5, 0.0, 0.0, 1.0))
    }
}

/// One 2-D feature of an image and the 3-D point it observes, if any.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point2D {
    /// COLMAP pixel coordinates (top-left pixel centre at (0.5, 0.5)).
    pub xy: [f64; 2],
    /// The id of the 3-D point it observes; `None` for an untriangulated feature.
    pub point3d_id: Option<u64>,
}

/// One registered image: its pose and its 2-D points.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// COLMAP's image id.
    pub id: u32,
    /// World → camera rotation as written (w, x, y, z); not necessarily of unit norm.
    pub qvec: [f64; 4],
    /// World → camera translation.
    pub tvec: [f64; 3],
    /// The id of its camera in [`Model::cameras`].
    pub camera_id: u32,
    /// The file name relative to the image folder, as COLMAP stores it (may contain `/`).
    pub name: String,
    /// Its 2-D features, in COLMAP's order (a track's point index refers to it).
    pub points2d: Vec<Point2D>,
}

impl Image {
    /// E (4×4, world → camera) from the normalised quaternion and the translation; `None` for a zero or
    /// non-finite quaternion.
    pub fn extrinsics(&self) -> Option<Matrix4<f64>> {
        let [w, x, y, z] = self.qvec;
        let q = Quaternion::new(w, x, y, z);
        let norm = q.norm();
        if !(norm.is_finite() && norm > 1e-12 && self.tvec.iter().all(|v| v.is_finite())) {
            return None;
        }
        let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
        let mut e = Matrix4::identity();
        e.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        for i in 0..3 {
            e[(i, 3)] = self.tvec[i];
        }
        Some(e)
    }

    /// The distinct 3-D points this image observes, sorted.
    pub fn observed_points(&self) -> Vec<u64> {
        let mut ids: Vec<u64> = self.points2d.iter().filter_map(|p| p.point3d_id).collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }
}

/// One triangulated 3-D point.
#[derive(Clone, Debug, PartialEq)]
pub struct Point3D {
    /// COLMAP's point id.
    pub id: u64,
    /// Position in world coordinates (COLMAP's units).
    pub xyz: [f64; 3],
    /// Colour, 8-bit RGB.
    pub rgb: [u8; 3],
    /// Mean reprojection error, pixels.
    pub error: f64,
    /// (image id, index into that image's 2-D points).
    pub track: Vec<(u32, u32)>,
}

/// Which of COLMAP's two encodings a model folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelFormat {
    /// `cameras.bin`, `images.bin`, `points3D.bin`.
    Binary,
    /// `cameras.txt`, `images.txt`, `points3D.txt`.
    Text,
}

impl ModelFormat {
    /// The files' extension without the dot: `bin` or `txt`.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Binary => "bin",
            Self::Text => "txt",
        }
    }
}

/// A COLMAP sparse model, keyed by COLMAP's ids.
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    /// The cameras by id.
    pub cameras: BTreeMap<u32, Camera>,
    /// The registered images by id.
    pub images: BTreeMap<u32, Image>,
    /// The triangulated points by id.
    pub points: BTreeMap<u64, Point3D>,
}

const FILES: [&str; 3] = ["cameras", "images", "points3D"];

/// The format of the model in `dir`: binary when all three `.bin` files are there (COLMAP's own preference),
/// else text when all three `.txt` files are. Anything else is an error naming what is missing, and pointing to
/// the numbered sub-folders COLMAP's mapper writes (`sparse/0`, …) when `dir` holds those instead.
pub fn detect_format(dir: &Path) -> Result<ModelFormat> {
    if !dir.is_dir() {
        return Err(DataError::Missing {
            path: dir.to_path_buf(),
            why: "the COLMAP sparse model folder (cameras, images, points3D .bin or .txt)".into(),
        });
    }
    for format in [ModelFormat::Binary, ModelFormat::Text] {
        if FILES.iter().all(|f| dir.join(format!("{f}.{}", format.extension())).is_file()) {
            return Ok(format);
        }
    }
    let present: Vec<String> = FILES
        .iter()
        .flat_map(|f| ["bin", "txt"].map(|e| format!("{f}.{e}")))
        .filter(|n| dir.join(n).is_file())
        .collect();
    let mut subs: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| DataError::io(dir, e))?
        .filter_map(std::result::Result::ok)
        .filter(|e| {
            let p = e.path();
            p.is_dir() && (p.join("cameras.bin").is_file() || p.join("cameras.txt").is_file())
        })
        .filter_map(|e| e.file_name().to_str().map(String::from))
        .collect();
    subs.sort();
    let why = if !subs.is_empty() {
        format!(
            "holds no model itself but the sub-folders {} do (COLMAP's mapper writes one model per folder): pass one \
             of them, usually {}",
            subs.join(", "),
            dir.join(&subs[0]).display()
        )
    } else if present.is_empty() {
        "holds no COLMAP model: expected cameras, images and points3D as .bin or .txt".into()
    } else {
        format!(
            "has {} but not all three of cameras, images and points3D in one format (.bin or .txt)",
            present.join(", ")
        )
    };
    Err(DataError::malformed(dir, why))
}

/// Reads the model in `dir` (see [`detect_format`]) and checks that it hangs together: every image's camera
/// exists, every observed 3-D point exists.
pub fn read_model(dir: &Path) -> Result<Model> {
    let format = detect_format(dir)?;
    read_model_as(dir, format)
}

/// [`read_model`] in a given format.
pub fn read_model_as(dir: &Path, format: ModelFormat) -> Result<Model> {
    let path = |f: &str| dir.join(format!("{f}.{}", format.extension()));
    let (cameras, images, points) = match format {
        ModelFormat::Binary => {
            (binary::cameras(&path("cameras"))?, binary::images(&path("images"))?, binary::points3d(&path("points3D"))?)
        }
        ModelFormat::Text => {
            (text::cameras(&path("cameras"))?, text::images(&path("images"))?, text::points3d(&path("points3D"))?)
        }
    };
    let model = Model { cameras, images, points };
    model.check(&path("images"))?;
    Ok(model)
}

impl Model {
    fn check(&self, images_path: &Path) -> Result<()> {
        for im in self.images.values() {
            if !self.cameras.contains_key(&im.camera_id) {
                return Err(DataError::malformed(
                    images_path,
                    format!(
                        "image {} ({}) uses camera {}, which the cameras file does not have",
                        im.id, im.name, im.camera_id
                    ),
                ));
            }
            if let Some(p) = im.points2d.iter().filter_map(|p| p.point3d_id).find(|p| !self.points.contains_key(p)) {
                return Err(DataError::malformed(
                    images_path,
                    format!(
                        "image {} ({}) observes 3-D point {p}, which the points3D file does not have",
                        im.id, im.name
                    ),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
