//! Dead reckoning: the spec's Kalman / RTS / ZUPT vectors, the hard-iron fit, simulated logs
//! against the known path, and bad input.

use std::path::Path;

use data::Pose2;
use data::realworld::{
    DeadReckoningConfig, SensorLog, SensorSample, YawFilter, YawFilterConfig, calibrate_hard_iron,
    parse_sensor_csv, reconstruct,
};
use data::rng::Rng;

mod common;

fn vectors() -> serde_json::Value {
    let path = common::repo().join("tests/fixtures/reference-vectors.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn pairs(v: &serde_json::Value) -> Vec<[f64; 2]> {
    v.as_array().unwrap().iter().map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]).collect()
}

fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
    (a[0] - b[0]).abs() < tol && (a[1] - b[1]).abs() < tol
}

#[test]
fn kalman_and_rts_match_the_spec_vector_across_the_pi_crossing() {
    let v = &vectors()["kalman"];
    let zs = floats(&v["zs"]);
    let dt = v["dt"].as_f64().unwrap();
    let times: Vec<f64> = (0..zs.len()).map(|k| k as f64 * dt).collect();
    let config = YawFilterConfig {
        q: v["q"].as_f64().unwrap(),
        r_yaw: v["r"].as_f64().unwrap(),
        r_rate: 1.0,
        r_zupt: 1.0,
    };
    let yaw: Vec<Option<f64>> = zs.iter().map(|&z| Some(z)).collect();
    let x0 = pairs(&serde_json::json!([v["x0"]]))[0];
    let filter = YawFilter::run(
        config,
        &times,
        &yaw,
        &vec![None; zs.len()],
        &vec![false; zs.len()],
        x0,
        [[0.01, 0.0], [0.0, 1.0]],
    );
    for (got, want) in filter.filtered.iter().zip(pairs(&v["filtered"])) {
        assert!(close(got.x, want, 1e-6), "{:?} vs {want:?}", got.x);
    }
    for (got, want) in filter.filtered.iter().zip(v["filtered_P"].as_array().unwrap()) {
        let want = pairs(want);
        for i in 0..2 {
            assert!(close(got.p[i], want[i], 1e-7), "{:?} vs {want:?}", got.p);
        }
    }
    for (got, want) in filter.smooth().iter().zip(pairs(&v["smoothed"])) {
        assert!(close(got.x, want, 1e-6), "{:?} vs {want:?}", got.x);
    }
}

#[test]
fn zupt_matches_the_spec_vector() {
    let k = &vectors()["kalman"];
    let v = &vectors()["zupt"];
    let zs = floats(&v["zs"]);
    let times: Vec<f64> = (0..zs.len()).map(|i| i as f64 * 0.1).collect();
    let yaw: Vec<Option<f64>> = zs.iter().map(|&z| Some(z)).collect();
    let flags: Vec<bool> = v["zupt"].as_array().unwrap().iter().map(|b| b.as_bool().unwrap()).collect();
    let config = YawFilterConfig {
        q: k["q"].as_f64().unwrap(),
        r_yaw: k["r"].as_f64().unwrap(),
        r_rate: 1.0,
        r_zupt: v["r_zupt"].as_f64().unwrap(),
    };
    let run = |flags: &[bool]| {
        YawFilter::run(
            config,
            &times,
            &yaw,
            &vec![None; zs.len()],
            flags,
            [0.5, 0.3],
            [[0.01, 0.0], [0.0, 1.0]],
        )
    };
    let with = run(&flags);
    for (got, want) in with.filtered.iter().zip(pairs(&v["filtered_with_zupt"])) {
        assert!(close(got.x, want, 1e-6), "{:?} vs {want:?}", got.x);
    }
    for (got, want) in with.smooth().iter().zip(pairs(&v["smoothed_with_zupt"])) {
        assert!(close(got.x, want, 1e-6), "{:?} vs {want:?}", got.x);
    }
    let without = run(&vec![false; zs.len()]);
    for (got, want) in without.filtered.iter().zip(pairs(&v["filtered_without"])) {
        assert!(close(got.x, want, 1e-6), "{:?} vs {want:?}", got.x);
    }
}

#[test]
fn the_hard_iron_fit_finds_the_circle_centre() {
    let mut rng = Rng::new(1);
    let points: Vec<[f64; 2]> = (0..200)
        .map(|_| {
            let a = rng.range(0.0, std::f64::consts::TAU);
            [0.3 + 0.5 * a.cos() + rng.range(-0.01, 0.01), -0.2 + 0.5 * a.sin() + rng.range(-0.01, 0.01)]
        })
        .collect();
    let [cx, cy] = calibrate_hard_iron(&points).unwrap();
    assert!((cx - 0.3).abs() < 0.005 && (cy + 0.2).abs() < 0.005, "{cx} {cy}");
    assert!(calibrate_hard_iron(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_none(), "collinear");
    assert!(calibrate_hard_iron(&[[0.0, 0.0], [1.0, 1.0]]).is_none());
}

/// A simulated drive: straight runs, turns and stops at 20 Hz, with encoder scale errors and
/// slip bursts, and a magnetometer with a hard-iron offset and noise. Returns the log, the true
/// poses and the distance travelled.
fn simulate(seed: u64, gyro: bool) -> (SensorLog, Vec<Pose2>, f64) {
    let mut rng = Rng::new(seed);
    let dt = 0.05;
    let (ticks_per_metre, track) = (1000.0, 0.3);
    let (scale_l, scale_r) = (1.0 + rng.range(-0.03, 0.03), 1.0 + rng.range(-0.03, 0.03));
    let offset = [rng.range(-0.3, 0.3), rng.range(-0.3, 0.3)];
    let mut pose = Pose2::new(0.0, 0.0, rng.range(-3.0, 3.0));
    let (mut left, mut right, mut t, mut travelled) = (0.0f64, 0.0f64, 0.0, 0.0);
    let (mut samples, mut truth) = (Vec::new(), Vec::new());
    // Segments: (duration s, speed m/s, yaw rate rad/s).
    let mut segments = Vec::new();
    for _ in 0..8 {
        segments.push((rng.range(4.0, 10.0), rng.range(0.5, 1.0), 0.0));
        segments.push((rng.range(1.5, 3.0), rng.range(0.2, 0.5), rng.range(-0.8, 0.8)));
        if rng.chance(0.5) {
            segments.push((rng.range(1.0, 3.0), 0.0, 0.0));
        }
    }
    for (duration, v, w) in segments {
        for _ in 0..(duration / dt) as usize {
            let (vl, vr) = (v - w * track / 2.0, v + w * track / 2.0);
            let slip = if rng.chance(0.02) { rng.range(1.0, 1.5) } else { 1.0 };
            left += vl * dt * ticks_per_metre * scale_l * slip;
            right += vr * dt * ticks_per_metre * scale_r;
            pose = Pose2::new(
                pose.x + v * dt * (pose.yaw + w * dt / 2.0).cos(),
                pose.y + v * dt * (pose.yaw + w * dt / 2.0).sin(),
                pose.yaw + w * dt,
            );
            travelled += v * dt;
            t += dt;
            // The field (magnetic "north" along world x) seen in the robot frame, plus offset
            // and noise.
            let (s, c) = pose.yaw.sin_cos();
            let mag = [c + offset[0] + rng.range(-0.1, 0.1), -s + offset[1] + rng.range(-0.1, 0.1)];
            let gyro_z = gyro.then(|| w + rng.range(-0.02, 0.02));
            samples.push(SensorSample {
                time: t,
                left_ticks: left.round(),
                right_ticks: right.round(),
                mag,
                gyro_z,
            });
            truth.push(pose);
        }
    }
    (SensorLog::new(samples).unwrap(), truth, travelled)
}

/// Position error at sample `k` (start aligned), metres.
fn error_at(poses: &[Pose2], truth: &[Pose2], k: usize) -> f64 {
    let [dx, dy] = [truth[k].x - truth[0].x, truth[k].y - truth[0].y];
    (poses[k].x - dx).hypot(poses[k].y - dy)
}

/// Final-position error as a percentage of the distance travelled.
fn final_error(poses: &[Pose2], truth: &[Pose2], travelled: f64) -> f64 {
    100.0 * error_at(poses, truth, truth.len() - 1) / travelled
}

/// Mean position error along the whole path as a percentage of the distance travelled.
fn path_error(poses: &[Pose2], truth: &[Pose2], travelled: f64) -> f64 {
    100.0 * (0..truth.len()).map(|k| error_at(poses, truth, k)).sum::<f64>() / truth.len() as f64 / travelled
}

#[test]
fn smoothing_beats_the_filter_alone_and_raw_integration_on_simulated_logs() {
    let config = DeadReckoningConfig::default();
    let seeds = 6;
    let (mut finals, mut paths, mut stationary) = ([0.0; 3], [0.0; 3], 0);
    for seed in 0..seeds {
        let (log, truth, travelled) = simulate(seed, seed % 2 == 1);
        let r = reconstruct(&log, &config).unwrap();
        assert_eq!(r.smoothed.len(), truth.len());
        let variants = [&r.raw, &r.filtered, &r.smoothed];
        let final_errors = variants.map(|v| final_error(v, &truth, travelled));
        let path_errors = variants.map(|v| path_error(v, &truth, travelled));
        println!(
            "seed {seed}: {travelled:.0} m; final error raw {:.2} %, filter {:.2} %, smoothed {:.2} %; \
             mean path error raw {:.2} %, filter {:.2} %, smoothed {:.2} %",
            final_errors[0], final_errors[1], final_errors[2], path_errors[0], path_errors[1], path_errors[2]
        );
        assert!(
            final_errors[2] < final_errors[0],
            "seed {seed}: smoothed beats raw integration {final_errors:?}"
        );
        for i in 0..3 {
            finals[i] += final_errors[i] / seeds as f64;
            paths[i] += path_errors[i] / seeds as f64;
        }
        stationary += r.stationary.iter().filter(|&&s| s).count();
    }
    println!("mean over seeds: final error {finals:.2?} %, path error {paths:.2?} % (raw, filter, smoothed)");
    assert!(finals[2] < finals[1] && finals[1] < finals[0], "final errors {finals:?}");
    assert!(paths[2] < paths[1] && paths[1] < paths[0], "path errors {paths:?}");
    assert!(stationary > 0, "the stops are detected and used as zero-velocity updates");
}

#[test]
fn bad_logs_are_named_errors() {
    let path = Path::new("log.csv");
    let good = "time,left_ticks,right_ticks,mag_x,mag_y,gyro_z\n0.0,0,0,1,0,\n0.1,5,5,0.9,0.1,0.01\n";
    assert_eq!(parse_sensor_csv(good, path).unwrap().samples.len(), 2);
    let no_gyro = "time,left_ticks,right_ticks,mag_x,mag_y\n0.0,0,0,1,0\n0.1,5,5,0.9,0.1\n";
    assert!(parse_sensor_csv(no_gyro, path).unwrap().samples[1].gyro_z.is_none());
    let cases = [
        (
            "time,left_ticks,right_ticks,mag_x,mag_y\n0.2,0,0,1,0\n0.1,5,5,0.9,0.1\n",
            "line 3: time does not increase",
        ),
        (
            "time,left_ticks,right_ticks,mag_x,mag_y\n0.0,0,0,1,0\n0.1,5,NaN,0.9,0.1\n",
            "line 3: `right_ticks` is \"NaN\"",
        ),
        ("time,left,right_ticks,mag_x,mag_y\n0.0,0,0,1,0\n", "line 1: header"),
        ("time,left_ticks,right_ticks,mag_x,mag_y\n0.0,0,0,1\n", "line 2: 4 cells, the header has 5"),
        ("time,left_ticks,right_ticks,mag_x,mag_y\n0.0,0,0,1,0\n", "need at least 2 samples"),
        ("", "is empty"),
    ];
    for (text, want) in cases {
        let err = parse_sensor_csv(text, path).unwrap_err().to_string();
        assert!(err.contains("log.csv") && err.contains(want), "{err:?} should say {want:?}");
    }
    // A robot that never turns gives no circle to calibrate on: an error, not a panic.
    let straight: Vec<SensorSample> = (0..10)
        .map(|k| SensorSample {
            time: k as f64,
            left_ticks: k as f64,
            right_ticks: k as f64,
            mag: [1.0, 0.0],
            gyro_z: None,
        })
        .collect();
    let err = reconstruct(&SensorLog::new(straight).unwrap(), &DeadReckoningConfig::default()).unwrap_err();
    assert!(err.to_string().contains("never turned"));
}

#[test]
fn the_dead_reckon_command_writes_the_trajectory() {
    let (log, truth, _) = simulate(2, true);
    let mut csv = String::from("time,left_ticks,right_ticks,mag_x,mag_y,gyro_z\n");
    for s in &log.samples {
        let gyro = s.gyro_z.map(|g| g.to_string()).unwrap_or_default();
        csv.push_str(&format!(
            "{},{},{},{},{},{gyro}\n",
            s.time, s.left_ticks, s.right_ticks, s.mag[0], s.mag[1]
        ));
    }
    let tmp = tempfile::tempdir().unwrap();
    let (input, out) = (tmp.path().join("log.csv"), tmp.path().join("traj.json"));
    std::fs::write(&input, csv).unwrap();
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_data"))
        .args(["dead-reckon", "--input"])
        .arg(&input)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let poses = json["poses"].as_array().unwrap();
    assert_eq!(poses.len(), truth.len());
    let last = poses.last().unwrap();
    let (q, q0) = (truth.last().unwrap(), truth[0]);
    let error = (last[1].as_f64().unwrap() - (q.x - q0.x)).hypot(last[2].as_f64().unwrap() - (q.y - q0.y));
    assert!(error < 1.0, "the written trajectory ends near the true end: {error} m");
    // A log with a timestamp going back is refused with the line, and nothing is written.
    std::fs::write(&input, "time,left_ticks,right_ticks,mag_x,mag_y\n1,0,0,1,0\n0.5,1,1,1,0\n").unwrap();
    let bad = tmp.path().join("bad.json");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_data"))
        .args(["dead-reckon", "--input"])
        .arg(&input)
        .arg("--out")
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("line 3"));
    assert!(!bad.exists());
}
