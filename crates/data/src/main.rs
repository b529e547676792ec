//! The `data` command line: dataset tools.
//!
//! * `data generate --config configs/data/tiny.toml --out data/tiny`: procedural scenes to a
//!   dataset (format v2: frames, depth, occupancy).
//! * `data validate DIR`: checks a dataset and lists every problem it finds.
//! * `data show DIR --episode N --out sheet.png`: a contact sheet of one episode.
//! * `data dead-reckon --input log.csv --out traj.json`: a 2D trajectory from wheel-encoder
//!   and magnetometer logs.
//! * `data annotate-depth --frames DIR --out DATASET`: occupancy labels from depth frames with
//!   poses, written as a dataset.
//! * `data import streamvln SRC --out DATASET`: a peer's dataset converted (`data::import`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

use data::generate::{DataConfig, generate};

mod sheet;

#[derive(Parser)]
#[command(name = "data", about = "span-nav dataset tools", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a dataset from procedural scenes.
    Generate {
        /// Data config (TOML), e.g. configs/data/tiny.toml.
        #[arg(long)]
        config: PathBuf,
        /// Output directory; must not exist.
        #[arg(long)]
        out: PathBuf,
    },
    /// Check a dataset (format v1 or v2) and report every problem; exits 1 when there is one.
    Validate {
        /// Dataset directory (the one holding manifest.json).
        dir: PathBuf,
    },
    /// Reconstruct a 2D trajectory from wheel encoders and a magnetometer (see
    /// `data::realworld` for the CSV format).
    DeadReckon {
        #[arg(long)]
        input: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Robot and noise parameters (TOML, `DeadReckoningConfig`); defaults when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Label a folder of depth frames with poses (see `data::realworld` for its layout) and
    /// write it as a one-episode dataset.
    AnnotateDepth {
        #[arg(long)]
        frames: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Fuse each frame with the frame this many seconds later (the paper uses 1 s).
        #[arg(long)]
        fuse_after: Option<f64>,
        /// The episode's instruction.
        #[arg(long, default_value = "Follow the recorded path.")]
        instruction: String,
    },
    /// Convert a peer's dataset into format v2 (see `data::import` for each format).
    Import {
        format: ImportFormat,
        /// The source dataset's directory.
        src: PathBuf,
        /// Output directory; must not exist.
        #[arg(long)]
        out: PathBuf,
        /// The format's settings (TOML: `StreamVlnConfig` for streamvln, `InternNavConfig` for
        /// internnav, defaults when absent; `LeRobotMapping` for lerobot, required).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Skip an episode that cannot be read (counted in the summary) instead of stopping.
        #[arg(long)]
        skip_bad_episodes: bool,
        #[command(flatten)]
        camera: CameraVariant,
    },
    /// Write a contact sheet of one episode: frames, occupancy from above, the trajectory.
    Show {
        dir: PathBuf,
        /// Episode number (0-based line of episodes.jsonl).
        #[arg(long, default_value_t = 0)]
        episode: usize,
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Command::Generate { config, out } => run_generate(&config, &out),
        Command::Validate { dir } => return validate(&dir),
        Command::Show { dir, episode, out } => sheet::show(&dir, episode, &out),
        Command::DeadReckon { input, out, config } => dead_reckon(&input, &out, config.as_deref()),
        Command::AnnotateDepth { frames, out, fuse_after, instruction } => {
            annotate_depth(&frames, &out, fuse_after, instruction)
        }
        Command::Import { format, src, out, config, skip_bad_episodes, camera } => {
            import(format, &src, &out, config.as_deref(), skip_bad_episodes, &camera)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Which of InternData-N1's camera variants to read (`pose.{height}cm_{pitch}deg`); over the
/// config's `camera_height_cm` and `camera_pitch_deg`.
#[derive(clap::Args)]
struct CameraVariant {
    /// Camera height, centimetres (internnav).
    #[arg(long)]
    height: Option<u32>,
    /// Camera pitch, degrees down (internnav).
    #[arg(long)]
    pitch: Option<u32>,
}

/// The formats `data import` reads.
#[derive(Clone, Copy, clap::ValueEnum)]
enum ImportFormat {
    /// StreamVLN / NaVILA-style `annotations.json` with frame folders.
    Streamvln,
    /// InternData-N1 (VLN-CE trajectories) in InternNav's per-scene LeRobot v2.1 layout.
    Internnav,
    /// A LeRobot dataset (v2.0, v2.1, v3.0; image or AV1 / H.264 video features, depth) through a
    /// feature mapping (`--config`).
    Lerobot,
}

fn import(
    format: ImportFormat,
    src: &Path,
    out: &Path,
    config: Option<&Path>,
    skip_bad: bool,
    camera: &CameraVariant,
) -> Result<()> {
    let summary = match format {
        ImportFormat::Streamvln => {
            let config: data::import::streamvln::StreamVlnConfig = match config {
                Some(path) => data::config::load_toml(path)?,
                None => Default::default(),
            };
            data::import::streamvln::import(src, out, &config, skip_bad)?
        }
        ImportFormat::Internnav => {
            let mut config: data::import::internnav::InternNavConfig = match config {
                Some(path) => data::config::load_toml(path)?,
                None => Default::default(),
            };
            config.camera_height_cm = camera.height.unwrap_or(config.camera_height_cm);
            config.camera_pitch_deg = camera.pitch.unwrap_or(config.camera_pitch_deg);
            data::import::internnav::import(src, out, &config, skip_bad)?
        }
        ImportFormat::Lerobot => {
            let config: data::import::lerobot::LeRobotMapping = match config {
                Some(path) => data::config::load_toml(path)?,
                None => anyhow::bail!(
                    "`data import lerobot` needs --config: the mapping of the dataset's features"
                ),
            };
            data::import::lerobot::import(src, out, &config, skip_bad)?
        }
    };
    println!("{}: {summary}", out.display());
    Ok(())
}

fn run_generate(config_path: &Path, out: &Path) -> Result<()> {
    let config: DataConfig = data::config::load_toml(config_path)?;
    let bar = data::progress::bar(config.indoor_scenes as u64, "scenes");
    bar.set_prefix("generating");
    let start = std::time::Instant::now();
    let manifest = generate(&config, out, &|n| bar.set_position(n as u64))
        .with_context(|| format!("generating {} from {}", out.display(), config_path.display()))?;
    bar.finish_and_clear();
    let c = manifest.counts;
    println!(
        "{}: {} episodes, {} steps, {} frames, {} depth images, {} occupancy samples, {} QA in {:.1} s",
        out.display(),
        c.episodes,
        c.steps,
        c.frames,
        c.depth,
        c.occupancy_samples,
        c.qa,
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

fn dead_reckon(input: &Path, out: &Path, config: Option<&Path>) -> Result<()> {
    use data::realworld::{DeadReckoningConfig, parse_sensor_csv, reconstruct};
    let config: DeadReckoningConfig = match config {
        Some(path) => data::config::load_toml(path)?,
        None => DeadReckoningConfig::default(),
    };
    let text = std::fs::read_to_string(input).with_context(|| format!("reading {}", input.display()))?;
    let log = parse_sensor_csv(&text, input)?;
    let r = reconstruct(&log, &config).with_context(|| format!("reconstructing {}", input.display()))?;
    let rows = |poses: &[data::Pose2]| -> Vec<[f64; 4]> {
        r.times.iter().zip(poses).map(|(&t, p)| [t, p.x, p.y, p.yaw]).collect()
    };
    let json = serde_json::json!({
        "columns": ["time", "x", "y", "yaw"],
        "poses": rows(&r.smoothed),
        "filtered": rows(&r.filtered),
        "raw": rows(&r.raw),
        "stationary": r.stationary,
        "hard_iron": r.hard_iron,
    });
    // Durably: a failed run leaves no half file.
    data::durable::write_file(out, serde_json::to_string(&json)?.as_bytes()).context("cannot write")?;
    let last = r.smoothed.last().expect("a log has samples");
    println!("{}: {} poses, ends at ({:.2}, {:.2}) m", out.display(), r.smoothed.len(), last.x, last.y);
    Ok(())
}

fn annotate_depth(frames: &Path, out: &Path, fuse_after: Option<f64>, instruction: String) -> Result<()> {
    use data::realworld::{AnnotateOptions, DepthOccupancyConfig, annotate_recording, read_depth_folder};
    let recording = read_depth_folder(frames)?;
    let options = AnnotateOptions {
        grid: data::GridSpec::default(),
        depth: DepthOccupancyConfig::default(),
        fuse_after,
        task: data::dataset::TaskKind::PointGoal,
        instruction,
        waypoints: 8,
        spacing: 0.25,
    };
    let manifest = annotate_recording(&recording, &options, out)?;
    println!("{}: {} frames labelled", out.display(), manifest.counts.occupancy_samples);
    Ok(())
}

fn validate(dir: &Path) -> ExitCode {
    let problems = data::dataset::validate(dir);
    if problems.is_empty() {
        println!("{}: valid", dir.display());
        return ExitCode::SUCCESS;
    }
    for problem in &problems {
        eprintln!("error: {problem}");
    }
    eprintln!("{}: {} problem(s)", dir.display(), problems.len());
    ExitCode::FAILURE
}
