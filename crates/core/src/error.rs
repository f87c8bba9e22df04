//! The library's one error type. Every message names the problem and, where there is one, the fix.

use std::path::PathBuf;

/// Everything that can go wrong in `sampar-core`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// An operating-system error on a named file (said in words, never as a dump).
    #[error("{path}: {}", crate::output::io_reason(source))]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// Volume dimensions that describe no volume (zero, or a product that overflows).
    #[error("invalid volume dimensions {dims:?}: {reason}")]
    InvalidDims {
        /// The dimensions given.
        dims: Vec<u64>,
        /// Why they describe no volume.
        reason: String,
    },
    /// A volume larger than the library will allocate.
    #[error(
        "a volume of {dims:?} {dtype} voxels needs {bytes} bytes, more than the limit of {limit}"
    )]
    TooLarge {
        /// The volume's dimensions.
        dims: [usize; 3],
        /// Its voxel type.
        dtype: &'static str,
        /// The bytes it needs.
        bytes: u128,
        /// The limit, and where it comes from.
        limit: String,
    },
    /// A data file whose length disagrees with its header or flags.
    #[error(
        "{path}: holds {actual} bytes of voxel data but {expected} were expected ({what}); \
         check --dims and --dtype, or the header"
    )]
    SizeMismatch {
        /// The data file.
        path: PathBuf,
        /// The bytes the header or flags call for.
        expected: u64,
        /// The bytes the file holds.
        actual: u64,
        /// What the expected size was computed from.
        what: String,
    },
    /// A raw file whose dimensions or voxel type are given neither by options nor by its name.
    #[error(
        "{path}: the {missing} of this raw file {} unknown; pass --dims NX,NY,NZ --dtype \
         u8|u16|i16|f32, or name the file like name_256x256x128_uint8.raw",
        if missing.contains(" and ") { "are" } else { "is" }
    )]
    RawShapeUnknown {
        /// The raw file.
        path: PathBuf,
        /// What is missing: the dimensions, the voxel type or both.
        missing: String,
    },
    /// A detached NRRD header whose data file cannot be opened.
    #[error(
        "{header}: its data file {data} cannot be opened ({}); put the data file beside \
         the header or correct the header's `data file:` line",
        crate::output::io_reason(source)
    )]
    DataFile {
        /// The header.
        header: PathBuf,
        /// The data file it names.
        data: PathBuf,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// A voxel type name that is not one of u8, u16, i16, f32.
    #[error("unknown voxel type '{0}': use one of u8, u16, i16, f32")]
    UnknownDtype(String),
    /// A volume file whose header cannot be read.
    #[error("{path}: {reason}")]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// What is wrong with its header.
        reason: String,
    },
    /// A file format or feature the readers do not support.
    #[error("{path}: {reason}")]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// What it uses that is not supported, and what to do.
        reason: String,
    },
    /// A non-finite value in a float volume.
    #[error(
        "the volume holds a non-finite value ({value}) at voxel ({i}, {j}, {k}); \
         give --nan VALUE, --nan min or --nan max to map NaN and infinities to a value \
         (images often mark \"no data\" with NaN), or replace them before rendering"
    )]
    NonFinite {
        /// The voxel's x index.
        i: usize,
        /// Its y index.
        j: usize,
        /// Its z index.
        k: usize,
        /// The value (NaN or an infinity).
        value: f32,
    },
    /// A bad spacing.
    #[error(
        "invalid spacing {0:?}: every spacing must be a number from 1e-30 to 1e30 world units \
         per voxel (--spacing SX,SY,SZ)"
    )]
    InvalidSpacing([f64; 3]),
    /// A transfer function that cannot be used.
    #[error("transfer function: {0}")]
    TransferFunction(String),
    /// A camera that defines no view.
    #[error("camera: {0}")]
    Camera(String),
    /// A render setting that is out of range.
    #[error("{0}")]
    InvalidSetting(String),
    /// What a command would allocate exceeds the memory this process may use
    /// ([`crate::memory::Estimate`]); nothing was allocated for it.
    #[error("not enough memory: {0}")]
    TooMuchMemory(String),
    /// Writing an output file failed; nothing was left at `path`.
    #[error("cannot write {path}: {reason}")]
    Output {
        /// The output path.
        path: PathBuf,
        /// Why it could not be written.
        reason: String,
    },
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
