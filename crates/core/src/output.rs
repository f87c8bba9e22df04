//! Rendered images and their files: OpenEXR (RGBA f32, premultiplied, ZIP) and a PNG preview.
//!
//! Every file is written whole or not at all: the bytes go to a temporary file beside the
//! target, which is renamed over it only once it is complete (`docs/conventions.md`, "Output").

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// A premultiplied linear RGBA image, row-major, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    width: usize,
    height: usize,
    pixels: Vec<[f32; 4]>,
}

impl Image {
    /// A transparent black image.
    pub fn new(width: usize, height: usize) -> Image {
        Image {
            width,
            height,
            pixels: vec![[0.0; 4]; width * height],
        }
    }

    /// An image from its pixels (row-major, `width * height` of them).
    pub fn from_pixels(width: usize, height: usize, pixels: Vec<[f32; 4]>) -> Image {
        assert_eq!(
            pixels.len(),
            width * height,
            "pixel count must match the size"
        );
        Image {
            width,
            height,
            pixels,
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn pixels(&self) -> &[[f32; 4]] {
        &self.pixels
    }
    pub fn pixels_mut(&mut self) -> &mut [[f32; 4]] {
        &mut self.pixels
    }
    /// Pixel `(x, y)`, `y = 0` the top row.
    pub fn get(&self, x: usize, y: usize) -> [f32; 4] {
        self.pixels[y * self.width + x]
    }

    /// Writes OpenEXR: scanlines, channels R, G, B, A as 32-bit float, ZIP compression.
    pub fn write_exr(&self, path: &Path) -> Result<()> {
        use exr::prelude::{
            Blocks, Compression, Encoding, LineOrder, SpecificChannels, WritableImage,
        };
        let (w, h) = (self.width, self.height);
        let channels = SpecificChannels::rgba(|exr::math::Vec2(x, y): exr::math::Vec2<usize>| {
            let p = self.pixels[y * w + x];
            (p[0], p[1], p[2], p[3])
        });
        let encoding = Encoding {
            compression: Compression::ZIP16,
            blocks: Blocks::ScanLines,
            line_order: LineOrder::Increasing,
        };
        let image = exr::image::Image::from_encoded_channels((w, h), encoding, channels);
        write_atomically(path, |file| {
            let mut buffer = std::io::Cursor::new(Vec::new());
            image
                .write()
                .to_buffered(&mut buffer)
                .map_err(|e| e.to_string())?;
            file.write_all(buffer.get_ref()).map_err(|e| e.to_string())
        })
    }

    /// Reads an RGBA OpenEXR file (for tests and comparisons).
    pub fn read_exr(path: &Path) -> Result<Image> {
        let image = exr::prelude::read_first_rgba_layer_from_file(
            path,
            |resolution, _| Image::new(resolution.width(), resolution.height()),
            |img: &mut Image, pos: exr::math::Vec2<usize>, (r, g, b, a): (f32, f32, f32, f32)| {
                let w = img.width;
                img.pixels[pos.y() * w + pos.x()] = [r, g, b, a];
            },
        )
        .map_err(|e| Error::BadHeader {
            path: path.to_path_buf(),
            reason: format!("not a readable RGBA OpenEXR file: {e}"),
        })?;
        Ok(image.layer_data.channel_data.pixels)
    }

    /// The image over an opaque background, sRGB-encoded to 8 bits per channel.
    pub fn to_srgb8(&self, background: [f32; 3]) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.pixels.len() * 3);
        for p in &self.pixels {
            for c in 0..3 {
                let linear = p[c] + (1.0 - p[3]) * background[c];
                out.push(srgb_encode(linear));
            }
        }
        out
    }

    /// Writes a PNG preview: the image over `background` (linear RGB), sRGB 8-bit.
    pub fn write_png(&self, path: &Path, background: [f32; 3]) -> Result<()> {
        use image::ImageEncoder;
        let bytes = self.to_srgb8(background);
        let (w, h) = (self.width as u32, self.height as u32);
        write_atomically(path, |file| {
            image::codecs::png::PngEncoder::new(file)
                .write_image(&bytes, w, h, image::ExtendedColorType::Rgb8)
                .map_err(|e| e.to_string())
        })
    }
}

/// Linear to sRGB, 8 bits, rounded.
pub fn srgb_encode(linear: f32) -> u8 {
    let x = linear.clamp(0.0, 1.0);
    let s = if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// Checks that `path` can be written: its directory exists and it is not a directory.
pub fn check_writable(path: &Path) -> Result<()> {
    let dir = parent_dir(path);
    if !dir.is_dir() {
        return Err(Error::Output {
            path: path.to_path_buf(),
            reason: format!(
                "the directory '{}' does not exist; create it or write elsewhere",
                dir.display()
            ),
        });
    }
    if path.is_dir() {
        return Err(Error::Output {
            path: path.to_path_buf(),
            reason: "it is a directory; give a file name".into(),
        });
    }
    Ok(())
}

fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Writes through `fill` into a temporary file beside `path`, then renames it over `path`; on
/// any failure the temporary file is removed and `path` is left as it was.
pub fn write_atomically(
    path: &Path,
    fill: impl FnOnce(&mut std::fs::File) -> std::result::Result<(), String>,
) -> Result<()> {
    check_writable(path)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = parent_dir(path).join(format!(".{name}.{}.tmp", std::process::id()));
    let fail = |reason: String| {
        let _ = std::fs::remove_file(&tmp);
        Error::Output {
            path: path.to_path_buf(),
            reason,
        }
    };
    let mut file = std::fs::File::create(&tmp).map_err(|e| fail(e.to_string()))?;
    fill(&mut file).map_err(fail)?;
    file.sync_all().map_err(|e| fail(e.to_string()))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(|e| fail(e.to_string()))
}
