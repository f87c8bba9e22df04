//! `sampar-cli view` measured in a real browser (issue 16): a scripted orbit of full-quality
//! frames in headless chromium, each camera sent when the previous frame arrived, for the
//! 256³ built-in scene at 512². Prints frames/s and the median latency from the camera message
//! to the frame drawn in the page, per setting.
//!
//! `cargo bench --bench view` (needs chromium and chromedriver, as the browser test does).
//! `SAMPAR_VIEW_SCREENSHOT=docs/img/view.png` also writes a screenshot of the page.

#[path = "../tests/browser.rs"]
mod browser;

use std::path::PathBuf;

fn main() {
    let dir = std::env::temp_dir().join(format!("sampar-view-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let frames = 40;
    println!("| setting | frames/s | median latency (ms) | while dragging (half size): frames/s | latency (ms) |");
    println!("| --- | --- | --- | --- | --- |");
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
            let result = client
                .execute_async(&format!("const done = arguments[0]; window.sampar.orbitBenchmark({frames}, 9).then(done);"), vec![])
                .await
                .unwrap();
            let dragging = client
                .execute_async(&format!("const done = arguments[0]; window.sampar.orbitBenchmark({frames}, 9, 'interactive').then(done);"), vec![])
                .await
                .unwrap();
            println!(
                "| {name} | {:.1} | {:.1} | {:.1} | {:.1} |",
                result["fps"].as_f64().unwrap(),
                result["latency_ms"].as_f64().unwrap(),
                dragging["fps"].as_f64().unwrap(),
                dragging["latency_ms"].as_f64().unwrap()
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
