//! The viewer isolates its pages (`docs/reliability.md`): a page that stops reading holds up
//! no other page and is dropped after `STALL_SECONDS`; saves number on after the folder's
//! files and never write through a link.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

use crate::common::TempDir;

type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn serve(flags: &[&str]) -> std::net::SocketAddr {
    let flags: Vec<String> = flags.iter().map(|s| s.to_string()).collect();
    sampar_cli::view::spawn(&flags).unwrap()
}

async fn connect(addr: std::net::SocketAddr) -> (Socket, Value) {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws"))
        .await
        .unwrap();
    let hello = match ws.next().await.unwrap().unwrap() {
        Message::Text(t) => serde_json::from_str::<Value>(&t).unwrap(),
        other => panic!("{other:?}"),
    };
    (ws, hello)
}

fn render_message(id: u64, hello: &Value, quality: &str) -> Message {
    Message::Text(
        json!({
            "type": "render", "id": id, "camera": hello["camera"], "size": hello["size"],
            "quality": quality, "settings": hello["settings"],
        })
        .to_string()
        .into(),
    )
}

/// The next message that is not a frame's text (frames are binary), within `seconds`.
async fn next_of(ws: &mut Socket, seconds: u64) -> Option<Message> {
    tokio::time::timeout(Duration::from_secs(seconds), ws.next())
        .await
        .ok()
        .flatten()
        .and_then(|m| m.ok())
}

/// A page that asks for frame after frame and reads none (a frozen browser) fills its socket;
/// another page still gets its frames at once (the render turn is not held while a frame
/// waits for its page), and the stalled page is dropped after the stated bound.
#[test]
fn a_page_that_stops_reading_holds_up_no_other_page_and_is_dropped() {
    let dir = TempDir::new("reliability-stall");
    let save = dir.path("saved").to_string_lossy().into_owned();
    // 1024 x 1024 frames: 4 MiB each, so that a few fill the socket's buffers.
    let addr = serve(&[
        "--port",
        "0",
        "--scene-size",
        "16",
        "--size",
        "1024,1024",
        "--save-dir",
        &save,
    ]);
    runtime().block_on(async {
        let (mut stalled, hello) = connect(addr).await;
        for id in 0..40 {
            stalled
                .send(render_message(id, &hello, "full"))
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        // The stalled page's writer now waits on a full socket. Another page:
        let (mut other, hello) = connect(addr).await;
        let start = Instant::now();
        for id in 0..3 {
            other
                .send(render_message(id, &hello, "full"))
                .await
                .unwrap();
            match next_of(&mut other, 8).await {
                Some(Message::Binary(_)) => {}
                m => panic!(
                    "frame {id} of the other page: {m:?} after {:?}",
                    start.elapsed()
                ),
            }
        }
        println!("the other page's 3 frames took {:?}", start.elapsed());
        // The stalled page is dropped: reading now, what it was sent ends, then the
        // connection closes (STALL_SECONDS after it stopped taking frames, and some margin).
        let bound = sampar_cli::view::STALL_SECONDS + 20;
        let (mut frames, start) = (0, Instant::now());
        loop {
            match next_of(&mut stalled, bound).await {
                Some(Message::Binary(_)) => frames += 1,
                Some(Message::Close(_)) | None => break,
                Some(_) => {}
            }
            assert!(start.elapsed() < Duration::from_secs(bound), "not dropped");
        }
        println!("the stalled page had {frames} frames in flight when it was dropped");
        // Queued frames per page are bounded: far fewer than the 40 it asked for reached it.
        assert!(frames < 40, "{frames}");
    });
}

/// Saves number on after the files of the save folder (an earlier run's `view-0.exr` is kept),
/// and a symlink named like a save (`view-N.exr`, `view-N.png`, `tf-N.json`) is never written
/// through: its target outside the folder is unchanged, and the save takes another number.
#[cfg(unix)]
#[test]
fn saves_number_on_and_never_follow_a_link_in_the_save_folder() {
    let dir = TempDir::new("reliability-saves");
    let save = dir.path("saved");
    std::fs::create_dir(&save).unwrap();
    let outside = dir.path("outside.txt");
    std::fs::write(&outside, b"outside").unwrap();
    std::fs::write(save.join("view-0.exr"), b"earlier run").unwrap();
    for name in ["view-1.exr", "view-2.png", "tf-3.json", "view-5.png"] {
        std::os::unix::fs::symlink(&outside, save.join(name)).unwrap();
    }
    std::os::unix::fs::symlink(dir.path("nowhere"), save.join("view-4.exr")).unwrap();
    let save_s = save.to_string_lossy().into_owned();
    let addr = serve(&[
        "--port",
        "0",
        "--scene-size",
        "16",
        "--size",
        "32,24",
        "--save-dir",
        &save_s,
    ]);
    runtime().block_on(async {
        let (mut ws, hello) = connect(addr).await;
        ws.send(render_message(1, &hello, "full")).await.unwrap();
        assert!(matches!(
            next_of(&mut ws, 30).await,
            Some(Message::Binary(_))
        ));
        ws.send(Message::Text(json!({"type": "save"}).to_string().into()))
            .await
            .unwrap();
        let saved: Value = match next_of(&mut ws, 30).await {
            Some(Message::Text(t)) => serde_json::from_str(&t).unwrap(),
            m => panic!("{m:?}"),
        };
        assert_eq!(saved["type"], "saved", "{saved}");
        let path = saved["path"].as_str().unwrap().to_string();
        // After the largest number in the folder (5): 6.
        assert!(path.ends_with("view-6.exr"), "{path}");
        // A loaded transfer function takes the next number, past every taken name.
        let points = r#"{"points": [[0, 0, 0, 0, 0], [255, 1, 1, 1, 1]]}"#;
        let tf = json!({"type": "transfer_function", "json": points});
        ws.send(Message::Text(tf.to_string().into())).await.unwrap();
        match next_of(&mut ws, 30).await {
            Some(Message::Text(t)) => assert!(t.contains("loaded-7"), "{t}"),
            m => panic!("{m:?}"),
        }
    });
    assert_eq!(std::fs::read(&outside).unwrap(), b"outside");
    assert_eq!(
        std::fs::read(save.join("view-0.exr")).unwrap(),
        b"earlier run"
    );
    assert!(std::fs::symlink_metadata(save.join("view-4.exr"))
        .unwrap()
        .file_type()
        .is_symlink());
    assert!(
        !dir.path("nowhere").exists(),
        "a dangling link is not followed"
    );
    assert!(save.join("view-6.png").is_file());
    assert!(save.join("tf-7.json").is_file());
}
