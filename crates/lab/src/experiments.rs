//! The paper's experiments (§6, Fig. 10) on procedural stand-ins, and their reference images.
//!
//! Fig. 10 shows six images: (a) an opaque cube, 2x2x2 Lagrange, perspective; (b) an opaque
//! checker cube with nearest neighbour and no mip levels (aliased) and (c) the same with the
//! 3x3x3 box filter on mip levels (anti-aliased); (d) a CT engine block in perspective and (e) in
//! parallel projection, 3x3x3 Lagrange; (f) a ray caster with mip levels, 258 samples deep,
//! comparable to (d). [`experiments`] describes them as data, [`run`] renders each one and its
//! reference, and [`write_report`] writes the images and the error table.
//!
//! The reference of every image is the ray caster (`f64` arithmetic, trilinear field) with
//! `spp x spp` rays per pixel, a step of 0.25 voxel and no mip levels: the closest the project
//! gets to the exact integral of `docs/conventions.md`. The metrics of `sampar_core::metrics`
//! compare two images over all four premultiplied channels.

use std::path::Path;
use std::sync::Arc;

use glam::DVec3;

use sampar_core::datapath::kernel::Kernel;
use sampar_core::geometry::camera::{Camera, Projection};
use sampar_core::metrics::{max_abs_error, psnr, rmse};
use sampar_core::output::{write_bytes_atomically, Image};

use crate::on_off;
use sampar_core::data::procedural::Scene;
use sampar_core::data::pyramid::Pyramid;
use sampar_core::datapath::transfer::TransferFunction;
use sampar_core::render::{self, Engine, RenderSettings};
use sampar_core::settings::RaycastSettings;
use sampar_core::settings::ShearWarpSettings;
use sampar_core::{Error, Result};

/// Step of the reference ray caster, in voxels.
pub const REFERENCE_STEP: f64 = 0.25;
/// Background of the PNG previews (linear RGB): the CLI's default dark grey.
pub const PNG_BACKGROUND: [f32; 3] = [0.1, 0.1, 0.12];

// ---------------------------------------------------------------------------------------------
// The experiments as data
// ---------------------------------------------------------------------------------------------

/// Sizes of one run of the experiments.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperConfig {
    /// Image side in pixels (square images).
    pub size: usize,
    /// Small volumes (32^3 cube, 64^3 checker and phantom) and 2x2 reference rays per pixel,
    /// for tests; otherwise the paper's 64^3, 128^3, 256^3 and 4x4.
    pub quick: bool,
    /// Worker threads (`None`: one per core).
    pub threads: Option<usize>,
}

impl PaperConfig {
    /// The full-size run at `size` pixels.
    pub fn full(size: usize) -> PaperConfig {
        PaperConfig {
            size,
            quick: false,
            threads: None,
        }
    }

    /// The quick run: 96-pixel images on small volumes.
    pub fn quick() -> PaperConfig {
        PaperConfig {
            size: 96,
            quick: true,
            threads: None,
        }
    }

    /// Reference rays per pixel per axis.
    pub fn reference_spp(&self) -> usize {
        if self.quick {
            2
        } else {
            4
        }
    }
}

/// Where an experiment's camera is, relative to its volume.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraSpec {
    /// [`Camera::framing`]: the whole volume in view from `direction`.
    Framing {
        /// From the target towards the eye.
        direction: [f64; 3],
        /// Vertical field of view in degrees (perspective).
        fov_deg: f64,
        /// Parallel projection instead of perspective.
        parallel: bool,
    },
    /// Eye and target given as fractions of the volume's extent (`0` and `1` are the first and
    /// last voxel centres on each axis), perspective with `fov_deg`, up `+y`.
    Placed {
        /// The eye, in fractions of the extent.
        eye: [f64; 3],
        /// The target, in fractions of the extent.
        target: [f64; 3],
        /// Vertical field of view in degrees.
        fov_deg: f64,
    },
}

impl CameraSpec {
    /// The camera for a cubic volume of `edge` voxels (unit spacing) and `size`-pixel images.
    pub fn camera(&self, pyramid: &Pyramid, size: usize) -> Result<Camera> {
        match *self {
            CameraSpec::Framing {
                direction,
                fov_deg,
                parallel,
            } => Camera::framing(
                pyramid.base(),
                Some(DVec3::from_array(direction)),
                parallel,
                fov_deg,
                size,
                size,
            ),
            CameraSpec::Placed {
                eye,
                target,
                fov_deg,
            } => {
                let extent = DVec3::from_array(pyramid.base().extent());
                Camera::new(
                    DVec3::from_array(eye) * extent,
                    DVec3::from_array(target) * extent,
                    DVec3::Y,
                    Projection::Perspective { fov_deg },
                    size,
                    size,
                )
            }
        }
    }
}

/// How an experiment's image is computed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Method {
    /// The shear-warp renderer with `kernel`, on mip levels when `mip`.
    ShearWarp {
        /// The resampling kernel.
        kernel: Kernel,
        /// Slices resampled from mip levels.
        mip: bool,
    },
    /// The ray caster with mip levels from the pixel footprint (Fig. 10f), with as many samples
    /// along the ray through the centre pixel as `samples_per_edge` per volume edge voxel
    /// (the paper's 258 slices for a 256^3 volume: 258/256).
    RaycastMip {
        /// Samples along the centre ray per volume edge voxel.
        samples_per_edge: f64,
    },
}

/// One image of Fig. 10.
#[derive(Clone, Debug, PartialEq)]
pub struct Experiment {
    /// `a` to `f`.
    pub id: char,
    /// What the paper shows in this image.
    pub stands_for: &'static str,
    /// The procedural stand-in for the paper's data.
    pub scene: Scene,
    /// The scene's name as `--scene` takes it.
    pub scene_name: String,
    /// Voxels per axis.
    pub edge: usize,
    /// Where the camera is.
    pub camera: CameraSpec,
    /// The transfer function.
    pub tf: TransferFunction,
    /// How the image is computed.
    pub method: Method,
}

impl Experiment {
    /// `fig10a` ... `fig10f`: the stem of the image files.
    pub fn stem(&self) -> String {
        format!("fig10{}", self.id)
    }

    /// The engine's name for the table.
    pub fn engine_name(&self) -> &'static str {
        match self.method {
            Method::ShearWarp { .. } => Engine::ShearWarp.name(),
            Method::RaycastMip { .. } => Engine::Raycast.name(),
        }
    }

    /// The kernel's name for the table (the ray caster interpolates trilinearly).
    pub fn kernel_name(&self) -> String {
        match self.method {
            Method::ShearWarp { kernel, .. } => kernel.to_string(),
            Method::RaycastMip { .. } => "trilinear".into(),
        }
    }

    /// Whether the image samples mip levels.
    pub fn mip(&self) -> bool {
        match self.method {
            Method::ShearWarp { mip, .. } => mip,
            Method::RaycastMip { .. } => true,
        }
    }
}

/// The opaque cube's transfer function: every value an opaque warm grey.
pub fn cube_tf() -> TransferFunction {
    TransferFunction::new(vec![[0.0, 0.85, 0.62, 0.35, 1.0]], 1.0).expect("valid")
}

/// The checker's transfer function: 100 opaque blue, 200 opaque orange, linear between.
pub fn checker_tf() -> TransferFunction {
    TransferFunction::new(
        vec![
            [100.0, 0.10, 0.30, 0.90, 1.0],
            [200.0, 0.95, 0.60, 0.10, 1.0],
        ],
        1.0,
    )
    .expect("valid")
}

/// The phantom's transfer function, in HU: air and water clear, the 40 HU insert faint, the
/// metal (1500 HU) a translucent copper so the bores show through, the dense insert (3000 HU)
/// opaque white: a CT bone-like ramp. The opacities are per voxel of a 256^3 volume: the unit
/// length is `edge / 256`, so a smaller stand-in (`--quick`) has the same optical depth.
pub fn phantom_tf(edge: usize) -> TransferFunction {
    TransferFunction::new(
        vec![
            [-1000.0, 0.0, 0.0, 0.0, 0.0],
            [20.0, 0.0, 0.0, 0.0, 0.0],
            [40.0, 0.30, 0.60, 0.90, 0.02],
            [300.0, 0.30, 0.60, 0.90, 0.0],
            [1000.0, 0.80, 0.45, 0.25, 0.003],
            [1500.0, 0.95, 0.75, 0.50, 0.008],
            [3000.0, 1.0, 1.0, 1.0, 0.9],
        ],
        edge as f64 / 256.0,
    )
    .expect("valid")
}

/// The oblique close-up camera of the checker (b, c): the eye a little above the top face and
/// in front of the near face, looking down the length of the cube, so that most of the image
/// is the top face receding from magnified (near) to strongly minified (far: many voxels per
/// pixel, where nearest neighbour aliases), and the front face (slice 0, never minified) is
/// mostly out of view. `docs/paper.md` explains the choice.
pub const CHECKER_CAMERA: CameraSpec = CameraSpec::Placed {
    eye: [0.55, 1.2, -0.3],
    target: [0.5, 0.8, 1.0],
    fov_deg: 30.0,
};

/// The six experiments of Fig. 10 at the sizes of `config`.
pub fn experiments(config: &PaperConfig) -> Vec<Experiment> {
    let (cube, checker, phantom) = if config.quick {
        (32, 64, 64)
    } else {
        (64, 128, 256)
    };
    let framed = |fov_deg: f64, parallel: bool| CameraSpec::Framing {
        direction: [0.45, 0.35, 1.0],
        fov_deg,
        parallel,
    };
    let checker_scene = Scene::Checker { cell: 2 };
    vec![
        Experiment {
            id: 'a',
            stands_for: "opaque cube 64^3, perspective, 2x2x2 Lagrange",
            scene: Scene::Constant { value: 100.0 },
            scene_name: "constant:100".into(),
            edge: cube,
            camera: framed(30.0, false),
            tf: cube_tf(),
            method: Method::ShearWarp {
                kernel: Kernel::Lagrange2,
                mip: true,
            },
        },
        Experiment {
            id: 'b',
            stands_for: "opaque checker cube 128^3, perspective, nearest, no mip levels (aliased)",
            scene: checker_scene,
            scene_name: "checker:2".into(),
            edge: checker,
            camera: CHECKER_CAMERA,
            tf: checker_tf(),
            method: Method::ShearWarp {
                kernel: Kernel::Nearest,
                mip: false,
            },
        },
        Experiment {
            id: 'c',
            stands_for: "the same with the 3x3x3 box filter on mip levels (anti-aliased)",
            scene: checker_scene,
            scene_name: "checker:2".into(),
            edge: checker,
            camera: CHECKER_CAMERA,
            tf: checker_tf(),
            method: Method::ShearWarp {
                kernel: Kernel::Box3,
                mip: true,
            },
        },
        Experiment {
            id: 'd',
            stands_for: "CT engine block 256^3, perspective, 3x3x3 Lagrange",
            scene: Scene::Phantom,
            scene_name: "phantom".into(),
            edge: phantom,
            camera: framed(40.0, false),
            tf: phantom_tf(phantom),
            method: Method::ShearWarp {
                kernel: Kernel::Lagrange3,
                mip: true,
            },
        },
        Experiment {
            id: 'e',
            stands_for: "CT engine block 256^3, parallel, 3x3x3 Lagrange",
            scene: Scene::Phantom,
            scene_name: "phantom".into(),
            edge: phantom,
            camera: framed(40.0, true),
            tf: phantom_tf(phantom),
            method: Method::ShearWarp {
                kernel: Kernel::Lagrange3,
                mip: true,
            },
        },
        Experiment {
            id: 'f',
            stands_for: "ray caster with mip levels, 258 samples deep, comparable to (d)",
            scene: Scene::Phantom,
            scene_name: "phantom".into(),
            edge: phantom,
            camera: framed(40.0, false),
            tf: phantom_tf(phantom),
            method: Method::RaycastMip {
                samples_per_edge: 258.0 / 256.0,
            },
        },
    ]
}

// ---------------------------------------------------------------------------------------------
// The runner
// ---------------------------------------------------------------------------------------------

/// One rendered experiment with its reference and errors.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// What was rendered.
    pub experiment: Experiment,
    /// The camera, resolved against the volume.
    pub camera: Camera,
    /// The engine's settings.
    pub settings: RenderSettings,
    /// The experiment's image.
    pub image: Image,
    /// The ray-cast reference of the same view.
    pub reference: Image,
    /// PSNR of the image against the reference, in dB.
    pub psnr: f64,
    /// RMSE of the image against the reference.
    pub rmse: f64,
    /// The largest channel difference.
    pub max_abs_error: f64,
    /// The image's frame time.
    pub render_seconds: f64,
    /// The reference's frame time.
    pub reference_seconds: f64,
    /// Samples the image's engine took.
    pub samples: u64,
}

/// All six outcomes and the run's sizes.
#[derive(Clone, Debug)]
pub struct Report {
    /// The sizes the run used.
    pub config: PaperConfig,
    /// Images a to f, in order.
    pub outcomes: Vec<Outcome>,
}

impl Report {
    /// The outcome of image `id`.
    pub fn get(&self, id: char) -> Option<&Outcome> {
        self.outcomes.iter().find(|o| o.experiment.id == id)
    }

    /// PSNR of (c) minus PSNR of (b), in dB: how much closer the box filter on mip levels comes
    /// to the supersampled reference than nearest neighbour without them. Positive when the
    /// paper's anti-aliasing claim holds.
    pub fn aliasing_margin_db(&self) -> Option<f64> {
        Some(self.get('c')?.psnr - self.get('b')?.psnr)
    }
}

/// The reference settings: ray caster, `spp x spp` rays, step 0.25, no mip levels.
pub fn reference_settings(config: &PaperConfig) -> RenderSettings {
    RenderSettings {
        engine: Engine::Raycast,
        raycast: RaycastSettings {
            step: REFERENCE_STEP,
            spp: config.reference_spp(),
            mip: false,
            ..Default::default()
        },
        shearwarp: ShearWarpSettings::default(),
        threads: config.threads,
        ..Default::default()
    }
}

/// The step (in voxels) that puts `samples` samples on the ray through the image centre.
fn step_for_samples(camera: &Camera, pyramid: &Pyramid, samples: f64) -> Result<f64> {
    let ray = camera.ray_at(camera.width() as f64 * 0.5, camera.height() as f64 * 0.5);
    let hi = DVec3::from_array(pyramid.base().extent());
    match ray.clip_to_box(DVec3::ZERO, hi) {
        Some((t0, t1)) if t1 > t0 => Ok((t1 - t0) / samples.max(1.0)),
        _ => Err(Error::InvalidSetting(
            "the centre ray misses the volume; the step cannot be set from it".into(),
        )),
    }
}

/// The settings of an experiment's own image.
fn image_settings(
    e: &Experiment,
    camera: &Camera,
    pyramid: &Pyramid,
    config: &PaperConfig,
) -> Result<RenderSettings> {
    Ok(match e.method {
        Method::ShearWarp { kernel, mip } => RenderSettings {
            engine: Engine::ShearWarp,
            raycast: RaycastSettings::default(),
            shearwarp: ShearWarpSettings {
                kernel,
                mip,
                // The paper's base plane: one ray per voxel of slice 0, and its slices alone.
                base_scale: sampar_core::settings::BaseScale::Fixed(1),
                preintegrate: 1,
                ..Default::default()
            },
            threads: config.threads,
            ..Default::default()
        },
        Method::RaycastMip { samples_per_edge } => RenderSettings {
            engine: Engine::Raycast,
            raycast: RaycastSettings {
                step: step_for_samples(camera, pyramid, samples_per_edge * e.edge as f64)?,
                spp: 1,
                mip: true,
                ..Default::default()
            },
            shearwarp: ShearWarpSettings::default(),
            threads: config.threads,
            ..Default::default()
        },
    })
}

/// Renders every experiment and its reference (each distinct reference once). `log` receives
/// one line per render.
pub fn run(config: &PaperConfig, log: &dyn Fn(&str)) -> Result<Report> {
    if config.size == 0 {
        return Err(Error::InvalidSetting(
            "the image size must be at least 1 pixel".into(),
        ));
    }
    let mut volumes: Vec<(Scene, usize, Arc<Pyramid>)> = Vec::new();
    let mut references: Vec<(Scene, usize, Camera, TransferFunction, Image, f64)> = Vec::new();
    let mut outcomes = Vec::new();
    let ref_settings = reference_settings(config);
    for e in experiments(config) {
        // Step 1: the volume (shared between experiments on the same scene).
        let pyramid = match volumes
            .iter()
            .find(|(s, n, _)| *s == e.scene && *n == e.edge)
        {
            Some((_, _, p)) => p.clone(),
            None => {
                let volume = e.scene.generate([e.edge; 3])?;
                let p = Arc::new(Pyramid::new(Arc::new(volume)));
                volumes.push((e.scene, e.edge, p.clone()));
                p
            }
        };
        let camera = e.camera.camera(&pyramid, config.size)?;
        // Step 2: the image.
        let settings = image_settings(&e, &camera, &pyramid, config)?;
        let (image, stats) = render::render(&pyramid, &camera, &e.tf, &settings, &|_, _| {})?;
        log(&format!(
            "({}) {} {} {}: {:.2} s",
            e.id,
            e.scene_name,
            e.engine_name(),
            e.kernel_name(),
            stats.render_seconds
        ));
        // Step 3: the reference (shared between experiments that see the same thing).
        let found = references.iter().find(|(s, n, c, tf, _, _)| {
            *s == e.scene && *n == e.edge && *c == camera && *tf == e.tf
        });
        let (reference, reference_seconds) = match found {
            Some((_, _, _, _, r, secs)) => (r.clone(), *secs),
            None => {
                let (r, rs) = render::render(&pyramid, &camera, &e.tf, &ref_settings, &|_, _| {})?;
                log(&format!(
                    "({}) reference: raycast spp {} step {}: {:.2} s",
                    e.id, ref_settings.raycast.spp, REFERENCE_STEP, rs.render_seconds
                ));
                references.push((
                    e.scene,
                    e.edge,
                    camera,
                    e.tf.clone(),
                    r.clone(),
                    rs.render_seconds,
                ));
                (r, rs.render_seconds)
            }
        };
        // Step 4: the errors.
        outcomes.push(Outcome {
            psnr: psnr(&image, &reference)?,
            rmse: rmse(&image, &reference)?,
            max_abs_error: max_abs_error(&image, &reference)?,
            render_seconds: stats.render_seconds,
            reference_seconds,
            samples: stats.samples,
            experiment: e,
            camera,
            settings,
            image,
            reference,
        });
    }
    Ok(Report {
        config: *config,
        outcomes,
    })
}

// ---------------------------------------------------------------------------------------------
// The report
// ---------------------------------------------------------------------------------------------

fn projection_name(c: &Camera) -> &'static str {
    match c.projection() {
        Projection::Perspective { .. } => "perspective",
        Projection::Parallel { .. } => "parallel",
    }
}

/// The sentence that states the measured anti-aliasing margin.
pub fn margin_sentence(report: &Report) -> String {
    match report.aliasing_margin_db() {
        Some(m) => format!(
            "Anti-aliasing: (c) box3 on mip levels is {m:+.2} dB PSNR against the supersampled \
             reference relative to (b) nearest without mip levels ({}).",
            if m > 0.0 {
                "(c) is closer: the claim holds"
            } else {
                "(c) is NOT closer: the claim fails"
            }
        ),
        None => "Anti-aliasing: (b) or (c) missing".into(),
    }
}

/// The error table as markdown, with the margin and the reference settings.
pub fn table_markdown(report: &Report) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let spp = report.config.reference_spp();
    let _ = writeln!(
        s,
        "# Fig. 10 on procedural stand-ins ({} px{})\n",
        report.config.size,
        if report.config.quick { ", quick" } else { "" }
    );
    let _ = writeln!(
        s,
        "Reference: the ray caster (f64, trilinear), {spp}x{spp} rays per pixel, step \
         {REFERENCE_STEP} voxel, no mip levels. Errors over premultiplied R, G, B, A; PSNR peak 1.\n"
    );
    let _ = writeln!(
        s,
        "| image | scene | engine | kernel | mip | projection | PSNR (dB) | RMSE | max err | render s |"
    );
    let _ = writeln!(
        s,
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for o in &report.outcomes {
        let e = &o.experiment;
        let _ = writeln!(
            s,
            "| ({}) | {} {}^3 | {} | {} | {} | {} | {:.2} | {:.5} | {:.4} | {:.3} |",
            e.id,
            e.scene_name,
            e.edge,
            e.engine_name(),
            e.kernel_name(),
            on_off(e.mip()),
            projection_name(&o.camera),
            o.psnr,
            o.rmse,
            o.max_abs_error,
            o.render_seconds
        );
    }
    let _ = writeln!(s, "\n{}\n", margin_sentence(report));
    let _ = writeln!(s, "Cameras and settings:\n");
    for o in &report.outcomes {
        let c = &o.camera;
        let proj = match c.projection() {
            Projection::Perspective { fov_deg } => format!("perspective fov {fov_deg}"),
            Projection::Parallel { scale } => format!("parallel scale {scale:.2}"),
        };
        let extra = match o.experiment.method {
            Method::RaycastMip { .. } => format!(
                ", step {:.4} voxel ({} samples)",
                o.settings.raycast.step, o.samples
            ),
            Method::ShearWarp { .. } => String::new(),
        };
        let _ = writeln!(
            s,
            "- ({}) {}: eye {:.2?}, target {:.2?}, {proj}{extra}; reference {:.2} s",
            o.experiment.id,
            o.experiment.stands_for,
            c.eye().to_array(),
            c.target().to_array(),
            o.reference_seconds
        );
    }
    s
}

/// The error table as CSV (one header line, one line per image).
pub fn table_csv(report: &Report) -> String {
    /// One line of `table.csv`.
    #[derive(serde::Serialize)]
    struct CsvRow<'a> {
        image: char,
        scene: &'a str,
        edge: usize,
        engine: &'a str,
        kernel: &'a str,
        mip: &'a str,
        projection: &'a str,
        psnr_db: f64,
        rmse: f64,
        max_abs_error: f64,
        render_seconds: f64,
        reference_seconds: f64,
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    for o in &report.outcomes {
        let e = &o.experiment;
        w.serialize(CsvRow {
            image: e.id,
            scene: &e.scene_name,
            edge: e.edge,
            engine: e.engine_name(),
            kernel: &e.kernel_name(),
            mip: on_off(e.mip()),
            projection: projection_name(&o.camera),
            psnr_db: o.psnr,
            rmse: o.rmse,
            max_abs_error: o.max_abs_error,
            render_seconds: o.render_seconds,
            reference_seconds: o.reference_seconds,
        })
        .expect("CSV into memory");
    }
    String::from_utf8(w.into_inner().expect("CSV into memory")).expect("CSV is UTF-8")
}

/// Writes `fig10X.exr`, `fig10X.png`, `fig10X-ref.png`, `table.md` and `table.csv` into `dir`
/// (which must exist).
pub fn write_report(report: &Report, dir: &Path) -> Result<()> {
    for o in &report.outcomes {
        let stem = o.experiment.stem();
        o.image.write_exr(&dir.join(format!("{stem}.exr")))?;
        o.image
            .write_png(&dir.join(format!("{stem}.png")), PNG_BACKGROUND)?;
        o.reference
            .write_png(&dir.join(format!("{stem}-ref.png")), PNG_BACKGROUND)?;
    }
    write_bytes_atomically(&dir.join("table.md"), table_markdown(report).as_bytes())?;
    write_bytes_atomically(&dir.join("table.csv"), table_csv(report).as_bytes())
}
