//! Occupancy sample reads from a shard on one thread, for the default 120 × 80 × 16 grid
//! (19.2 KB per sample). Goal (issue 2): ≥ 50,000 samples/s on one core.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use data::dataset::{Dataset, DatasetSpec, DatasetWriter, Generator};
use data::{CameraSpec, GridSpec, OccupancyGrid};

const SAMPLES: u64 = 2_000;

fn dataset(dir: &std::path::Path) -> Dataset {
    let spec = DatasetSpec {
        generator: Generator { name: "bench".into(), seed: 1 },
        grid: GridSpec::default(),
        cameras: vec![CameraSpec::default()],
        trajectory_waypoints: 8,
        splits: vec!["train".into()],
        samples_per_shard: 1024,
    };
    let mut writer = DatasetWriter::create(dir, spec).unwrap();
    let grid = GridSpec::default();
    for s in 0..SAMPLES {
        let mut g = OccupancyGrid::new(grid);
        for i in (s as usize % 7..grid.voxel_count()).step_by(7) {
            g.set(grid.voxel_at(i), true);
        }
        writer.add_occupancy(&g).unwrap();
    }
    writer.finish().unwrap();
    Dataset::open(dir).unwrap()
}

fn occupancy_read(c: &mut Criterion) {
    let tmp = tempfile::tempdir().unwrap();
    let dataset = dataset(&tmp.path().join("ds"));
    // A fixed pseudo-random order, so reads are not sequential.
    let order: Vec<u64> = (0..SAMPLES).map(|i| (i * 7_919) % SAMPLES).collect();
    let mut group = c.benchmark_group("occupancy");
    group.throughput(Throughput::Elements(SAMPLES));
    group.bench_function("read_one_core_default_grid", |b| {
        b.iter(|| {
            for &s in &order {
                black_box(dataset.occupancy(s).unwrap());
            }
        })
    });
    let mut dense = vec![0.0f32; 8 * GridSpec::default().voxel_count()];
    group.throughput(Throughput::Elements(8));
    group.bench_function("dense_batch_8_default_grid", |b| {
        b.iter(|| dataset.occupancy_dense_batch(black_box(&order[..8]), &mut dense).unwrap())
    });
    group.finish();
}

criterion_group!(benches, occupancy_read);
criterion_main!(benches);
