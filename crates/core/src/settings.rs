//! Every knob of the engines in one place: the options a user sets, typed once.
//!
//! [`RenderOptions`] is what a user may say about how an image is computed: each field is
//! `None` when not given, its values typed ([`Switch`] for on/off, [`KernelName`], the engine
//! and mode enums, numbers in checked ranges). The command line derives its flags from it
//! (with the `clap` feature: `--help` lists every enum's values and aliases), the viewer and
//! the Python binding fill the same struct, and one table ([`Opt::engines`]) says which engine
//! takes which option. [`RenderOptions::settings`] checks it against that table and resolves
//! the defaults into the [`RenderSettings`] the engines read.
//!
//! ```
//! use sampar_core::settings::{Engine, KernelName, Opt, RenderOptions, Switch};
//!
//! let mut o = RenderOptions::default();
//! o.set(Opt::Kernel, "trilinear")?; // a name users know, for lagrange2
//! o.set(Opt::Shade, "on")?;
//! assert_eq!(o.kernel, Some(KernelName::Lagrange2));
//! assert_eq!(o.shade, Some(Switch::On));
//! assert!(o.set(Opt::Shade, "yes").is_err()); // on or off, nothing else
//! let s = o.settings(None, None)?;
//! assert_eq!(s.engine, Engine::ShearWarp);
//! assert!(s.shearwarp.shading.is_some());
//! // An option of another engine is refused, not ignored.
//! o.set(Opt::Spp, "2")?;
//! assert!(o.settings(None, None).unwrap_err().to_string().contains("--spp applies to"));
//! # Ok::<(), sampar_core::Error>(())
//! ```

pub use crate::datapath::arith::{Arith, FixedFormat};
pub use crate::datapath::classify::{ProjectionMode, DEFAULT_PREINTEGRATE};
pub use crate::datapath::kernel::Kernel;
pub use crate::datapath::shade::Shading;
pub use crate::engine::raycast::RaycastSettings;
pub use crate::engine::shearwarp::lanes::LaneChoice;
pub use crate::engine::shearwarp::ShearWarpSettings;
pub use crate::geometry::shear::{BaseScale, Crop};
pub use crate::render::{Engine, RenderSettings};

use crate::data::orientation::Orientation;
use crate::{Error, Result};

// ---------------------------------------------------------------------------------------------
// Named values
// ---------------------------------------------------------------------------------------------

/// A value named by a word: its names, aliases and help written once, from which come its
/// parsing (case-insensitive), the error that lists the names, and with the `clap` feature
/// `--help`'s possible values.
pub trait Choice: Sized + Copy + PartialEq + 'static {
    /// The flag that takes these values (without its dashes), for the error message.
    const FLAG: &'static str;
    /// Every value, in the order `--help` lists them.
    const VALUES: &'static [Self];
    /// The value's name, the other names it is known by, and one line of help.
    fn describe(self) -> (&'static str, &'static [&'static str], &'static str);

    /// The name the value is written with.
    fn choice_name(self) -> &'static str {
        self.describe().0
    }

    /// The value called `text` (its name or an alias, any case), or an error naming the flag
    /// and every name.
    fn from_name(text: &str) -> Result<Self> {
        let t = text.trim().to_ascii_lowercase();
        Self::VALUES
            .iter()
            .copied()
            .find(|v| {
                let (name, aliases, _) = v.describe();
                name == t || aliases.contains(&t.as_str())
            })
            .ok_or_else(|| {
                Error::InvalidSetting(format!("--{} {text:?}: say {}", Self::FLAG, Self::names()))
            })
    }

    /// `a, b or c`: every name.
    fn names() -> String {
        let names: Vec<&str> = Self::VALUES.iter().map(|v| v.choice_name()).collect();
        match names.split_last() {
            Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
            _ => names.join(""),
        }
    }
}

/// `clap::ValueEnum` from [`Choice`]: the possible values of `--help`, with their aliases.
macro_rules! value_enum {
    ($($t:ty),*) => {$(
        #[cfg(feature = "clap")]
        impl clap::ValueEnum for $t {
            fn value_variants<'a>() -> &'a [Self] {
                <$t as Choice>::VALUES
            }
            fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
                let (name, aliases, help) = Choice::describe(*self);
                // The aliases are accepted and, named in the help, found.
                let help = match aliases {
                    [] => help.to_string(),
                    _ => format!("{help} (also {})", aliases.join(", ")),
                };
                Some(
                    clap::builder::PossibleValue::new(name)
                        .aliases(aliases.iter().copied())
                        .help(help),
                )
            }
        }
    )*};
}

/// An option that is on or off: exactly `on` or `off`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Switch {
    /// On.
    On,
    /// Off.
    Off,
}

impl Switch {
    /// True for [`Switch::On`].
    pub fn is_on(self) -> bool {
        self == Switch::On
    }

    /// `On` for true.
    pub fn from_bool(on: bool) -> Switch {
        if on {
            Switch::On
        } else {
            Switch::Off
        }
    }
}

impl Choice for Switch {
    const FLAG: &'static str = "shade";
    const VALUES: &'static [Self] = &[Switch::On, Switch::Off];
    fn describe(self) -> (&'static str, &'static [&'static str], &'static str) {
        match self {
            Switch::On => ("on", &[], "on"),
            Switch::Off => ("off", &[], "off"),
        }
    }
}

/// The resampling kernels by name (`--kernel`); the sinc's taps are `--kernel-size`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelName {
    /// One tap, the nearest voxel.
    Nearest,
    /// Two taps: trilinear interpolation.
    Lagrange2,
    /// Three taps, quadratic Lagrange.
    Lagrange3,
    /// Three taps of equal weight (blurs).
    Box3,
    /// A Lanczos-windowed sinc of `--kernel-size` taps.
    Sinc,
}

impl Choice for KernelName {
    const FLAG: &'static str = "kernel";
    const VALUES: &'static [Self] = &[
        KernelName::Nearest,
        KernelName::Lagrange2,
        KernelName::Lagrange3,
        KernelName::Box3,
        KernelName::Sinc,
    ];
    fn describe(self) -> (&'static str, &'static [&'static str], &'static str) {
        match self {
            KernelName::Nearest => ("nearest", &["nn"], "one tap, the nearest voxel"),
            KernelName::Lagrange2 => (
                "lagrange2",
                &["trilinear", "linear"],
                "two taps: trilinear interpolation (the default)",
            ),
            KernelName::Lagrange3 => (
                "lagrange3",
                &["quadratic", "triquadratic"],
                "three taps, quadratic Lagrange through the nearest voxel and its neighbours",
            ),
            KernelName::Box3 => ("box3", &["box"], "three taps of weight 1/3 (blurs)"),
            KernelName::Sinc => (
                "sinc",
                &["lanczos"],
                "a Lanczos-windowed sinc of --kernel-size taps (2 to 8)",
            ),
        }
    }
}

impl KernelName {
    /// The kernel of this name with `size` taps (required for the sinc; for the others
    /// optional, and then their fixed size).
    pub fn kernel(self, size: Option<usize>) -> Result<Kernel> {
        let name = match self {
            KernelName::Nearest => "nearest",
            KernelName::Lagrange2 => "lagrange2",
            KernelName::Lagrange3 => "lagrange3",
            KernelName::Box3 => "box3",
            KernelName::Sinc => "sinc",
        };
        Kernel::parse(name, size)
    }
}

impl Choice for Engine {
    const FLAG: &'static str = "engine";
    const VALUES: &'static [Self] = &[Engine::ShearWarp, Engine::Emulator, Engine::Raycast];
    fn describe(self) -> (&'static str, &'static [&'static str], &'static str) {
        match self {
            Engine::ShearWarp => (
                "shearwarp",
                &["shear-warp"],
                "the paper's algorithm as a direct computation (the default)",
            ),
            Engine::Emulator => (
                "emulator",
                &[],
                "the cycle-level pipeline hardware: shearwarp's bits, or a clear refusal of a \
                 view its i-stage cannot hold",
            ),
            Engine::Raycast => ("raycast", &["raycaster"], "the sample-order reference"),
        }
    }
}

impl Choice for ProjectionMode {
    const FLAG: &'static str = "mode";
    const VALUES: &'static [Self] = &[
        ProjectionMode::Composite,
        ProjectionMode::Mip,
        ProjectionMode::Minip,
        ProjectionMode::Average,
    ];
    fn describe(self) -> (&'static str, &'static [&'static str], &'static str) {
        match self {
            ProjectionMode::Composite => (
                "composite",
                &[],
                "emission-absorption compositing (the default)",
            ),
            ProjectionMode::Mip => ("mip", &["max"], "maximum intensity projection"),
            ProjectionMode::Minip => ("minip", &["min"], "minimum intensity projection"),
            ProjectionMode::Average => ("average", &["mean"], "the mean value along the ray"),
        }
    }
}

impl Choice for LaneChoice {
    const FLAG: &'static str = "simd";
    const VALUES: &'static [Self] = &[
        LaneChoice::Auto,
        LaneChoice::Scalar,
        LaneChoice::Avx2,
        LaneChoice::Avx512,
        LaneChoice::Portable,
    ];
    fn describe(self) -> (&'static str, &'static [&'static str], &'static str) {
        match self {
            LaneChoice::Auto => (
                "auto",
                &["on"],
                "the fastest vector lanes this CPU has, measured once per run (the default)",
            ),
            LaneChoice::Scalar => ("off", &["scalar"], "the scalar loops"),
            LaneChoice::Avx2 => (
                "avx2",
                &[],
                "eight AVX2 lanes (refused where the CPU lacks them)",
            ),
            LaneChoice::Avx512 => (
                "avx512",
                &[],
                "sixteen AVX-512 lanes (refused where the CPU lacks them)",
            ),
            LaneChoice::Portable => (
                "portable",
                &[],
                "the vector kernels on plain Rust arrays (any CPU)",
            ),
        }
    }
}

value_enum!(Switch, KernelName, Engine, ProjectionMode, LaneChoice);

// ---------------------------------------------------------------------------------------------
// The options and the engines that take them
// ---------------------------------------------------------------------------------------------

/// One render option: its flag, its Python keyword, and the engines that take it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Opt {
    /// `--engine`.
    Engine,
    /// `--kernel`.
    Kernel,
    /// `--kernel-size`.
    KernelSize,
    /// `--pyramid`.
    Pyramid,
    /// `--mode`.
    Mode,
    /// `--arith`.
    Arith,
    /// `--pipelines`.
    Pipelines,
    /// `--base-scale`.
    BaseScale,
    /// `--preintegrate`.
    Preintegrate,
    /// `--shade`.
    Shade,
    /// `--ambient`.
    Ambient,
    /// `--diffuse`.
    Diffuse,
    /// `--specular`.
    Specular,
    /// `--specular-power`.
    SpecularPower,
    /// `--skip`.
    Skip,
    /// `--simd`.
    Simd,
    /// `--step`.
    Step,
    /// `--spp`.
    Spp,
    /// `--threads`.
    Threads,
    /// `--crop`.
    Crop,
}

const EVERY_ENGINE: &[Engine] = &[Engine::ShearWarp, Engine::Emulator, Engine::Raycast];
const SLICE_ENGINES: &[Engine] = &[Engine::ShearWarp, Engine::Emulator];
const LIT_ENGINES: &[Engine] = &[Engine::ShearWarp, Engine::Raycast];

impl Opt {
    /// Every option, in the order of `--help`.
    pub const ALL: [Opt; 20] = [
        Opt::Engine,
        Opt::Kernel,
        Opt::KernelSize,
        Opt::Pyramid,
        Opt::Mode,
        Opt::Arith,
        Opt::Pipelines,
        Opt::BaseScale,
        Opt::Preintegrate,
        Opt::Shade,
        Opt::Ambient,
        Opt::Diffuse,
        Opt::Specular,
        Opt::SpecularPower,
        Opt::Skip,
        Opt::Simd,
        Opt::Step,
        Opt::Spp,
        Opt::Threads,
        Opt::Crop,
    ];

    /// The long flag without its dashes (`kernel-size`).
    pub fn flag(self) -> &'static str {
        match self {
            Opt::Engine => "engine",
            Opt::Kernel => "kernel",
            Opt::KernelSize => "kernel-size",
            Opt::Pyramid => "pyramid",
            Opt::Mode => "mode",
            Opt::Arith => "arith",
            Opt::Pipelines => "pipelines",
            Opt::BaseScale => "base-scale",
            Opt::Preintegrate => "preintegrate",
            Opt::Shade => "shade",
            Opt::Ambient => "ambient",
            Opt::Diffuse => "diffuse",
            Opt::Specular => "specular",
            Opt::SpecularPower => "specular-power",
            Opt::Skip => "skip",
            Opt::Simd => "simd",
            Opt::Step => "step",
            Opt::Spp => "spp",
            Opt::Threads => "threads",
            Opt::Crop => "crop",
        }
    }

    /// The keyword of a language binding (`kernel_size`).
    pub fn keyword(self) -> String {
        self.flag().replace('-', "_")
    }

    /// The option of a keyword or a flag name (`kernel_size`, `kernel-size`).
    pub fn from_keyword(name: &str) -> Option<Opt> {
        let flag = name.replace('_', "-");
        Opt::ALL.into_iter().find(|o| o.flag() == flag)
    }

    /// The engines that take this option. One table, read by the command line, the viewer and
    /// the bindings: an option given to another engine is refused ([`RenderOptions::settings`]).
    /// Shading (`--shade`) is an option of every engine, so that `--shade off` is always
    /// accepted; the emulator refuses `on` (it has no gradient stages), and its coefficients
    /// belong to the engines that shade.
    pub fn engines(self) -> &'static [Engine] {
        match self {
            Opt::Kernel | Opt::KernelSize | Opt::Arith | Opt::BaseScale | Opt::Preintegrate => {
                SLICE_ENGINES
            }
            Opt::Pipelines => &[Engine::Emulator],
            Opt::Skip | Opt::Simd => &[Engine::ShearWarp],
            Opt::Step | Opt::Spp => &[Engine::Raycast],
            Opt::Ambient | Opt::Diffuse | Opt::Specular | Opt::SpecularPower => LIT_ENGINES,
            Opt::Engine | Opt::Pyramid | Opt::Mode | Opt::Shade | Opt::Threads | Opt::Crop => {
                EVERY_ENGINE
            }
        }
    }

    /// True when `engine` takes this option.
    pub fn applies_to(self, engine: Engine) -> bool {
        self.engines().contains(&engine)
    }

    /// The error for this option given to an engine that does not take it.
    fn not_for(self, engine: Engine) -> Error {
        let names: Vec<&str> = self.engines().iter().map(|e| e.name()).collect();
        Error::InvalidSetting(format!(
            "--{} applies to --engine {}, not to --engine {}; drop it or choose that engine",
            self.flag(),
            names.join(" and "),
            engine.name()
        ))
    }
}

/// The render options a user gave; `None` is "not given" (the engine's default). With the
/// `clap` feature these are the flags of `sampar-cli render` (flattened into its arguments).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct RenderOptions {
    /// Rendering engine (default shearwarp).
    #[cfg_attr(feature = "clap", arg(long, value_enum, ignore_case = true))]
    pub engine: Option<Engine>,
    /// Resampling kernel of shear-warp and the emulator (default lagrange2, trilinear).
    #[cfg_attr(feature = "clap", arg(long, value_enum, ignore_case = true))]
    pub kernel: Option<KernelName>,
    /// Taps per axis of the sinc kernel, 2 to 8.
    #[cfg_attr(feature = "clap", arg(long))]
    pub kernel_size: Option<usize>,
    /// Sample from the mip-map pyramid. Shear-warp and the emulator (default on) pick the
    /// level per slice (Eq. 2, 6; parallel views need none above 0); the ray caster (default
    /// off) per sample from the pixel footprint.
    #[cfg_attr(feature = "clap", arg(long, value_enum))]
    pub pyramid: Option<Switch>,
    /// What a ray makes of its samples (default composite); mip, minip and average colour the
    /// maximum, minimum or mean value by the transfer function, opacity 1 where the ray meets
    /// the volume. Every engine.
    #[cfg_attr(feature = "clap", arg(long, value_enum, ignore_case = true))]
    pub mode: Option<ProjectionMode>,
    /// Datapath arithmetic of shear-warp and the emulator: f32 (the default), fixed (default
    /// widths), fixed:WEIGHT,ACC (fraction bits), or
    /// fixed:weight=12,acc=12,accbits=40,voxel=8,color=12,trans=16.
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_arith))]
    pub arith: Option<Arith>,
    /// Emulator: the hardware pipelines N_p, 1 to 64 (default 4).
    #[cfg_attr(feature = "clap", arg(long))]
    pub pipelines: Option<usize>,
    /// Shear-warp and emulator: base-plane rays per voxel along each in-slice axis, 1 to 8
    /// (1 is the paper's base plane), or auto (the default): the smallest that makes a
    /// base-plane pixel at the volume's centre no larger than an image pixel, at most 4.
    #[cfg_attr(
        feature = "clap",
        arg(long, value_parser = parse_base_scale)
    )]
    pub base_scale: Option<BaseScale>,
    /// Shear-warp and emulator: sub-steps per slice step, 1 to 16: the value is taken linear
    /// along each ray between its samples at consecutive slices and each segment composited in
    /// N sub-steps (no more volume reads); 1 samples the slices alone (the paper's datapath).
    #[cfg_attr(
        feature = "clap",
        arg(long, value_parser = parse_preintegrate)
    )]
    pub preintegrate: Option<u32>,
    /// Gradient shading (default: the transfer function's "shade", else off):
    /// post-classification Phong with a headlight (docs/conventions.md). Shear-warp and
    /// raycast; the emulator takes off alone.
    #[cfg_attr(feature = "clap", arg(long, value_enum))]
    pub shade: Option<Switch>,
    /// With shading: the ambient coefficient ka (default 0.1).
    #[cfg_attr(feature = "clap", arg(long, allow_hyphen_values = true))]
    pub ambient: Option<f32>,
    /// With shading: the diffuse coefficient kd (default 0.7).
    #[cfg_attr(feature = "clap", arg(long, allow_hyphen_values = true))]
    pub diffuse: Option<f32>,
    /// With shading: the specular coefficient ks (default 0.2).
    #[cfg_attr(feature = "clap", arg(long, allow_hyphen_values = true))]
    pub specular: Option<f32>,
    /// With shading: the specular power p, a whole number 1 to 128 (default 10).
    #[cfg_attr(feature = "clap", arg(long))]
    pub specular_power: Option<u32>,
    /// Shear-warp: skip samples that cannot change a pixel (empty space, opaque pixels;
    /// default on). The image is the same bits either way; off shows what skipping buys.
    #[cfg_attr(feature = "clap", arg(long, value_enum))]
    pub skip: Option<Switch>,
    /// Shear-warp: the inner loops (default auto). The image is the same bits in every case;
    /// SAMPAR_SIMD sets what auto picks.
    #[cfg_attr(feature = "clap", arg(long, value_enum, ignore_case = true))]
    pub simd: Option<LaneChoice>,
    /// Ray caster: step in units of the smallest spacing (default 0.5).
    #[cfg_attr(feature = "clap", arg(long, allow_hyphen_values = true))]
    pub step: Option<f64>,
    /// Ray caster: N x N rays per pixel (default 1).
    #[cfg_attr(feature = "clap", arg(long))]
    pub spp: Option<usize>,
    /// Worker threads (default: one per core). The image is the same for any count.
    #[cfg_attr(feature = "clap", arg(long))]
    pub threads: Option<usize>,
    /// Render only what lies in the world box X0,X1,Y0,Y1,Z0,Z1 (VTK's cropping region), in
    /// every engine.
    #[cfg_attr(
        feature = "clap",
        arg(long, allow_hyphen_values = true, value_parser = parse_crop)
    )]
    pub crop: Option<[f64; 6]>,
}

impl RenderOptions {
    /// The options given, in [`Opt::ALL`]'s order.
    pub fn given(&self) -> Vec<Opt> {
        Opt::ALL
            .into_iter()
            .filter(|&o| self.value_text(o).is_some())
            .collect()
    }

    /// The engine these options render with.
    pub fn engine(&self) -> Engine {
        self.engine.unwrap_or(Engine::ShearWarp)
    }

    /// Sets `opt` from its text, as the flag reads it (`"lagrange3"`, `"on"`, `"1,2,3,4,5,6"`),
    /// or refuses it naming the flag.
    pub fn set(&mut self, opt: Opt, text: &str) -> Result<()> {
        let bad =
            |reason: String| Error::InvalidSetting(format!("--{} {text}: {reason}", opt.flag()));
        match opt {
            Opt::Engine => self.engine = Some(Engine::from_name(text)?),
            Opt::Kernel => self.kernel = Some(KernelName::from_name(text)?),
            Opt::KernelSize => self.kernel_size = Some(parse_count(text).map_err(bad)?),
            Opt::Pyramid => self.pyramid = Some(switch(opt, text)?),
            Opt::Mode => self.mode = Some(ProjectionMode::from_name(text)?),
            Opt::Arith => self.arith = Some(parse_arith(text).map_err(bad)?),
            Opt::Pipelines => self.pipelines = Some(parse_count(text).map_err(bad)?),
            Opt::BaseScale => self.base_scale = Some(parse_base_scale(text).map_err(bad)?),
            Opt::Preintegrate => self.preintegrate = Some(parse_preintegrate(text).map_err(bad)?),
            Opt::Shade => self.shade = Some(switch(opt, text)?),
            Opt::Ambient => self.ambient = Some(parse_real(text).map_err(bad)?),
            Opt::Diffuse => self.diffuse = Some(parse_real(text).map_err(bad)?),
            Opt::Specular => self.specular = Some(parse_real(text).map_err(bad)?),
            Opt::SpecularPower => self.specular_power = Some(parse_count(text).map_err(bad)?),
            Opt::Skip => self.skip = Some(switch(opt, text)?),
            Opt::Simd => self.simd = Some(LaneChoice::from_name(text)?),
            Opt::Step => self.step = Some(parse_real(text).map_err(bad)?),
            Opt::Spp => self.spp = Some(parse_count(text).map_err(bad)?),
            Opt::Threads => self.threads = Some(parse_count(text).map_err(bad)?),
            Opt::Crop => self.crop = Some(parse_crop(text).map_err(bad)?),
        }
        Ok(())
    }

    /// Forgets `opt` (back to the engine's default).
    pub fn clear(&mut self, opt: Opt) {
        match opt {
            Opt::Engine => self.engine = None,
            Opt::Kernel => self.kernel = None,
            Opt::KernelSize => self.kernel_size = None,
            Opt::Pyramid => self.pyramid = None,
            Opt::Mode => self.mode = None,
            Opt::Arith => self.arith = None,
            Opt::Pipelines => self.pipelines = None,
            Opt::BaseScale => self.base_scale = None,
            Opt::Preintegrate => self.preintegrate = None,
            Opt::Shade => self.shade = None,
            Opt::Ambient => self.ambient = None,
            Opt::Diffuse => self.diffuse = None,
            Opt::Specular => self.specular = None,
            Opt::SpecularPower => self.specular_power = None,
            Opt::Skip => self.skip = None,
            Opt::Simd => self.simd = None,
            Opt::Step => self.step = None,
            Opt::Spp => self.spp = None,
            Opt::Threads => self.threads = None,
            Opt::Crop => self.crop = None,
        }
    }

    /// The value of `opt` as its flag takes it, or `None` when not given: what
    /// [`RenderOptions::set`] reads back to the same value.
    pub fn value_text(&self, opt: Opt) -> Option<String> {
        let list = |v: &[f64]| v.iter().map(f64::to_string).collect::<Vec<_>>().join(",");
        match opt {
            Opt::Engine => self.engine.map(|v| v.choice_name().into()),
            Opt::Kernel => self.kernel.map(|v| v.choice_name().into()),
            Opt::KernelSize => self.kernel_size.map(|v| v.to_string()),
            Opt::Pyramid => self.pyramid.map(|v| v.choice_name().into()),
            Opt::Mode => self.mode.map(|v| v.choice_name().into()),
            Opt::Arith => self.arith.map(|v| v.name()),
            Opt::Pipelines => self.pipelines.map(|v| v.to_string()),
            Opt::BaseScale => self.base_scale.map(|v| v.name()),
            Opt::Preintegrate => self.preintegrate.map(|v| v.to_string()),
            Opt::Shade => self.shade.map(|v| v.choice_name().into()),
            Opt::Ambient => self.ambient.map(|v| v.to_string()),
            Opt::Diffuse => self.diffuse.map(|v| v.to_string()),
            Opt::Specular => self.specular.map(|v| v.to_string()),
            Opt::SpecularPower => self.specular_power.map(|v| v.to_string()),
            Opt::Skip => self.skip.map(|v| v.choice_name().into()),
            Opt::Simd => self.simd.map(|v| v.choice_name().into()),
            Opt::Step => self.step.map(|v| v.to_string()),
            Opt::Spp => self.spp.map(|v| v.to_string()),
            Opt::Threads => self.threads.map(|v| v.to_string()),
            Opt::Crop => self.crop.map(|v| list(&v)),
        }
    }

    /// The given options as flags (`["--kernel", "lagrange3", ...]`): a command line that
    /// gives the same options.
    pub fn flags(&self) -> Vec<String> {
        self.given()
            .into_iter()
            .flat_map(|o| {
                let value = self.value_text(o).expect("given");
                [format!("--{}", o.flag()), value]
            })
            .collect()
    }

    /// These options with those that `engine` does not take dropped, and the engine set: what
    /// a front end that switches engines (the viewer) keeps of a command line's options.
    pub fn for_engine(&self, engine: Engine) -> RenderOptions {
        let mut kept = *self;
        for o in self.given() {
            if !o.applies_to(engine) {
                kept.clear(o);
            }
        }
        kept.engine = Some(engine);
        kept
    }

    /// Refuses an option that the engine does not take ([`Opt::engines`]).
    pub fn check_engine(&self) -> Result<()> {
        let engine = self.engine();
        match self.given().into_iter().find(|o| !o.applies_to(engine)) {
            Some(o) => Err(o.not_for(engine)),
            None => Ok(()),
        }
    }

    /// The shading these options and a transfer function that says `tf_shade` ask for:
    /// `--shade` wins over the transfer function's `"shade"`; the coefficients only with
    /// shading on.
    pub fn shading(&self, tf_shade: Option<bool>) -> Result<Option<Shading>> {
        let on = self.shade.map(Switch::is_on).or(tf_shade).unwrap_or(false);
        if !on {
            let coefficients = [
                Opt::Ambient,
                Opt::Diffuse,
                Opt::Specular,
                Opt::SpecularPower,
            ];
            if let Some(o) = coefficients
                .into_iter()
                .find(|&o| self.value_text(o).is_some())
            {
                return Err(Error::InvalidSetting(format!(
                    "--{} sets a shading coefficient, but shading is off; give --shade on",
                    o.flag()
                )));
            }
            return Ok(None);
        }
        let d = Shading::default();
        let shading = Shading {
            ambient: self.ambient.unwrap_or(d.ambient),
            diffuse: self.diffuse.unwrap_or(d.diffuse),
            specular: self.specular.unwrap_or(d.specular),
            power: self.specular_power.unwrap_or(d.power),
        };
        shading.check()?;
        Ok(Some(shading))
    }

    /// The crop box in the engines' native frame: the world box given, moved by the volume's
    /// `orientation` (refused for an oblique volume, whose world box is no box of its voxels).
    pub fn native_crop(&self, orientation: Option<&Orientation>) -> Result<Option<Crop>> {
        match (self.crop, orientation) {
            (Some(world), Some(o)) => {
                Crop::new(world)?;
                let native = o.native_box(world).ok_or_else(|| {
                    Error::InvalidSetting(format!(
                        "--crop {world:?}: this volume lies oblique in its world ({}), so a \
                         world box is not a box of its voxels; give --orientation ignore to \
                         crop (and view) it in index x spacing",
                        o.source()
                    ))
                })?;
                Ok(Some(Crop::new(native)?))
            }
            (Some(world), None) => Ok(Some(Crop::new(world)?)),
            (None, _) => Ok(None),
        }
    }

    /// The settings the engines read: the options checked against the engine
    /// ([`RenderOptions::check_engine`]) and the defaults filled in. `orientation` is the
    /// volume's (the crop box is in its world); `tf_shade` the transfer function's `"shade"`.
    pub fn settings(
        &self,
        orientation: Option<&Orientation>,
        tf_shade: Option<bool>,
    ) -> Result<RenderSettings> {
        self.check_engine()?;
        let mode = self.mode.unwrap_or_default();
        let crop = self.native_crop(orientation)?;
        let shading = self.shading(tf_shade)?;
        let kernel = self.kernel.unwrap_or(KernelName::Lagrange2);
        let defaults = ShearWarpSettings::default();
        Ok(RenderSettings {
            engine: self.engine(),
            raycast: RaycastSettings {
                step: self.step.unwrap_or(0.5),
                spp: self.spp.unwrap_or(1),
                mip: self.pyramid.is_some_and(Switch::is_on),
                mode,
                crop,
                shading,
            },
            shearwarp: ShearWarpSettings {
                kernel: kernel.kernel(self.kernel_size)?,
                mip: self.pyramid.is_none_or(Switch::is_on),
                mode,
                crop,
                arith: self.arith.unwrap_or_default(),
                skip: self.skip.is_none_or(Switch::is_on),
                lanes: self.simd.unwrap_or_default(),
                base_scale: self.base_scale.unwrap_or(BaseScale::Auto),
                preintegrate: self.preintegrate.unwrap_or(defaults.preintegrate),
                shading,
                ..defaults
            },
            pipelines: self.pipelines.unwrap_or(4),
            threads: self.threads,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// The values' parsers, shared by the flags and the bindings
// ---------------------------------------------------------------------------------------------

fn switch(opt: Opt, text: &str) -> Result<Switch> {
    Switch::from_name(text)
        .map_err(|_| Error::InvalidSetting(format!("--{} {text:?}: say on or off", opt.flag())))
}

/// The reason of a core parse error that names its flag (`--arith X: reason; use ...`).
fn reason(e: Error) -> String {
    let text = match e {
        Error::InvalidSetting(s) => s,
        other => other.to_string(),
    };
    match text.strip_prefix("--") {
        Some(rest) => rest
            .split_once(": ")
            .map_or(text.clone(), |(_, r)| r.to_string()),
        None => text,
    }
}

/// A whole number (a count).
pub fn parse_count<T: std::str::FromStr>(text: &str) -> std::result::Result<T, String> {
    text.trim()
        .parse::<T>()
        .map_err(|_| format!("'{text}' is not a whole number >= 0"))
}

/// A finite number.
pub fn parse_real<T: std::str::FromStr + Into<f64> + Copy>(
    text: &str,
) -> std::result::Result<T, String> {
    match text.trim().parse::<T>() {
        Ok(v) if v.into().is_finite() => Ok(v),
        _ => Err(format!("'{text}' is not a finite number")),
    }
}

/// `--arith`: `f32`, `fixed`, `fixed:W,A` or `fixed:key=value,...`.
pub fn parse_arith(text: &str) -> std::result::Result<Arith, String> {
    Arith::parse(text).map_err(reason)
}

/// `--base-scale`: `auto` or 1 to 8.
pub fn parse_base_scale(text: &str) -> std::result::Result<BaseScale, String> {
    BaseScale::parse(text).map_err(reason)
}

/// `--preintegrate N`: 1 to `MAX_PREINTEGRATE`.
pub fn parse_preintegrate(text: &str) -> std::result::Result<u32, String> {
    let max = crate::datapath::classify::MAX_PREINTEGRATE;
    match text.trim().parse::<u32>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n),
        _ => Err(format!(
            "'{text}': sub-steps per slice step are a whole number from 1 (off) to {max}"
        )),
    }
}

/// `N` comma-separated finite numbers.
pub fn parse_numbers<const N: usize>(
    text: &str,
    what: &str,
) -> std::result::Result<[f64; N], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {N} comma-separated {what}, got '{text}'"));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("'{p}' is not a finite number (in '{text}')"))?;
    }
    Ok(out)
}

/// `N` comma-separated whole numbers `>= 0`.
pub fn parse_whole<const N: usize>(
    text: &str,
    what: &str,
) -> std::result::Result<[usize; N], String> {
    let v = parse_numbers::<N>(text, what)?;
    let mut out = [0usize; N];
    for (o, x) in out.iter_mut().zip(v) {
        if x < 0.0 || x.fract() != 0.0 || x > (1u64 << 53) as f64 {
            return Err(format!("'{text}': {what} must be whole numbers >= 0"));
        }
        *o = x as usize;
    }
    Ok(out)
}

/// `X,Y,Z`.
pub fn parse_vec3(text: &str) -> std::result::Result<glam::DVec3, String> {
    parse_numbers::<3>(text, "numbers X,Y,Z").map(glam::DVec3::from_array)
}

/// `--crop X0,X1,Y0,Y1,Z0,Z1`: six numbers.
pub fn parse_crop(text: &str) -> std::result::Result<[f64; 6], String> {
    parse_numbers::<6>(text, "numbers X0,X1,Y0,Y1,Z0,Z1")
}

/// `--window W,L`: two numbers.
pub fn parse_window(text: &str) -> std::result::Result<(f64, f64), String> {
    let [w, l] = parse_numbers::<2>(text, "numbers WIDTH,LEVEL")?;
    Ok((w, l))
}

/// `W,H` in pixels.
pub fn parse_size(text: &str) -> std::result::Result<[usize; 2], String> {
    parse_whole::<2>(text, "sizes W,H")
}

/// `NX,NY,NZ`.
pub fn parse_dims(text: &str) -> std::result::Result<[usize; 3], String> {
    parse_whole::<3>(text, "dimensions NX,NY,NZ")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every name and alias of every named value reads back to its value, and an unknown
    /// name is refused with the names that work.
    #[test]
    fn every_name_and_alias_parses_to_its_value() {
        fn check<T: Choice + std::fmt::Debug>() {
            for &v in T::VALUES {
                let (name, aliases, help) = v.describe();
                assert!(!help.is_empty());
                assert_eq!(T::from_name(name).unwrap(), v);
                assert_eq!(T::from_name(&name.to_ascii_uppercase()).unwrap(), v);
                for a in aliases {
                    assert_eq!(T::from_name(a).unwrap(), v, "{a}");
                }
            }
            let e = T::from_name("no-such").unwrap_err().to_string();
            assert!(e.contains(&T::names()), "{e}");
        }
        check::<Switch>();
        check::<KernelName>();
        check::<Engine>();
        check::<ProjectionMode>();
        check::<LaneChoice>();
        assert_eq!(
            KernelName::from_name("trilinear").unwrap(),
            KernelName::Lagrange2
        );
        assert_eq!(LaneChoice::from_name("on").unwrap(), LaneChoice::Auto);
    }

    /// On/off options take exactly `on` or `off`.
    #[test]
    fn switches_take_on_or_off_alone() {
        let mut o = RenderOptions::default();
        for bad in ["yes", "true", "1", "no"] {
            let e = o.set(Opt::Shade, bad).unwrap_err().to_string();
            assert!(e.contains("say on or off"), "{e}");
        }
        o.set(Opt::Skip, "off").unwrap();
        assert_eq!(o.skip, Some(Switch::Off));
    }

    /// Every option's text reads back to the same options.
    #[test]
    fn value_texts_read_back() {
        let mut o = RenderOptions::default();
        for (opt, text) in [
            (Opt::Engine, "emulator"),
            (Opt::Kernel, "sinc"),
            (Opt::KernelSize, "4"),
            (Opt::Pyramid, "off"),
            (Opt::Mode, "mip"),
            (Opt::Arith, "fixed:10,12"),
            (Opt::Pipelines, "8"),
            (Opt::BaseScale, "2"),
            (Opt::Preintegrate, "3"),
            (Opt::Shade, "off"),
            (Opt::Ambient, "0.25"),
            (Opt::Skip, "on"),
            (Opt::Simd, "portable"),
            (Opt::Step, "0.25"),
            (Opt::Spp, "2"),
            (Opt::Threads, "3"),
            (Opt::Crop, "0,1,-2,3,4,5.5"),
        ] {
            o.set(opt, text).unwrap();
        }
        let mut back = RenderOptions::default();
        for pair in o.flags().chunks(2) {
            let opt = Opt::from_keyword(pair[0].trim_start_matches("--")).unwrap();
            back.set(opt, &pair[1]).unwrap();
        }
        assert_eq!(back, o);
    }

    /// The table: an option of another engine is refused naming the engines that take it, and
    /// `for_engine` keeps only what the engine takes.
    #[test]
    fn options_of_another_engine_are_refused_or_dropped() {
        let mut o = RenderOptions::default();
        o.set(Opt::Ambient, "0.3").unwrap();
        o.set(Opt::Shade, "on").unwrap();
        o.set(Opt::Step, "0.25").unwrap();
        o.set(Opt::Engine, "emulator").unwrap();
        let e = o.settings(None, None).unwrap_err().to_string();
        assert!(
            e.contains(
                "--ambient applies to --engine shearwarp and raycast, not to --engine emulator"
            ),
            "{e}"
        );
        let kept = o.for_engine(Engine::Emulator);
        assert_eq!(kept.ambient, None);
        assert_eq!(kept.step, None);
        assert_eq!(kept.shade, Some(Switch::On));
        let ray = o.for_engine(Engine::Raycast);
        assert_eq!(ray.step, Some(0.25));
        assert!(ray.settings(None, None).unwrap().raycast.shading.is_some());
    }

    /// The defaults each engine gets when nothing is given.
    #[test]
    fn defaults_are_the_engines_defaults() {
        let s = RenderOptions::default().settings(None, None).unwrap();
        assert_eq!(s, RenderSettings::default());
    }
}
