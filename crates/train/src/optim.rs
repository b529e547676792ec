//! Optimizer settings shared by the trainers (AdamW, global-norm clipping) and the
//! learning-rate schedule: linear warmup, then cosine decay. The schedule is a pure function of
//! the step, so a resumed run continues with exactly the rate it would have had.

use std::f64::consts::PI;

use data::config::{Invalid, Validate, require_finite, require_positive};
use serde::{Deserialize, Serialize};

/// An `[*.optim]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OptimConfig {
    /// Peak learning rate, reached at the end of warmup.
    pub lr: f64,
    /// Learning rate at the last step.
    pub min_lr: f64,
    pub warmup_steps: u64,
    /// AdamW's decoupled weight decay.
    pub weight_decay: f64,
    /// Maximum global L2 norm of the gradients; 0 turns clipping off.
    pub grad_clip: f64,
}

impl Default for OptimConfig {
    fn default() -> Self {
        Self { lr: 1e-3, min_lr: 1e-5, warmup_steps: 100, weight_decay: 0.01, grad_clip: 1.0 }
    }
}

impl Validate for OptimConfig {
    fn validate(&self) -> Result<(), Invalid> {
        require_positive("lr", self.lr)?;
        for (key, v) in
            [("min_lr", self.min_lr), ("weight_decay", self.weight_decay), ("grad_clip", self.grad_clip)]
        {
            require_finite(key, v)?;
            if v < 0.0 {
                return Err(Invalid::new(key, format!("expected a number >= 0, got {v}")));
            }
        }
        if self.min_lr > self.lr {
            return Err(Invalid::new(
                "min_lr",
                format!("expected at most lr = {}, got {}", self.lr, self.min_lr),
            ));
        }
        Ok(())
    }
}

impl OptimConfig {
    /// The schedule over a run of `total_steps`.
    pub fn schedule(&self, total_steps: u64) -> WarmupCosine {
        WarmupCosine { peak: self.lr, min: self.min_lr, warmup_steps: self.warmup_steps, total_steps }
    }
}

/// `lr(s)` for the 0-based step `s`: `peak · (s + 1) / warmup` during warmup, then
/// `min + (peak − min) · (1 + cos(π · t)) / 2` with `t = (s − warmup) / (total − warmup)`
/// clamped to `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarmupCosine {
    pub peak: f64,
    pub min: f64,
    pub warmup_steps: u64,
    pub total_steps: u64,
}

impl WarmupCosine {
    pub fn lr(&self, step: u64) -> f64 {
        if step < self.warmup_steps {
            return self.peak * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        self.min + (self.peak - self.min) * 0.5 * (1.0 + (PI * t).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: WarmupCosine = WarmupCosine { peak: 1e-3, min: 1e-5, warmup_steps: 10, total_steps: 110 };

    #[test]
    fn warms_up_linearly_to_the_peak() {
        assert!((S.lr(0) - 1e-4).abs() < 1e-15);
        assert!((S.lr(4) - 5e-4).abs() < 1e-15);
        assert!((S.lr(9) - 1e-3).abs() < 1e-15);
    }

    #[test]
    fn decays_by_a_half_cosine_to_the_minimum() {
        assert!((S.lr(10) - 1e-3).abs() < 1e-15);
        assert!((S.lr(60) - (1e-3 + 1e-5) / 2.0).abs() < 1e-15, "half way");
        assert!((S.lr(110) - 1e-5).abs() < 1e-15);
        assert!((S.lr(500) - 1e-5).abs() < 1e-15, "stays at the minimum past the end");
        let rates: Vec<f64> = (10..=110).map(|s| S.lr(s)).collect();
        assert!(rates.windows(2).all(|w| w[1] <= w[0]), "monotone after warmup");
    }

    #[test]
    fn no_warmup_starts_at_the_peak() {
        let s = WarmupCosine { warmup_steps: 0, ..S };
        assert_eq!(s.lr(0), 1e-3);
    }
}
