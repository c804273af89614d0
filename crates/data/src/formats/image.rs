//! PNG and JPEG images through the `image` crate, as planar `[3, H, W]` floats in [0, 1].

use std::path::Path;

use image::{GrayImage, ImageFormat, RgbImage};

use crate::error::{DataError, Result};
use crate::raster::{ImageF32, MaskMap};

fn image_error(path: &Path, source: image::ImageError) -> DataError {
    match source {
        image::ImageError::IoError(e) => DataError::io(path, e),
        source => DataError::Image { path: path.to_path_buf(), source },
    }
}

/// Reads an image as RGB (grey and RGBA inputs are converted).
pub fn read_rgb(path: &Path) -> Result<ImageF32> {
    let img = image::ImageReader::open(path)
        .map_err(|e| DataError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))?
        .decode()
        .map_err(|e| image_error(path, e))?
        .into_rgb8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    let mut out = ImageF32::new(3, h, w, 0.0);
    for (x, y, p) in img.enumerate_pixels() {
        for c in 0..3 {
            out.set(c, y as usize, x as usize, p.0[c] as f32 / 255.0);
        }
    }
    Ok(out)
}

/// Reads a grey image and thresholds it (`value > threshold`), e.g. DTU's `depth_visual` masks.
pub fn read_mask(path: &Path, threshold: u8) -> Result<MaskMap> {
    let img = image::open(path).map_err(|e| image_error(path, e))?.into_luma8();
    Ok(MaskMap {
        width: img.width() as usize,
        height: img.height() as usize,
        data: img.as_raw().iter().map(|&v| v > threshold).collect(),
    })
}

/// Width and height from the header, without decoding the pixels.
pub fn dimensions(path: &Path) -> Result<(usize, usize)> {
    let (w, h) = image::ImageReader::open(path)
        .map_err(|e| DataError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))?
        .into_dimensions()
        .map_err(|e| image_error(path, e))?;
    Ok((w as usize, h as usize))
}

/// Decodes the whole image (a truncated or corrupt pixel stream fails here, not only a bad header) and returns
/// its width and height; the pixels are dropped.
pub fn decode_check(path: &Path) -> Result<(usize, usize)> {
    let img = image::ImageReader::open(path)
        .map_err(|e| DataError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))?
        .decode()
        .map_err(|e| image_error(path, e))?;
    Ok((img.width() as usize, img.height() as usize))
}

fn format_of(path: &Path) -> Result<ImageFormat> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("png") => Ok(ImageFormat::Png),
        Some("jpg") | Some("jpeg") => Ok(ImageFormat::Jpeg),
        _ => Err(DataError::malformed(path, "image files must end in .png, .jpg or .jpeg")),
    }
}

fn create_parent(path: &Path) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| DataError::io(parent, e))?;
    }
    Ok(())
}

/// Writes a `[3, H, W]` image in [0, 1] as 8-bit PNG or JPEG (quality 95), by the file's extension.
pub fn write_rgb(path: &Path, img: &ImageF32) -> Result<()> {
    let format = format_of(path)?;
    let mut rgb = RgbImage::new(img.width as u32, img.height as u32);
    for (x, y, p) in rgb.enumerate_pixels_mut() {
        for c in 0..3 {
            p.0[c] = (img.at(c, y as usize, x as usize).clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    create_parent(path)?;
    match format {
        ImageFormat::Jpeg => {
            let file = std::fs::File::create(path).map_err(|e| DataError::io(path, e))?;
            let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(file), 95);
            enc.encode_image(&rgb).map_err(|e| image_error(path, e))
        }
        _ => rgb.save_with_format(path, format).map_err(|e| image_error(path, e)),
    }
}

/// Writes a mask as an 8-bit grey PNG (255 = valid).
pub fn write_mask(path: &Path, mask: &MaskMap) -> Result<()> {
    let data = mask.data.iter().map(|&m| if m { 255 } else { 0 }).collect();
    let img = GrayImage::from_raw(mask.width as u32, mask.height as u32, data)
        .ok_or_else(|| DataError::malformed(path, "mask buffer does not match its size"))?;
    create_parent(path)?;
    img.save_with_format(path, format_of(path)?).map_err(|e| image_error(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::TempDir;

    fn pattern() -> ImageF32 {
        let mut img = ImageF32::new(3, 6, 10, 0.0);
        for y in 0..6 {
            for x in 0..10 {
                img.set(0, y, x, x as f32 / 9.0);
                img.set(1, y, x, y as f32 / 5.0);
                img.set(2, y, x, 0.5);
            }
        }
        img
    }

    #[test]
    fn png_round_trips_to_8_bit_precision() {
        let dir = TempDir::new("img");
        let path = dir.path().join("a/b.png");
        let img = pattern();
        write_rgb(&path, &img).unwrap();
        assert_eq!(dimensions(&path).unwrap(), (10, 6));
        let back = read_rgb(&path).unwrap();
        assert_eq!((back.channels, back.height, back.width), (3, 6, 10));
        for (a, b) in img.data.iter().zip(&back.data) {
            assert!((a - b).abs() <= 0.5 / 255.0 + 1e-6);
        }
    }

    #[test]
    fn jpeg_is_close() {
        let dir = TempDir::new("img");
        let path = dir.path().join("c.jpg");
        write_rgb(&path, &pattern()).unwrap();
        let back = read_rgb(&path).unwrap();
        let err: f32 = pattern().data.iter().zip(&back.data).map(|(a, b)| (a - b).abs()).sum::<f32>() / 180.0;
        assert!(err < 0.03, "{err}");
    }

    #[test]
    fn masks_round_trip_and_bad_files_are_named() {
        let dir = TempDir::new("img");
        let path = dir.path().join("m.png");
        let mask = MaskMap { width: 3, height: 1, data: vec![true, false, true] };
        write_mask(&path, &mask).unwrap();
        assert_eq!(read_mask(&path, 10).unwrap(), mask);
        let bad = dir.path().join("bad.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let msg = read_rgb(&bad).unwrap_err().to_string();
        assert!(msg.contains("bad.png"), "{msg}");
        let missing = read_rgb(&dir.path().join("none.jpg")).unwrap_err().to_string();
        assert!(missing.contains("none.jpg"), "{missing}");
        assert!(write_rgb(&dir.path().join("x.bmp"), &pattern()).is_err());
    }

    #[test]
    fn a_truncated_png_passes_the_header_but_not_the_decode() {
        let dir = TempDir::new("img");
        let path = dir.path().join("t.png");
        let mut noisy = ImageF32::new(3, 48, 64, 0.0);
        for (i, v) in noisy.data.iter_mut().enumerate() {
            *v = ((i * 7919) % 251) as f32 / 250.0;
        }
        write_rgb(&path, &noisy).unwrap();
        assert_eq!(decode_check(&path).unwrap(), (64, 48));
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        assert_eq!(dimensions(&path).unwrap(), (64, 48), "the header is intact");
        let msg = decode_check(&path).unwrap_err().to_string();
        assert!(msg.contains("t.png"), "{msg}");
    }
}
