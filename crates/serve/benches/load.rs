//! The server under load (`cargo bench --workspace --bench load`, or `cargo xtask loadtest`):
//! 1, 4 and 16 concurrent sessions stepping a random tiny bundle (the tiny VLM, the tiny world's
//! 96 × 96 camera; `SERVE_BENCH_BUNDLE=DIR` benches another bundle), each step one PNG frame.
//! Prints requests per second, client-side p50 and p99 latency and the server's peak memory,
//! beside the in-process `PlannerSession::step_images` time on the same frames, and the server's
//! overhead at one session (goal: at most 10 % or 5 ms, whichever is larger).

use std::io::{BufRead, BufReader, Cursor};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use image::RgbImage;
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::{Bundle, PlannerSession, Robot, load_bundle, nav_prefix, nav_suffix, random_bundle};
use serde_json::{Value, json};

const BOUNDARY: &str = "load-bench-boundary";
/// `(sessions, steps per session)`.
const LEVELS: [(usize, usize); 3] = [(1, 60), (4, 20), (16, 6)];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn main() {
    // `cargo bench` passes its filter (and `--bench`): run only when no filter or ours is given.
    let filters: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with("--")).collect();
    if !filters.is_empty() && !filters.iter().any(|f| "serve/load".contains(f.as_str())) {
        return;
    }
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let device = burn::prelude::Device::flex();
    let (bundle, dir) = match std::env::var_os("SERVE_BENCH_BUNDLE") {
        Some(dir) => (
            load_bundle(&PathBuf::from(&dir), &device).expect("SERVE_BENCH_BUNDLE loads"),
            PathBuf::from(dir),
        ),
        None => {
            let data: data::generate::DataConfig =
                data::config::load_toml(&root().join("configs/data/tiny.toml"))
                    .expect("the tiny data config");
            let vlm = Qwen3VlConfig::load(&root().join("configs/vlm/tiny.json")).expect("the tiny VLM");
            let robot = Robot { cameras: data.cameras, grid: data.grid };
            let bundle = random_bundle(&vlm, &robot, true, tmp.path(), &device, 1).expect("a random bundle");
            (bundle, tmp.path().join("bundle"))
        }
    };
    let camera = bundle.config.robot.clone().expect("the bundle records its robot").cameras.remove(0);
    let frames: Vec<RgbImage> = (0..8)
        .map(|k| {
            RgbImage::from_fn(camera.width, camera.height, |x, y| {
                image::Rgb([(x * 3 + k * 29) as u8, (y * 5) as u8, k as u8])
            })
        })
        .collect();
    let in_process = in_process_ms(&bundle, &frames, 40);
    println!("in-process PlannerSession::step_images: p50 {:.2} ms", percentile(&in_process, 0.5));

    let mut server = Command::new(env!("CARGO_BIN_EXE_serve"))
        .arg("--bundle")
        .arg(&dir)
        .args(["--addr", "127.0.0.1:0", "--max-sessions", "64"])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .expect("serve starts");
    let mut line = String::new();
    BufReader::new(server.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let url =
        format!("http://{}", line.trim().strip_prefix("listening on ").expect("serve prints its address"));
    let pngs: Vec<Vec<u8>> = frames
        .iter()
        .map(|f| {
            let mut out = Cursor::new(Vec::new());
            f.write_to(&mut out, image::ImageFormat::Png).unwrap();
            out.into_inner()
        })
        .collect();

    println!(
        "{:>8} {:>8} {:>10} {:>10} {:>10} {:>14}",
        "sessions", "steps", "req/s", "p50 ms", "p99 ms", "peak RSS MiB"
    );
    let mut single_p50 = 0.0;
    for (sessions, steps) in LEVELS {
        let start = Instant::now();
        let latencies: Vec<f64> = std::thread::scope(|scope| {
            let workers: Vec<_> = (0..sessions)
                .map(|s| {
                    let (url, pngs, name) = (&url, &pngs, &camera.name);
                    scope.spawn(move || session_run(url, pngs, name, steps, s))
                })
                .collect();
            workers.into_iter().flat_map(|w| w.join().expect("a client thread")).collect()
        });
        let seconds = start.elapsed().as_secs_f64();
        let p50 = percentile(&latencies, 0.5);
        if sessions == 1 {
            single_p50 = p50;
        }
        println!(
            "{sessions:>8} {:>8} {:>10.1} {p50:>10.2} {:>10.2} {:>14.1}",
            latencies.len(),
            latencies.len() as f64 / seconds,
            percentile(&latencies, 0.99),
            peak_rss_mib(server.id())
        );
    }
    let local = percentile(&in_process, 0.5);
    let overhead = single_p50 - local;
    let allowed = (0.1 * local).max(5.0);
    println!(
        "one session: the server adds {overhead:.2} ms to the in-process step's {local:.2} ms ({:+.1} %); the goal allows {allowed:.2} ms",
        100.0 * overhead / local
    );
    let _ = server.kill();
    let _ = server.wait();
}

/// Milliseconds of each in-process step of one session over `frames`, after two warm-up steps.
fn in_process_ms(bundle: &Bundle, frames: &[RgbImage], steps: usize) -> Vec<f64> {
    let prefix = bundle.tokenizer.encode(&nav_prefix("go to the door")).unwrap();
    let suffix = bundle.tokenizer.encode(&nav_suffix(None)).unwrap();
    let mut session = PlannerSession::new(&bundle.model, prefix, 0);
    (0..steps + 2)
        .filter_map(|k| {
            let start = Instant::now();
            session
                .step_images(std::slice::from_ref(&frames[k % frames.len()]), &suffix, &bundle.processor)
                .unwrap();
            (k >= 2).then(|| start.elapsed().as_secs_f64() * 1e3)
        })
        .collect()
}

/// One client: opens a VLN session and steps it `steps` times (after two warm-up steps); returns
/// each step's round trip in milliseconds.
fn session_run(url: &str, pngs: &[Vec<u8>], camera: &str, steps: usize, salt: usize) -> Vec<f64> {
    let agent: ureq::Agent =
        ureq::Agent::config_builder().timeout_global(Some(Duration::from_secs(120))).build().into();
    let reply: Value = agent
        .post(format!("{url}/v1/sessions"))
        .send_json(json!({ "task": "vln", "instruction": "go to the door" }))
        .unwrap()
        .body_mut()
        .read_json()
        .unwrap();
    let id = reply["session"].as_str().unwrap().to_owned();
    (0..steps + 2)
        .filter_map(|k| {
            let png = &pngs[(k + salt) % pngs.len()];
            let mut body = Vec::new();
            body.extend_from_slice(format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"json\"\r\n\r\n{{\"seq\": {k}}}\r\n").as_bytes());
            body.extend_from_slice(format!("--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"{camera}\"\r\n\r\n").as_bytes());
            body.extend_from_slice(png);
            body.extend_from_slice(format!("\r\n--{BOUNDARY}--\r\n").as_bytes());
            let start = Instant::now();
            agent
                .post(format!("{url}/v1/sessions/{id}/step"))
                .content_type(format!("multipart/form-data; boundary={BOUNDARY}"))
                .send(&body[..])
                .expect("a step")
                .body_mut()
                .read_to_string()
                .unwrap();
            (k >= 2).then(|| start.elapsed().as_secs_f64() * 1e3)
        })
        .collect()
}

fn percentile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The server's peak resident memory (`VmHWM`), in MiB.
fn peak_rss_mib(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}
