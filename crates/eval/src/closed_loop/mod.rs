//! The closed-loop benchmark (`eval closed-loop`): policies driven through held-out simulated
//! scenes, scored with the navigation metrics. `run` documents the loop and the output
//! directory; `sim` the robot, controller and collisions; `policy` SPAN-Nav and the baselines.

pub mod config;
pub mod episodes;
pub mod picture;
pub mod policy;
pub mod record;
pub mod remote;
pub mod report;
pub mod run;
pub mod sim;

pub use config::{ClosedLoopConfig, SuccessDistance};
pub use episodes::{EvalEpisode, EvalScene, split_episodes};
pub use policy::{
    GoStraight, GoalAccess, Observation, PlanShape, Planned, Policy, Privileged, SpanNavPolicy,
};
pub use record::ClosedLoopRecord;
pub use remote::RemotePolicy;
pub use report::{report, table};
pub use run::{RunSpec, open_run, plan_limit, run_episodes, stops};
pub use sim::Sim;
