//! The MPI side of a distributed `render`: every rank runs the same steps; a failure on any
//! rank is agreed on by all at the next step, so the run ends everywhere with the failing
//! rank's message on rank 0, and no output is written.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;
use std::time::Instant;

use mpi::collective::SystemOperation;
use mpi::datatype::{Partition, PartitionMut};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use mpi::Count;

use sampar_core::geometry::camera::Camera;
use sampar_core::render::{BasePlane, Engine, RenderSettings, RenderStats, Renderer};
use sampar_core::settings::ProjectionMode;
use sampar_core::Pyramid;

use super::composite::{cut, drawn_rect, over_behind, strip, Rect};
use super::{RankStats, RunStats};
use crate::outputs::Transaction;
use crate::render_cmd as cmd;
use crate::{CliError, RenderArgs};
use sampar_core::data::brick::VoxelBox;
use sampar_core::data::procedural::Scene;
use sampar_core::datapath::transfer::TransferFunction;
use sampar_core::estimate::Shape;
use sampar_core::geometry::camera::Projection;
use sampar_core::render::{reach_of_views, window_for, Prepared};

/// `render` under an MPI launcher: one rank is today's render; more render their bricks.
pub(crate) fn render_command(a: &RenderArgs) -> Result<(), CliError> {
    let Some((universe, _)) = mpi::initialize_with_threading(mpi::Threading::Funneled) else {
        return Err(core("MPI was started twice in one process".into()));
    };
    let world = universe.world();
    if world.size() == 1 {
        return cmd::render_local(a);
    }
    let ranks = Ranks {
        rank: world.rank() as usize,
        size: world.size() as usize,
        world,
    };
    let result = run(a, &ranks);
    if let Err(e) = &result {
        // Every error here was agreed on by all ranks (`Ranks::agree`): rank 0 says it, and
        // the others wait until it has, for a launcher ends the job when a rank exits non-zero.
        if !matches!(e, CliError::Reported) {
            for line in e.to_string().lines() {
                eprintln!("{}", sampar_core::text::escape_controls(line));
            }
        }
        ranks.world.barrier();
        return Err(CliError::Reported);
    }
    result
}

fn core(message: String) -> CliError {
    CliError::Core(sampar_core::Error::InvalidSetting(message))
}

struct Ranks {
    world: SimpleCommunicator,
    rank: usize,
    size: usize,
}

impl Ranks {
    /// Every rank's `result` of one step, agreed on: `Ok` on every rank when no rank failed;
    /// otherwise rank 0 returns the failing ranks' messages and the others a failure already
    /// reported.
    fn agree<T>(&self, result: Result<T, CliError>) -> Result<T, CliError> {
        let failed = i32::from(result.is_err());
        let mut any = 0i32;
        self.world
            .all_reduce_into(&failed, &mut any, SystemOperation::max());
        if any == 0 {
            return result;
        }
        let message = match &result {
            Err(e) => e.to_string().into_bytes(),
            Ok(_) => Vec::new(),
        };
        let texts = self.gather_bytes(&message);
        match texts {
            Some(texts) => Err(CliError::Ranks(failure_text(&texts))),
            None => Err(CliError::Reported),
        }
    }

    /// `f` on this rank, a panic turned into an error.
    fn local<T>(&self, f: impl FnOnce() -> Result<T, CliError>) -> Result<T, CliError> {
        catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|panic| {
            let what = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "a panic".into());
            Err(core(format!("panicked: {what}")))
        })
    }

    /// Every rank's bytes at rank 0 (`None` on the others).
    fn gather_bytes(&self, bytes: &[u8]) -> Option<Vec<Vec<u8>>> {
        let root = self.world.process_at_rank(0);
        let len = bytes.len() as Count;
        if self.rank != 0 {
            root.gather_into(&len);
            root.gather_varcount_into(bytes);
            return None;
        }
        let mut lens = vec![0 as Count; self.size];
        root.gather_into_root(&len, &mut lens[..]);
        let displs = displacements(&lens);
        let mut all = vec![0u8; lens.iter().map(|&n| n as usize).sum()];
        {
            let mut part = PartitionMut::new(&mut all[..], &lens[..], &displs[..]);
            root.gather_varcount_into_root(bytes, &mut part);
        }
        Some(
            (0..self.size)
                .map(|r| all[displs[r] as usize..(displs[r] + lens[r]) as usize].to_vec())
                .collect(),
        )
    }
}

/// One line per failing rank, or one for all when they failed alike.
fn failure_text(texts: &[Vec<u8>]) -> String {
    let n = texts.len();
    let failed: Vec<(usize, String)> = texts
        .iter()
        .enumerate()
        .filter(|(_, t)| !t.is_empty())
        .map(|(r, t)| (r, String::from_utf8_lossy(t).into_owned()))
        .collect();
    if failed.len() == n && failed.iter().all(|(_, t)| *t == failed[0].1) {
        return format!("every rank of {n}: {}", failed[0].1);
    }
    failed
        .iter()
        .map(|(r, t)| format!("rank {r} of {n}: {t}"))
        .collect::<Vec<_>>()
        .join("\n")
}

fn displacements(counts: &[Count]) -> Vec<Count> {
    counts
        .iter()
        .scan(0, |at, &c| {
            let d = *at;
            *at += c;
            Some(d)
        })
        .collect()
}

/// The options a distributed render refuses: other engines, and the projection modes, whose
/// pixels are not composited with `over`.
fn check_distributable(settings: &RenderSettings) -> Result<(), CliError> {
    if settings.engine != Engine::ShearWarp {
        return Err(core(format!(
            "--engine {}: a render over several MPI ranks composites shear-warp base planes; \
             use --engine shearwarp, or run the {} on one rank",
            settings.engine.name(),
            settings.engine.name()
        )));
    }
    let mode = settings.shearwarp.mode;
    if mode != ProjectionMode::Composite {
        return Err(core(format!(
            "--mode {}: the ranks' partial images are composited with over, which a {} \
             projection's pixels do not follow; use --mode composite, or run on one rank",
            mode.name(),
            mode.name()
        )));
    }
    Ok(())
}

/// What one frame's brick gave.
struct Partial {
    base: BasePlane,
    stats: RenderStats,
}

/// This rank's base plane of `camera`: its brick's samples (the engine's `owned` box),
/// transparent where the brick holds none.
fn render_partial(renderer: &Renderer<'_>, camera: &Camera) -> Result<Partial, CliError> {
    let (base, stats) = renderer.render_base_plane(camera, &|_, _| {})?;
    Ok(Partial { base, stats })
}

/// Direct-send: each rank's part of every strip to the strip's owner, composited there in
/// `order` (front to back), the strips gathered to rank 0. Returns the whole base plane on
/// rank 0, and the bytes this rank sent to others.
fn exchange(r: &Ranks, base: &BasePlane, order: &[usize]) -> (Option<Vec<[f32; 4]>>, u64) {
    let (w, h, n) = (base.width, base.height, r.size);
    let rect = drawn_rect(&base.pixels, w);
    let mut flat = vec![0u64; 4 * n];
    r.world.all_gather_into(&rect.to_array()[..], &mut flat[..]);
    let rects: Vec<Rect> = flat
        .chunks_exact(4)
        .map(|c| Rect::from_array([c[0], c[1], c[2], c[3]]))
        .collect();
    // What goes to each strip's owner.
    let mut send = Vec::new();
    let mut send_counts = vec![0 as Count; n];
    for (dst, count) in send_counts.iter_mut().enumerate() {
        let (y0, y1) = strip(h, n, dst);
        let before = send.len();
        cut(&base.pixels, w, rect.rows(y0, y1), &mut send);
        *count = (send.len() - before) as Count;
    }
    let (y0, y1) = strip(h, n, r.rank);
    let recv_counts: Vec<Count> = rects
        .iter()
        .map(|q| (q.rows(y0, y1).pixels() * 4) as Count)
        .collect();
    let (send_displs, recv_displs) = (displacements(&send_counts), displacements(&recv_counts));
    let mut recv = vec![0f32; recv_counts.iter().map(|&c| c as usize).sum()];
    {
        let out = Partition::new(&send[..], &send_counts[..], &send_displs[..]);
        let mut into = PartitionMut::new(&mut recv[..], &recv_counts[..], &recv_displs[..]);
        r.world.all_to_all_varcount_into(&out, &mut into);
    }
    // This rank's strip, front to back.
    let mut acc = vec![[0f32; 4]; (y1 - y0) * w];
    for &s in order {
        let part = rects[s].rows(y0, y1);
        let at = recv_displs[s] as usize;
        over_behind(
            &mut acc,
            w,
            y0,
            part,
            &recv[at..at + recv_counts[s] as usize],
        );
    }
    let strip_floats: Vec<f32> = acc.iter().flatten().copied().collect();
    let mut sent = 4 * (send.len() - send_counts[r.rank] as usize) as u64;
    let root = r.world.process_at_rank(0);
    if r.rank != 0 {
        sent += 4 * strip_floats.len() as u64;
        root.gather_varcount_into(&strip_floats[..]);
        return (None, sent);
    }
    let counts: Vec<Count> = (0..n)
        .map(|q| {
            let (a, b) = strip(h, n, q);
            ((b - a) * w * 4) as Count
        })
        .collect();
    let displs = displacements(&counts);
    let mut whole = vec![0f32; w * h * 4];
    {
        let mut into = PartitionMut::new(&mut whole[..], &counts[..], &displs[..]);
        root.gather_varcount_into_root(&strip_floats[..], &mut into);
    }
    let pixels = whole
        .chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect();
    (Some(pixels), sent)
}

/// What the frames of a distributed run measured, on rank 0 (the image's frames) and on every
/// rank (its own part).
#[derive(Default)]
struct Measured {
    first: Option<RenderStats>,
    all: Vec<RenderStats>,
    frame_seconds: Vec<f64>,
    seconds_sum: f64,
    write_seconds: f64,
    render_seconds: f64,
    composite_seconds: f64,
    bytes_sent: u64,
    samples: u64,
}

/// What a rank holds of the volume: its window's voxels, and what the whole volume is.
struct Part {
    /// The window's voxels (the whole volume's when the window is all of it).
    volume: sampar_core::Volume,
    window: VoxelBox,
    brick: VoxelBox,
    /// The whole volume's voxels per axis, and the value range of all of it.
    dims: [usize; 3],
    range: (f64, f64),
    bytes_read: u64,
}

/// The steps of [`cmd::render_local`], on every rank, with the bricks between them.
fn run(a: &RenderArgs, r: &Ranks) -> Result<(), CliError> {
    // Step 1: the flags, and on rank 0 every output name, before any work.
    let count = r.agree(cmd::frame_count(a))?;
    let flags_only = r.agree(cmd::flags_estimate(a, count))?;
    let image_format = r.agree(if r.rank == 0 {
        cmd::check_outputs(a, count).map(Some)
    } else {
        Ok(None)
    })?;
    // Step 2: what the volume is (a file's header, or the built-in scene made whole), the
    // camera, the settings and the bricks; then this rank's window of it alone.
    let read_start = Instant::now();
    let (shape, made) = r.agree(r.local(|| volume_shape(a)))?;
    let scene = made.as_ref().map(|(_, scene)| *scene);
    let given = r.agree(r.local(|| given_transfer_function(a, scene)))?;
    let (camera, mut settings) = r.agree(r.local(|| {
        let camera = a.camera.camera_for_shape(&shape.0, shape.1.as_ref())?;
        let shade = given.as_ref().and_then(|tf| tf.shade());
        let settings = a.options.settings(shape.1.as_ref(), shade)?;
        check_distributable(&settings)?;
        Ok((camera, settings))
    }))?;
    let dims = shape.0.dims;
    let (bricks, reach) = r.agree(r.local(|| {
        let cameras = (0..count)
            .map(|n| cmd::frame_camera(a, &camera, n, count))
            .collect::<Result<Vec<_>, _>>()?;
        let bricks = VoxelBox::whole(dims).kd_split(r.size).map_err(|e| {
            core(format!(
                "{e}: {} ranks are too many for this volume; use fewer",
                r.size
            ))
        })?;
        let reach = reach_of_views(dims, shape.0.spacing, &cameras, &settings.shearwarp)?;
        Ok((bricks, reach))
    }))?;
    let brick = bricks[r.rank];
    settings.shearwarp.owned = Some(brick);
    let window = window_for(brick, dims, &settings.shearwarp, &reach);
    let made = made.map(|(volume, _)| volume);
    let part = r.agree(r.local(|| read_part(a, &flags_only, made, brick, window, dims)))?;
    let part = Part {
        range: r.value_range(part.range),
        ..part
    };
    let read_seconds = read_start.elapsed().as_secs_f64();
    let tf = match given {
        Some(tf) => tf,
        // Made from the whole volume's histogram: the sum of the bricks'.
        None => TransferFunction::from_histogram_of(&r.histogram(&part), shape.0.spacing),
    };
    // Step 3: the estimate of this rank's part, then its renderer.
    let pyramid = Pyramid::new(Arc::new(part.volume));
    let estimate = r.agree(r.local(|| {
        let estimate = cmd::render_estimate(a, pyramid.base(), &settings, &camera, count, 0)?;
        let estimate = sampar_core::memory::Estimate {
            frames_bytes: flags_only.frames_bytes,
            ..estimate
        };
        estimate.check(cmd::HINT)?;
        Ok(estimate)
    }))?;
    let renderer = r.agree(r.local(|| {
        let prepared = Prepared::windowed(&pyramid, part.window.lo, part.dims, part.range)?;
        Ok(Renderer::with_prepared(Arc::new(prepared), &tf, &settings)?)
    }))?;
    // Step 5: the frames.
    let mut outputs = Transaction::default();
    let spacing = shape.0.spacing;
    let m = frames(
        a,
        r,
        &renderer,
        (&camera, count),
        image_format,
        (VoxelBox::whole(dims), spacing),
        &mut outputs,
    )?;
    // Step 6: every rank's account, the stats and the outputs on rank 0.
    let mine = RankStats {
        rank: r.rank,
        brick: [brick.lo, brick.hi],
        window: [window.lo, window.hi],
        read_seconds,
        bytes_read: part.bytes_read,
        render_seconds: m.render_seconds,
        composite_seconds: m.composite_seconds,
        bytes_sent: m.bytes_sent,
        samples: m.samples,
        peak_resident_bytes: sampar_core::memory::peak_resident_bytes(),
    };
    let json = serde_json::to_vec(&mine).expect("the rank's stats serialise");
    let everyone = r.gather_bytes(&json);
    if r.rank != 0 {
        return r.agree(Ok(()));
    }
    let per_rank = everyone
        .expect("rank 0 gathers")
        .iter()
        .map(|j| serde_json::from_slice(j).expect("a rank's stats"))
        .collect::<Vec<RankStats>>();
    let run_stats = RunStats {
        ranks: r.size,
        compositing: "direct-send",
        max_level: reach.max_level,
        per_rank,
    };
    let written = r.local(|| {
        let first = m.first.clone().expect("rank 0 has a first frame");
        if let Some(path) = &a.stats {
            let context = cmd::StatsContext {
                a,
                pyramid: &pyramid,
                camera: &camera,
                settings: &settings,
                tf: &tf,
                scene: scene.is_some(),
                estimate: &estimate,
            };
            let timings = crate::stats_file::Timings {
                load_seconds: read_seconds,
                prepare_seconds: renderer.prepare_seconds(),
                render_seconds: m.seconds_sum,
                write_seconds: m.write_seconds,
            };
            let text = cmd::stats_text(
                &context,
                &first,
                m.frame_seconds.clone(),
                timings,
                (count > 1).then_some(&m.all),
                Some(&run_stats),
            );
            outputs.add(sampar_core::output::stage_bytes(path, text.as_bytes())?);
        }
        outputs.commit()?;
        if !a.quiet {
            cmd::summary(
                a,
                &camera,
                &first,
                count,
                m.seconds_sum,
                renderer.prepare_seconds(),
            );
            eprintln!(
                "  {} ranks, direct-send compositing: {:.2} ms exchanging on rank 0",
                r.size,
                m.composite_seconds * 1e3 / count as f64
            );
        }
        Ok(())
    });
    r.agree(written)
}

/// Renders and composites the frames; rank 0 warps and stages them.
#[allow(clippy::too_many_arguments)]
fn frames(
    a: &RenderArgs,
    r: &Ranks,
    renderer: &Renderer<'_>,
    (camera, count): (&Camera, usize),
    image_format: Option<cmd::ImageFormat>,
    (whole, spacing): (VoxelBox, [f64; 3]),
    outputs: &mut Transaction,
) -> Result<Measured, CliError> {
    let mut m = Measured::default();
    let mut last = None;
    for n in 0..count {
        let cam = r.agree(cmd::frame_camera(a, camera, n, count))?;
        // One-time work out of the frame's time, as in one process.
        r.agree(r.local(|| Ok(renderer.prepare(&cam).map(|_| ())?)))?;
        let start = Instant::now();
        let partial = r.agree(r.local(|| render_partial(renderer, &cam)))?;
        let rendered = start.elapsed().as_secs_f64();
        m.render_seconds += rendered;
        let order = r.agree(front_to_back(whole, r.size, &cam, spacing))?;
        let exchange_start = Instant::now();
        let (base, sent) = exchange(r, &partial.base, &order);
        let samples_here = partial.stats.samples;
        let mut samples = 0u64;
        r.world
            .all_reduce_into(&samples_here, &mut samples, SystemOperation::sum());
        let exchanged = exchange_start.elapsed().as_secs_f64();
        m.composite_seconds += exchanged;
        m.bytes_sent += sent;
        m.samples += samples_here;
        let staged = r.local(|| {
            let Some(pixels) = base else { return Ok(()) };
            let warp_start = Instant::now();
            let mut plane = partial.base;
            plane.pixels = pixels;
            let image = renderer.warp(plane);
            let warped = warp_start.elapsed().as_secs_f64();
            let seconds = start.elapsed().as_secs_f64();
            let mut stats = partial.stats.clone();
            stats.render_seconds = seconds;
            stats.samples = samples;
            stats.samples_per_second = samples as f64 / seconds.max(1e-9);
            if let Some(p) = stats.frame_phases.as_mut() {
                p.composite_seconds += exchanged;
                p.warp_seconds = warped;
                p.setup_seconds = (seconds - p.composite_seconds - warped).max(0.0);
            }
            m.seconds_sum += seconds;
            if a.orbit.is_some() {
                let write_start = Instant::now();
                let format = image_format.expect("rank 0 checked the outputs");
                cmd::stage_frame(a, &image, Some(n), format, outputs)?;
                m.write_seconds += write_start.elapsed().as_secs_f64();
            } else {
                last = Some(image);
            }
            if a.stats.is_some() {
                m.frame_seconds.push(seconds);
                m.all.push(stats.clone());
            }
            m.first.get_or_insert(stats);
            Ok(())
        });
        r.agree(staged)?;
    }
    if let Some(image) = &last {
        let written = r.local(|| {
            let write_start = Instant::now();
            let format = image_format.expect("rank 0 checked the outputs");
            cmd::stage_frame(a, image, None, format, outputs)?;
            m.write_seconds += write_start.elapsed().as_secs_f64();
            Ok(())
        });
        r.agree(written)?;
    } else if a.orbit.is_none() {
        r.agree(Ok(()))?;
    }
    Ok(m)
}

/// The ranks' bricks front to back for `camera` (in the volume's index x `spacing` frame): at
/// each cut of the k-d split, the side holding the eye first in perspective, the side the
/// rays leave first in parallel projection.
fn front_to_back(
    whole: VoxelBox,
    n: usize,
    camera: &Camera,
    spacing: [f64; 3],
) -> Result<Vec<usize>, CliError> {
    let parallel = matches!(camera.projection(), Projection::Parallel { .. });
    let (eye, forward) = (camera.eye(), camera.forward());
    Ok(whole.kd_front_to_back(n, &mut |axis, plane| {
        if parallel {
            forward[axis] > 0.0
        } else {
            eye[axis] < plane as f64 * spacing[axis]
        }
    })?)
}

/// The volume's shape and orientation.
type VolumeShape = (Shape, Option<sampar_core::data::orientation::Orientation>);

/// The shape of a file's volume from its header, its voxels unread; or a built-in scene, made
/// whole (every rank makes it and keeps its window), with its shape.
fn volume_shape(
    a: &RenderArgs,
) -> Result<(VolumeShape, Option<(sampar_core::Volume, Scene)>), CliError> {
    if let Some(info) = a.input.info()? {
        let shape = Shape {
            dims: info.dims,
            spacing: a.input.spacing.map_or(info.spacing, |s| s.to_array()),
            voxel_type: info.voxel_type,
        };
        return Ok(((shape, info.orientation), None));
    }
    let loaded = a.input.load()?;
    let shape = Shape::of(&loaded.volume);
    let orientation = loaded.volume.orientation().cloned();
    let scene = loaded.scene.expect("a volume without a file is a scene");
    Ok(((shape, orientation), Some((loaded.volume, scene))))
}

/// The transfer function the flags (or the scene) give, or `None` when it is to be made from
/// the volume's histogram.
fn given_transfer_function(
    a: &RenderArgs,
    scene: Option<Scene>,
) -> Result<Option<TransferFunction>, CliError> {
    let needs_data = a.look.tf.is_none() && a.look.window.is_none() && scene.is_none();
    if needs_data {
        return Ok(None);
    }
    // No voxel is read for these: a stand-in of one voxel.
    let stand_in = sampar_core::Volume::new([1; 3], [1.0; 3], sampar_core::VoxelData::U8(vec![0]))?;
    Ok(Some(a.look.transfer_function(&stand_in, scene)?))
}

/// This rank's window: read from the file alone (`io::load_box_counted`), or cut from the
/// built-in scene `made` whole.
fn read_part(
    a: &RenderArgs,
    flags_only: &sampar_core::memory::Estimate,
    made: Option<sampar_core::Volume>,
    brick: VoxelBox,
    window: VoxelBox,
    dims: [usize; 3],
) -> Result<Part, CliError> {
    let (volume, bytes_read) = match made {
        Some(scene) => (sampar_core::data::brick::cut(&scene, window)?, 0),
        None => {
            let plan = cmd::volume_plan(flags_only, Default::default());
            a.input.load_part(window, Some(plan))?
        }
    };
    let range = volume.value_range();
    Ok(Part {
        volume,
        window,
        brick,
        dims,
        range,
        bytes_read,
    })
}

impl Ranks {
    /// The whole volume's value range from every rank's window's.
    fn value_range(&self, (lo, hi): (f64, f64)) -> (f64, f64) {
        let (mut min, mut max) = (0f64, 0f64);
        self.world
            .all_reduce_into(&lo, &mut min, SystemOperation::min());
        self.world
            .all_reduce_into(&hi, &mut max, SystemOperation::max());
        (min, max)
    }

    /// The whole volume's histogram (256 bins over its range) from every rank's brick's.
    fn histogram(&self, part: &Part) -> sampar_core::data::volume::Histogram {
        let (lo, hi) = (
            [0, 1, 2].map(|a| part.brick.lo[a] - part.window.lo[a]),
            [0, 1, 2].map(|a| part.brick.hi[a] - part.window.lo[a]),
        );
        let mine = part.volume.histogram_of_box(256, part.range, lo, hi);
        let mut counts = vec![0u64; 256];
        self.world
            .all_reduce_into(&mine.counts[..], &mut counts[..], SystemOperation::sum());
        sampar_core::data::volume::Histogram { counts, ..mine }
    }
}
