//! `data show`: a contact sheet of one episode. Top row: frames of the first camera at up to
//! eight steps; middle row: their occupancy from above (grey where a step has none); bottom:
//! the robot's path in the world frame with the ground-truth trajectory of each shown step.

use std::path::Path;

use anyhow::{Context, Result, bail};
use image::{Rgb, RgbImage, imageops};

use data::dataset::Dataset;

const TILE: u32 = 128;
const COLUMNS: usize = 8;

pub fn show(dir: &Path, episode: usize, out: &Path) -> Result<()> {
    let dataset = Dataset::open(dir)?;
    let record = dataset
        .episodes()?
        .nth(episode)
        .with_context(|| format!("{}: there is no episode {episode}", dir.display()))??;
    if record.steps.is_empty() {
        bail!("episode {} has no steps", record.episode_id);
    }
    let shown: Vec<usize> = (0..COLUMNS.min(record.steps.len()))
        .map(|k| k * (record.steps.len() - 1) / (COLUMNS.min(record.steps.len()) - 1).max(1))
        .collect();
    let mut sheet = RgbImage::from_pixel(TILE * COLUMNS as u32, TILE * 3 + 8, Rgb([255, 255, 255]));
    for (col, &s) in shown.iter().enumerate() {
        let step = &record.steps[s];
        let frame = dataset.load_frame(&step.frames[0], 0)?;
        let frame = imageops::resize(&frame, TILE, TILE, imageops::FilterType::Nearest);
        imageops::overlay(&mut sheet, &frame, i64::from(col as u32 * TILE), 0);
        let occupancy = match step.occupancy {
            Some(sample) => {
                let top = dataset.occupancy(sample)?.top_down_image(1);
                imageops::resize(&top, TILE, TILE, imageops::FilterType::Nearest)
            }
            None => RgbImage::from_pixel(TILE, TILE, Rgb([200, 200, 200])),
        };
        imageops::overlay(&mut sheet, &occupancy, i64::from(col as u32 * TILE), i64::from(TILE + 4));
    }
    draw_path(&mut sheet, &record, &shown, TILE * 2 + 8);
    sheet.save(out).with_context(|| format!("writing {}", out.display()))?;
    println!("{}: episode {} ({:?}): {}", out.display(), record.episode_id, record.task, record.instruction);
    Ok(())
}

/// The path (grey), the shown steps' ground-truth waypoints (red) and the goal (blue), fitted
/// into a strip `top..top + TILE`.
fn draw_path(sheet: &mut RgbImage, record: &data::dataset::EpisodeRecord, shown: &[usize], top: u32) {
    let mut points: Vec<[f64; 2]> = record.steps.iter().map(|s| [s.pose.x, s.pose.y]).collect();
    points.extend(record.goal);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &points {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1.0) * 1.2;
    let width = sheet.width();
    let scale = f64::from(TILE - 8) / span;
    let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let mut put = |p: [f64; 2], colour: [u8; 3], r: i64| {
        let x = f64::from(width) / 2.0 + (p[0] - centre[0]) * scale;
        let y = f64::from(top) + f64::from(TILE) / 2.0 - (p[1] - centre[1]) * scale;
        for dy in -r..=r {
            for dx in -r..=r {
                let (px, py) = (x as i64 + dx, y as i64 + dy);
                if px >= 0 && py >= i64::from(top) && (px as u32) < width && (py as u32) < top + TILE {
                    sheet.put_pixel(px as u32, py as u32, Rgb(colour));
                }
            }
        }
    };
    for s in &record.steps {
        put([s.pose.x, s.pose.y], [120, 120, 120], 1);
    }
    for &i in shown {
        let step = &record.steps[i];
        for w in step.trajectory.to_world(&step.pose) {
            put([w.x, w.y], [220, 30, 30], 0);
        }
    }
    if let Some(goal) = record.goal {
        put(goal, [30, 60, 220], 3);
    }
}
