//! The planner's config: `configs/planner.toml` holds the defaults, unknown keys and bad values
//! are errors naming the key.

use data::config::{load_toml, parse_toml};
use data::planner::{Drive, PlannerConfig};
use std::path::Path;

mod common;

#[test]
fn the_committed_config_is_the_default() {
    let path = common::repo().join("configs/planner.toml");
    let loaded: PlannerConfig = load_toml(&path).unwrap();
    assert_eq!(loaded, PlannerConfig::default());
    // The paper's values.
    assert_eq!(loaded.z_limit, 0.7);
    assert_eq!(loaded.known_map.field.x_min, -2.0);
    assert_eq!(loaded.known_map.field.x_max, 4.0);
}

#[test]
fn partial_configs_fill_in_defaults() {
    let text = "[robot]\ndrive = \"holonomic\"\n[episode]\nmax_steps = 500\n";
    let config: PlannerConfig = parse_toml(text, Path::new("p.toml")).unwrap();
    assert_eq!(config.robot.drive, Drive::Holonomic);
    assert_eq!(config.episode.max_steps, 500);
    assert_eq!(config.controller, PlannerConfig::default().controller);
}

#[test]
fn bad_planner_configs_name_the_key() {
    let unknown = parse_toml::<PlannerConfig>("[controller]\nw_speeed = 1.0\n", Path::new("p.toml"));
    let message = unknown.unwrap_err().to_string();
    assert!(message.contains("p.toml") && message.contains("unknown field `w_speeed`"), "{message}");
    let negative = parse_toml::<PlannerConfig>("[robot]\nmax_speed = -1.0\n", Path::new("p.toml"));
    assert!(negative.unwrap_err().to_string().contains("key `robot.max_speed`"));
    let zero = parse_toml::<PlannerConfig>("[known_map]\nreplan_every = 0\n", Path::new("p.toml"));
    assert!(zero.unwrap_err().to_string().contains("key `known_map.replan_every`"));
}
