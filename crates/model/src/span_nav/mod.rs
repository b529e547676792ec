//! SPAN-Nav (paper §3): observation encoding with history compression, the cross-scene spatial
//! token (Proj_O2H / Proj_H2O around the occupancy VQ-VAE), the spatial chain-of-thought and the
//! action head, the QA path, and the planner session for inference. `model` documents the token
//! order; `history` the sampling distribution.

pub mod bundle;
pub mod config;
pub mod history;
pub mod model;
pub mod planner;
pub mod projector;
pub mod prompt;
pub mod random;
pub mod sequence;

pub use bundle::{Bundle, BundleConfig, Robot, applied_fully, image_processor, load_bundle, save_bundle};
pub use config::{ActionHeadConfig, HistoryConfig, ProjectorConfig, SpanNavConfig, SpatialMode};
pub use model::{
    Forcing, FrameRow, FrameTokens, Freeze, MarkedFrame, NavInput, NavOutput, Occupancy, QaInput, QaOutput,
    RowStates, SpanNav,
};
pub use planner::{Plan, PlannerSession};
pub use projector::ActionModes;
pub use prompt::{nav_prefix, nav_suffix, qa_prompt, step_goal, step_suffix};
pub use random::random_bundle;
