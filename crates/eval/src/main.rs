//! `eval`: navigation metrics of episode records, and the closed-loop benchmark.
//!
//! * `eval metrics --episodes FILE.jsonl --out FILE.json`
//! * `eval closed-loop --bundle DIR --split test --episodes N --out DIR` (SPAN-Nav from an
//!   export bundle; `--policy remote --url URL` the same model served by `serve`;
//!   `--policy privileged|straight|straight-oracle` runs a baseline instead)
//! * `eval open-loop --bundle DIR --dataset DIR --split val --out FILE.json` (SPAN-Nav's plans
//!   on a split's recorded episodes against their labels)
//! * `eval dagger --bundle DIR --dataset DIR --out DIR` (a DAgger round: the dataset plus the
//!   expert's labels of the states SPAN-Nav visits on the training split's episodes)

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand, ValueEnum};
use data::config::load_toml;
use data::dataset::Dataset;
use data::generate::DataConfig;
use eval::closed_loop::{
    ClosedLoopConfig, GoStraight, PlanShape, Policy, Privileged, RemotePolicy, RunSpec, SpanNavPolicy,
    open_run, report, run_episodes, split_episodes, table,
};
use eval::dagger::{self, Round};
use eval::episodes::read_episodes;
use eval::metrics::{EpisodeMetrics, aggregate};
use eval::open_loop;
use indicatif::ProgressBar;
use model::backend::BackendKind;
use model::span_nav::load_bundle;

#[derive(Parser)]
#[command(name = "eval", about = "Evaluate span-nav policies")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PolicyKind {
    /// SPAN-Nav from `--bundle`.
    SpanNav,
    /// SPAN-Nav served over HTTP by `serve` at `--url` (its records equal the in-process
    /// policy's on the same bundle).
    Remote,
    /// The A*+VO planner on the full true map (upper bound).
    Privileged,
    /// Straight with no more than the model is told (the fair lower bound): at the goal for
    /// point goal and urban, straight ahead for VLN.
    Straight,
    /// Straight at every task's goal, VLN's included (an oracle).
    StraightOracle,
}

#[derive(Subcommand)]
enum Command {
    /// Navigation metrics (NE, SR, OS, SPL, nDTW, SDTW, Cost, SNS) of episode records.
    Metrics {
        /// JSON Lines, one episode per line (`docs/evaluation.md`).
        #[arg(long)]
        episodes: PathBuf,
        /// Writes `{"aggregate": {...}, "per_episode": [...]}`.
        #[arg(long)]
        out: PathBuf,
    },
    /// Runs a policy in the simulator on a split's scenes; resumes an interrupted run in `--out`.
    ClosedLoop {
        /// The export bundle (`train export`), for `--policy span-nav`.
        #[arg(long)]
        bundle: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "span-nav")]
        policy: PolicyKind,
        /// The server of `--policy remote` (`http://HOST:PORT`).
        #[arg(long)]
        url: Option<String>,
        /// The server's bearer token file (its `--token-file`), for `--policy remote`.
        #[arg(long)]
        token_file: Option<PathBuf>,
        #[arg(long, default_value = "test")]
        split: String,
        /// The first N episodes of the split (all when absent).
        #[arg(long)]
        episodes: Option<usize>,
        #[arg(long, default_value = "configs/eval/tiny.toml")]
        config: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "flex")]
        backend: BackendKind,
    },
    /// Scores an export bundle's plans on a dataset split's recorded episodes (`L_act` against
    /// the labels, next to the split's mean trajectory).
    OpenLoop {
        /// The export bundle (`train export`).
        #[arg(long)]
        bundle: PathBuf,
        /// A dataset (format v2 or v1), for example `data/tiny`.
        #[arg(long)]
        dataset: PathBuf,
        #[arg(long, default_value = "val")]
        split: String,
        /// The first N episodes of the split (all when absent).
        #[arg(long)]
        episodes: Option<usize>,
        /// A plan or label whose last waypoint lies within this many metres of the robot is a
        /// stop (the closed loop's `stop_distance`).
        #[arg(long, default_value_t = ClosedLoopConfig::DEFAULT_STOP_DISTANCE)]
        stop_distance: f64,
        /// Writes the report (`{"split", "episodes", "all", "by_task"}`).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "flex")]
        backend: BackendKind,
    },
    /// Collects a DAgger round: SPAN-Nav drives the closed loop on a split's episodes, the
    /// privileged A*+VO expert labels each state it visits, and `--out` gets `--dataset`'s
    /// records followed by these (`docs/evaluation.md`).
    Dagger {
        /// The export bundle (`train export`) that drives.
        #[arg(long)]
        bundle: PathBuf,
        /// The dataset the bundle was trained on, generated with `--config`'s data config.
        #[arg(long)]
        dataset: PathBuf,
        /// The split whose episodes are driven.
        #[arg(long, default_value = "train")]
        split: String,
        /// The first N episodes of the split (all when absent).
        #[arg(long)]
        episodes: Option<usize>,
        /// The round number, in the new episodes' ids (`{episode}-dagger{round}`).
        #[arg(long, default_value_t = 1)]
        round: u32,
        /// DAgger's `β`: the probability that a plan step executes the expert's plan instead of
        /// the policy's.
        #[arg(long, default_value_t = 0.0)]
        expert_share: f64,
        #[arg(long, default_value = "configs/eval/tiny.toml")]
        config: PathBuf,
        /// The new dataset; must not exist.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "flex")]
        backend: BackendKind,
    },
}

/// The first line of a bearer-token file.
fn read_token(path: &Path) -> Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read the token file", path.display()))?;
    Ok(text.lines().next().unwrap_or("").trim().to_owned())
}

fn main() -> ExitCode {
    model::occ_vqvae::allocator::keep_freed_memory();
    let cli = Cli::parse();
    if let Command::ClosedLoop { backend, .. }
    | Command::OpenLoop { backend, .. }
    | Command::Dagger { backend, .. } = &cli.command
    {
        backend.pin_default_device();
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Writes `json` to `out` durably (`data::durable`).
fn write_json(out: &Path, json: &serde_json::Value) -> Result<()> {
    data::durable::write_file(out, serde_json::to_string_pretty(json)?.as_bytes()).context("cannot write")
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Metrics { episodes, out } => {
            let per_episode: Vec<EpisodeMetrics> =
                read_episodes(&episodes)?.iter().map(|e| e.metrics()).collect();
            let aggregate = aggregate(&per_episode);
            let keys = ["ne", "sr", "os", "spl", "ndtw", "sdtw", "cost", "sns"];
            println!("{:>8} {}", "episodes", keys.map(|k| format!("{k:>7}")).join(" "));
            let values: Vec<String> =
                keys.iter().map(|k| format!("{:>7.4}", aggregate[*k].as_f64().unwrap_or(f64::NAN))).collect();
            println!("{:>8} {}", per_episode.len(), values.join(" "));
            write_json(&out, &serde_json::json!({ "aggregate": aggregate, "per_episode": per_episode }))
        }
        Command::ClosedLoop { bundle, policy, url, token_file, split, episodes, config, out, backend } => {
            let config: ClosedLoopConfig = load_toml(&config)?;
            let data: DataConfig = load_toml(&config.data)?;
            check_split(&split)?;
            let shape = PlanShape { waypoints: data.trajectory.waypoints, spacing: data.trajectory.spacing };
            let loaded = match (policy, &bundle) {
                (PolicyKind::SpanNav, Some(dir)) => {
                    let device = backend.device()?;
                    Some(load_bundle(dir, &device).with_context(|| format!("bundle {}", dir.display()))?)
                }
                (PolicyKind::SpanNav, None) => bail!("--policy span-nav needs --bundle DIR"),
                (_, Some(_)) => bail!("--bundle is only for --policy span-nav"),
                (_, None) => None,
            };
            if (policy == PolicyKind::Remote) != url.is_some() || (token_file.is_some() && url.is_none()) {
                bail!("--url (and --token-file) go with --policy remote, which needs --url");
            }
            let mut policy: Box<dyn Policy + '_> = match (&loaded, policy) {
                (Some(b), _) => Box::new(SpanNavPolicy::new(b, data.grid)?),
                (None, PolicyKind::Remote) => {
                    let url = url.as_deref().context("--policy remote needs --url")?;
                    let token = token_file.as_deref().map(read_token).transpose()?;
                    Box::new(RemotePolicy::connect(url, token, data.grid)?)
                }
                (None, PolicyKind::Privileged) => {
                    Box::new(Privileged::new(shape, Privileged::lookahead_for(shape, &data)))
                }
                (None, PolicyKind::StraightOracle) => Box::new(GoStraight::oracle(shape)),
                (None, _) => Box::new(GoStraight::fair(shape)),
            };
            let spec = RunSpec {
                policy: policy.name().to_owned(),
                bundle: bundle.clone(),
                split: split.clone(),
                config: config.clone(),
            };
            open_run(&out, &spec)?;
            let scenes = split_episodes(&data, &split, episodes, &config.success_distance);
            let total: usize = scenes.iter().map(|s| s.episodes.len()).sum();
            let bar = episode_bar(total);
            let records = run_episodes(policy.as_mut(), &scenes, &data, &config, &out, &|r| {
                bar.set_message(format!("{} {}", r.metrics_input.episode_id, r.end));
                bar.inc(1);
            })?;
            bar.finish_and_clear();
            let report = report(&spec.policy, &split, &records);
            write_json(&out.join("report.json"), &report)?;
            print!("{}", table(&report));
            Ok(())
        }
        Command::OpenLoop { bundle, dataset, split, episodes, stop_distance, out, backend } => {
            if !(stop_distance.is_finite() && stop_distance > 0.0) {
                bail!("--stop-distance: expected a positive number of metres, got {stop_distance}");
            }
            let device = backend.device()?;
            let loaded =
                load_bundle(&bundle, &device).with_context(|| format!("bundle {}", bundle.display()))?;
            let data = Dataset::open(&dataset)?;
            let records = open_loop::split_records(&data, &split, episodes)?;
            let bar = data::progress::bar(records.len() as u64, "episodes");
            bar.set_prefix("open loop");
            let report = open_loop::score(&split, &records, stop_distance, |episode| {
                let plans = open_loop::plan_recorded(&loaded, &data, episode);
                bar.inc(1);
                plans
            })
            .with_context(|| format!("dataset {}", dataset.display()))?;
            bar.finish_and_clear();
            if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(parent)
                    .with_context(|| format!("{}: cannot create", parent.display()))?;
            }
            write_json(&out, &serde_json::to_value(&report)?)?;
            print!("{}", open_loop::table(&report));
            Ok(())
        }
        Command::Dagger { bundle, dataset, split, episodes, round, expert_share, config, out, backend } => {
            let config: ClosedLoopConfig = load_toml(&config)?;
            let data: DataConfig = load_toml(&config.data)?;
            check_split(&split)?;
            let device = backend.device()?;
            let loaded =
                load_bundle(&bundle, &device).with_context(|| format!("bundle {}", bundle.display()))?;
            let mut learner = SpanNavPolicy::new(&loaded, data.grid)?;
            let source = Dataset::open(&dataset)?;
            let scenes = split_episodes(&data, &split, episodes, &config.success_distance);
            let total: usize = scenes.iter().map(|s| s.episodes.len()).sum();
            let bar = episode_bar(total);
            let (manifest, counts) = dagger::collect(
                &mut learner,
                &scenes,
                &data,
                &config,
                &Round { source: &source, number: round, expert_share, out: &out },
                &|id| {
                    bar.set_message(id.to_owned());
                    bar.inc(1);
                },
            )?;
            bar.finish_and_clear();
            println!(
                "{}: {} DAgger episodes ({} steps, {} labelled a stop, {} against an obstacle labelled with \
                 the route; {} ended with a stop, {} against an obstacle and {} at the step limit) after \
                 the {} episodes of {}",
                out.display(),
                counts.episodes,
                counts.steps,
                counts.stop_labels,
                counts.route_labels,
                counts.stops,
                counts.expert_stuck,
                counts.episodes - counts.stops - counts.expert_stuck,
                source.manifest().counts.episodes,
                dataset.display()
            );
            println!(
                "{}: {} episodes, {} steps in all",
                out.display(),
                manifest.counts.episodes,
                manifest.counts.steps
            );
            Ok(())
        }
    }
}

/// A progress bar over `total` closed-loop episodes, the last one's id as its message.
fn episode_bar(total: usize) -> ProgressBar {
    data::progress::bar(total as u64, "episodes")
}

/// `--split`: one of the generated splits.
fn check_split(split: &str) -> Result<()> {
    if !["train", "val", "test"].contains(&split) {
        bail!("--split must be train, val or test, got `{split}`");
    }
    Ok(())
}
