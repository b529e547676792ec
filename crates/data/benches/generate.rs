//! Rendering and dataset generation on one core. Goals (issue 4): report frames/s at 128 × 128
//! and generated samples/s; `data generate` on the tiny config in under 2 minutes.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use data::generate::{DataConfig, generate};
use data::world::{IndoorConfig, Person, generate_indoor, render};
use data::{CameraSpec, Pose2};

fn one_core() -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a one-thread pool")
}

fn generation(c: &mut Criterion) {
    let pool = one_core();
    let world = generate_indoor(&IndoorConfig::default(), 3);
    let camera = CameraSpec::default(); // 128 × 128
    let room = &world.rooms[0].bounds;
    let pose = Pose2::new((room[0] + room[2]) / 2.0, (room[1] + room[3]) / 2.0, 0.4);
    let persons = [Person { position: [pose.x + 1.5, pose.y], radius: 0.25, height: 1.7 }];
    let mut group = c.benchmark_group("generate");
    group.throughput(Throughput::Elements(1));
    group.bench_function("render_128x128_one_core", |b| {
        b.iter(|| pool.install(|| black_box(render(&world, &camera, &pose, &persons))))
    });
    // Two indoor scenes and one urban scene, two episodes each, 128 × 128 frames.
    let mut config = DataConfig {
        indoor_scenes: 2,
        urban_scenes: 1,
        val_scenes: 0,
        test_scenes: 0,
        episodes_per_scene: 2,
        ..DataConfig::default()
    };
    config.indoor.width = 7.0;
    config.indoor.depth = 6.0;
    config.urban.width = 20.0;
    config.urban.depth = 18.0;
    let tmp = tempfile::tempdir().expect("a temporary directory");
    let probe = generate(&config, &tmp.path().join("probe"), &|_| {}).expect("generation");
    group.sample_size(10);
    group.throughput(Throughput::Elements(probe.counts.steps));
    let mut run = 0;
    group.bench_function("generate_samples_one_core", |b| {
        b.iter(|| {
            run += 1;
            let out = tmp.path().join(format!("run-{run}"));
            pool.install(|| black_box(generate(&config, &out, &|_| {}).expect("generation")));
            std::fs::remove_dir_all(&out).expect("cleanup");
        })
    });
    group.finish();
}

criterion_group!(benches, generation);
criterion_main!(benches);
