//! Where the volume and its transfer function come from: `render`'s reader flags (a file with
//! `--dims`, `--nan`, `--timepoint`, ... or a built-in `--scene`) and its transfer-function
//! flags (`--tf`, `--window`), typed once (with the `clap` feature, the flags themselves) for
//! the command line, the viewer and the Python binding.

use std::path::PathBuf;
use std::time::Instant;

use glam::DVec3;

use crate::data::procedural::Scene;
use crate::data::volume::{NonFinite, Volume, VoxelType};
use crate::datapath::transfer::TransferFunction;
use crate::io::{self, RawOptions};
use crate::settings::Choice;
#[cfg(feature = "clap")]
use crate::settings::{parse_dims, parse_vec3, parse_window};
use crate::{Error, Result};

/// `--orientation`: where a file's volume lies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OrientationChoice {
    /// By the file's orientation, in the patient's RAS+ world (mm).
    File,
    /// Index x spacing is the world, the storage order.
    Ignore,
}

impl Choice for OrientationChoice {
    const FLAG: &'static str = "orientation";
    const VALUES: &'static [Self] = &[OrientationChoice::File, OrientationChoice::Ignore];
    fn describe(self) -> (&'static str, &'static [&'static str], &'static str) {
        match self {
            OrientationChoice::File => (
                "file",
                &[],
                "place the volume in the patient's RAS+ world (mm) by the file's orientation \
                 (the default)",
            ),
            OrientationChoice::Ignore => (
                "ignore",
                &[],
                "index x spacing is the world, the storage order (as raw files always are)",
            ),
        }
    }
}

#[cfg(feature = "clap")]
impl clap::ValueEnum for OrientationChoice {
    fn value_variants<'a>() -> &'a [Self] {
        <Self as Choice>::VALUES
    }
    fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
        let (name, _, help) = self.describe();
        Some(clap::builder::PossibleValue::new(name).help(help))
    }
}

/// How to get the volume: a file (raw, NRRD, NIfTI) or a built-in scene.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct VolumeOptions {
    /// Volume file: .raw (with --dims/--dtype or a name like ct_256x256x128_uint8.raw),
    /// .nrrd/.nhdr, .nii/.nii.gz, or a DICOM folder or .dcm file. Without it, the built-in
    /// scene of --scene is used (rendered by `render`, described by `info`).
    pub volume: Option<PathBuf>,
    /// Built-in scene when no file is given: blobs (the default), constant[:V], ramp,
    /// checker[:CELL], phantom, shell, head (the Shepp-Logan head in HU, oriented RAS+).
    #[cfg_attr(feature = "clap", arg(long))]
    pub scene: Option<String>,
    /// Voxels per axis of the built-in scene.
    #[cfg_attr(feature = "clap", arg(long, default_value_t = 128))]
    pub scene_size: usize,
    /// Raw files: dimensions NX,NY,NZ.
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_dims))]
    pub dims: Option<[usize; 3]>,
    /// Raw files: voxel type u8, u16, i16 or f32.
    #[cfg_attr(feature = "clap", arg(long))]
    pub dtype: Option<String>,
    /// Voxel spacing SX,SY,SZ (overrides the file's).
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_vec3, allow_hyphen_values = true))]
    pub spacing: Option<DVec3>,
    /// Raw files: big-endian data.
    #[cfg_attr(feature = "clap", arg(long))]
    pub big_endian: bool,
    /// NaN and infinities in float data (how many images mark "no data"): map them to VALUE,
    /// or to the least (min) or greatest (max) finite voxel. Default: refuse the volume.
    #[cfg_attr(feature = "clap", arg(long, allow_hyphen_values = true))]
    pub nan: Option<String>,
    /// 4D NIfTI and NRRD files (fMRI, time series): the 3D volume to read, 0-based along the
    /// fourth, non-spatial axis (NIfTI's fourth dimension; NRRD's axis whose kind is not
    /// domain or space). Default: refuse a file holding more than one, saying how many.
    #[cfg_attr(feature = "clap", arg(long))]
    pub timepoint: Option<usize>,
    /// Where a file's volume lies: by its orientation (NIfTI sform, else qform; NRRD space,
    /// space directions and space origin), or by index x spacing.
    #[cfg_attr(feature = "clap", arg(long, value_enum))]
    pub orientation: Option<OrientationChoice>,
    /// DICOM: of a folder holding several series, the SeriesInstanceUID of the one to read
    /// (without it such a folder is refused with the list of its series).
    #[cfg_attr(feature = "clap", arg(long))]
    pub series: Option<String>,
    /// The largest volume to load, in voxels. Default: 40 % of the memory this process may
    /// use (the least of the machine's memory, the cgroup limit and `ulimit -v`) in bytes;
    /// also `SAMPAR_MAX_VOXELS`.
    #[cfg_attr(feature = "clap", arg(long))]
    pub max_voxels: Option<u64>,
}

impl Default for VolumeOptions {
    fn default() -> Self {
        VolumeOptions {
            volume: None,
            scene: None,
            scene_size: 128,
            dims: None,
            dtype: None,
            spacing: None,
            big_endian: false,
            nan: None,
            timepoint: None,
            orientation: None,
            series: None,
            max_voxels: None,
        }
    }
}

/// A loaded volume and where it came from.
pub struct Loaded {
    /// The volume.
    pub volume: Volume,
    /// The built-in scene it was made from, whose preset is the default transfer function.
    pub scene: Option<Scene>,
    /// Seconds the loading took.
    pub load_seconds: f64,
}

impl VolumeOptions {
    /// The reader options by their keyword (a flag's name with `_` for `-`), for a binding's
    /// `load(path, **keywords)`.
    pub const KEYWORDS: [&'static str; 9] = [
        "dims",
        "dtype",
        "spacing",
        "big_endian",
        "nan",
        "timepoint",
        "orientation",
        "series",
        "max_voxels",
    ];

    /// Sets the reader option `keyword` (one of [`VolumeOptions::KEYWORDS`]) from its flag's
    /// text (`"64,64,32"`, `"on"` for a switch), or refuses it naming the flag.
    pub fn set(&mut self, keyword: &str, text: &str) -> Result<()> {
        let flag = keyword.replace('_', "-");
        let bad = |reason: String| Error::InvalidSetting(format!("--{flag} {text}: {reason}"));
        match keyword {
            "dims" => self.dims = Some(crate::settings::parse_dims(text).map_err(bad)?),
            "dtype" => self.dtype = Some(text.to_string()),
            "spacing" => {
                self.spacing = Some(crate::settings::parse_vec3(text).map_err(bad)?);
            }
            "big_endian" => {
                self.big_endian = crate::settings::Switch::from_name(text)
                    .map_err(|_| bad("say on or off".into()))?
                    .is_on();
            }
            "nan" => self.nan = Some(text.to_string()),
            "timepoint" => {
                self.timepoint = Some(crate::settings::parse_count(text).map_err(bad)?);
            }
            "orientation" => self.orientation = Some(OrientationChoice::from_name(text)?),
            "series" => self.series = Some(text.to_string()),
            "max_voxels" => {
                self.max_voxels = Some(crate::settings::parse_count(text).map_err(bad)?);
            }
            other => {
                return Err(Error::InvalidSetting(format!(
                    "unknown reader option '{other}'; they are: {}",
                    Self::KEYWORDS.join(", ")
                )))
            }
        }
        Ok(())
    }

    /// Loads (or makes) the volume these options name.
    pub fn load(&self) -> Result<Loaded> {
        self.load_planned(None)
    }

    /// The reader's options these flags give (`--dims`, `--dtype`, `--nan`, ...).
    pub fn raw_options(&self) -> Result<RawOptions> {
        let a = self;
        let dtype = a
            .dtype
            .as_deref()
            .map(str::parse::<VoxelType>)
            .transpose()?;
        Ok(RawOptions {
            dims: a.dims,
            dtype,
            spacing: a.spacing.map(|s| s.to_array()),
            big_endian: a.big_endian,
            non_finite: match &a.nan {
                Some(s) => NonFinite::parse(s)?,
                None => NonFinite::Refuse,
            },
            timepoint: a.timepoint,
            ignore_orientation: a.orientation == Some(OrientationChoice::Ignore),
            series: a.series.clone(),
        })
    }

    /// Of a volume file (not a built-in scene), what its header says, the voxels unread
    /// (`io::read_info`); `None` for a scene.
    pub fn info(&self) -> Result<Option<crate::io::VolumeInfo>> {
        crate::memory::set_max_voxels(self.max_voxels);
        match &self.volume {
            Some(path) => Ok(Some(io::read_info(path, &self.raw_options()?)?)),
            None => Ok(None),
        }
    }

    /// Of a volume file, the voxels of `part` alone (`io::load_box_counted`), with `plan`
    /// checked for them before they are read, and the bytes read for them.
    pub fn load_part(
        &self,
        part: crate::data::brick::VoxelBox,
        plan: Option<crate::io::plan::PlanCheck>,
    ) -> Result<(Volume, u64)> {
        let path = self.volume.as_ref().ok_or_else(|| {
            Error::InvalidSetting("a built-in scene has no file to read a part of".into())
        })?;
        let raw = self.raw_options()?;
        let read = match plan {
            Some(plan) => {
                crate::io::plan::with_plan(plan, || io::load_box_counted(path, &raw, part))?
            }
            None => io::load_box_counted(path, &raw, part)?,
        };
        let volume = match self.spacing {
            Some(s) => read.volume.respaced(s.to_array())?,
            None => read.volume,
        };
        Ok((volume, read.bytes_read))
    }

    /// [`VolumeOptions::load`] that runs `plan` (what the whole command needs,
    /// [`crate::io::plan::PlanCheck`]) once the volume's size is known and before its voxels
    /// are read or made.
    pub fn load_planned(&self, plan: Option<crate::io::plan::PlanCheck>) -> Result<Loaded> {
        let a = self;
        let start = Instant::now();
        if a.max_voxels == Some(0) {
            return Err(Error::InvalidSetting(
                "--max-voxels 0: give a voxel count of at least 1".into(),
            ));
        }
        crate::memory::set_max_voxels(a.max_voxels);
        let (volume, scene) = match &a.volume {
            Some(path) => {
                let raw = a.raw_options()?;
                let mut volume = match plan {
                    Some(plan) => crate::io::plan::with_plan(plan, || io::load(path, &raw))?,
                    None => io::load(path, &raw)?,
                };
                if let Some(s) = a.spacing {
                    volume = volume.respaced(s.to_array())?;
                }
                (volume, None)
            }
            None => {
                if let Some(t) = a.timepoint.filter(|&t| t > 0) {
                    return Err(Error::InvalidSetting(format!(
                        "--timepoint {t} picks a volume of a 4D NIfTI or NRRD file; the built-in \
                     scenes are 3D: drop it"
                    )));
                }
                let scene = Scene::parse(a.scene.as_deref().unwrap_or("blobs"))?;
                let n = a.scene_size;
                let spacing = a.spacing.map_or([1.0; 3], |s| s.to_array());
                crate::data::volume::checked_voxel_count([n as u64; 3], scene.voxel_type())?;
                if let Some(plan) = plan {
                    plan([n; 3], scene.voxel_type(), 0)?;
                }
                let volume = scene.generate_as([n, n, n], spacing, scene.voxel_type())?;
                let volume = if a.orientation == Some(OrientationChoice::Ignore) {
                    volume.with_orientation(None)
                } else {
                    volume
                };
                (volume, Some(scene))
            }
        };
        Ok(Loaded {
            volume,
            scene,
            load_seconds: start.elapsed().as_secs_f64(),
        })
    }
}

/// How the transfer function is chosen: `--tf` or `--window` (one of them), else the scene's
/// preset, else one made from the volume's histogram.
#[derive(Clone, Debug, Default, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct TransferOptions {
    /// Transfer function: a JSON file or a preset (blobs, ct-bone, ct-bone-shaded, ct-brain,
    /// ct-skin, ct-ventricles, grey-ramp, mri, shell).
    /// Default: the scene's preset, or one derived from the data's histogram.
    #[cfg_attr(feature = "clap", arg(long))]
    pub tf: Option<String>,
    /// A radiology window W,L (width, level, in the data's units: HU for CT): a grey ramp
    /// transfer function over [L - W/2, L + W/2], black and transparent below, white and
    /// opaque above. Not with --tf.
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_window, allow_hyphen_values = true))]
    pub window: Option<(f64, f64)>,
}

impl TransferOptions {
    /// The transfer function for `volume`, made from the built-in `scene` when it was.
    pub fn transfer_function(
        &self,
        volume: &Volume,
        scene: Option<Scene>,
    ) -> Result<TransferFunction> {
        if let Some((w, l)) = self.window {
            if self.tf.is_some() {
                return Err(Error::InvalidSetting(
                    "--window builds the transfer function, and so does --tf: give one of them"
                        .into(),
                ));
            }
            return TransferFunction::window(w, l);
        }
        match (&self.tf, scene) {
            (Some(name), _) => TransferFunction::load(name),
            (None, Some(scene)) => TransferFunction::preset(scene.preset()),
            (None, None) => Ok(TransferFunction::from_histogram(volume)),
        }
    }
}
