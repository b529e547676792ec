//! The chat prompts SPAN-Nav is trained and evaluated with (Qwen's chat markup around the frames),
//! shared by the trainer and the planner's users so that both see the same text.
//!
//! A navigation prompt is the instruction, the frames, and then, for goal-conditioned tasks
//! (point goal, urban), the goal restated in the robot's current frame at that step, as a
//! PointNav goal sensor gives it. The instruction alone states the goal in the start frame; a
//! model would otherwise have to integrate its own motion from the frames to find it again.

use data::dataset::TaskKind;
use data::generate::goal_update;
use data::pose::Pose2;

use super::config::SpanNavConfig;

/// The navigation prompt's text before the frames.
pub fn nav_prefix(instruction: &str) -> String {
    format!("<|im_start|>user\nYou are a robot. Task: {instruction}\nObservations:")
}

/// The navigation prompt's text after the frames: the step's goal (in the robot frame, metres,
/// x forward and y left; see [`step_goal`]) when there is one, then the assistant's turn.
pub fn nav_suffix(goal: Option<[f64; 2]>) -> String {
    let goal = goal.map(|g| format!("\n{}", goal_update(g))).unwrap_or_default();
    format!("{goal}<|im_end|>\n<|im_start|>assistant\n")
}

/// The goal a step's prompt restates: `goal` (world frame) in the frame of the robot at `pose`,
/// for goal-conditioned tasks when `restate` (`span_nav.goal_each_step`); `None` otherwise.
pub fn step_goal(restate: bool, task: TaskKind, goal: Option<[f64; 2]>, pose: &Pose2) -> Option<[f64; 2]> {
    goal.filter(|_| restate && task.is_goal_conditioned()).map(|g| pose.inverse_transform_point(g))
}

/// The suffix of a step's prompt as training and inference build it: the goal of a
/// goal-conditioned `task` (`goal` in the world frame) restated from `pose` when
/// `config.goal_each_step`.
pub fn step_suffix(config: &SpanNavConfig, task: TaskKind, goal: Option<[f64; 2]>, pose: &Pose2) -> String {
    nav_suffix(step_goal(config.goal_each_step, task, goal, pose))
}

/// The QA prompt: `(question before the frames, text after them, answer)`.
pub fn qa_prompt(question: &str, answer: &str) -> (String, String, String) {
    (
        format!("<|im_start|>user\n{question}\n"),
        "<|im_end|>\n<|im_start|>assistant\n".to_owned(),
        format!("{answer}<|im_end|>"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn goal_is_restated_in_the_robot_frame_for_goal_conditioned_tasks() {
        // The robot at (1, 1) facing +y: a goal at (1, 3) is 2 m straight ahead.
        let pose = Pose2 { x: 1.0, y: 1.0, yaw: std::f64::consts::FRAC_PI_2 };
        let ahead = step_goal(true, TaskKind::PointGoal, Some([1.0, 3.0]), &pose).unwrap();
        assert!((ahead[0] - 2.0).abs() < 1e-12 && ahead[1].abs() < 1e-12, "{ahead:?}");
        assert_eq!(
            nav_suffix(Some(ahead)),
            "\nGoal: 2.0 m, 0 degrees left, straight ahead.<|im_end|>\n<|im_start|>assistant\n"
        );
        // A goal at (0, 1) is 1 m to the robot's left.
        let left = step_goal(true, TaskKind::Urban, Some([0.0, 1.0]), &pose).unwrap();
        assert!(nav_suffix(Some(left)).starts_with("\nGoal: 1.0 m, 90 degrees left, to your left."));
        assert_eq!(step_goal(true, TaskKind::Vln, Some([1.0, 3.0]), &pose), None);
        assert_eq!(step_goal(false, TaskKind::PointGoal, Some([1.0, 3.0]), &pose), None);
        assert_eq!(nav_suffix(None), "<|im_end|>\n<|im_start|>assistant\n");
    }
}
