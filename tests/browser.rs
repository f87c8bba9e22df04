//! Headless chromium driven by fantoccini through chromedriver, for the viewer's browser test
//! and its bench (`benches/view.rs` includes this file).

use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::{Client, ClientBuilder};
use serde_json::{json, Value};

fn path_of(env: &str, default: &str) -> PathBuf {
    PathBuf::from(std::env::var(env).unwrap_or_else(|_| default.to_string()))
}

fn program(env: &str, default: &str) -> PathBuf {
    let path = path_of(env, default);
    assert!(
        path.is_file(),
        "{} not found: install Debian's chromium and chromium-driver (apt-get install chromium \
         chromium-driver), as scripts/test.sh does, or set ${env}",
        path.display()
    );
    path
}

/// Why the browser cannot run here (chromium or chromedriver is not where `$CHROMIUM` and
/// `$CHROMEDRIVER`, else Debian's packages, put them), or `None` when both are there.
pub fn missing() -> Option<String> {
    [
        ("CHROMIUM", "/usr/bin/chromium"),
        ("CHROMEDRIVER", "/usr/bin/chromedriver"),
    ]
    .iter()
    .map(|(env, default)| path_of(env, default))
    .find(|p| !p.is_file())
    .map(|p| {
        format!(
            "{} not found (install Debian's chromium and chromium-driver, as scripts/test.sh \
             does where it can, or set $CHROMIUM and $CHROMEDRIVER)",
            p.display()
        )
    })
}

/// chromedriver on a free port, killed on drop.
pub struct Driver {
    child: Child,
    pub url: String,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn driver() -> Driver {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new(program("CHROMEDRIVER", "/usr/bin/chromedriver"))
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver starts");
    let start = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "chromedriver did not listen"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Driver {
        child,
        url: format!("http://127.0.0.1:{port}"),
    }
}

/// A headless chromium session on `driver`, with its own empty profile in `profile`.
pub async fn browser(driver: &Driver, profile: &Path) -> Client {
    let args = [
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--window-size=1100,800",
        &format!("--user-data-dir={}", profile.display()),
    ];
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": program("CHROMIUM", "/usr/bin/chromium").to_string_lossy(),
            "args": args,
        }),
    );
    let connector = hyper_util::client::legacy::connect::HttpConnector::new();
    ClientBuilder::new(connector)
        .capabilities(caps)
        .connect(&driver.url)
        .await
        .expect("a chromium session")
}

/// Evaluates `expr` in the page until it is truthy (30 s at most); returns its value.
pub async fn wait_for(client: &Client, expr: &str) -> Value {
    let start = Instant::now();
    loop {
        let v = client
            .execute(&format!("return ({expr});"), vec![])
            .await
            .unwrap();
        let truthy =
            !matches!(v, Value::Null | Value::Bool(false)) && v != json!(0) && v != json!("");
        if truthy {
            return v;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the page never made `{expr}` true"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
