//! Config loading: unknown keys and bad values are errors that name the file and the key.

use data::config::{ConfigError, Invalid, Validate, load_toml};
use data::{CameraSpec, GridSpec};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Example {
    grid: GridSpec,
    camera: CameraSpec,
}

impl Validate for Example {
    fn validate(&self) -> Result<(), Invalid> {
        self.grid.validate().map_err(|e| e.within("grid"))?;
        self.camera.validate().map_err(|e| e.within("camera"))
    }
}

const GOOD: &str = r#"
[grid]
x = { min = -2.0, max = 4.0, resolution = 0.05 }
y = { min = -2.0, max = 2.0, resolution = 0.05 }
z = { min = 0.0, max = 1.6, resolution = 0.1 }

[camera]
name = "front"
width = 128
height = 96
fx = 64.0
fy = 64.0
cx = 64.0
cy = 48.0
mount = { x = 0.1, y = 0.0, z = 0.5, yaw = 0.0, pitch = 0.1 }
"#;

fn load(text: &str) -> (tempfile::TempDir, Result<Example, ConfigError>) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("example.toml");
    std::fs::write(&path, text).unwrap();
    let result = load_toml::<Example>(&path);
    (dir, result)
}

#[test]
fn good_config_loads() {
    let (_dir, result) = load(GOOD);
    let example = result.unwrap();
    assert_eq!(example.grid, GridSpec::default());
    assert_eq!(example.camera.height, 96);
    assert_eq!(example.camera.mount.roll, 0.0, "roll defaults to 0");
}

#[test]
fn unknown_key_names_the_file_the_key_and_the_line() {
    let text = GOOD.replace("cy = 48.0", "cy = 48.0\nfocal = 3.0");
    let (_dir, result) = load(&text);
    let message = result.unwrap_err().to_string();
    for part in ["example.toml", "unknown field `focal`", "line 15"] {
        assert!(message.contains(part), "{part:?} not in {message}");
    }
}

#[test]
fn invalid_value_names_the_dotted_key() {
    let (_dir, result) = load(&GOOD.replace("resolution = 0.1", "resolution = 0.3"));
    let message = result.unwrap_err().to_string();
    assert!(message.contains("example.toml: key `grid.z.resolution`"), "{message}");
    let (_dir, result) = load(&GOOD.replace("pitch = 0.1", "pitch = nan"));
    let message = result.unwrap_err().to_string();
    assert!(message.contains("key `camera.mount.pitch`"), "{message}");
}

#[test]
fn wrong_type_and_missing_file_are_errors() {
    let (_dir, result) = load(&GOOD.replace("width = 128", "width = \"wide\""));
    let message = result.unwrap_err().to_string();
    assert!(message.contains("example.toml") && message.contains("width"), "{message}");
    let missing = load_toml::<Example>(std::path::Path::new("/nonexistent/span-nav.toml")).unwrap_err();
    assert!(missing.to_string().contains("/nonexistent/span-nav.toml: cannot read config"));
}
