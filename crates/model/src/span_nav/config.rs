//! SPAN-Nav's own configuration (`[span_nav]` in a training config): the spatial token, the
//! history compression, the projectors and the action head. The VLM (`Qwen3VlConfig`) and the
//! occupancy VQ-VAE (`VqVaeConfig`) are configured on their own; `SpanNav::new` takes all three.

use data::config::{Invalid, Validate, require_counts, require_finite, require_positive};
use serde::{Deserialize, Serialize};

use super::projector::ProjectorShape;

/// What the spatial token carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpatialMode {
    /// The VQ-VAE encoder's continuous latent (the paper's choice).
    Continuous,
    /// The latent quantized through the VQ codebook (the discrete-token ablation).
    Discrete,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpanNavConfig {
    pub spatial: SpatialMode,
    /// `false`: no spatial tokens at all (the "w/o occupancy" ablation).
    pub occupancy: bool,
    /// `false`: the spatial tokens are predicted but the action query cannot attend to them
    /// (the "w/o CoT" ablation).
    pub cot: bool,
    /// `N`: spatial tokens per step (1 by default; 4, 16 and 150 in the paper's ablation).
    pub spatial_tokens: usize,
    /// `M`: waypoints `(x, y, θ)` the action head predicts.
    pub waypoints: usize,
    /// Cameras per step; each has a learned view embedding.
    pub views: usize,
    /// Goal-conditioned tasks (point goal, urban) restate the goal in the robot's current frame
    /// after each step's frames (`prompt::step_goal`); `false`: the instruction's start-frame goal
    /// only, as in the paper's text.
    pub goal_each_step: bool,
    pub history: HistoryConfig,
    pub projector: ProjectorConfig,
    pub action_head: ActionHeadConfig,
}

/// History frames: how many are kept and how they are compressed (see `history`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistoryConfig {
    /// `K`: history frames kept per step (all of them while fewer exist).
    pub frames: usize,
    /// Average pooling window over the merged visual tokens of a history frame (`p × p`).
    pub pool: usize,
    /// Forgetting rate `k` of the sampling weight `ε + (1 − ε) · exp(−k · (age − 1) / T)`.
    pub decay: f64,
    /// `ε`: the weight's floor, so old frames stay possible.
    pub floor: f64,
    /// Ages (in steps) at or beyond this share the last time embedding.
    pub max_age: usize,
}

/// The O2H / H2O projectors: attention between the latent map's cells and the spatial tokens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectorConfig {
    /// Width of the projectors' attention.
    pub width: usize,
    pub heads: usize,
    /// Attention parts per spatial token (`width` each): with one token, more than one part is
    /// what lets H2O's cells read different parts of it (see `projector`). One by default: on
    /// the small world 16 parts did not raise SR (docs/evaluation.md).
    pub parts: usize,
}

impl ProjectorConfig {
    pub fn shape(&self) -> ProjectorShape {
        ProjectorShape { width: self.width, heads: self.heads, parts: self.parts }
    }
}

/// The action head: an MLP from the action query's hidden state to `M × 3`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionHeadConfig {
    pub hidden: usize,
    /// Linear layers (≥ 1); GELU between them.
    pub layers: usize,
    /// `true`: the head reads the action's latent `z_in` (`[C_z, x, y]` flattened) beside
    /// `E_act`, a path around O2H and the LLM that the paper does not have (docs/span-nav.md).
    /// Needs the spatial input, so `occupancy` and `cot`.
    pub reads_latent: bool,
    /// `K`: trajectories the head predicts, each with a score; the plan is the best-scored one.
    /// 1 (the paper's single regressed plan) by default; with more, `L_act` is the error of the
    /// mode closest to the label (plus `ε` times the others', `[stageN.loss] other_modes`) and the
    /// scores learn that mode by cross entropy (winner takes all; docs/span-nav.md).
    pub modes: usize,
    /// `true`: the head also gives a stop logit (from its last hidden layer), trained by binary
    /// cross entropy on whether the label is a stop, and the plan stops when its probability is
    /// above one half, in place of the closed loop's rule on the plan's length (not in the paper;
    /// docs/span-nav.md).
    pub stop: bool,
    /// With `stop`: a label is a stop when its last waypoint lies within this many metres of the
    /// robot (the closed loop's `stop_distance`, one waypoint spacing).
    pub stop_radius: f64,
}

impl Default for SpanNavConfig {
    fn default() -> Self {
        Self {
            spatial: SpatialMode::Continuous,
            occupancy: true,
            cot: true,
            spatial_tokens: 1,
            waypoints: 8,
            views: 1,
            goal_each_step: true,
            history: HistoryConfig::default(),
            projector: ProjectorConfig::default(),
            action_head: ActionHeadConfig::default(),
        }
    }
}

impl Default for HistoryConfig {
    fn default() -> Self {
        Self { frames: 8, pool: 2, decay: 3.0, floor: 0.1, max_age: 64 }
    }
}

impl Default for ProjectorConfig {
    fn default() -> Self {
        Self { width: 256, heads: 4, parts: 1 }
    }
}

impl Default for ActionHeadConfig {
    fn default() -> Self {
        Self { hidden: 256, layers: 3, reads_latent: false, modes: 1, stop: false, stop_radius: 0.25 }
    }
}

impl Validate for SpanNavConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_counts(&[
            ("spatial_tokens", self.spatial_tokens),
            ("waypoints", self.waypoints),
            ("views", self.views),
            ("history.pool", self.history.pool),
            ("history.max_age", self.history.max_age),
            ("projector.width", self.projector.width),
            ("projector.heads", self.projector.heads),
            ("projector.parts", self.projector.parts),
            ("action_head.hidden", self.action_head.hidden),
            ("action_head.layers", self.action_head.layers),
            ("action_head.modes", self.action_head.modes),
        ])?;
        if !self.projector.width.is_multiple_of(self.projector.heads) {
            return Err(Invalid::new(
                "projector.heads",
                format!(
                    "must divide projector.width = {}, got {}",
                    self.projector.width, self.projector.heads
                ),
            ));
        }
        require_finite("history.decay", self.history.decay)?;
        if self.history.decay < 0.0 {
            return Err(Invalid::new("history.decay", format!("expected ≥ 0, got {}", self.history.decay)));
        }
        require_positive("history.floor", self.history.floor)?;
        if self.history.floor > 1.0 {
            return Err(Invalid::new(
                "history.floor",
                format!("expected a value in (0, 1], got {}", self.history.floor),
            ));
        }
        require_positive("action_head.stop_radius", self.action_head.stop_radius)?;
        if self.action_head.reads_latent && !(self.occupancy && self.cot) {
            return Err(Invalid::new(
                "action_head.reads_latent",
                "needs occupancy = true and cot = true (without them there is no spatial input to read)",
            ));
        }
        if !self.occupancy && self.spatial == SpatialMode::Discrete {
            return Err(Invalid::new(
                "spatial",
                "\"discrete\" needs occupancy = true (there is no token to quantize)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_their_key() {
        SpanNavConfig::default().validate().unwrap();
        let mut c = SpanNavConfig::default();
        c.projector.heads = 3;
        assert_eq!(c.validate().unwrap_err().key, "projector.heads");
        let mut c = SpanNavConfig::default();
        c.history.floor = 0.0;
        assert_eq!(c.validate().unwrap_err().key, "history.floor");
        let c = SpanNavConfig { spatial_tokens: 0, ..SpanNavConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "spatial_tokens");
        let mut c = SpanNavConfig::default();
        c.action_head.modes = 0;
        assert_eq!(c.validate().unwrap_err().key, "action_head.modes");
        let mut c = SpanNavConfig::default();
        c.action_head.stop_radius = f64::NAN;
        assert_eq!(c.validate().unwrap_err().key, "action_head.stop_radius");
        let mut c = SpanNavConfig { cot: false, ..SpanNavConfig::default() };
        c.action_head.reads_latent = true;
        assert_eq!(c.validate().unwrap_err().key, "action_head.reads_latent");
        let parsed: Result<SpanNavConfig, _> = toml::from_str("spatial_token = 4");
        assert!(parsed.unwrap_err().to_string().contains("spatial_token"));
        let parsed: SpanNavConfig = toml::from_str("spatial = \"discrete\"\nspatial_tokens = 4").unwrap();
        assert_eq!((parsed.spatial, parsed.spatial_tokens), (SpatialMode::Discrete, 4));
    }
}
