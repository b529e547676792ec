//! `loss.png`: the loss curves of a run, one panel per term (top to bottom in the order given),
//! each scaled to its own range, with the step on the horizontal axis. The panels are
//! separated by grey lines; a faint line marks each panel's zero when it is in range.

use std::path::Path;

use anyhow::{Context, Result};
use data::draw::line;
use image::{Rgb, RgbImage};

/// A named curve: `(step, value)` points in step order.
pub type Series = (String, Vec<(f64, f64)>);

const WIDTH: u32 = 640;
const PANEL: u32 = 120;
const MARGIN: u32 = 6;
const COLORS: [[u8; 3]; 6] =
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75]];

/// Draws `series` (`(name, [(step, value)])`, one panel each) to `path`.
pub fn loss_curves(series: &[Series], path: &Path) -> Result<()> {
    let height = PANEL * series.len().max(1) as u32;
    let mut img = RgbImage::from_pixel(WIDTH, height, Rgb([255, 255, 255]));
    let steps = series.iter().flat_map(|(_, p)| p.iter().map(|&(s, _)| s));
    let (s0, s1) = steps.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| (a.min(s), b.max(s)));
    for (k, (_, points)) in series.iter().enumerate() {
        let top = k as u32 * PANEL;
        if k > 0 {
            for x in 0..WIDTH {
                img.put_pixel(x, top, Rgb([180, 180, 180]));
            }
        }
        let finite: Vec<(f64, f64)> = points.iter().copied().filter(|p| p.1.is_finite()).collect();
        let (lo, hi) =
            finite.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
        if finite.is_empty() {
            continue;
        }
        let span = if hi > lo { hi - lo } else { 1.0 };
        let to_px = |(s, v): (f64, f64)| {
            let x = if s1 > s0 { (s - s0) / (s1 - s0) } else { 0.5 };
            let y = 1.0 - (v - lo) / span;
            let px = MARGIN as f64 + x * f64::from(WIDTH - 2 * MARGIN - 1);
            let py = f64::from(top + MARGIN) + y * f64::from(PANEL - 2 * MARGIN - 1);
            (px.round() as i64, py.round() as i64)
        };
        if lo <= 0.0 && hi >= 0.0 {
            let (_, zero) = to_px((s0, 0.0));
            for x in 0..WIDTH {
                img.put_pixel(x, zero as u32, Rgb([235, 235, 235]));
            }
        }
        let color = Rgb(COLORS[k % COLORS.len()]);
        for pair in finite.windows(2) {
            line(&mut img, to_px(pair[0]), to_px(pair[1]), color);
        }
        if finite.len() == 1 {
            let (x, y) = to_px(finite[0]);
            img.put_pixel(x as u32, y as u32, color);
        }
    }
    data::durable::write_with(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png).map_err(std::io::Error::other)
    })
    .context("cannot write the plot")
}

/// The `kind = "train"` records of `metrics.jsonl` as one series per term in `terms`.
pub fn train_series(metrics: &Path, terms: &[&str]) -> Result<Vec<Series>> {
    let text =
        std::fs::read_to_string(metrics).with_context(|| format!("{}: cannot read", metrics.display()))?;
    let records: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .filter(|r: &serde_json::Value| r["kind"] == "train")
        .collect();
    Ok(terms
        .iter()
        .filter(|t| records.iter().any(|r| r[**t].is_number()))
        .map(|t| {
            let points =
                records.iter().filter_map(|r| Some((r["step"].as_f64()?, r[*t].as_f64()?))).collect();
            ((*t).to_owned(), points)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_term_gets_a_panel_and_its_curve() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.png");
        let falling: Vec<(f64, f64)> = (0..50).map(|s| (s as f64, 10.0 / (1.0 + s as f64))).collect();
        let flat: Vec<(f64, f64)> = (0..50).map(|s| (s as f64, 1.0)).collect();
        loss_curves(&[("loss".into(), falling), ("act".into(), flat)], &path).unwrap();
        let img = image::open(&path).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), (WIDTH, 2 * PANEL));
        // The falling curve starts at the top-left of its panel and ends at the bottom-right.
        let (x0, y0) = (MARGIN, MARGIN);
        assert_eq!(img.get_pixel(x0, y0).0, COLORS[0]);
        assert_eq!(img.get_pixel(WIDTH - MARGIN - 1, PANEL - MARGIN - 1).0, COLORS[0]);
        // The flat one (no range) runs along its panel's bottom edge.
        assert_eq!(img.get_pixel(WIDTH / 2, 2 * PANEL - MARGIN - 1).0, COLORS[1]);
    }
}
