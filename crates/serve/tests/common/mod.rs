//! What the server's tests share: a random tiny bundle for the tiny world's camera, the real
//! `serve` binary started on a free port, and a small HTTP client.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Cursor, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use data::config::load_toml;
use data::generate::DataConfig;
use image::RgbImage;
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::{Bundle, Robot, random_bundle};
use serde_json::Value;

pub fn root() -> PathBuf {
    let package = std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR");
    PathBuf::from(package).join("../..")
}

/// The tiny world's data config (`configs/data/tiny.toml`).
pub fn tiny_data() -> DataConfig {
    load_toml(&root().join("configs/data/tiny.toml")).unwrap()
}

/// A random SPAN-Nav with a stop output for the tiny world's camera and grid, in `dir/bundle`.
pub fn bundle(dir: &Path) -> Bundle {
    let data = tiny_data();
    let vlm = Qwen3VlConfig::load(&root().join("configs/vlm/tiny.json")).unwrap();
    let robot = Robot { cameras: data.cameras.clone(), grid: data.grid };
    random_bundle(&vlm, &robot, true, dir, &burn::prelude::Device::flex(), 5).unwrap()
}

/// The `serve` binary, running until dropped.
pub struct Server {
    pub child: Child,
    pub url: String,
    pub addr: String,
}

impl Server {
    /// Starts `serve --bundle DIR --addr 127.0.0.1:0 ARGS…` and waits for its `listening on`.
    pub fn start(bundle: &Path, args: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_serve"))
            .arg("--bundle")
            .arg(bundle)
            .args(["--addr", "127.0.0.1:0"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let addr = line
            .trim()
            .strip_prefix("listening on ")
            .unwrap_or_else(|| panic!("serve printed {line:?}"))
            .to_owned();
        Self { child, url: format!("http://{addr}"), addr }
    }

    /// Whether the process still runs.
    pub fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// Everything the server logged, once it has exited.
    pub fn stderr(&mut self) -> String {
        let mut text = String::new();
        self.child.stderr.take().unwrap().read_to_string(&mut text).unwrap();
        text
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A client that returns every status as a response.
pub fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(60)))
        .http_status_as_error(false)
        .build()
        .into()
}

/// A response's status and JSON body (`Null` when empty).
pub fn read(response: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> (u16, Value) {
    let mut response = response.unwrap();
    let status = response.status().as_u16();
    let text = response.body_mut().read_to_string().unwrap();
    let json = if text.is_empty() {
        Value::Null
    } else {
        serde_json::from_str(&text).unwrap_or_else(|_| panic!("not JSON: {text:?}"))
    };
    (status, json)
}

pub fn get(url: &str) -> (u16, Value) {
    read(agent().get(url).call())
}

pub fn post_json(url: &str, body: &Value) -> (u16, Value) {
    read(agent().post(url).send_json(body))
}

pub const BOUNDARY: &str = "test-boundary-41";

/// A multipart body of `(name, bytes)` parts.
pub fn multipart(parts: &[(&str, &[u8])]) -> Vec<u8> {
    let mut body = Vec::new();
    for (name, bytes) in parts {
        body.extend_from_slice(
            format!(
                "--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{name}\"; filename=\"{name}\"\r\n\r\n"
            )
            .as_bytes(),
        );
        body.extend_from_slice(bytes);
        body.extend_from_slice(b"\r\n");
    }
    body.extend_from_slice(format!("--{BOUNDARY}--\r\n").as_bytes());
    body
}

pub fn post_multipart(url: &str, body: &[u8]) -> (u16, Value) {
    read(agent().post(url).content_type(format!("multipart/form-data; boundary={BOUNDARY}")).send(body))
}

/// A frame of the tiny camera's size whose pixels depend on `k`.
pub fn frame(k: u32, width: u32, height: u32) -> RgbImage {
    RgbImage::from_fn(width, height, |x, y| {
        image::Rgb([(x * 3 + k * 40) as u8, (y * 2 + k * 17) as u8, (x + y + k) as u8])
    })
}

pub fn encode(image: &RgbImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    image.write_to(&mut out, format).unwrap();
    out.into_inner()
}

/// Opens a session; returns its id.
pub fn open(url: &str, body: Value) -> String {
    let (status, reply) = post_json(&format!("{url}/v1/sessions"), &body);
    assert_eq!(status, 201, "{reply}");
    reply["session"].as_str().unwrap().to_owned()
}

/// One step of session `id` with frame `k`.
pub fn step(url: &str, id: &str, seq: u64, goal: Option<[f64; 2]>, k: u32) -> (u16, Value) {
    let png = encode(&frame(k, 96, 96), image::ImageFormat::Png);
    let json = serde_json::json!({ "seq": seq, "goal": goal }).to_string();
    post_multipart(
        &format!("{url}/v1/sessions/{id}/step"),
        &multipart(&[("json", json.as_bytes()), ("front", &png)]),
    )
}
