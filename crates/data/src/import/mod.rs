//! `data import FORMAT SRC --out DIR`: the peers' datasets converted into dataset format v2, one
//! module per format. Every importer writes through [`DatasetWriter`](crate::dataset::DatasetWriter)
//! (so an interrupted import leaves nothing that opens as a dataset), checks every record as it
//! is written, and returns an [`ImportSummary`].
//!
//! * [`streamvln`]: StreamVLN / NaVILA-style trajectories (`annotations.json` and frame folders),
//!   poses integrated from the discrete actions.

pub mod streamvln;

use std::fmt;

use image::RgbImage;
use image::imageops::{FilterType, resize};

use crate::camera::CameraSpec;

/// What an import wrote and what it left out.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ImportSummary {
    pub episodes: usize,
    pub steps: usize,
    pub frames: usize,
    /// Steps with an occupancy label.
    pub annotated_steps: usize,
    /// `(source episode, why)` of each episode left out (with `--skip-bad-episodes`).
    pub skipped: Vec<(String, String)>,
}

impl fmt::Display for ImportSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} episodes, {} steps, {} frames, {} annotated steps; {} episodes skipped",
            self.episodes,
            self.steps,
            self.frames,
            self.annotated_steps,
            self.skipped.len()
        )?;
        for (episode, why) in &self.skipped {
            write!(f, "\n  skipped {episode}: {why}")?;
        }
        Ok(())
    }
}

/// `image` at `camera`'s size (bilinear), unchanged when it already is.
pub fn fit_to_camera(image: RgbImage, camera: &CameraSpec) -> RgbImage {
    if image.dimensions() == (camera.width, camera.height) {
        image
    } else {
        resize(&image, camera.width, camera.height, FilterType::Triangle)
    }
}
