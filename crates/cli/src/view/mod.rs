//! `sampar-cli view`: an interactive viewer in the browser.
//!
//! A local HTTP server (axum on tokio: the best-kept async server with WebSockets in the Rust
//! ecosystem) serves one page, embedded in the binary, and streams frames to it over a
//! WebSocket (`protocol`). The volume is loaded and prepared once; each combination of
//! transfer function and settings gets a renderer that shares the prepared data (slice
//! copies, gradients, occupancy), so a change of transfer function rebuilds only what depends
//! on it. Each page has its own camera; only its newest request is rendered (a request not yet
//! started is replaced by a newer one); renders from every page wait in one first-come queue.
//! Every image the page sees is what `sampar-cli render` makes of the same flags, and the page
//! shows that command line.

pub mod protocol;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path as UrlPath, State};
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use clap::Args;
use tokio::sync::{mpsc, watch, Semaphore};

use sampar_core::counters::EngineCounters;
use sampar_core::data::procedural::Scene;
use sampar_core::datapath::transfer::TransferFunction;
use sampar_core::geometry::camera::Camera;
use sampar_core::render::Prepared;
use sampar_core::render::Renderer;
use sampar_core::{Pyramid, Volume};

use crate::{bindings, load_input, CliError, RenderArgs};
use protocol::{CameraMessage, ClientMessage, FrameHeader, Quality, ServerMessage, ViewSettings};
use sampar_core::settings::{Choice, Engine, Opt, RenderOptions, Switch};

/// The page: HTML, CSS and JavaScript in one file, no build step and nothing from a CDN.
const PAGE: &str = include_str!("page.html");

/// Renderers kept (one per transfer function and settings), the oldest dropped first.
const RENDERERS_KEPT: usize = 8;
/// Pages connected at once; more get "503 Service Unavailable".
const MAX_CONNECTIONS: usize = 32;
/// Transfer functions the pages may load (the same JSON twice is kept once).
const MAX_LOADED: usize = 64;
/// Views the pages may save in one run of the server.
const MAX_SAVES: usize = 1000;
/// How long a page may leave a frame (or any message) unread before it is dropped: a frozen
/// browser or a stalled tunnel. Renders never wait for a page: the render turn is given back
/// before the frame is handed to the page's writer.
pub const STALL_SECONDS: u64 = 10;
/// Messages queued for one page beside the one being sent: with that one, a page holds at most
/// three frames, each at most `4 x MAX_SIDE^2` bytes (64 MiB; 1 MiB at 512 x 512).
pub const QUEUED_PER_PAGE: usize = 2;

/// The named views a page can pick.
const VIEWS: [&str; 12] = [
    "anterior",
    "posterior",
    "left",
    "right",
    "superior",
    "inferior",
    "+x",
    "-x",
    "+y",
    "-y",
    "+z",
    "-z",
];

/// Arguments of `sampar-cli view`: the volume and render flags of `render` (their values are
/// the page's starting controls), and where to listen.
#[derive(Args, Debug)]
pub struct ViewArgs {
    /// TCP port to listen on (0: any free port).
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// Address to listen on: loopback by default, so only this machine (or an SSH tunnel) can
    /// connect; 0.0.0.0 listens on every interface.
    #[arg(long, default_value = "127.0.0.1")]
    bind: std::net::IpAddr,
    /// Directory the page's "save" writes EXR and PNG files into (created if missing).
    #[arg(long, default_value = "sampar-view")]
    save_dir: PathBuf,
    #[command(flatten)]
    render: RenderArgs,
}

/// What every connection shares.
struct Shared {
    volume: &'static Volume,
    /// What `sampar-cli info` says of the volume (made once: it reads every voxel).
    description: String,
    /// The camera flags of the command line (`--eye`, `--view`, `--fov`, ...), without the size.
    start_camera: Vec<String>,
    /// The preview's background, linear RGB (`--background`).
    background: [f32; 3],
    /// Listening on loopback: requests must then name a loopback host (DNS rebinding).
    loopback: bool,
    connections: std::sync::atomic::AtomicUsize,
    saves: std::sync::atomic::AtomicUsize,
    scene: Option<Scene>,
    prepared: Arc<Prepared<'static>>,
    /// `render` flags that select the volume (`[FILE] --dims ...` or `--scene ...`).
    volume_flags: Vec<String>,
    /// Render options from the command line that the page has no control for.
    fixed: RenderOptions,
    /// The command line's `--window`, used while the page's transfer function is `auto`.
    window: Option<(f64, f64)>,
    initial: ViewSettings,
    size: [u32; 2],
    renderers: Mutex<Vec<(String, Arc<Renderer<'static>>)>>,
    /// Transfer functions loaded: name to the JSON file for `--tf`, and the JSON texts seen.
    loaded: Mutex<HashMap<String, PathBuf>>,
    loaded_texts: Mutex<HashMap<String, String>>,
    /// One render at a time, in the order asked (tokio's semaphore is fair).
    queue: Semaphore,
    save_dir: PathBuf,
    /// Files the server wrote and serves: name to path (nothing else is served).
    saved: Mutex<HashMap<String, PathBuf>>,
    counter: AtomicU64,
}

/// Quotes a flag value for a shell when it needs it.
fn shell_word(w: &str) -> String {
    if !w.is_empty()
        && w.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_.,/+:=".contains(c))
    {
        w.to_string()
    } else {
        format!("'{}'", w.replace('\'', "'\\''"))
    }
}

/// The flags of `v` as `render` takes them.
fn volume_flags(v: &crate::VolumeArgs) -> Vec<String> {
    let mut f = Vec::new();
    let mut push = |flag: &str, value: Option<String>| {
        if let Some(value) = value {
            f.push(flag.to_string());
            f.push(value);
        }
    };
    match &v.volume {
        Some(_) => {
            push(
                "--dims",
                v.dims.map(|d| format!("{},{},{}", d[0], d[1], d[2])),
            );
            push("--dtype", v.dtype.clone());
        }
        None => {
            push(
                "--scene",
                Some(v.scene.clone().unwrap_or_else(|| "blobs".into())),
            );
            push("--scene-size", Some(v.scene_size.to_string()));
        }
    }
    push(
        "--spacing",
        v.spacing.map(|s| format!("{},{},{}", s.x, s.y, s.z)),
    );
    push("--nan", v.nan.clone());
    push("--timepoint", v.timepoint.map(|t| t.to_string()));
    push(
        "--orientation",
        v.orientation.map(|o| o.choice_name().to_string()),
    );
    push("--series", v.series.clone());
    push("--max-voxels", v.max_voxels.map(|m| m.to_string()));
    if v.big_endian {
        f.push("--big-endian".into());
    }
    if let Some(path) = &v.volume {
        f.insert(0, path.to_string_lossy().into_owned());
    }
    f
}

/// The command line's render options that the page has no control for (the page sets the
/// engine, kernel, base scale, mode and shading): kept for every engine that takes them, as the
/// core's table says ([`Opt::engines`]), so that switching engine in the page drops the others'.
fn fixed_options(a: &RenderArgs) -> RenderOptions {
    let mut o = a.options;
    for page in [
        Opt::Engine,
        Opt::Kernel,
        Opt::KernelSize,
        Opt::BaseScale,
        Opt::Mode,
        Opt::Shade,
    ] {
        o.clear(page);
    }
    o
}

/// The command line's camera flags (without `--size`), the page's starting camera.
fn camera_flags_of(a: &RenderArgs) -> Vec<String> {
    let v = |p: glam::DVec3| format!("{},{},{}", p.x, p.y, p.z);
    let mut f = Vec::new();
    for (flag, value) in [
        ("--eye", a.camera.eye.map(v)),
        ("--target", a.camera.target.map(v)),
        ("--up", a.camera.up.map(v)),
        ("--view", a.camera.view.clone()),
        ("--fov", a.camera.fov.map(|x| x.to_string())),
        (
            "--parallel-scale",
            a.camera.parallel_scale.map(|x| x.to_string()),
        ),
    ] {
        if let Some(value) = value {
            f.extend([flag.to_string(), value]);
        }
    }
    if a.camera.parallel {
        f.push("--parallel".into());
    }
    f
}

/// Whether a `Host` header names this machine: `localhost` or an IP address (a DNS name could
/// be a rebinding attack on a loopback server).
fn host_is_local(host: &str) -> bool {
    let name = match host.rsplit_once(':') {
        Some((n, port)) if port.chars().all(|c| c.is_ascii_digit()) => n,
        _ => host,
    };
    let name = name.trim_start_matches('[').trim_end_matches(']');
    name.eq_ignore_ascii_case("localhost") || name.parse::<std::net::IpAddr>().is_ok()
}

/// Refuses a request whose `Host` is not local on a loopback server, and a WebSocket whose
/// `Origin` is another site's (browsers let any page open a WebSocket to localhost).
fn check_request(
    shared: &Shared,
    headers: &axum::http::HeaderMap,
    websocket: bool,
) -> Result<(), Response> {
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    if shared.loopback && !host_is_local(host) {
        return Err((
            StatusCode::FORBIDDEN,
            "this viewer answers to localhost only",
        )
            .into_response());
    }
    if websocket {
        if let Some(origin) = headers.get(header::ORIGIN) {
            let origin = origin.to_str().unwrap_or("");
            if origin != format!("http://{host}") {
                return Err((
                    StatusCode::FORBIDDEN,
                    "a page of another site may not connect to this viewer",
                )
                    .into_response());
            }
        }
    }
    Ok(())
}

impl Shared {
    /// The flags of a request's settings (without the camera): the command line's options
    /// that the page's engine takes, then the page's controls where that engine takes them.
    fn settings_flags(&self, s: &ViewSettings) -> Result<Vec<String>, String> {
        let text = |e: sampar_core::Error| e.to_string();
        let engine = Engine::from_name(&s.engine).map_err(text)?;
        let mut o = self.fixed.for_engine(engine);
        if Opt::Kernel.applies_to(engine) {
            // `sinc4` is `--kernel sinc --kernel-size 4`.
            match s.kernel.strip_prefix("sinc") {
                Some(taps) if !taps.is_empty() => {
                    o.set(Opt::Kernel, "sinc").map_err(text)?;
                    o.set(Opt::KernelSize, taps).map_err(text)?;
                }
                _ => o.set(Opt::Kernel, &s.kernel).map_err(text)?,
            }
        }
        if Opt::BaseScale.applies_to(engine) {
            o.set(Opt::BaseScale, &s.base_scale).map_err(text)?;
        }
        o.set(Opt::Mode, &s.mode).map_err(text)?;
        o.shade = Some(Switch::from_bool(s.shade));
        if !s.shade {
            // The page's switch turns shading off: the command line's coefficients wait.
            for c in [
                Opt::Ambient,
                Opt::Diffuse,
                Opt::Specular,
                Opt::SpecularPower,
            ] {
                o.clear(c);
            }
        }
        let mut f = o.flags();
        if let (Some((w, l)), "auto") = (self.window, s.tf.as_str()) {
            f.extend(["--window".to_string(), format!("{w},{l}")]);
        }
        match s.tf.as_str() {
            "auto" => {}
            name if name.starts_with("loaded-") => {
                let loaded = self.loaded.lock().expect("loaded transfer functions");
                let path = loaded.get(name).ok_or_else(|| {
                    format!("no transfer function '{name}' was loaded; load its JSON first")
                })?;
                f.extend(["--tf".to_string(), path.to_string_lossy().into_owned()]);
            }
            preset => {
                if !TransferFunction::preset_names().contains(&preset) {
                    return Err(format!(
                        "unknown transfer function '{preset}'; presets: {}",
                        TransferFunction::preset_names().join(", ")
                    ));
                }
                f.extend(["--tf".to_string(), preset.to_string()]);
            }
        }
        Ok(f)
    }

    /// The renderer of the settings `flags` (no camera), made on first use (sharing the
    /// prepared data) and kept.
    fn renderer(&self, flags: &[String]) -> Result<Arc<Renderer<'static>>, CliError> {
        let key = flags.join("\u{1f}");
        if let Some((_, r)) = self
            .renderers
            .lock()
            .expect("renderers")
            .iter()
            .find(|(k, _)| *k == key)
        {
            return Ok(r.clone());
        }
        let tf = bindings::transfer_function(self.volume, self.scene, flags)?;
        let settings = bindings::settings(self.volume, &tf, flags)?;
        let renderer = Arc::new(Renderer::with_prepared(
            self.prepared.clone(),
            &tf,
            &settings,
        )?);
        let mut kept = self.renderers.lock().expect("renderers");
        kept.push((key, renderer.clone()));
        if kept.len() > RENDERERS_KEPT {
            kept.remove(0);
        }
        Ok(renderer)
    }

    /// A camera message as `render` flags at `size`.
    fn camera_flags(c: &CameraMessage, size: [u32; 2]) -> Vec<String> {
        let v = |p: [f64; 3]| format!("{},{},{}", p[0], p[1], p[2]);
        let mut f = vec![
            "--eye".to_string(),
            v(c.eye),
            "--target".into(),
            v(c.target),
            "--up".into(),
            v(c.up),
            "--size".into(),
            format!("{},{}", size[0], size[1]),
        ];
        match (c.fov, c.parallel_scale) {
            (_, Some(s)) => f.extend(["--parallel-scale".to_string(), s.to_string()]),
            (Some(fov), None) => f.extend(["--fov".to_string(), fov.to_string()]),
            (None, None) => {}
        }
        f
    }

    /// The world camera message of a native camera.
    fn message_of(&self, c: &Camera) -> CameraMessage {
        bindings::world_camera(self.volume, c)
    }

    /// The command line that renders `flags` (settings and camera) to `output`.
    fn command_line(&self, flags: &[String], output: &str) -> String {
        std::iter::once("sampar-cli render".to_string())
            .chain(self.volume_flags.iter().map(|w| shell_word(w)))
            .chain(flags.iter().map(|w| shell_word(w)))
            .chain(["-o".to_string(), shell_word(output)])
            .collect::<Vec<_>>()
            .join(" ")
    }
}

/// A request ready to render.
#[derive(Clone)]
struct Request {
    id: u64,
    camera: CameraMessage,
    size: [u32; 2],
    quality: Quality,
    settings: ViewSettings,
}

/// What one render gives: the frame message, the image, and the flags that reproduce it.
struct Rendered {
    frame: Vec<u8>,
    image: sampar_core::output::Image,
    flags: Vec<String>,
}

/// Renders `req` (the caller holds the queue's permit) on a blocking thread.
async fn render(shared: &Arc<Shared>, req: &Request) -> Result<Rendered, String> {
    protocol::check_render(&req.camera, req.size)?;
    let size = match req.quality {
        Quality::Full => req.size,
        Quality::Interactive => req.size.map(|s| s.div_ceil(2)),
    };
    let settings_flags = shared.settings_flags(&req.settings)?;
    let mut flags = settings_flags.clone();
    flags.extend(Shared::camera_flags(&req.camera, size));
    let mut full_flags = settings_flags.clone();
    full_flags.extend(Shared::camera_flags(&req.camera, req.size));
    let job = shared.clone();
    let (id, quality) = (req.id, req.quality);
    let result = tokio::task::spawn_blocking(move || {
        let camera = bindings::camera(job.volume, &flags)?;
        // Keyed by the settings alone: every camera of one setting shares the renderer.
        let renderer = job.renderer(&settings_flags)?;
        renderer.prepare(&camera)?;
        let start = Instant::now();
        let (image, stats) = renderer.render(&camera, &|_, _| {})?;
        let seconds = start.elapsed().as_secs_f64();
        let (skipped_fraction, cycles, hardware_fps) = match &stats.engine_counters {
            EngineCounters::ShearWarp(c) => (
                Some(c.skipped_empty as f64 / (stats.samples.max(1)) as f64),
                None,
                None,
            ),
            EngineCounters::Emulator(c) => {
                (None, Some(c.counts.cycles), Some(c.counts.frame_rate_hz))
            }
            EngineCounters::Raycast(_) => (None, None, None),
        };
        let header = FrameHeader {
            id,
            width: image.width() as u32,
            height: image.height() as u32,
            quality,
            render_ms: seconds * 1e3,
            engine: stats.engine,
            samples: stats.samples,
            skipped_fraction,
            cycles,
            hardware_fps,
            cli: job.command_line(&full_flags, "view.exr"),
        };
        let frame = frame_message(&image, &header, job.background);
        Ok::<_, CliError>(Rendered {
            frame,
            image,
            flags: full_flags,
        })
    })
    .await
    .map_err(|e| format!("the render stopped: {e}"))?;
    result.map_err(|e| crate::bindings::one_line(&e))
}

/// The frame as one binary message: header length, header, sRGB RGBA pixels over
/// `background`.
fn frame_message(
    image: &sampar_core::output::Image,
    header: &FrameHeader,
    background: [f32; 3],
) -> Vec<u8> {
    let json = serde_json::to_vec(header).expect("the header serialises");
    let rgb = image.to_srgb8(background);
    let mut out = Vec::with_capacity(4 + json.len() + rgb.len() / 3 * 4);
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    for p in rgb.chunks_exact(3) {
        out.extend_from_slice(&[p[0], p[1], p[2], 255]);
    }
    out
}

fn text(m: &ServerMessage) -> Message {
    Message::Text(serde_json::to_string(m).expect("messages serialise").into())
}

fn error(message: impl Into<String>) -> Message {
    text(&ServerMessage::Error {
        message: message.into(),
    })
}

/// One page's connection: a reader of its messages, a renderer of its newest request, and a
/// writer; they end when the page goes.
async fn connection(socket: WebSocket, shared: Arc<Shared>) {
    use futures_util::{SinkExt, StreamExt};
    let (mut sink, mut stream) = socket.split();
    let (out_tx, mut out_rx) = mpsc::channel::<Message>(QUEUED_PER_PAGE);
    let (req_tx, mut req_rx) = watch::channel::<Option<Request>>(None);
    let (save_tx, mut save_rx) = mpsc::channel::<()>(4);

    // The writer: a page that takes no message for STALL_SECONDS is dropped.
    let stall = std::time::Duration::from_secs(STALL_SECONDS);
    let mut writer = tokio::spawn(async move {
        while let Some(m) = out_rx.recv().await {
            match tokio::time::timeout(stall, sink.send(m)).await {
                Ok(Ok(())) => {}
                _ => break,
            }
        }
    });

    // The hello: the default framing camera and the controls.
    let hello = {
        let mut flags = Shared::camera_flags_default(shared.size);
        flags.extend(shared.start_camera.iter().cloned());
        match bindings::camera(shared.volume, &flags) {
            Ok(c) => text(&ServerMessage::Hello {
                camera: shared.message_of(&c),
                settings: shared.initial.clone(),
                size: shared.size,
                presets: TransferFunction::preset_names(),
                views: VIEWS.to_vec(),
                volume: shared.description.clone(),
            }),
            Err(e) => error(bindings::one_line(&e)),
        }
    };
    let _ = out_tx.send(hello).await;

    // The renderer of the newest request.
    let render_out = out_tx.clone();
    let render_shared = shared.clone();
    let renderer = tokio::spawn(async move {
        let mut last_full: Option<Request> = None;
        loop {
            tokio::select! {
                changed = req_rx.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    // Wait for this page's turn, then take its newest request: one that came
                    // while waiting replaces the one that woke us.
                    let Ok(turn) = render_shared.queue.acquire().await else { break };
                    if req_rx.has_changed().is_err() {
                        break; // the page left while it waited
                    }
                    let Some(req) = req_rx.borrow_and_update().clone() else { continue };
                    let rendered = render(&render_shared, &req).await;
                    // The turn goes back before the frame is handed over: a page that does
                    // not read holds up no other page.
                    drop(turn);
                    let reply = match rendered {
                        Ok(r) => {
                            if req.quality == Quality::Full {
                                last_full = Some(req.clone());
                            }
                            Message::Binary(r.frame.into())
                        }
                        Err(m) => error(m),
                    };
                    if tokio::time::timeout(stall, render_out.send(reply)).await.map_or(true, |r| r.is_err()) {
                        break;
                    }
                }
                asked = save_rx.recv() => {
                    if asked.is_none() {
                        break;
                    }
                    let reply = match &last_full {
                        None => error("nothing to save yet: wait for a full-quality frame"),
                        Some(req) => {
                            let Ok(turn) = render_shared.queue.acquire().await else { break };
                            save(&render_shared, req, turn).await
                        }
                    };
                    if tokio::time::timeout(stall, render_out.send(reply)).await.map_or(true, |r| r.is_err()) {
                        break;
                    }
                }
            }
        }
    });

    // The reader, until the page goes or its writer gave up on it.
    let mut writer_done = false;
    loop {
        let message = tokio::select! {
            _ = &mut writer => {
                writer_done = true;
                break;
            }
            message = stream.next() => message,
        };
        let Some(Ok(message)) = message else { break };
        let text_in = match message {
            Message::Text(t) => t.to_string(),
            Message::Close(_) => break,
            Message::Binary(_) => {
                let _ = out_tx.send(error("send JSON text messages")).await;
                continue;
            }
            _ => continue,
        };
        let parsed: Result<ClientMessage, _> = serde_json::from_str(&text_in);
        match parsed {
            Err(e) => {
                let _ = out_tx
                    .send(error(format!(
                        "a message the viewer does not understand: {e}"
                    )))
                    .await;
            }
            Ok(ClientMessage::Render {
                id,
                camera,
                size,
                quality,
                settings,
            }) => {
                req_tx.send_replace(Some(Request {
                    id,
                    camera,
                    size,
                    quality,
                    settings,
                }));
            }
            Ok(ClientMessage::View {
                name,
                parallel,
                size,
            }) => {
                let mut flags = Shared::camera_flags_default(size);
                if let Some(n) = &name {
                    flags.extend(["--view".to_string(), n.clone()]);
                }
                if parallel {
                    flags.push("--parallel".into());
                }
                let reply = if size.iter().any(|&s| s == 0 || s > protocol::MAX_SIDE) {
                    error(format!("size {}x{} is out of range", size[0], size[1]))
                } else {
                    match bindings::camera(shared.volume, &flags) {
                        Ok(c) => text(&ServerMessage::Camera {
                            camera: shared.message_of(&c),
                        }),
                        Err(e) => error(bindings::one_line(&e)),
                    }
                };
                let _ = out_tx.send(reply).await;
            }
            Ok(ClientMessage::TransferFunction { json }) => {
                let job = shared.clone();
                let reply = tokio::task::spawn_blocking(move || load_tf(&job, &json))
                    .await
                    .unwrap_or_else(|e| error(format!("loading stopped: {e}")));
                let _ = out_tx.send(reply).await;
            }
            Ok(ClientMessage::Save) => {
                let _ = save_tx.send(()).await;
            }
        }
    }
    drop(req_tx);
    drop(save_tx);
    drop(out_tx);
    if writer_done {
        renderer.abort();
    }
    let _ = renderer.await;
    if !writer_done {
        let _ = writer.await;
    }
}

impl Shared {
    /// `--size W,H` alone: the default framing.
    fn camera_flags_default(size: [u32; 2]) -> Vec<String> {
        vec!["--size".to_string(), format!("{},{}", size[0], size[1])]
    }
}

/// Writes `files` (extension and bytes) as `PREFIX-N.EXT` in the save folder, one number N for
/// all of them, and returns N. The numbers go on from the largest of the folder's files at the
/// start ([`first_free_number`]); a name taken by anything (a file, a symlink, dangling or
/// not) is never written through or replaced: the next number is tried.
fn save_numbered(
    shared: &Shared,
    prefix: &str,
    files: &[(&str, &[u8])],
) -> Result<u64, sampar_core::Error> {
    let dir = &shared.save_dir;
    for _ in 0..1000 {
        let n = shared.counter.fetch_add(1, Ordering::Relaxed);
        let names: Vec<String> = files
            .iter()
            .map(|(ext, _)| format!("{prefix}-{n}.{ext}"))
            .collect();
        if names
            .iter()
            .any(|name| std::fs::symlink_metadata(dir.join(name)).is_ok())
        {
            continue;
        }
        let mut staged = Vec::new();
        for (name, (_, bytes)) in names.iter().zip(files) {
            staged.push(sampar_core::output::stage_new(dir, name, |w| {
                std::io::Write::write_all(w, bytes)
            })?);
        }
        let mut placed = Vec::new();
        for (s, name) in staged.iter_mut().zip(&names) {
            if !s.commit_new()? {
                break;
            }
            placed.push(name);
        }
        if placed.len() == names.len() {
            return Ok(n);
        }
        // A name was taken meanwhile: the files of this number just placed are this
        // server's own, made a moment ago.
        for name in placed {
            let _ = std::fs::remove_file(dir.join(name));
        }
    }
    Err(sampar_core::Error::Output {
        path: dir.clone(),
        reason: "1000 numbers in a row were taken; empty the save folder or give another \
                 --save-dir"
            .into(),
    })
}

/// One more than the largest N of the folder's `view-N.*` and `tf-N.json` (0 for none), so
/// that a run's saves never meet an earlier run's.
fn first_free_number(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let rest = name
                .strip_prefix("view-")
                .or_else(|| name.strip_prefix("tf-"))?;
            rest.split('.').next()?.parse::<u64>().ok()
        })
        .map(|n| n.saturating_add(1))
        .max()
        .unwrap_or(0)
}

/// Checks a transfer function the page sent and keeps it as a JSON file for `--tf`.
fn load_tf(shared: &Shared, json: &str) -> Message {
    if json.len() > 1 << 20 {
        return error("the transfer function's JSON is over 1 MiB");
    }
    if let Err(e) = TransferFunction::from_json(json) {
        return error(e.to_string());
    }
    let mut texts = shared
        .loaded_texts
        .lock()
        .expect("loaded transfer functions");
    if let Some(name) = texts.get(json) {
        return text(&ServerMessage::TransferFunction { name: name.clone() });
    }
    if texts.len() >= MAX_LOADED {
        return error(format!(
            "{MAX_LOADED} transfer functions are loaded already; restart the viewer for more"
        ));
    }
    let n = match save_numbered(shared, "tf", &[("json", json.as_bytes())]) {
        Ok(n) => n,
        Err(e) => return error(e.to_string()),
    };
    let name = format!("loaded-{n}");
    let path = shared.save_dir.join(format!("tf-{n}.json"));
    shared
        .loaded
        .lock()
        .expect("loaded transfer functions")
        .insert(name.clone(), path);
    texts.insert(json.to_string(), name.clone());
    text(&ServerMessage::TransferFunction { name })
}

/// Renders `req` again (the bits are the same) and writes it as `view-N.exr` and `.png` on a
/// blocking thread, and says where. Keeping the request rather than its image keeps a page's
/// memory small.
async fn save(
    shared: &Arc<Shared>,
    req: &Request,
    turn: tokio::sync::SemaphorePermit<'_>,
) -> Message {
    if shared.saves.fetch_add(1, Ordering::Relaxed) >= MAX_SAVES {
        return error(format!(
            "{MAX_SAVES} views were saved already; restart the viewer to save more"
        ));
    }
    let rendered = render(shared, req).await;
    drop(turn); // writing the files holds up no other page
    let rendered = match rendered {
        Ok(r) => r,
        Err(m) => return error(m),
    };
    let job = shared.clone();
    tokio::task::spawn_blocking(move || {
        let image = &rendered.image;
        let encoded = image
            .exr_bytes(Path::new("view.exr"))
            .and_then(|exr| Ok((exr, image.png_bytes(job.background)?)));
        let (exr, png) = match encoded {
            Ok(e) => e,
            Err(e) => return error(e.to_string()),
        };
        let n = match save_numbered(&job, "view", &[("exr", &exr), ("png", &png)]) {
            Ok(n) => n,
            Err(e) => return error(e.to_string()),
        };
        let (exr_name, png_name) = (format!("view-{n}.exr"), format!("view-{n}.png"));
        let (exr, png) = (job.save_dir.join(&exr_name), job.save_dir.join(&png_name));
        let mut saved = job.saved.lock().expect("saved files");
        saved.insert(exr_name.clone(), exr.clone());
        saved.insert(png_name.clone(), png);
        text(&ServerMessage::Saved {
            exr: format!("/saved/{exr_name}"),
            png: format!("/saved/{png_name}"),
            path: exr.to_string_lossy().into_owned(),
            cli: job.command_line(&rendered.flags, &exr.to_string_lossy()),
        })
    })
    .await
    .unwrap_or_else(|e| error(format!("saving stopped: {e}")))
}

async fn page(headers: axum::http::HeaderMap, State(shared): State<Arc<Shared>>) -> Response {
    if let Err(refused) = check_request(&shared, &headers, false) {
        return refused;
    }
    Html(PAGE).into_response()
}

/// A page's count in [`Shared::connections`], given back when the connection ends.
struct Connected(Arc<Shared>);

impl Drop for Connected {
    fn drop(&mut self) {
        self.0.connections.fetch_sub(1, Ordering::Relaxed);
    }
}

async fn websocket(
    ws: WebSocketUpgrade,
    headers: axum::http::HeaderMap,
    State(shared): State<Arc<Shared>>,
) -> Response {
    if let Err(refused) = check_request(&shared, &headers, true) {
        return refused;
    }
    if shared.connections.fetch_add(1, Ordering::Relaxed) >= MAX_CONNECTIONS {
        shared.connections.fetch_sub(1, Ordering::Relaxed);
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            format!("{MAX_CONNECTIONS} pages are connected already"),
        )
            .into_response();
    }
    let connected = Connected(shared.clone());
    ws.max_message_size(2 << 20)
        .on_upgrade(move |socket| async move {
            connection(socket, shared).await;
            drop(connected);
        })
}

/// A file the server saved, by its exact name; nothing else.
async fn saved(
    UrlPath(name): UrlPath<String>,
    headers: axum::http::HeaderMap,
    State(shared): State<Arc<Shared>>,
) -> Response {
    if let Err(refused) = check_request(&shared, &headers, false) {
        return refused;
    }
    let path = shared
        .saved
        .lock()
        .expect("saved files")
        .get(&name)
        .cloned();
    let Some(path) = path else {
        return (StatusCode::NOT_FOUND, "not a file this viewer saved").into_response();
    };
    match tokio::fs::read(&path).await {
        Ok(bytes) => {
            let kind = if name.ends_with(".png") {
                "image/png"
            } else {
                "image/x-exr"
            };
            (
                [
                    (header::CONTENT_TYPE, kind.to_string()),
                    (
                        header::CONTENT_DISPOSITION,
                        format!("attachment; filename=\"{name}\""),
                    ),
                ],
                bytes,
            )
                .into_response()
        }
        Err(_) => (StatusCode::NOT_FOUND, "the file is gone").into_response(),
    }
}

/// Loads and prepares the volume, binds, and returns the server ready to run.
pub struct Server {
    listener: tokio::net::TcpListener,
    app: Router,
}

impl Server {
    /// Where it listens.
    pub fn address(&self) -> SocketAddr {
        self.listener.local_addr().expect("a bound listener")
    }

    /// Serves until the process ends.
    pub async fn run(self) -> std::io::Result<()> {
        axum::serve(self.listener, self.app).await
    }
}

/// Loads the volume, prepares it and binds the listener (on the runtime of the caller).
pub async fn bind(a: &ViewArgs) -> Result<Server, CliError> {
    for (flag, given) in [
        ("--orbit", a.render.orbit.is_some()),
        ("--repeat", a.render.repeat.is_some()),
        ("--png", a.render.png.is_some()),
        ("--stats", a.render.stats.is_some()),
    ] {
        if given {
            return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
                "{flag} is a flag of render's outputs and does not apply to view; drop it (the \
                 page saves views with its save button)"
            ))));
        }
    }
    let input = load_input(&a.render.input)?;
    let tf = crate::transfer_for(&a.render, &input)?;
    let settings = crate::settings_for(&a.render, &input.volume, &tf)?;
    let [w, h] = a.render.camera.size;
    let size = [w as u32, h as u32];
    protocol::check_render(
        &CameraMessage {
            eye: [0.0, 0.0, 1.0],
            target: [0.0; 3],
            up: [0.0, 1.0, 0.0],
            fov: Some(30.0),
            parallel_scale: None,
        },
        size,
    )
    .map_err(|m| CliError::Core(sampar_core::Error::InvalidSetting(format!("--size: {m}"))))?;
    std::fs::create_dir_all(&a.save_dir).map_err(|e| {
        CliError::Core(sampar_core::Error::Io {
            path: a.save_dir.clone(),
            source: e,
        })
    })?;
    // The volume and its prepared data live as long as the server.
    let scene = input.scene;
    let pyramid: &'static Pyramid = Box::leak(Box::new(Pyramid::new(Arc::new(input.volume))));
    let volume: &'static Volume = pyramid.base();
    let first = Renderer::new(pyramid, &tf, &settings)?;
    // A transfer function file given on the command line is the page's first loaded one.
    let mut loaded = HashMap::new();
    let tf_name = match &a.render.look.tf {
        None => "auto".to_string(),
        Some(t) if TransferFunction::preset_names().contains(&t.as_str()) => t.clone(),
        Some(path) => {
            loaded.insert("loaded-file".to_string(), PathBuf::from(path));
            "loaded-file".to_string()
        }
    };
    let initial = ViewSettings {
        engine: settings.engine.name().to_string(),
        tf: tf_name,
        shade: settings.shearwarp.shading.is_some(),
        mode: settings.shearwarp.mode.name().to_string(),
        kernel: settings.shearwarp.kernel.to_string(),
        base_scale: settings.shearwarp.base_scale.name(),
    };
    let bg = a.render.background;
    let shared = Arc::new(Shared {
        volume,
        description: crate::describe(volume),
        start_camera: camera_flags_of(&a.render),
        background: [bg.x as f32, bg.y as f32, bg.z as f32],
        loopback: a.bind.is_loopback(),
        connections: std::sync::atomic::AtomicUsize::new(0),
        saves: std::sync::atomic::AtomicUsize::new(0),
        scene,
        prepared: first.prepared().clone(),
        volume_flags: volume_flags(&a.render.input),
        fixed: fixed_options(&a.render),
        window: a.render.look.window,
        initial,
        size,
        renderers: Mutex::new(Vec::new()),
        loaded: Mutex::new(loaded),
        loaded_texts: Mutex::new(HashMap::new()),
        queue: Semaphore::new(1),
        save_dir: a.save_dir.clone(),
        saved: Mutex::new(HashMap::new()),
        counter: AtomicU64::new(first_free_number(&a.save_dir)),
    });
    let app = Router::new()
        .route("/", get(page))
        .route("/ws", get(websocket))
        .route("/saved/{name}", get(saved))
        .with_state(shared);
    let listener = tokio::net::TcpListener::bind((a.bind, a.port))
        .await
        .map_err(|e| {
            CliError::Core(sampar_core::Error::InvalidSetting(format!(
                "cannot listen on {}:{}: {e}; give another --port (0 picks a free one)",
                a.bind, a.port
            )))
        })?;
    Ok(Server { listener, app })
}

/// `sampar-cli view`: prints the URL and serves until interrupted.
pub fn view_command(a: &ViewArgs) -> Result<(), CliError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| {
            CliError::Core(sampar_core::Error::InvalidSetting(format!(
                "cannot start the server's threads: {e}"
            )))
        })?;
    runtime.block_on(async {
        let server = bind(a).await?;
        let addr = server.address();
        let host = if addr.ip().is_unspecified() {
            "127.0.0.1".to_string()
        } else {
            addr.ip().to_string()
        };
        println!("sampar-cli view: open http://{host}:{}/", addr.port());
        if addr.ip().is_loopback() {
            println!(
                "  listening on loopback only (this machine); from elsewhere: ssh -L {p}:localhost:{p} this-host, or give --bind 0.0.0.0",
                p = addr.port()
            );
        } else {
            println!("  listening on {addr}: every machine that can reach it can connect");
        }
        server.run().await.map_err(|e| {
            CliError::Core(sampar_core::Error::InvalidSetting(format!("the server stopped: {e}")))
        })
    })
}

/// `view`'s flags alone.
#[derive(clap::Parser, Debug)]
#[command(name = "sampar-cli view", no_binary_name = true)]
struct ViewFlags {
    #[command(flatten)]
    view: ViewArgs,
}

/// For tests and measurements: parses `view`'s flags (as after `sampar-cli view`), loads and
/// binds, and serves on a thread of its own for as long as the process runs. Returns the
/// address it listens on (`--port 0` picks a free port).
pub fn spawn(flags: &[String]) -> Result<SocketAddr, CliError> {
    use clap::Parser;
    let args = ViewFlags::try_parse_from(flags)
        .map_err(CliError::Usage)?
        .view;
    // A thread of its own with its own runtime, so that a caller on a runtime can call this.
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let runtime = match tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
        {
            Ok(r) => r,
            Err(e) => {
                let _ = ready_tx.send(Err(CliError::Core(sampar_core::Error::InvalidSetting(
                    format!("cannot start the server's threads: {e}"),
                ))));
                return;
            }
        };
        runtime.block_on(async move {
            match bind(&args).await {
                Ok(server) => {
                    let _ = ready_tx.send(Ok(server.address()));
                    let _ = server.run().await;
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                }
            }
        });
    });
    ready_rx.recv().unwrap_or_else(|_| {
        Err(CliError::Core(sampar_core::Error::InvalidSetting(
            "the server's thread ended before it listened".into(),
        )))
    })
}
