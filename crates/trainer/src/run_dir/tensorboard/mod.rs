//! TensorBoard event files, written by a small writer of our own.
//!
//! Why not tensorboard-rs 0.5.9 (the crate the user named): its `add_image` builds the PNG with width and height
//! swapped (`RgbImage::new(dim[1], dim[2])` for `dim = [3, H, W]`), so every non-square image comes out garbled;
//! it panics on I/O errors (`expect("")`, in a background thread), names files by the host name it reads
//! through `gethostname`, leaves half of its API unimplemented, and pulls in image 0.23 and protobuf 2.
//! Scalars and images are four small protobuf messages (see [`proto`]) in TFRecord framing (see [`record`]),
//! tested against event files written by TensorFlow/PyTorch (`tests/fixtures/tensorboard/`).

pub mod proto;
pub mod record;

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use proto::{Event, Image, Value, What};

fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// Appends events to one `events.out.tfevents.*` file in a log directory.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates `logdir` if needed and a new event file in it, starting with the `brain.Event:2` record.
    /// The name follows TensorFlow's `events.out.tfevents.<seconds>.<host>.<pid>.<suffix>` so TensorBoard finds
    /// it; a resumed run adds a second file to the same directory, which TensorBoard merges.
    pub fn create(logdir: &Path) -> Result<Self, TensorboardError> {
        fs::create_dir_all(logdir).map_err(|e| TensorboardError::io(logdir, e))?;
        let wall_time = now();
        let host = fs::read_to_string("/etc/hostname").ok().map(|h| h.trim().to_string()).filter(|h| !h.is_empty());
        let host = host.unwrap_or_else(|| "localhost".into());
        let name = format!("events.out.tfevents.{:010}.{host}.{}.m2depth", wall_time as u64, std::process::id());
        let path = logdir.join(name);
        let file = File::create(&path).map_err(|e| TensorboardError::io(&path, e))?;
        let mut writer = Self { path, out: BufWriter::new(file) };
        writer.write_event(&Event { wall_time, step: 0, what: What::FileVersion("brain.Event:2".into()) })?;
        writer.flush()?;
        Ok(writer)
    }

    /// The event file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write_event(&mut self, event: &Event) -> Result<(), TensorboardError> {
        if let Some(e) = common::atomic::injected_failure(&self.path) {
            return Err(TensorboardError::io(&self.path, e));
        }
        record::write_record(&mut self.out, &proto::encode_event(event))
            .map_err(|e| TensorboardError::io(&self.path, e))
    }

    /// A scalar point of the plot `tag` at `step`.
    pub fn scalar(&mut self, tag: &str, value: f32, step: u64) -> Result<(), TensorboardError> {
        let values = vec![Value::Scalar { tag: tag.into(), value }];
        self.write_event(&Event { wall_time: now(), step: step as i64, what: What::Summary(values) })
    }

    /// An RGB image (`rgb`: `height × width × 3` bytes, row-major, interleaved), stored as PNG.
    pub fn image_rgb(
        &mut self,
        tag: &str,
        width: u32,
        height: u32,
        rgb: &[u8],
        step: u64,
    ) -> Result<(), TensorboardError> {
        let expected = width as usize * height as usize * 3;
        if rgb.len() != expected {
            return Err(TensorboardError::ImageSize { tag: tag.into(), bytes: rgb.len(), width, height });
        }
        let mut encoded = Vec::new();
        image::codecs::png::PngEncoder::new(&mut encoded)
            .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
            .map_err(|source| TensorboardError::Png { tag: tag.into(), source })?;
        let image = Image { height, width, colorspace: 3, encoded };
        let values = vec![Value::Image { tag: tag.into(), image }];
        self.write_event(&Event { wall_time: now(), step: step as i64, what: What::Summary(values) })
    }

    /// Pushes buffered records to the file.
    pub fn flush(&mut self) -> Result<(), TensorboardError> {
        if let Some(e) = common::atomic::injected_failure(&self.path) {
            return Err(TensorboardError::io(&self.path, e));
        }
        self.out.flush().map_err(|e| TensorboardError::io(&self.path, e))
    }
}

use image::ImageEncoder;

/// A TensorBoard log that cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TensorboardError {
    /// The event file could not be created, written or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The event file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// An image whose buffer does not hold width × height RGB pixels.
    #[error("TensorBoard image `{tag}`: {bytes} bytes for {width}×{height} RGB (expected {})", *width as usize * *height as usize * 3)]
    ImageSize {
        /// The image's tag.
        tag: String,
        /// Bytes given.
        bytes: usize,
        /// Width, in pixels.
        width: u32,
        /// Height, in pixels.
        height: u32,
    },
    /// The PNG encoder failed.
    #[error("TensorBoard image `{tag}`: PNG encoding failed: {source}")]
    Png {
        /// The image's tag.
        tag: String,
        /// The encoder's error.
        source: image::ImageError,
    },
    /// An event file is damaged.
    #[error("{}: {source}", path.display())]
    Damaged {
        /// The event file.
        path: PathBuf,
        /// What is damaged.
        source: EventFileError,
    },
}

impl TensorboardError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), source }
    }
}

/// A damaged event file: its framing or a payload.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum EventFileError {
    /// The record framing (lengths, CRCs).
    #[error(transparent)]
    Record(#[from] record::RecordError),
    /// A record's payload (the `Event` protobuf).
    #[error(transparent)]
    Proto(#[from] proto::ProtoError),
}

/// Reads every event of a file (checking the framing CRCs).
pub fn read_events(path: &Path) -> Result<Vec<Event>, TensorboardError> {
    let bytes = fs::read(path).map_err(|e| TensorboardError::io(path, e))?;
    let damaged = |source: EventFileError| TensorboardError::Damaged { path: path.to_path_buf(), source };
    let records = record::read_records(&bytes).map_err(|e| damaged(e.into()))?;
    records.into_iter().map(|r| proto::decode_event(r).map_err(|e| damaged(e.into()))).collect()
}

#[cfg(test)]
mod tests;
