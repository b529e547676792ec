//! Image and video preprocessing against transformers (`scripts/make_qwen3vl_processor_fixtures.py`):
//! `pixel_values` to 1e-5 and the same grids as `Qwen2VLImageProcessor` (torchvision backend)
//! on four images (downscaled, upscaled, unchanged, height only) and as `Qwen3VLVideoProcessor`
//! on a 10-frame clip (the same sampled frames); `smart_resize` on the spec's vectors; config
//! errors that name the file and the key.

use std::path::{Path, PathBuf};

use image::RgbImage;
use model::qwen3vl::preprocess::smart_resize;
use model::qwen3vl::{Checkpoint, ImageProcessor, Video, VideoProcessor};

mod common;

fn fixtures() -> PathBuf {
    common::repo().join("tests/fixtures")
}

fn png(path: &Path) -> RgbImage {
    image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8()
}

fn grids(file: &Checkpoint, name: &str) -> Vec<[usize; 3]> {
    file.read_i64(name).unwrap().chunks(3).map(|g| [g[0] as usize, g[1] as usize, g[2] as usize]).collect()
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "lengths differ");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn smart_resize_matches_the_spec_vectors() {
    let text = std::fs::read_to_string(fixtures().join("reference-vectors.json")).unwrap();
    let vectors: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (hw, resized) in [("480x640", (480, 640)), ("224x224", (256, 256)), ("360x640", (352, 640))] {
        let v = &vectors["qwen3vl"][hw];
        let expected =
            (v["resized"][0].as_u64().unwrap() as usize, v["resized"][1].as_u64().unwrap() as usize);
        assert_eq!(expected, resized, "{hw}: the fixture changed");
        let (h, w) = hw.split_once('x').unwrap();
        let got = smart_resize(h.parse().unwrap(), w.parse().unwrap(), 32, 65536, 16777216).unwrap();
        assert_eq!(got, expected, "{hw}");
        let tokens = (got.0 / 16) * (got.1 / 16) / 4;
        assert_eq!(tokens as u64, v["llm_tokens"].as_u64().unwrap(), "{hw}");
    }
    assert!(smart_resize(1, 201, 32, 0, 1 << 20).is_err(), "aspect ratio over 200");
    assert!(smart_resize(0, 10, 32, 0, 1 << 20).is_err(), "empty image");
}

#[test]
fn pixel_values_match_the_hf_image_processor() {
    let dir = fixtures().join("qwen3vl-processor");
    let processor = ImageProcessor::from_file(&dir.join("preprocessor_config.json")).unwrap();
    let images: Vec<RgbImage> = (0..4).map(|i| png(&dir.join(format!("image_{i}.png")))).collect();
    let expected = Checkpoint::open_file(&dir.join("expected.safetensors")).unwrap();
    let out = processor.preprocess(&images).unwrap();
    assert_eq!(out.grids, grids(&expected, "image_grid_thw"));
    assert_eq!(vec![out.rows(), out.cols], expected.shape("pixel_values").unwrap().to_vec());
    let err = max_abs(&out.values, &expected.read_f32("pixel_values").unwrap());
    assert!(err <= 1e-5, "pixel_values differ by {err}");
    // Under Qwen3-VL-2B's released config (patch 16, 65536..16777216 pixels): the grids.
    let real = ImageProcessor {
        config: model::qwen3vl::VisionPreprocess {
            min_pixels: 65536,
            max_pixels: 16777216,
            patch_size: 16,
            image_mean: [0.5; 3],
            image_std: [0.5; 3],
            ..processor.config.clone()
        },
    };
    let real_grids: Vec<[usize; 3]> = images
        .iter()
        .map(|im| {
            let (h, w) = real.resized_size(im.height() as usize, im.width() as usize).unwrap();
            [1, h / 16, w / 16]
        })
        .collect();
    assert_eq!(real_grids, grids(&expected, "real_config_image_grid_thw"));
}

#[test]
fn video_matches_the_hf_video_processor() {
    let dir = fixtures().join("qwen3vl-processor");
    let processor = VideoProcessor::from_file(&dir.join("video_preprocessor_config.json")).unwrap();
    let strip = png(&dir.join("video.png"));
    let (width, height) = (strip.width(), strip.height() / 10);
    let frames =
        (0..10).map(|t| image::imageops::crop_imm(&strip, 0, t * height, width, height).to_image()).collect();
    let out = processor.preprocess(&Video { frames, fps: 4.0 }).unwrap();
    let expected = Checkpoint::open_file(&dir.join("expected.safetensors")).unwrap();
    let indices: Vec<usize> =
        expected.read_i64("video_frame_indices").unwrap().into_iter().map(|i| i as usize).collect();
    assert_eq!(out.frame_indices, indices);
    assert_eq!(out.pixel_values.grids, grids(&expected, "video_grid_thw"));
    let err = max_abs(&out.pixel_values.values, &expected.read_f32("pixel_values_videos").unwrap());
    assert!(err <= 1e-5, "pixel_values_videos differ by {err}");
    // Frames [0, 2, 4, 7, 9] at 4 fps, the last repeated: groups (0, 0.5), (1, 1.75), (2.25, 2.25).
    assert_eq!(out.timestamps, [0.25, 1.375, 2.25]);
}

#[test]
fn config_errors_name_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("preprocessor_config.json");
    for (json, needle) in [
        (r#"{"patch_size": 16, "bogus_key": 1}"#, "bogus_key"),
        (r#"{"resample": 2}"#, "resample"),
        (r#"{"image_mean": [0.5, 0.5]}"#, "image_mean"),
        (r#"{"size": {"shortest_edge": 10, "longest_edge": 5}}"#, "size"),
        (r#"{"do_normalize": false}"#, "do_normalize"),
        ("{", "EOF"),
    ] {
        std::fs::write(&path, json).unwrap();
        let e = ImageProcessor::from_file(&path).unwrap_err().to_string();
        assert!(e.contains("preprocessor_config.json") && e.contains(needle), "{json}: {e}");
    }
    let missing = ImageProcessor::from_file(&dir.path().join("absent.json")).unwrap_err().to_string();
    assert!(missing.contains("absent.json"), "{missing}");
    let processor =
        ImageProcessor::from_file(&fixtures().join("qwen3vl-processor/preprocessor_config.json")).unwrap();
    let e = processor.preprocess(&[RgbImage::new(1, 300)]).unwrap_err().to_string();
    assert!(e.contains("image 0") && e.contains("aspect ratio"), "{e}");
}
