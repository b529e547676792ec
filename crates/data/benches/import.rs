//! `data import streamvln` throughput: a StreamVLN folder of 4 walks × 30 frames at 640 × 480
//! (VLN-CE's camera), imported at the default 128 × 96, on one core and on all cores. The
//! StreamVLN format has no depth, so no time goes to depth-to-occupancy here; the frames' JPEG
//! decoding, resizing and PNG encoding are the work.
//!
//! `cargo bench -p data --bench import`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use data::import::streamvln::{SourceWalk, StreamVlnConfig, import, write_source};

const FRAMES: usize = 30;

fn streamvln(c: &mut Criterion) {
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let src = tmp.path().join("src");
    let actions: Vec<i64> = std::iter::once(-1).chain((1..FRAMES).map(|k| [1, 1, 2, 1, 3][k % 5])).collect();
    let videos: Vec<String> = (0..4).map(|k| format!("images/scene{k}_r2r_{k:06}")).collect();
    let walks: Vec<SourceWalk> = videos
        .iter()
        .map(|video| SourceWalk { video, instructions: &["Walk ahead, then turn."], actions: &actions })
        .collect();
    write_source(&src, &walks, [640, 480]).expect("the source folder");
    let frames = (walks.len() * FRAMES) as u64;
    let mut group = c.benchmark_group("import_streamvln");
    group.sample_size(10);
    group.throughput(Throughput::Elements(frames));
    let one_core = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a one-thread pool");
    let mut round = 0;
    for (name, pool) in [("one_core", Some(&one_core)), ("all_cores", None)] {
        group.bench_function(format!("{frames}_frames_640x480_{name}"), |b| {
            b.iter(|| {
                round += 1;
                let out = tmp.path().join(format!("out-{round}"));
                let run = || import(&src, &out, &StreamVlnConfig::default(), false).expect("imports");
                let summary = match pool {
                    Some(pool) => pool.install(run),
                    None => run(),
                };
                assert_eq!(summary.frames as u64, frames);
                std::fs::remove_dir_all(&out).expect("removes the import");
            })
        });
    }
    group.finish();
}

criterion_group!(benches, streamvln);
criterion_main!(benches);
