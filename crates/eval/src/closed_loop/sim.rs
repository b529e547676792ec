//! The simulator of the closed loop: the robot in a voxel world among pedestrians, driven along
//! a plan by a path-following controller, with collisions checked against the world and the
//! pedestrians.
//!
//! Each control step (`dt` of the data config's controller) the controller turns the plan into
//! a `(v, ω)` command within the robot's speed and acceleration limits (differential drive),
//! the robot moves unless the new pose would overlap an obstacle (then it moves up to the
//! obstacle and stops), and the pedestrians walk (and yield to the robot, as in the data). For
//! collisions the robot's body is a cylinder of radius `W / 2` (`W` the footprint's width), as
//! habitat's agents are, checked against the voxel world's traversability map (its distance
//! field, less half a cell) and the pedestrians' discs. A collision is a contact's onset:
//! pushing into the same wall for several steps is one collision.

use data::camera::CameraSpec;
use data::generate::{DataConfig, PreparedScene, persons_at};
use data::planner::{Command, Crowd, Footprint, RobotConfig, Walkers, integrate};
use data::pose::Pose2;
use data::world::{Frame, Person, render};
use image::RgbImage;

use super::policy::Observation;

/// The robot and the pedestrians during one episode.
pub struct Sim<'a> {
    scene: &'a PreparedScene,
    /// The footprint the pedestrians yield to.
    footprint: Footprint,
    config: &'a DataConfig,
    pub pose: Pose2,
    velocity: Command,
    pub crowd: Walkers,
    /// The robot's pose after every control step, the start first.
    pub poses: Vec<Pose2>,
    pub collisions: u64,
    /// Where each collision happened (the robot's position), metres.
    pub collision_points: Vec<[f64; 2]>,
    in_contact: bool,
}

impl<'a> Sim<'a> {
    pub fn new(scene: &'a PreparedScene, config: &'a DataConfig, start: Pose2, crowd: Walkers) -> Self {
        let robot = config.planner.robot;
        Self {
            scene,
            footprint: Footprint { length: robot.length, width: robot.width },
            config,
            pose: start,
            velocity: Command::default(),
            crowd,
            poses: vec![start],
            collisions: 0,
            collision_points: Vec::new(),
            in_contact: false,
        }
    }

    fn robot(&self) -> &'a RobotConfig {
        &self.config.planner.robot
    }

    /// The control step, seconds.
    fn dt(&self) -> f64 {
        self.config.planner.controller.dt
    }

    /// The pedestrians now, as the renderer and the occupancy labels see them.
    pub fn persons(&self) -> Vec<Person> {
        persons_at(self.config, self.crowd.obstacles())
    }

    /// Each camera's frame at the robot's pose, in camera order.
    pub fn frames(&self, cameras: &[CameraSpec]) -> Vec<RgbImage> {
        self.rendered(cameras).into_iter().map(|f| f.rgb).collect()
    }

    /// What `cameras` see now, RGB and depth.
    pub fn rendered(&self, cameras: &[CameraSpec]) -> Vec<Frame> {
        let persons = self.persons();
        cameras.iter().map(|c| render(&self.scene.world, c, &self.pose, &persons)).collect()
    }

    /// What a policy sees now: `frames` (rendered at this pose, or none) and the episode's goal.
    pub fn observation<'o>(&'o self, frames: &'o [RgbImage], goal: [f64; 2]) -> Observation<'o> {
        Observation { frames, pose: self.pose, goal, crowd: &self.crowd, scene: self.scene }
    }

    /// Smallest gap between the body and a pedestrian, metres (infinite with none).
    pub fn pedestrian_gap(&self) -> f64 {
        self.crowd
            .obstacles()
            .iter()
            .map(|o| {
                (o.position[0] - self.pose.x).hypot(o.position[1] - self.pose.y) - o.radius - self.radius()
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The body's radius, metres.
    pub fn radius(&self) -> f64 {
        self.robot().width / 2.0
    }

    /// The scene the robot is in.
    pub fn scene(&self) -> &'a PreparedScene {
        self.scene
    }

    /// Whether the body centred at `p` clears the walls and objects and lies on the map: the
    /// traversability map's distance field, less half a cell, is at least the body's radius.
    pub fn clears_static(&self, p: [f64; 2]) -> bool {
        let clearance = &self.scene.planner.clearance;
        clearance.at(p).is_some_and(|d| d - clearance.resolution / 2.0 >= self.radius())
    }

    /// Whether the body at `pose` overlaps a wall, an object, a pedestrian or leaves the map.
    pub fn blocked(&self, pose: &Pose2) -> bool {
        !self.clears_static([pose.x, pose.y])
            || self
                .crowd
                .obstacles()
                .iter()
                .any(|o| (o.position[0] - pose.x).hypot(o.position[1] - pose.y) < o.radius + self.radius())
    }

    /// Follows `plan` (world-frame poses, nearest first) for `steps` control steps; returns the
    /// number of steps that ended with a pedestrian closer than `personal_space` metres.
    pub fn follow(&mut self, plan: &[Pose2], steps: usize, lookahead: f64, personal_space: f64) -> u64 {
        let mut violations = 0;
        let mut progress = 0;
        for _ in 0..steps {
            let command = self.steer(plan, &mut progress, lookahead);
            let next = integrate(&self.pose, &command, self.dt());
            let moved = !self.blocked(&next);
            if moved {
                self.pose = next;
                self.velocity = command;
            } else {
                // Up to the obstacle: the largest free part of the step (bisection), then stop.
                let (mut free, mut hit) = (0.0, 1.0);
                for _ in 0..8 {
                    let mid = (free + hit) / 2.0;
                    if self.blocked(&integrate(&self.pose, &command, mid * self.dt())) {
                        hit = mid;
                    } else {
                        free = mid;
                    }
                }
                self.pose = integrate(&self.pose, &command, free * self.dt());
                self.velocity = Command::default();
            }
            let pose = self.pose;
            self.crowd.advance(self.dt(), &pose, &self.footprint);
            let contact = !moved || self.blocked(&self.pose);
            if contact && !self.in_contact {
                self.collisions += 1;
                self.collision_points.push([self.pose.x, self.pose.y]);
            }
            self.in_contact = contact;
            self.poses.push(self.pose);
            violations += u64::from(self.pedestrian_gap() < personal_space);
        }
        violations
    }

    /// Pure pursuit: the arc through the first plan point at least `lookahead` away (searching
    /// from `progress`, which only moves forward; the last point when none is), at the top speed
    /// the yaw-rate limit allows on that arc, slowing down over the last `lookahead` metres;
    /// turning in place while the point is more than 60° off the heading.
    fn steer(&self, plan: &[Pose2], progress: &mut usize, lookahead: f64) -> Command {
        let Some(last) = plan.last() else { return self.limited(0.0, 0.0) };
        let here = [self.pose.x, self.pose.y];
        let far = |p: &Pose2| (p.x - here[0]).hypot(p.y - here[1]) >= lookahead;
        *progress = (*progress..plan.len()).find(|&i| far(&plan[i])).unwrap_or(plan.len() - 1);
        let target = plan[*progress];
        let [bx, by] = self.pose.inverse_transform_point([target.x, target.y]);
        let distance = bx.hypot(by);
        let to_end = last.distance(&self.pose);
        if distance < 0.02 || to_end < 0.02 {
            return self.limited(0.0, 0.0);
        }
        let alpha = by.atan2(bx);
        let r = self.robot();
        if alpha.abs() > std::f64::consts::FRAC_PI_3 {
            return self.limited(0.0, r.max_yaw_rate * alpha.signum());
        }
        let curvature = 2.0 * alpha.sin() / distance;
        let v = (r.max_speed * (to_end / lookahead).min(1.0)).min(r.max_yaw_rate / curvature.abs().max(1e-9));
        self.limited(v, v * curvature)
    }

    /// The command closest to `(v, ω)` within the speed and acceleration limits.
    fn limited(&self, v: f64, omega: f64) -> Command {
        let r = self.robot();
        let (dv, dw) = (r.max_accel * self.dt(), r.max_yaw_accel * self.dt());
        let v = v.clamp(0.0, r.max_speed).clamp(self.velocity.vx - dv, self.velocity.vx + dv);
        let omega = omega
            .clamp(-r.max_yaw_rate, r.max_yaw_rate)
            .clamp(self.velocity.omega - dw, self.velocity.omega + dw);
        Command { vx: v, vy: 0.0, omega }
    }
}

#[cfg(test)]
mod tests {
    use data::generate::{DataConfig, Family, SceneRef, prepare_scene};

    use super::*;

    fn scene() -> (DataConfig, PreparedScene) {
        let config = DataConfig::default();
        let prepared = prepare_scene(&config, SceneRef { family: Family::Indoor, index: 0 });
        (config, prepared)
    }

    /// A free pose with `room` metres of clearance.
    fn open_pose(prepared: &PreparedScene, room: f64) -> Pose2 {
        let c = &prepared.planner.clearance;
        let (i, _) = c.cells.iter().enumerate().find(|(_, d)| **d >= room).expect("an open spot");
        let [x, y] = c.center(i % c.width, i / c.width);
        Pose2::new(x, y, 0.0)
    }

    #[test]
    fn following_a_straight_plan_drives_along_it_within_the_limits() {
        let (config, prepared) = scene();
        let start = open_pose(&prepared, 1.2);
        let plan: Vec<Pose2> =
            (1..=8).map(|m| start.compose(&Pose2::new(0.125 * m as f64, 0.0, 0.0))).collect();
        let mut sim = Sim::new(&prepared, &config, start, Walkers::default());
        sim.follow(&plan, 40, 0.4, 0.3);
        let end = sim.pose;
        assert!(end.distance(&plan[7]) < 0.05, "{end:?} vs {:?}", plan[7]);
        assert_eq!(sim.collisions, 0);
        let dt = config.planner.controller.dt;
        for w in sim.poses.windows(2) {
            assert!(w[0].distance(&w[1]) <= config.planner.robot.max_speed * dt + 1e-9);
        }
    }

    #[test]
    fn driving_into_a_wall_is_one_collision_and_the_robot_stays_out() {
        let (config, prepared) = scene();
        let start = open_pose(&prepared, 0.5);
        // A plan straight through whatever lies 20 m ahead.
        let plan: Vec<Pose2> =
            (1..=40).map(|m| start.compose(&Pose2::new(0.5 * m as f64, 0.0, 0.0))).collect();
        let mut sim = Sim::new(&prepared, &config, start, Walkers::default());
        sim.follow(&plan, 300, 0.4, 0.3);
        assert_eq!(sim.collisions, 1, "one contact, however long the robot pushes");
        assert!(sim.poses.iter().all(|q| !sim.blocked(q)));
    }
}
