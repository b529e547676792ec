//! The policies the harness runs: SPAN-Nav from an export bundle, and the baselines — the
//! privileged A*+VO planner on the full map (the upper bound), going straight with no more than
//! the model is told (the fair lower bound), and going straight at every task's goal (an oracle
//! for VLN, whose goal the model is never told). All answer each plan step with `M` waypoints in
//! the robot frame.

use anyhow::{Context, Result, bail};
use data::dataset::TaskKind;
use data::generate::{DataConfig, PreparedScene};
use data::grid::GridSpec;
use data::occupancy::OccupancyGrid;
use data::planner::{Knowledge, Outcome, PlannerMap, Walkers};
use data::pose::Pose2;
use data::rng::Rng;
use data::trajectory::{Trajectory, Waypoint};
use image::RgbImage;
use model::span_nav::{Bundle, PlannerSession, nav_prefix, step_suffix};

use super::episodes::EvalEpisode;

/// What a policy sees at a plan step. SPAN-Nav uses the frames, the instruction given at the
/// episode's start and, for goal-conditioned tasks, the goal relative to its pose (a PointNav
/// goal sensor); the baselines use the privileged state.
pub struct Observation<'a> {
    /// One frame per camera, in camera order (empty for policies that do not look).
    pub frames: &'a [RgbImage],
    pub pose: Pose2,
    pub goal: [f64; 2],
    pub crowd: &'a Walkers,
    pub scene: &'a PreparedScene,
}

/// A plan step's answer.
pub struct Planned {
    /// `M` waypoints `(x, y, θ)` relative to the robot (metres, radians).
    pub trajectory: Trajectory,
    /// The occupancy the policy predicts around the robot (policies with an occupancy head).
    pub occupancy: Option<OccupancyGrid>,
    /// The policy's own stop decision (a model with a stop output); `None`: the closed loop's
    /// rule on the plan's length decides.
    pub stop: Option<bool>,
}

pub trait Policy {
    /// `span-nav`, `privileged`, `straight`.
    fn name(&self) -> &'static str;
    /// Whether the harness must render the cameras for it.
    fn needs_frames(&self) -> bool;
    /// Starts an episode.
    fn begin(&mut self, episode: &EvalEpisode, scene: &PreparedScene) -> Result<()>;
    fn plan(&mut self, observation: &Observation) -> Result<Planned>;
}

/// The shape of the plans: `M` waypoints `spacing` metres apart along the path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanShape {
    pub waypoints: usize,
    pub spacing: f64,
}

/// What a go-straight baseline knows of the goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalAccess {
    /// What SPAN-Nav's prompt gives: the goal of the goal-conditioned tasks (point goal, urban,
    /// [`TaskKind::is_goal_conditioned`]); a VLN goal is known only from its instruction, so the
    /// baseline goes straight ahead and never stops.
    AsPrompted,
    /// Every task's goal, VLN's included: an oracle, not a lower bound.
    Oracle,
}

/// Going straight: at the goal (waypoints on the segment to it, stopping on it) where the goal is
/// known to it ([`GoalAccess`]), straight ahead along the robot's heading otherwise.
pub struct GoStraight {
    pub shape: PlanShape,
    pub goal: GoalAccess,
    /// The episode's task (set by `begin`).
    task: Option<TaskKind>,
}

impl GoStraight {
    /// The fair lower bound: no more of the goal than the model's prompt gives.
    pub fn fair(shape: PlanShape) -> Self {
        Self { shape, goal: GoalAccess::AsPrompted, task: None }
    }

    /// Straight at every task's goal.
    pub fn oracle(shape: PlanShape) -> Self {
        Self { shape, goal: GoalAccess::Oracle, task: None }
    }

    /// Whether it heads for the goal of an episode of `task`.
    pub fn knows_goal(&self, task: TaskKind) -> bool {
        self.goal == GoalAccess::Oracle || task.is_goal_conditioned()
    }
}

impl Policy for GoStraight {
    fn name(&self) -> &'static str {
        match self.goal {
            GoalAccess::AsPrompted => "straight",
            GoalAccess::Oracle => "straight-oracle",
        }
    }

    fn needs_frames(&self) -> bool {
        false
    }

    fn begin(&mut self, episode: &EvalEpisode, _scene: &PreparedScene) -> Result<()> {
        self.task = Some(episode.task);
        Ok(())
    }

    fn plan(&mut self, o: &Observation) -> Result<Planned> {
        let task = self.task.context("plan before begin")?;
        let (distance, bearing) = if self.knows_goal(task) {
            let [bx, by] = o.pose.inverse_transform_point(o.goal);
            (bx.hypot(by), by.atan2(bx))
        } else {
            (f64::INFINITY, 0.0)
        };
        let waypoints = (1..=self.shape.waypoints)
            .map(|m| {
                let s = (m as f64 * self.shape.spacing).min(distance);
                Waypoint { x: s * bearing.cos(), y: s * bearing.sin(), theta: bearing }
            })
            .collect();
        Ok(Planned { trajectory: Trajectory { waypoints }, occupancy: None, stop: None })
    }
}

/// The privileged A*+VO planner: at each plan step the data's expert planner runs from the
/// robot's pose on the full true map (A* on the roadmap, the truncated-VO controller among a
/// copy of the pedestrians) for `lookahead_steps` control steps, and its executed path,
/// resampled like the dataset's labels, is the plan.
pub struct Privileged {
    pub shape: PlanShape,
    pub lookahead_steps: usize,
    /// The scene's planner with its episode cut to the lookahead.
    planner: Option<(String, PlannerMap)>,
}

impl Privileged {
    pub fn new(shape: PlanShape, lookahead_steps: usize) -> Self {
        Self { shape, lookahead_steps, planner: None }
    }

    /// Control steps to look ahead so that the plan can fill `shape` at half the robot's top
    /// speed.
    pub fn lookahead_for(shape: PlanShape, data: &DataConfig) -> usize {
        let length = shape.waypoints as f64 * shape.spacing;
        let seconds = length / (0.5 * data.planner.robot.max_speed);
        (seconds / data.planner.controller.dt).ceil() as usize
    }

    /// The plan and how the planner's run over the lookahead ended: `Reached` when the goal is
    /// within it; a plan that stops without reaching is the planner finding no motion (a body
    /// pressed against an obstacle, which its controller's footprint overlaps).
    pub fn plan_run(&self, o: &Observation) -> Result<(Trajectory, Outcome)> {
        let (_, planner) = self.planner.as_ref().context("plan before begin")?;
        let run = planner.plan_episode(o.pose, o.goal, &mut o.crowd.clone(), Knowledge::Privileged);
        let trajectory =
            Trajectory::from_world_path(&o.pose, &run.poses, self.shape.spacing, self.shape.waypoints)?;
        Ok((trajectory, run.outcome))
    }
}

impl Policy for Privileged {
    fn name(&self) -> &'static str {
        "privileged"
    }

    fn needs_frames(&self) -> bool {
        false
    }

    fn begin(&mut self, episode: &EvalEpisode, scene: &PreparedScene) -> Result<()> {
        if self.planner.as_ref().is_none_or(|(id, _)| *id != episode.scene_id) {
            let mut planner = scene.planner.clone();
            planner.config.episode.max_steps = self.lookahead_steps;
            self.planner = Some((episode.scene_id.clone(), planner));
        }
        Ok(())
    }

    fn plan(&mut self, o: &Observation) -> Result<Planned> {
        Ok(Planned { trajectory: self.plan_run(o)?.0, occupancy: None, stop: None })
    }
}

/// SPAN-Nav from an export bundle: one planner session per episode, the instruction in the
/// prompt, the cameras' frames each step.
pub struct SpanNavPolicy<'m> {
    bundle: &'m Bundle,
    grid: GridSpec,
    /// The episode's session and task.
    session: Option<(PlannerSession<'m>, TaskKind)>,
}

/// The planner session's seed for an episode (closed and open loop alike), derived from its id.
pub fn episode_seed(episode_id: &str) -> u64 {
    episode_id.bytes().fold(Rng::new(0), |rng, b| rng.fork(u64::from(b))).next_u64()
}

impl<'m> SpanNavPolicy<'m> {
    /// `grid` is the occupancy grid the model's decoder predicts (the data config's).
    pub fn new(bundle: &'m Bundle, grid: GridSpec) -> Result<Self> {
        let v = &bundle.config.vqvae;
        let [z, x, y] = grid.shape_zxy();
        if bundle.config.span_nav.occupancy && (v.height_slices, v.grid) != (z, [x, y]) {
            bail!(
                "the bundle's occupancy decoder predicts {} × {:?} cells but the data config's grid has {z} × [{x}, {y}]",
                v.height_slices,
                v.grid
            );
        }
        Ok(Self { bundle, grid, session: None })
    }
}

impl Policy for SpanNavPolicy<'_> {
    fn name(&self) -> &'static str {
        "span-nav"
    }

    fn needs_frames(&self) -> bool {
        true
    }

    fn begin(&mut self, episode: &EvalEpisode, _scene: &PreparedScene) -> Result<()> {
        let prefix = self.bundle.tokenizer.encode(&nav_prefix(&episode.instruction))?;
        let seed = episode_seed(&episode.episode_id);
        self.session = Some((PlannerSession::new(&self.bundle.model, prefix, seed), episode.task));
        Ok(())
    }

    fn plan(&mut self, o: &Observation) -> Result<Planned> {
        let (session, task) = self.session.as_mut().context("plan before begin")?;
        let suffix = step_suffix(&self.bundle.config.span_nav, *task, Some(o.goal), &o.pose);
        let plan =
            session.step_images(o.frames, &self.bundle.tokenizer.encode(&suffix)?, &self.bundle.processor)?;
        let stop = plan.stops();
        let occupancy = plan.occupancy(self.grid).transpose()?;
        Ok(Planned { trajectory: Trajectory::from_rows(&plan.trajectory), occupancy, stop })
    }
}
