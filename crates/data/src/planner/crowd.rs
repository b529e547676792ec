//! Dynamic obstacles: moving discs, and pedestrians that walk along paths.

use super::footprint::Footprint;
use crate::pose::Pose2;

/// A disc-shaped moving obstacle: position and velocity in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MovingDisc {
    pub position: [f64; 2],
    /// Metres per second.
    pub velocity: [f64; 2],
    pub radius: f64,
}

impl MovingDisc {
    /// Position after `t` seconds at constant velocity.
    pub fn predict(&self, t: f64) -> [f64; 2] {
        [self.position[0] + t * self.velocity[0], self.position[1] + t * self.velocity[1]]
    }
}

/// The dynamic obstacles of an episode, advanced by the simulation one control step at a time.
pub trait Crowd {
    /// The obstacles now.
    fn obstacles(&self) -> &[MovingDisc];
    /// Advances by `dt` seconds; the robot's footprint at `robot` lets agents react to it.
    fn advance(&mut self, dt: f64, robot: &Pose2, footprint: &Footprint);
}

/// No dynamic obstacles.
impl Crowd for Vec<MovingDisc> {
    fn obstacles(&self) -> &[MovingDisc] {
        self
    }

    fn advance(&mut self, dt: f64, _robot: &Pose2, _footprint: &Footprint) {
        for disc in self.iter_mut() {
            disc.position = disc.predict(dt);
        }
    }
}

/// A pedestrian walking back and forth along a polyline at constant speed. It pauses while its
/// next step would bring it closer to the robot's footprint and within `yield_distance` of it,
/// as people do when a robot is in their way, and turns back after waiting `patience` seconds (so a robot
/// waiting for it and it waiting for the robot cannot block each other forever).
#[derive(Debug, Clone, PartialEq)]
pub struct Walker {
    pub path: Vec<[f64; 2]>,
    /// Metres per second.
    pub speed: f64,
    pub radius: f64,
    /// Clearance to the robot footprint below which the walker waits, metres.
    pub yield_distance: f64,
    /// Arc length along `path`, metres.
    pub progress: f64,
    /// +1 walking towards the path's end, -1 back.
    pub direction: f64,
    /// Seconds it waits for the robot before turning back.
    pub patience: f64,
    /// Seconds it has been waiting.
    pub waited: f64,
}

impl Walker {
    /// A walker at the start of `path`, heading towards its end.
    pub fn new(path: Vec<[f64; 2]>, speed: f64, radius: f64, yield_distance: f64, patience: f64) -> Self {
        Self { path, speed, radius, yield_distance, progress: 0.0, direction: 1.0, patience, waited: 0.0 }
    }

    fn length(&self) -> f64 {
        self.path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum()
    }

    /// Point at arc length `s` (clamped to the path).
    pub fn point_at(&self, s: f64) -> [f64; 2] {
        let mut left = s.max(0.0);
        for w in self.path.windows(2) {
            let len = (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            if left <= len && len > 0.0 {
                let f = left / len;
                return [w[0][0] + f * (w[1][0] - w[0][0]), w[0][1] + f * (w[1][1] - w[0][1])];
            }
            left -= len;
        }
        *self.path.last().expect("a walker has a path")
    }

    /// Next arc length and direction after walking `dt` seconds, bouncing at the ends.
    fn next_progress(&self, dt: f64) -> (f64, f64) {
        let total = self.length();
        if total <= 0.0 {
            return (0.0, self.direction);
        }
        let s = self.progress + self.direction * self.speed * dt;
        if s > total {
            (2.0 * total - s, -1.0)
        } else if s < 0.0 {
            (-s, 1.0)
        } else {
            (s, self.direction)
        }
    }
}

/// Pedestrians walking along paths.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Walkers {
    pub walkers: Vec<Walker>,
    discs: Vec<MovingDisc>,
}

impl Walkers {
    pub fn new(walkers: Vec<Walker>) -> Self {
        let mut crowd = Self { walkers, discs: Vec::new() };
        crowd.discs = crowd.walkers.iter().map(|w| Self::disc(w, [0.0, 0.0])).collect();
        crowd
    }

    fn disc(walker: &Walker, velocity: [f64; 2]) -> MovingDisc {
        MovingDisc { position: walker.point_at(walker.progress), velocity, radius: walker.radius }
    }
}

impl Crowd for Walkers {
    fn obstacles(&self) -> &[MovingDisc] {
        &self.discs
    }

    fn advance(&mut self, dt: f64, robot: &Pose2, footprint: &Footprint) {
        for (walker, disc) in self.walkers.iter_mut().zip(&mut self.discs) {
            let (s, direction) = walker.next_progress(dt);
            let next = walker.point_at(s);
            let now = walker.point_at(walker.progress);
            // Only a step that brings it closer to the robot, and too close, is held back.
            let gap_next = footprint.distance_to_point(robot, next);
            let blocked = gap_next - walker.radius < walker.yield_distance
                && gap_next < footprint.distance_to_point(robot, now);
            if blocked {
                walker.waited += dt;
                if walker.waited >= walker.patience {
                    walker.direction = -walker.direction;
                    walker.waited = 0.0;
                }
                *disc = Walkers::disc(walker, [0.0, 0.0]);
                continue;
            }
            walker.waited = 0.0;
            walker.progress = s;
            walker.direction = direction;
            *disc = Walkers::disc(walker, [(next[0] - now[0]) / dt, (next[1] - now[1]) / dt]);
        }
    }
}
