//! `sampar-cli view`'s server and message protocol, without a browser: frames,
//! interactive sizes, newest-request-only, several pages, a page that leaves mid-frame,
//! hostile messages, saved images equal to `sampar-cli render`, and what is served.

use std::io::{Read, Write};
use std::net::SocketAddr;
use std::sync::OnceLock;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

use crate::common::{same_bits, TempDir};

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// One server for the module: the blobs at 32³, 48x40 images, saving into a temp dir.
fn server() -> SocketAddr {
    static SERVER: OnceLock<(SocketAddr, TempDir)> = OnceLock::new();
    SERVER
        .get_or_init(|| {
            let dir = TempDir::new("view-server");
            let save = dir.path("saved").to_string_lossy().into_owned();
            let flags: Vec<String> = [
                "--port",
                "0",
                "--scene-size",
                "32",
                "--size",
                "48,40",
                "--save-dir",
                &save,
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            (sampar_cli::view::spawn(&flags).unwrap(), dir)
        })
        .0
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

async fn connect() -> (Socket, Value) {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", server()))
        .await
        .unwrap();
    let hello = next_text(&mut ws).await;
    assert_eq!(hello["type"], "hello", "{hello}");
    (ws, hello)
}

/// The next message, within 30 s.
async fn next(ws: &mut Socket) -> Message {
    tokio::time::timeout(Duration::from_secs(30), ws.next())
        .await
        .expect("a message within 30 s")
        .expect("the connection is open")
        .unwrap()
}

async fn next_text(ws: &mut Socket) -> Value {
    match next(ws).await {
        Message::Text(t) => serde_json::from_str(&t).unwrap(),
        other => panic!("expected text, got {other:?}"),
    }
}

/// The next frame: its header and its RGBA bytes.
async fn next_frame(ws: &mut Socket) -> (Value, Vec<u8>) {
    match next(ws).await {
        Message::Binary(b) => {
            let n = u32::from_le_bytes(b[..4].try_into().unwrap()) as usize;
            let header: Value = serde_json::from_slice(&b[4..4 + n]).unwrap();
            (header, b[4 + n..].to_vec())
        }
        Message::Text(t) => panic!("expected a frame, got {t}"),
        other => panic!("expected a frame, got {other:?}"),
    }
}

fn render_message(id: u64, hello: &Value, quality: &str) -> String {
    json!({
        "type": "render", "id": id, "camera": hello["camera"], "size": hello["size"],
        "quality": quality, "settings": hello["settings"],
    })
    .to_string()
}

async fn send(ws: &mut Socket, text: String) {
    ws.send(Message::Text(text.into())).await.unwrap();
}

#[test]
fn a_page_gets_its_frames_at_full_and_interactive_size() {
    runtime().block_on(async {
        let (mut ws, hello) = connect().await;
        assert_eq!(hello["size"], json!([48, 40]));
        assert!(hello["presets"].as_array().unwrap().len() > 3);
        send(&mut ws, render_message(1, &hello, "full")).await;
        let (h, pixels) = next_frame(&mut ws).await;
        assert_eq!(
            (h["id"].as_u64(), h["width"].as_u64(), h["height"].as_u64()),
            (Some(1), Some(48), Some(40))
        );
        assert_eq!(pixels.len(), 48 * 40 * 4);
        assert!(h["samples"].as_u64().unwrap() > 0);
        assert!(h["skipped_fraction"].as_f64().is_some());
        assert!(h["cli"]
            .as_str()
            .unwrap()
            .starts_with("sampar-cli render --scene blobs"));
        // The volume is visible: not every pixel is the background.
        assert!(pixels.chunks(4).any(|p| p[0] > 60), "the blobs are in view");
        send(&mut ws, render_message(2, &hello, "interactive")).await;
        let (h, pixels) = next_frame(&mut ws).await;
        assert_eq!(
            (h["width"].as_u64(), h["height"].as_u64()),
            (Some(24), Some(20))
        );
        assert_eq!(pixels.len(), 24 * 20 * 4);
        // The emulator's frames carry the hardware's cycles.
        let mut emulated: Value = serde_json::from_str(&render_message(3, &hello, "full")).unwrap();
        emulated["settings"]["engine"] = "emulator".into();
        send(&mut ws, emulated.to_string()).await;
        let (h, _) = next_frame(&mut ws).await;
        assert!(h["cycles"].as_u64().unwrap() > 0 && h["hardware_fps"].as_f64().unwrap() > 0.0);
        // Every kernel of the page's list, sinc4 as `--kernel sinc --kernel-size 4`.
        for (k, kernel) in ["nearest", "lagrange2", "lagrange3", "box3", "sinc4"]
            .iter()
            .enumerate()
        {
            let mut m: Value =
                serde_json::from_str(&render_message(10 + k as u64, &hello, "full")).unwrap();
            m["settings"]["kernel"] = (*kernel).into();
            send(&mut ws, m.to_string()).await;
            let (h, _) = next_frame(&mut ws).await;
            let cli = h["cli"].as_str().unwrap();
            let expected = if *kernel == "sinc4" {
                "--kernel sinc --kernel-size 4".to_string()
            } else {
                format!("--kernel {kernel}")
            };
            assert!(cli.contains(&expected), "{cli}");
        }
    });
}

#[test]
fn only_the_newest_request_is_rendered() {
    runtime().block_on(async {
        let (mut ws, hello) = connect().await;
        for id in 1..=8 {
            send(&mut ws, render_message(id, &hello, "full")).await;
        }
        let mut ids = Vec::new();
        while ids.last() != Some(&8) {
            let (h, _) = next_frame(&mut ws).await;
            ids.push(h["id"].as_u64().unwrap());
        }
        assert!(ids.windows(2).all(|w| w[0] < w[1]), "in order: {ids:?}");
        assert!(ids.len() < 8, "stale requests were dropped: {ids:?}");
    });
}

#[test]
fn hostile_messages_get_an_error_and_the_page_goes_on() {
    runtime().block_on(async {
        let (mut ws, hello) = connect().await;
        let mut big: Value = serde_json::from_str(&render_message(9, &hello, "full")).unwrap();
        big["size"] = json!([100000, 100000]);
        let mut unknown: Value = serde_json::from_str(&render_message(9, &hello, "full")).unwrap();
        unknown["colour"] = "red".into();
        let mut wrong: Value = serde_json::from_str(&render_message(9, &hello, "full")).unwrap();
        wrong["camera"]["eye"] = "here".into();
        let mut no_view: Value = serde_json::from_str(&render_message(9, &hello, "full")).unwrap();
        no_view["camera"]["target"] = no_view["camera"]["eye"].clone();
        let mut bad_engine: Value =
            serde_json::from_str(&render_message(9, &hello, "full")).unwrap();
        bad_engine["settings"]["engine"] = "gpu".into();
        let cases = [
            ("not json".to_string(), "does not understand"),
            (r#"{"type":"render"}"#.to_string(), "missing field"),
            (r#"{"type":"launch"}"#.to_string(), "unknown variant"),
            (
                render_message(9, &hello, "full").replace("\"eye\":[", "\"eye\":[NaN,"),
                "does not understand",
            ),
            (big.to_string(), "4096"),
            (unknown.to_string(), "unknown field"),
            (wrong.to_string(), "invalid type"),
            (no_view.to_string(), "camera"),
            (bad_engine.to_string(), "engine"),
            (
                json!({"type": "view", "name": "sideways", "parallel": false, "size": [8, 8]})
                    .to_string(),
                "sideways",
            ),
            (
                json!({"type": "transfer_function", "json": "{\"points\": 3}"}).to_string(),
                "transfer function",
            ),
        ];
        for (text, needle) in cases {
            send(&mut ws, text.clone()).await;
            let reply = next_text(&mut ws).await;
            assert_eq!(reply["type"], "error", "{text}: {reply}");
            let message = reply["message"].as_str().unwrap();
            assert!(
                message.contains(needle),
                "{text}: '{message}' lacks '{needle}'"
            );
        }
        ws.send(Message::Binary(vec![1, 2, 3].into()))
            .await
            .unwrap();
        assert_eq!(next_text(&mut ws).await["type"], "error");
        // The same page still renders.
        send(&mut ws, render_message(10, &hello, "full")).await;
        assert_eq!(next_frame(&mut ws).await.0["id"], 10);
    });
}

#[test]
fn pages_at_once_and_a_page_that_leaves_mid_frame() {
    runtime().block_on(async {
        // A page that asks and leaves at once.
        let (mut gone, hello) = connect().await;
        send(&mut gone, render_message(1, &hello, "full")).await;
        drop(gone);
        // Three pages, each its own camera.
        let mut pages = Vec::new();
        for k in 0..3 {
            let (mut ws, hello) = connect().await;
            let mut m: Value =
                serde_json::from_str(&render_message(100 + k, &hello, "full")).unwrap();
            m["camera"]["eye"][0] =
                json!(m["camera"]["eye"][0].as_f64().unwrap() + 10.0 * k as f64);
            send(&mut ws, m.to_string()).await;
            pages.push(ws);
        }
        let mut images = Vec::new();
        for (k, ws) in pages.iter_mut().enumerate() {
            let (h, pixels) = next_frame(ws).await;
            assert_eq!(h["id"].as_u64(), Some(100 + k as u64));
            images.push(pixels);
        }
        assert_ne!(images[0], images[2], "each page its own camera");
    });
}

#[test]
fn a_saved_view_is_the_exr_of_its_command_line() {
    let dir = TempDir::new("view-save");
    runtime().block_on(async {
        let (mut ws, hello) = connect().await;
        send(&mut ws, json!({"type": "save"}).to_string()).await;
        assert!(next_text(&mut ws).await["message"]
            .as_str()
            .unwrap()
            .contains("nothing to save"));
        let mut m: Value = serde_json::from_str(&render_message(1, &hello, "full")).unwrap();
        m["settings"]["kernel"] = "lagrange3".into();
        m["settings"]["shade"] = true.into();
        m["camera"]["eye"][1] = json!(m["camera"]["eye"][1].as_f64().unwrap() - 20.0);
        send(&mut ws, m.to_string()).await;
        next_frame(&mut ws).await;
        send(&mut ws, json!({"type": "save"}).to_string()).await;
        let saved = next_text(&mut ws).await;
        assert_eq!(saved["type"], "saved", "{saved}");
        // The command line renders the same bits.
        let cli = saved["cli"].as_str().unwrap();
        let out = dir.path("cli.exr").to_string_lossy().into_owned();
        let mut words: Vec<String> = cli.split_whitespace().skip(2).map(String::from).collect();
        let o = words.iter().position(|w| w == "-o").unwrap();
        words[o + 1] = out.clone();
        let mut args = vec!["sampar-cli".to_string(), "render".into(), "--quiet".into()];
        args.extend(words);
        sampar_cli::run(args).unwrap();
        let from_view =
            sampar::output::Image::read_exr(std::path::Path::new(saved["path"].as_str().unwrap()))
                .unwrap();
        let from_cli = sampar::output::Image::read_exr(std::path::Path::new(&out)).unwrap();
        assert!(same_bits(&from_view, &from_cli), "{cli}");
        // And it can be downloaded.
        let (status, body) = http_get(saved["exr"].as_str().unwrap());
        assert_eq!(status, 200);
        assert_eq!(&body[..4], &[0x76, 0x2f, 0x31, 0x01], "an OpenEXR file");
    });
}

#[test]
fn a_loaded_transfer_function_renders() {
    runtime().block_on(async {
        let (mut ws, hello) = connect().await;
        let tf = r#"{"points": [[0, 0, 0, 0, 0], [100, 1, 0, 0, 0.3], [255, 1, 1, 0, 1]]}"#;
        send(
            &mut ws,
            json!({"type": "transfer_function", "json": tf}).to_string(),
        )
        .await;
        let reply = next_text(&mut ws).await;
        assert_eq!(reply["type"], "transfer_function", "{reply}");
        let mut m: Value = serde_json::from_str(&render_message(1, &hello, "full")).unwrap();
        m["settings"]["tf"] = reply["name"].clone();
        send(&mut ws, m.to_string()).await;
        let (h, _) = next_frame(&mut ws).await;
        assert!(h["cli"].as_str().unwrap().contains("--tf "), "{h}");
    });
}

/// `GET path` over a raw socket: the status and the body.
fn http_get(path: &str) -> (u16, Vec<u8>) {
    let mut s = std::net::TcpStream::connect(server()).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut reply = Vec::new();
    s.read_to_end(&mut reply).unwrap();
    let text = String::from_utf8_lossy(&reply);
    let status = text[9..12].parse().unwrap();
    let body_at = reply.windows(4).position(|w| w == b"\r\n\r\n").unwrap() + 4;
    (status, reply[body_at..].to_vec())
}

#[test]
fn the_server_serves_its_page_and_nothing_else() {
    let (status, page) = http_get("/");
    assert_eq!(status, 200);
    let page = String::from_utf8(page).unwrap();
    assert!(page.contains("<canvas") && page.contains("WebSocket"));
    assert!(
        !page.contains("http://") && !page.contains("https://"),
        "nothing from a CDN"
    );
    for path in [
        "/saved/../../etc/passwd",
        "/saved/%2e%2e%2fCargo.toml",
        "/saved/tf-0.json",
        "/etc/passwd",
        "/Cargo.toml",
        "/saved/",
    ] {
        assert_eq!(http_get(path).0, 404, "{path}");
    }
}

#[test]
fn view_refuses_what_does_not_apply_and_a_busy_port() {
    for flag in [["--orbit", "3"], ["--stats", "s.json"], ["--png", "a.png"]] {
        let flags: Vec<String> = ["--port", "0", "--scene-size", "8", flag[0], flag[1]]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let e = sampar_cli::view::spawn(&flags).unwrap_err();
        assert!(e.to_string().contains("does not apply to view"), "{e}");
    }
    let taken = server().port().to_string();
    let flags: Vec<String> = ["--port", &taken, "--scene-size", "8"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let e = sampar_cli::view::spawn(&flags).unwrap_err();
    assert!(e.to_string().contains("another --port"), "{e}");
}

#[test]
fn other_sites_and_other_host_names_are_refused() {
    // A page of another site may not open the viewer's WebSocket.
    runtime().block_on(async {
        use tokio_tungstenite::tungstenite::client::IntoClientRequest;
        let mut request = format!("ws://{}/ws", server())
            .into_client_request()
            .unwrap();
        request
            .headers_mut()
            .insert("Origin", "http://evil.example".parse().unwrap());
        let refused = tokio_tungstenite::connect_async(request).await;
        assert!(refused.is_err(), "a foreign origin was let in");
        // The page's own origin is.
        let mut request = format!("ws://{}/ws", server())
            .into_client_request()
            .unwrap();
        let origin = format!("http://{}", server());
        request
            .headers_mut()
            .insert("Origin", origin.parse().unwrap());
        assert!(tokio_tungstenite::connect_async(request).await.is_ok());
    });
    // A DNS name that points at loopback (rebinding) gets nothing.
    let mut s = std::net::TcpStream::connect(server()).unwrap();
    write!(
        s,
        "GET / HTTP/1.1\r\nHost: evil.example\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut reply = String::new();
    s.read_to_string(&mut reply).unwrap();
    assert!(reply.starts_with("HTTP/1.1 403"), "{reply}");
}
