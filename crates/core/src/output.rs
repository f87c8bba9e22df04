//! Rendered images and their files: OpenEXR (RGBA f32, premultiplied, ZIP) and a PNG preview.
//!
//! Every file is written whole or not at all: the bytes go to a temporary file beside the
//! target, which is renamed over it only once it is complete (`docs/conventions.md`, "Output").

use std::fs::File;
use std::io::{BufWriter, Write};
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

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// The pixels, row-major from the top row: premultiplied linear RGBA.
    pub fn pixels(&self) -> &[[f32; 4]] {
        &self.pixels
    }
    /// The pixels, to change.
    pub fn pixels_mut(&mut self) -> &mut [[f32; 4]] {
        &mut self.pixels
    }
    /// Pixel `(x, y)`, `y = 0` the top row.
    pub fn get(&self, x: usize, y: usize) -> [f32; 4] {
        self.pixels[y * self.width + x]
    }

    /// Writes OpenEXR: scanlines, channels R, G, B, A as 32-bit float, ZIP compression.
    pub fn write_exr(&self, path: &Path) -> Result<()> {
        self.stage_exr(path)?.commit()
    }

    /// [`Image::write_exr`] staged, to be committed with the command's other outputs.
    pub fn stage_exr(&self, path: &Path) -> Result<Staged> {
        stage_bytes(path, &self.exr_bytes(path)?)
    }

    /// The OpenEXR file of [`Image::write_exr`] in memory (`path` for messages).
    pub fn exr_bytes(&self, path: &Path) -> Result<Vec<u8>> {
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
        let mut buffer = std::io::Cursor::new(Vec::new());
        image
            .write()
            .to_buffered(&mut buffer)
            .map_err(|e| Error::Output {
                path: path.to_path_buf(),
                reason: e.to_string(),
            })?;
        Ok(buffer.into_inner())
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
        let thresholds = srgb_thresholds();
        let mut out = Vec::with_capacity(self.pixels.len() * 3);
        for p in &self.pixels {
            for c in 0..3 {
                let linear = p[c] + (1.0 - p[3]) * background[c];
                // [`srgb_encode`] by its thresholds: the same byte, without a `powf`.
                out.push(thresholds.partition_point(|&t| t <= linear) as u8);
            }
        }
        out
    }

    /// Writes a PNG preview: the image over `background` (linear RGB), sRGB 8-bit.
    pub fn write_png(&self, path: &Path, background: [f32; 3]) -> Result<()> {
        self.stage_png(path, background)?.commit()
    }

    /// The PNG file of [`Image::write_png`] in memory.
    pub fn png_bytes(&self, background: [f32; 3]) -> Result<Vec<u8>> {
        use image::ImageEncoder;
        let rgb = self.to_srgb8(background);
        let mut out = Vec::new();
        image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Best,
            image::codecs::png::FilterType::Adaptive,
        )
        .write_image(
            &rgb,
            self.width as u32,
            self.height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| Error::Output {
            path: PathBuf::from("view.png"),
            reason: e.to_string(),
        })?;
        Ok(out)
    }

    /// [`Image::write_png`] staged, to be committed with the command's other outputs.
    pub fn stage_png(&self, path: &Path, background: [f32; 3]) -> Result<Staged> {
        let bytes = self.to_srgb8(background);
        stage(
            path,
            png_rgb8(&bytes, self.width as u32, self.height as u32),
        )
    }
}

/// `t[b - 1]`: the least linear `f32` that [`srgb_encode`] takes to `b` or more, for `b` in
/// 1..=255, found by bisection over the bit patterns of `[0, 1]` (whose order is the floats'
/// order) once per process. [`srgb_encode`] is non-decreasing, so the number of thresholds at
/// or below `x` is its byte.
fn srgb_thresholds() -> &'static [f32; 255] {
    static T: std::sync::OnceLock<[f32; 255]> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        std::array::from_fn(|i| {
            let b = i as u8 + 1;
            let (mut lo, mut hi) = (0u32, 1f32.to_bits());
            while lo < hi {
                let mid = lo + (hi - lo) / 2;
                if srgb_encode(f32::from_bits(mid)) >= b {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            f32::from_bits(lo)
        })
    })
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

/// Where an output goes, resolved before any work (`docs/conventions.md`, "Output").
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum OutputTarget {
    /// A regular file or a new name, after following symlinks: written to a temporary file
    /// beside it and renamed onto it (a symlink keeps pointing at it).
    File(PathBuf),
    /// A character device such as `/dev/null`: written through directly.
    Device(PathBuf),
}

impl OutputTarget {
    /// The path written.
    pub fn path(&self) -> &Path {
        match self {
            OutputTarget::File(p) | OutputTarget::Device(p) => p,
        }
    }

    /// A name for "the same file": the canonical directory and the file name (which may not
    /// exist yet), so that two outputs naming one file by two paths are told apart.
    pub fn identity(&self) -> PathBuf {
        let p = self.path();
        match (p.parent(), p.file_name()) {
            (Some(dir), Some(name)) => {
                let dir = if dir.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    dir
                };
                std::fs::canonicalize(dir)
                    .unwrap_or_else(|_| dir.to_path_buf())
                    .join(name)
            }
            _ => p.to_path_buf(),
        }
    }
}

/// Resolves the output path `path`: symlinks are followed (at most 40), a regular file or a new
/// name in an existing directory is a [`OutputTarget::File`], a character device a
/// [`OutputTarget::Device`]; a directory, FIFO, socket or block device is refused, as is a name
/// in a directory that does not exist.
pub fn resolve_output(path: &Path) -> Result<OutputTarget> {
    let refuse = |reason: String| Error::Output {
        path: path.to_path_buf(),
        reason,
    };
    let mut p = path.to_path_buf();
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let to = std::fs::read_link(&p).map_err(|e| refuse(io_reason(&e)))?;
                p = if to.is_absolute() {
                    to
                } else {
                    parent_dir(&p).join(to)
                };
            }
            Ok(m) if m.is_file() && m.permissions().readonly() => {
                return Err(refuse(format!(
                    "{} is read-only; make it writable (chmod u+w) or write elsewhere",
                    shown(&p, path)
                )))
            }
            Ok(m) if m.is_file() => return Ok(OutputTarget::File(p)),
            Ok(m) if m.is_dir() => {
                return Err(refuse(format!(
                    "{} is a directory; give a file name",
                    shown(&p, path)
                )))
            }
            Ok(m) => {
                return match special_kind(&m) {
                    Special::CharDevice => Ok(OutputTarget::Device(p)),
                    kind => Err(refuse(format!(
                        "{} is a {}, not a file; write to a regular file (or a character \
                         device such as /dev/null)",
                        shown(&p, path),
                        kind.name()
                    ))),
                };
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let dir = parent_dir(&p);
                if !dir.is_dir() {
                    return Err(refuse(format!(
                        "the directory '{}' does not exist; create it or write elsewhere",
                        dir.display()
                    )));
                }
                return Ok(OutputTarget::File(p));
            }
            Err(e) => return Err(refuse(io_reason(&e))),
        }
    }
    Err(refuse(
        "it is a chain of more than 40 symbolic links (a loop?); give the file itself".into(),
    ))
}

/// The identity of the file `path` names, symlinks followed: its device and inode (two paths,
/// hard links too, name one file when their identities agree); `None` when nothing is there.
pub fn file_identity(path: &Path) -> Option<(u64, u64)> {
    let m = std::fs::metadata(path).ok()?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        Some((m.dev(), m.ino()))
    }
    #[cfg(not(unix))]
    {
        let _ = m;
        None
    }
}

/// `p`, said as the target of `given` when a symlink led there.
fn shown(p: &Path, given: &Path) -> String {
    if p == given {
        "it".into()
    } else {
        format!("its target {}", p.display())
    }
}

/// The kinds of file that are neither regular files, directories nor symlinks.
enum Special {
    CharDevice,
    BlockDevice,
    Fifo,
    Socket,
    Other,
}

impl Special {
    fn name(&self) -> &'static str {
        match self {
            Special::CharDevice => "character device",
            Special::BlockDevice => "block device",
            Special::Fifo => "FIFO (named pipe)",
            Special::Socket => "socket",
            Special::Other => "special file",
        }
    }
}

fn special_kind(m: &std::fs::Metadata) -> Special {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = m.file_type();
        if t.is_char_device() {
            Special::CharDevice
        } else if t.is_block_device() {
            Special::BlockDevice
        } else if t.is_fifo() {
            Special::Fifo
        } else if t.is_socket() {
            Special::Socket
        } else {
            Special::Other
        }
    }
    #[cfg(not(unix))]
    {
        let _ = m;
        Special::Other
    }
}

/// An I/O error as a sentence (never a Debug dump).
pub fn io_reason(e: &std::io::Error) -> String {
    use std::io::ErrorKind;
    match e.kind() {
        ErrorKind::NotFound => "no such file or directory".into(),
        ErrorKind::PermissionDenied => "permission denied".into(),
        ErrorKind::UnexpectedEof => "the file ends too early (truncated)".into(),
        _ => {
            let text = e.to_string();
            // std's text ends in " (os error N)": keep the words.
            match text.find(" (os error") {
                Some(at) => text[..at].to_string(),
                None => text,
            }
        }
    }
}

/// Checks that `path` can be written: [`resolve_output`].
pub fn check_writable(path: &Path) -> Result<()> {
    resolve_output(path).map(|_| ())
}

fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Writes through `fill` to `path` whole or not at all ([`resolve_output`]): the one way every
/// output of the project is written. For a file, into a temporary file beside the
/// (symlink-followed) target, buffered, flushed and synced, then renamed onto it; on any
/// failure the temporary file is removed and the target left as it was. For a character
/// device, directly. A command with several outputs stages each ([`stage`]) and commits them
/// once all are written.
pub fn write_atomically(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    stage(path, fill)?.commit()
}

/// An output written whole to a temporary file (a character device is written through at
/// once), not yet in place: [`Staged::commit`] renames it onto its target; dropping it uncommitted
/// removes the temporary file. Temporary files are listed while they exist, so that an
/// interrupted process removes them ([`abandon_temporaries`]).
#[derive(Debug)]
pub struct Staged {
    /// The path the user gave, for messages.
    given: PathBuf,
    kind: StagedKind,
}

#[derive(Debug)]
enum StagedKind {
    File { tmp: PathBuf, target: PathBuf },
    Done,
}

/// The temporary files of this process that exist now (a set: an orbit stages one per frame
/// and takes each off again).
static TEMPORARIES: std::sync::Mutex<Option<std::collections::HashSet<PathBuf>>> =
    std::sync::Mutex::new(None);

fn temporaries() -> std::sync::MutexGuard<'static, Option<std::collections::HashSet<PathBuf>>> {
    TEMPORARIES.lock().unwrap_or_else(|e| e.into_inner())
}

/// Removes every temporary file of this process and keeps the list locked for ever, so that
/// no other thread makes or renames one afterwards: for a process about to end on a signal
/// (the CLI's SIGINT and SIGTERM handler), which then leaves no temporary file behind.
pub fn abandon_temporaries() {
    let list = temporaries();
    for tmp in list.iter().flatten() {
        let _ = std::fs::remove_file(tmp);
    }
    std::mem::forget(list);
}

/// A temporary name beside `target`: `.NAME.PID.N.tmp`, N counting this process's files.
fn temporary_beside(target: &Path) -> PathBuf {
    static COUNT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    parent_dir(target).join(format!(".{name}.{}.{n}.tmp", std::process::id()))
}

/// Writes through `fill` to a new temporary file beside `target` (created exclusively: a
/// symlink or file of that name is never followed or reused), synced; the temporary path.
fn write_temporary(
    target: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> std::result::Result<PathBuf, String> {
    let tmp = temporary_beside(target);
    let file = {
        // Listed before it exists and made under the list's lock, so that an interrupted
        // process removes it (the lock is never released once the process is ending).
        let mut list = temporaries();
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .map_err(|e| io_reason(&e))?;
        list.get_or_insert_with(Default::default)
            .insert(tmp.clone());
        file
    };
    let written = (|| {
        let mut w = BufWriter::new(file);
        fill(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()
    })();
    if let Err(e) = written {
        forget_temporary(&tmp, true);
        return Err(io_reason(&e));
    }
    Ok(tmp)
}

/// Takes `tmp` off the list of temporary files, removing it when `remove`.
fn forget_temporary(tmp: &Path, remove: bool) {
    let mut list = temporaries();
    if remove {
        let _ = std::fs::remove_file(tmp);
    }
    if let Some(list) = list.as_mut() {
        list.remove(tmp);
    }
}

/// Writes the output `path` through `fill` whole, to a temporary file beside its
/// (symlink-followed) target, and returns it staged (a character device is written now).
pub fn stage(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<Staged> {
    let fail = |reason: String| Error::Output {
        path: path.to_path_buf(),
        reason,
    };
    let kind = match resolve_output(path)? {
        // A device is no file that could be whole or absent: it is written through now.
        OutputTarget::Device(target) => {
            let file = std::fs::OpenOptions::new()
                .write(true)
                .open(&target)
                .map_err(|e| fail(io_reason(&e)))?;
            let mut w = BufWriter::new(file);
            fill(&mut w)
                .and_then(|()| w.flush())
                .map_err(|e| fail(io_reason(&e)))?;
            StagedKind::Done
        }
        OutputTarget::File(target) => StagedKind::File {
            tmp: write_temporary(&target, fill).map_err(fail)?,
            target,
        },
    };
    Ok(Staged {
        given: path.to_path_buf(),
        kind,
    })
}

/// Writes `bytes` as the output `path` whole, staged ([`stage`]).
pub fn stage_bytes(path: &Path, bytes: &[u8]) -> Result<Staged> {
    stage(path, |w| w.write_all(bytes))
}

/// Writes through `fill` as a new file `name` of `dir` whole, staged to be committed with
/// [`Staged::commit_new`]: nothing of that name is followed (a symlink there is not written
/// through) or replaced.
pub fn stage_new(
    dir: &Path,
    name: &str,
    fill: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<Staged> {
    let target = dir.join(name);
    let tmp = write_temporary(&target, fill).map_err(|reason| Error::Output {
        path: target.clone(),
        reason,
    })?;
    Ok(Staged {
        given: target.clone(),
        kind: StagedKind::File { tmp, target },
    })
}

impl Staged {
    /// The path the user gave.
    pub fn path(&self) -> &Path {
        &self.given
    }

    /// Puts the output in place: renames the temporary file onto its target (a symlink given
    /// keeps pointing at it), or writes a device.
    pub fn commit(mut self) -> Result<()> {
        let fail = |given: &Path, reason: String| Error::Output {
            path: given.to_path_buf(),
            reason,
        };
        match std::mem::replace(&mut self.kind, StagedKind::Done) {
            StagedKind::File { tmp, target } => {
                let list = temporaries();
                let renamed = std::fs::rename(&tmp, &target);
                drop(list);
                forget_temporary(&tmp, renamed.is_err());
                renamed.map_err(|e| fail(&self.given, io_reason(&e)))
            }
            StagedKind::Done => Ok(()),
        }
    }

    /// Puts a [`stage_new`] output in place only if nothing has its name (a hard link made
    /// from the temporary file, which fails on any existing name, a dangling symlink too, and
    /// follows none): `Ok(false)` when the name is taken, the output still staged.
    pub fn commit_new(&mut self) -> Result<bool> {
        let StagedKind::File { tmp, target } = &self.kind else {
            return Ok(true);
        };
        let list = temporaries();
        let linked = std::fs::hard_link(tmp, target);
        drop(list);
        match linked {
            Ok(()) => {
                forget_temporary(tmp, true);
                self.kind = StagedKind::Done;
                Ok(true)
            }
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => Ok(false),
            Err(e) => Err(Error::Output {
                path: self.given.clone(),
                reason: io_reason(&e),
            }),
        }
    }

    /// The same output staged under another new name of its folder (after [`commit_new`]
    /// found its name taken).
    ///
    /// [`commit_new`]: Staged::commit_new
    pub fn rename_to(&mut self, name: &str) {
        if let StagedKind::File { target, .. } = &mut self.kind {
            target.set_file_name(name);
            self.given = target.clone();
        }
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if let StagedKind::File { tmp, .. } = &self.kind {
            forget_temporary(tmp, true);
        }
    }
}

/// Writes `bytes` to `path` whole or not at all ([`write_atomically`]).
pub fn write_bytes_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically(path, |w| w.write_all(bytes))
}

/// Writes 8-bit RGB pixels (row-major, `width x height`) as a PNG, whole or not at all.
pub fn write_png_rgb8(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<()> {
    write_atomically(path, png_rgb8(rgb, width, height))
}

/// The writer of a PNG of 8-bit RGB pixels, for [`stage`] and its kin.
pub fn png_rgb8(
    rgb: &[u8],
    width: u32,
    height: u32,
) -> impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()> + '_ {
    use image::ImageEncoder;
    move |w| {
        image::codecs::png::PngEncoder::new_with_quality(
            w,
            image::codecs::png::CompressionType::Best,
            image::codecs::png::FilterType::Adaptive,
        )
        .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(std::io::Error::other)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_thresholds_give_srgb_encode_bit_for_bit() {
        let t = srgb_thresholds();
        let by_threshold = |x: f32| t.partition_point(|&v| v <= x) as u8;
        let mut x = -0.01f32;
        while x < 1.02 {
            assert_eq!(by_threshold(x), srgb_encode(x), "{x}");
            x += 1.0 / 65536.0;
        }
        // Every threshold and its neighbours.
        for &v in t.iter() {
            for y in [
                f32::from_bits(v.to_bits() - 1),
                v,
                f32::from_bits(v.to_bits() + 1),
            ] {
                assert_eq!(by_threshold(y), srgb_encode(y), "{y}");
            }
        }
        for y in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, 1.0, 2.0] {
            assert_eq!(by_threshold(y), srgb_encode(y), "{y}");
        }
    }
}
