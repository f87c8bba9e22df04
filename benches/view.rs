//! `sampar-cli view` measured in a real browser: scripted orbits of the 256³
//! built-in scene at 512² in headless chromium, per setting. "Drag": a new camera every 16 ms
//! for 4 s, as pointer events come, at full quality and at the half size of a drag; the server
//! renders the newest, so this is the frame rate a user sees. "One at a time": each camera
//! sent when the previous frame arrived (1 / latency). Prints frames/s and the median latency
//! from the camera message to the frame drawn in the page.
//!
//! `cargo bench --bench view` (needs chromium and chromedriver, as the browser test does).
//! `SAMPAR_VIEW_SCREENSHOT=docs/img/view.png` also writes a screenshot of the page.

#[path = "../tests/browser.rs"]
mod browser;

use std::path::PathBuf;

fn main() {
    if let Some(why) = browser::missing() {
        println!("skipped: the viewer bench in a browser: {why}");
        return;
    }
    let dir = std::env::temp_dir().join(format!("sampar-view-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let frames = 40;
    println!("| setting | drag, full quality: frames/s | latency (ms) | drag, half size: frames/s | latency (ms) | one at a time: frames/s | latency (ms) | no browser, one at a time: frames/s |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let settings: [(&str, &[&str]); 3] = [
        ("default (base scale auto, 3 sub-steps)", &[]),
        ("--preintegrate 1", &["--preintegrate", "1"]),
        (
            "--base-scale 1 --preintegrate 1 (the paper's datapath)",
            &["--base-scale", "1", "--preintegrate", "1"],
        ),
    ];
    for (k, (name, extra)) in settings.iter().enumerate() {
        let mut flags: Vec<String> = [
            "--port",
            "0",
            "--scene-size",
            "256",
            "--size",
            "512,512",
            "--save-dir",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        flags.push(dir.join("saved").to_string_lossy().into_owned());
        flags.extend(extra.iter().map(|s| s.to_string()));
        let addr = sampar_cli::view::spawn(&flags).unwrap();
        let alone = server_alone(addr, frames);
        let driver = browser::driver();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        runtime.block_on(async {
            let client = browser::browser(&driver, &dir.join(format!("profile-{k}"))).await;
            client.goto(&format!("http://{addr}/")).await.unwrap();
            browser::wait_for(&client, "window.sampar && window.sampar.state.last && window.sampar.state.last.quality === 'full'").await;
            // Warm up: every view direction the orbit takes prepares its slices once.
            client
                .execute_async("const done = arguments[0]; window.sampar.orbitBenchmark(72, 5).then(done);", vec![])
                .await
                .unwrap();
            let run = |script: String| {
                let client = client.clone();
                async move {
                    let v = client
                        .execute_async(&format!("const done = arguments[0]; {script}.then(done);"), vec![])
                        .await
                        .unwrap();
                    (v["fps"].as_f64().unwrap(), v["latency_ms"].as_f64().unwrap())
                }
            };
            let full = run("window.sampar.streamBenchmark(4, 2, 'full')".into()).await;
            let half = run("window.sampar.streamBenchmark(4, 2, 'interactive')".into()).await;
            let serial = run(format!("window.sampar.orbitBenchmark({frames}, 9)")).await;
            println!(
                "| {name} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {alone:.1} |",
                full.0, full.1, half.0, half.1, serial.0, serial.1
            );
            if k == 0 {
                if let Ok(path) = std::env::var("SAMPAR_VIEW_SCREENSHOT") {
                    let png = client.screenshot().await.unwrap();
                    std::fs::write(PathBuf::from(path), png).unwrap();
                }
            }
            client.close().await.unwrap();
        });
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Frames/s of the server alone: a WebSocket client in this process asks for `frames` cameras
/// of an orbit one at a time (no browser to share the two cores with).
fn server_alone(addr: std::net::SocketAddr, frames: usize) -> f64 {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::Message;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws")).await.unwrap();
        let hello: serde_json::Value = match ws.next().await.unwrap().unwrap() {
            Message::Text(t) => serde_json::from_str(&t).unwrap(),
            m => panic!("{m:?}"),
        };
        let mut camera = hello["camera"].clone();
        let target: Vec<f64> = (0..3).map(|i| camera["target"][i].as_f64().unwrap()).collect();
        let eye: Vec<f64> = (0..3).map(|i| camera["eye"][i].as_f64().unwrap()).collect();
        let mut ask = |ws_id: u64, angle: f64| {
            // About the y axis through the target (a turntable; the scene's up is +y).
            let (dx, dz) = (eye[0] - target[0], eye[2] - target[2]);
            let (c, s) = (angle.cos(), angle.sin());
            camera["eye"] = serde_json::json!([target[0] + c * dx + s * dz, eye[1], target[2] - s * dx + c * dz]);
            serde_json::json!({"type": "render", "id": ws_id, "camera": camera, "size": hello["size"],
                               "quality": "full", "settings": hello["settings"]}).to_string()
        };
        // Warm up every direction, then time.
        for i in 0..72u64 {
            ws.send(Message::Text(ask(i, i as f64 * 5f64.to_radians()).into())).await.unwrap();
            while !matches!(ws.next().await.unwrap().unwrap(), Message::Binary(_)) {}
        }
        let start = std::time::Instant::now();
        for i in 0..frames as u64 {
            ws.send(Message::Text(ask(100 + i, i as f64 * 9f64.to_radians()).into())).await.unwrap();
            while !matches!(ws.next().await.unwrap().unwrap(), Message::Binary(_)) {}
        }
        frames as f64 / start.elapsed().as_secs_f64()
    })
}
