//! `sampar-cli view` in a real browser. Debian's chromium, headless, driven through
//! chromedriver by fantoccini (WebDriver): the page loads and shows a frame, a drag turns the
//! volume, a control changes the image and the command line, the overlay counts, and a saved
//! view is the EXR `sampar-cli render` writes for its command line.
//!
//! `scripts/test.sh` installs chromium and chromedriver when they are missing and it can; where
//! they are not there, the test says "skipped: ..." and passes. `$CHROMIUM` and `$CHROMEDRIVER`
//! override where they are looked for.

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use fantoccini::actions::{InputSource, MouseActions, PointerAction, MOUSE_BUTTON_LEFT};
use fantoccini::{Client, Locator};

use crate::browser::{browser, driver, wait_for};
use crate::common::{same_bits, TempDir};

/// A hash of the canvas's pixels, computed in the page.
async fn canvas_hash(client: &Client) -> u64 {
    let v = client
        .execute(
            "const c = document.getElementById('view'); \
             const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
             let h = 2166136261; for (let i = 0; i < d.length; i++) { h = Math.imul(h ^ d[i], 16777619) >>> 0; } \
             return h;",
            vec![],
        )
        .await
        .unwrap();
    v.as_u64().unwrap()
}

fn server(size: &str, scene_size: &str, save: &Path) -> SocketAddr {
    let flags: Vec<String> = [
        "--port",
        "0",
        "--scene-size",
        scene_size,
        "--size",
        size,
        "--save-dir",
        &save.to_string_lossy(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    sampar_cli::view::spawn(&flags).unwrap()
}

#[test]
fn the_page_turns_the_volume_switches_controls_and_saves_the_clis_bits() {
    if let Some(why) = crate::browser::missing() {
        println!("skipped: the viewer in a browser: {why}");
        return;
    }
    let dir = TempDir::new("view-browser");
    let addr = server("160,120", "48", &dir.path("saved"));
    let driver = driver();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let client = browser(&driver, &dir.path("profile")).await;
        client.goto(&format!("http://{addr}/")).await.unwrap();
        // The first full frame.
        wait_for(&client, "window.sampar && window.sampar.state.last && window.sampar.state.last.quality === 'full'").await;
        let first = canvas_hash(&client).await;
        let frames = wait_for(&client, "window.sampar.state.frames").await.as_u64().unwrap();

        // A drag across the canvas turns the volume: new frames, a different image.
        let canvas = client.find(Locator::Id("view")).await.unwrap();
        let mut drag = MouseActions::new("mouse".into())
            .then(PointerAction::MoveToElement {
                element: canvas.clone(),
                duration: None,
                x: 0.0,
                y: 0.0,
            })
            .then(PointerAction::Down {
                button: MOUSE_BUTTON_LEFT,
            });
        for _ in 0..6 {
            drag = drag.then(PointerAction::MoveBy {
                duration: Some(Duration::from_millis(30)),
                x: 15.0,
                y: 4.0,
            });
        }
        drag = drag.then(PointerAction::Up {
            button: MOUSE_BUTTON_LEFT,
        });
        client.perform_actions(drag).await.unwrap();
        wait_for(&client, &format!("window.sampar.state.frames > {frames} && window.sampar.state.last.quality === 'full' && window.sampar.state.sent.size === 0")).await;
        let turned = canvas_hash(&client).await;
        assert_ne!(first, turned, "the drag changed the image");

        // A control: the kernel. The next full frame's command line says it.
        client
            .find(Locator::Id("kernel"))
            .await
            .unwrap()
            .select_by_value("lagrange3")
            .await
            .unwrap();
        wait_for(&client, "window.sampar.state.last.cli.includes('--kernel lagrange3')").await;
        // The overlay counts what the engine did.
        let overlay = client.find(Locator::Id("overlay")).await.unwrap().text().await.unwrap();
        assert!(
            overlay.contains("samples") && overlay.contains("skipped empty") && overlay.contains("frames/s"),
            "{overlay}"
        );

        // Save, and render the saved view's command line: the same bits.
        client.find(Locator::Id("save")).await.unwrap().click().await.unwrap();
        let saved = wait_for(&client, "window.sampar.state.saved").await;
        let link = client
            .find(Locator::Css("#saved a"))
            .await
            .unwrap()
            .attr("href")
            .await
            .unwrap()
            .unwrap();
        assert!(link.ends_with(".exr"), "{link}");
        let out = dir.path("cli.exr").to_string_lossy().into_owned();
        let mut words: Vec<String> = saved["cli"]
            .as_str()
            .unwrap()
            .split_whitespace()
            .skip(2)
            .map(String::from)
            .collect();
        let o = words.iter().position(|w| w == "-o").unwrap();
        words[o + 1] = out.clone();
        let mut args = vec!["sampar-cli".to_string(), "render".into(), "--quiet".into()];
        args.extend(words);
        sampar_cli::run(args).unwrap();
        let viewed = sampar::output::Image::read_exr(Path::new(saved["path"].as_str().unwrap())).unwrap();
        let rendered = sampar::output::Image::read_exr(Path::new(&out)).unwrap();
        assert!(same_bits(&viewed, &rendered), "{}", saved["cli"]);
        assert!(saved["cli"].as_str().unwrap().contains("--kernel lagrange3"));
        client.close().await.unwrap();
    });
}
