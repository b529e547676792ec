//! End to end over the data path as the trainer will see it: generate a small procedural
//! dataset, open it, stream its episodes and QA, and batch occupancy into tensor layout.

use span_nav::data::dataset::Dataset;
use span_nav::data::generate::{DataConfig, generate};
use span_nav::data::{CameraMount, CameraSpec};

#[test]
fn generated_data_streams_into_training_batches() {
    let mut config =
        DataConfig { indoor_scenes: 3, urban_scenes: 0, episodes_per_scene: 1, ..DataConfig::default() };
    config.indoor.width = 6.0;
    config.indoor.depth = 5.0;
    config.cameras = vec![
        CameraSpec::from_hfov("front", 24, 24, 1.5, CameraMount { z: 0.5, ..Default::default() }),
        CameraSpec::from_hfov(
            "left",
            24,
            24,
            1.5,
            CameraMount { z: 0.5, yaw: std::f64::consts::FRAC_PI_2, ..Default::default() },
        ),
    ];
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("ds");
    let manifest = generate(&config, &dir, &|_| {}).unwrap();
    let dataset = Dataset::open(&dir).unwrap();
    assert_eq!(dataset.manifest(), &manifest);
    let mut samples = Vec::new();
    for episode in dataset.episodes().unwrap() {
        let episode = episode.unwrap();
        for step in &episode.steps {
            assert_eq!(step.frames.len(), 2, "one frame per camera");
            for (camera, frame) in step.frames.iter().enumerate() {
                assert_eq!(dataset.load_frame(frame, camera).unwrap().dimensions(), (24, 24));
            }
            samples.extend(step.occupancy);
        }
    }
    assert_eq!(samples.len() as u64, manifest.counts.occupancy_samples);
    let batch = &samples[..samples.len().min(4)];
    let [z, x, y] = manifest.grid.shape_zxy();
    let mut dense = vec![0.0f32; batch.len() * z * x * y];
    dataset.occupancy_dense_batch(batch, &mut dense).unwrap();
    assert!(dense.iter().all(|&v| v == 0.0 || v == 1.0) && dense.contains(&1.0));
    assert_eq!(dataset.qa().unwrap().count() as u64, manifest.counts.qa);
}
