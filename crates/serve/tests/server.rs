//! The real `serve` binary over HTTP: the remote policy's closed loop equals the in-process one,
//! sessions keep their own history and order, every limit and malformed request is a JSON 4xx
//! or 503 after which the server still answers, SIGTERM finishes the request in flight, and the
//! compatibility routes answer the peers' clients.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use common::*;
use eval::closed_loop::{
    ClosedLoopConfig, ClosedLoopRecord, Policy, RemotePolicy, RunSpec, SpanNavPolicy, open_run, run_episodes,
    split_episodes,
};
use serde_json::{Value, json};

fn closed_loop(policy: &mut dyn Policy, out: &std::path::Path) -> Vec<ClosedLoopRecord> {
    let mut config: ClosedLoopConfig =
        data::config::load_toml(&root().join("configs/eval/tiny.toml")).unwrap();
    config.data = root().join(&config.data);
    config.min_step_limit = 4;
    config.step_limit_factor = 0.01;
    let data = tiny_data();
    let scenes = split_episodes(&data, "test", None, &config.success_distance);
    let spec =
        RunSpec { policy: policy.name().into(), bundle: None, split: "test".into(), config: config.clone() };
    open_run(out, &spec).unwrap();
    run_episodes(policy, &scenes, &data, &config, out, &|_| {}).unwrap()
}

#[test]
fn the_remote_policys_closed_loop_equals_the_in_process_one() {
    let tmp = tempfile::tempdir().unwrap();
    let bundle = bundle(tmp.path());
    let server = Server::start(&tmp.path().join("bundle"), &[]);
    let grid = tiny_data().grid;
    let local = closed_loop(&mut SpanNavPolicy::new(&bundle, grid).unwrap(), &tmp.path().join("local"));
    let mut remote_policy = RemotePolicy::connect(&server.url, None, grid).unwrap();
    let remote = closed_loop(&mut remote_policy, &tmp.path().join("remote"));
    assert_eq!(local.len(), 10);
    assert!(local.iter().all(|r| r.occupancy_iou.is_some() && r.plans >= 2), "{local:?}");
    assert!(local.iter().any(|r| r.task.is_goal_conditioned()), "the goal travels too");
    assert_eq!(remote, local, "the served model plans as the in-process one, occupancy and stops included");
}

#[test]
fn sessions_keep_their_own_history_order_their_steps_and_reset() {
    let tmp = tempfile::tempdir().unwrap();
    bundle(tmp.path());
    let server = Server::start(&tmp.path().join("bundle"), &[]);
    let url = &server.url;
    let (status, info) = get(&format!("{url}/v1/info"));
    assert_eq!(status, 200);
    assert_eq!(info["cameras"][0]["name"], "front");
    assert_eq!(info["waypoints"]["count"], 8);
    assert_eq!(info["model"]["stop_output"], true);

    let vln = json!({ "task": "vln", "instruction": "go to the door", "seed": 7 });
    let (a, b) = (open(url, vln.clone()), open(url, vln.clone()));
    // A and B interleaved, from different first frames to the same second frame.
    let a0 = step(url, &a, 0, None, 1).1;
    let b0 = step(url, &b, 0, None, 2).1;
    let a1 = step(url, &a, 1, None, 3).1;
    let b1 = step(url, &b, 5, None, 3).1;
    assert_eq!((a1["seq"].as_u64(), b1["seq"].as_u64()), (Some(1), Some(5)));
    assert_ne!(a0["waypoints"], b0["waypoints"], "different frames, different plans");
    assert_ne!(a1["waypoints"], b1["waypoints"], "the same frame after different histories");
    // A session alone gives A's plans: B's steps did not reach A's history.
    let alone = open(url, vln.clone());
    assert_eq!(step(url, &alone, 0, None, 1).1["waypoints"], a0["waypoints"]);
    assert_eq!(step(url, &alone, 1, None, 3).1["waypoints"], a1["waypoints"]);
    let reply = &a1;
    assert_eq!(reply["waypoints"].as_array().unwrap().len(), 8);
    assert!(
        reply["stop"].is_boolean()
            && reply["stop_probability"].is_number()
            && reply["latency_ms"].is_number()
    );
    assert!(reply.get("occupancy").is_none());

    // A stale or repeated `seq` is refused and plans nothing.
    for seq in [1, 0] {
        let (status, e) = step(url, &a, seq, None, 4);
        assert_eq!(status, 409, "{e}");
        assert_eq!(e["error"]["code"], "stale_seq");
    }
    assert_eq!(step(url, &a, 2, None, 4).0, 200);
    // Reset: a new episode with the same instruction, `seq` from anywhere again.
    let (status, _) = post_json(&format!("{url}/v1/sessions/{a}/reset"), &json!({}));
    assert_eq!(status, 200);
    assert_eq!(step(url, &a, 0, None, 1).1["waypoints"], a0["waypoints"]);

    // With `?occupancy=1` the bits of the decoded grid.
    let png = encode(&frame(1, 96, 96), image::ImageFormat::Png);
    let body = multipart(&[("json", br#"{"seq": 9}"#), ("front", &png)]);
    let (status, reply) = post_multipart(&format!("{url}/v1/sessions/{a}/step?occupancy=1"), &body);
    assert_eq!(status, 200, "{reply}");
    let [z, x, y] = tiny_data().grid.shape_zxy();
    assert_eq!(reply["occupancy"]["shape"], json!([z, x, y]));
    use base64::Engine;
    let bits = base64::engine::general_purpose::STANDARD
        .decode(reply["occupancy"]["bits"].as_str().unwrap())
        .unwrap();
    assert_eq!(bits.len(), (z * x * y).div_ceil(8));

    // Point goal: the goal at each step, or the session's.
    let pg = open(url, json!({ "task": "pointgoal", "instruction": "go to the goal" }));
    let (status, e) = step(url, &pg, 0, None, 1);
    assert_eq!((status, e["error"]["code"].as_str()), (422, Some("bad_goal")), "{e}");
    let near = step(url, &pg, 0, Some([1.0, 0.5]), 1).1;
    let far = step(
        url,
        &open(url, json!({ "task": "pointgoal", "instruction": "go to the goal", "goal": [3.0, -2.0] })),
        0,
        None,
        1,
    )
    .1;
    assert_ne!(near["waypoints"], far["waypoints"], "the goal reaches the plan");

    // Two sessions stepping at the same time from two threads plan as each alone.
    let steps = |id: String, k0: u32| {
        move || {
            (0..4)
                .map(|k| step(url, &id, u64::from(k), None, k0 + k).1["waypoints"].clone())
                .collect::<Vec<_>>()
        }
    };
    let (c, d) = (open(url, vln.clone()), open(url, vln.clone()));
    let (parallel_c, parallel_d) = std::thread::scope(|scope| {
        let c = scope.spawn(steps(c, 10));
        let d = scope.spawn(steps(d, 20));
        (c.join().unwrap(), d.join().unwrap())
    });
    assert_eq!(parallel_c, steps(open(url, vln.clone()), 10)());
    assert_eq!(parallel_d, steps(open(url, vln.clone()), 20)());

    // DELETE closes; the session is then unknown.
    assert_eq!(read(agent().delete(format!("{url}/v1/sessions/{b}")).call()).0, 204);
    let (status, e) = step(url, &b, 9, None, 1);
    assert_eq!((status, e["error"]["code"].as_str()), (404, Some("unknown_session")));
}

/// Every status of a refused request is 4xx or 503 with a JSON error.
fn refused(name: &str, (status, body): (u16, Value), expected: u16) {
    assert_eq!(status, expected, "{name}: {body}");
    assert!(body["error"]["code"].is_string() && body["error"]["message"].is_string(), "{name}: {body}");
}

/// The raw reply on `stream` (read until the server closes it or 10 s pass).
fn http_reply(mut stream: TcpStream) -> String {
    stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut reply = Vec::new();
    let _ = stream.read_to_end(&mut reply);
    String::from_utf8_lossy(&reply).into_owned()
}

/// A PNG whose header claims `width × height` over one pixel's data.
fn png_claiming(width: u32, height: u32) -> Vec<u8> {
    let mut png = encode(&frame(0, 1, 1), image::ImageFormat::Png);
    // IHDR: length (4) + "IHDR" (4) after the 8-byte signature; width and height, then the CRC
    // over the type and the 13 data bytes.
    png[16..20].copy_from_slice(&width.to_be_bytes());
    png[20..24].copy_from_slice(&height.to_be_bytes());
    let crc = crc32fast::hash(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    png
}

#[test]
fn malformed_requests_and_every_limit_are_json_errors_and_the_server_lives_on() {
    let tmp = tempfile::tempdir().unwrap();
    bundle(tmp.path());
    let mut server = Server::start(
        &tmp.path().join("bundle"),
        &[
            "--max-sessions",
            "3",
            "--max-body-bytes",
            "200000",
            "--idle-timeout-s",
            "1.5",
            "--max-steps-per-session",
            "2",
        ],
    );
    let url = server.url.clone();
    let id = open(&url, json!({ "task": "vln", "instruction": "go to the door" }));
    let session = format!("{url}/v1/sessions/{id}/step");
    let png = encode(&frame(1, 96, 96), image::ImageFormat::Png);
    let seq = br#"{"seq": 1}"#.as_slice();

    // Sessions: wrong JSON, unknown fields and tasks, empty instructions, goals for VLN.
    let sessions = format!("{url}/v1/sessions");
    let raw = |body: &str| read(agent().post(&sessions).content_type("application/json").send(body));
    refused("not JSON", raw("{task: vln"), 400);
    refused("unknown task", post_json(&sessions, &json!({ "task": "fly", "instruction": "x" })), 422);
    refused(
        "unknown field",
        post_json(&sessions, &json!({ "task": "vln", "instruction": "x", "speed": 1 })),
        422,
    );
    refused("empty instruction", post_json(&sessions, &json!({ "task": "vln", "instruction": " " })), 422);
    refused(
        "vln goal",
        post_json(&sessions, &json!({ "task": "vln", "instruction": "x", "goal": [1, 2] })),
        422,
    );
    refused(
        "other cameras",
        post_json(&sessions, &json!({ "task": "vln", "instruction": "x", "cameras": ["left"] })),
        422,
    );

    // Steps: truncated and malformed multipart bodies, garbage and oversized images.
    let body = multipart(&[("json", seq), ("front", &png)]);
    refused("truncated body", post_multipart(&session, &body[..body.len() / 2]), 400);
    refused("not multipart", read(agent().post(&session).content_type("text/plain").send("hello")), 400);
    refused("no json part", post_multipart(&session, &multipart(&[("front", &png)])), 400);
    refused(
        "bad json part",
        post_multipart(&session, &multipart(&[("json", b"{\"seq\": -1}"), ("front", &png)])),
        400,
    );
    refused("no image", post_multipart(&session, &multipart(&[("json", seq)])), 400);
    refused(
        "unknown part",
        post_multipart(&session, &multipart(&[("json", seq), ("front", &png), ("rear", &png)])),
        400,
    );
    refused(
        "garbage",
        post_multipart(&session, &multipart(&[("json", seq), ("front", b"\xff\xd8\xff garbage")])),
        422,
    );
    refused("not an image", post_multipart(&session, &multipart(&[("json", seq), ("front", b"hello")])), 415);
    let small = encode(&frame(1, 64, 96), image::ImageFormat::Jpeg);
    refused("wrong size", post_multipart(&session, &multipart(&[("json", seq), ("front", &small)])), 422);
    let huge = png_claiming(60_000, 60_000);
    refused("huge dimensions", post_multipart(&session, &multipart(&[("json", seq), ("front", &huge)])), 422);
    // Over the body limit: refused from its length, before the body is read.
    let mut stream = TcpStream::connect(&server.addr).unwrap();
    write!(
        stream,
        "POST /v1/sessions/{id}/step HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: 300000\r\n\r\n"
    )
    .unwrap();
    let reply = http_reply(stream);
    assert!(reply.starts_with("HTTP/1.1 413") && reply.contains("\"body_too_large\""), "{reply}");
    refused("bad query", post_multipart(&format!("{session}?occupancy=maybe"), &body), 400);
    refused("unknown session", post_multipart(&format!("{url}/v1/sessions/nope/step"), &body), 404);
    refused("unknown route", get(&format!("{url}/v2/everything")), 404);
    refused("wrong method", get(&session), 405);
    // Fuzz: the body cut at random places, and random bytes for the image.
    let mut rng = data::rng::Rng::new(11);
    for _ in 0..24 {
        let cut = 1 + rng.below(body.len() as u64 - 2) as usize;
        let (status, reply) = post_multipart(&session, &body[..cut]);
        assert!((400..500).contains(&status), "cut at {cut}: {status} {reply}");
        let noise: Vec<u8> = (0..1 + rng.below(4000)).map(|_| rng.next_u64() as u8).collect();
        let (status, reply) = post_multipart(&session, &multipart(&[("json", seq), ("front", &noise)]));
        assert!((400..500).contains(&status), "noise: {status} {reply}");
    }
    // A chunked body (no length) over the limit is refused as it is read.
    let mut stream = TcpStream::connect(&server.addr).unwrap();
    write!(
        stream,
        "POST /v1/sessions/{id}/step HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: multipart/form-data; boundary={BOUNDARY}\r\nTransfer-Encoding: chunked\r\n\r\n"
    )
    .unwrap();
    let chunk = vec![b'a'; 65536];
    for _ in 0..5 {
        if write!(stream, "{:x}\r\n", chunk.len())
            .and_then(|()| stream.write_all(&chunk))
            .and_then(|()| stream.write_all(b"\r\n"))
            .is_err()
        {
            break;
        }
    }
    let _ = stream.write_all(b"0\r\n\r\n");
    let reply = http_reply(stream);
    assert!(reply.starts_with("HTTP/1.1 413") && reply.contains("\"body_too_large\""), "{reply}");
    // None of those planned: the session's first step is still open to any `seq`.
    let step_at = |seq: u64| {
        post_multipart(
            &session,
            &multipart(&[("json", format!("{{\"seq\": {seq}}}").as_bytes()), ("front", &png)]),
        )
    };
    assert_eq!(step_at(0).0, 200);
    // The second step is the session's last (`--max-steps-per-session 2`).
    assert_eq!(step_at(1).0, 200);
    let (status, e) = step_at(2);
    assert_eq!((status, e["error"]["code"].as_str()), (409, Some("session_full")), "{e}");

    // The session cap, then idle expiry frees the places.
    open(&url, json!({ "task": "vln", "instruction": "a" }));
    open(&url, json!({ "task": "vln", "instruction": "b" }));
    refused("session cap", post_json(&sessions, &json!({ "task": "vln", "instruction": "c" })), 503);
    std::thread::sleep(Duration::from_millis(3200));
    refused("expired", post_multipart(&session, &body), 404);
    open(&url, json!({ "task": "vln", "instruction": "d" }));

    assert_eq!(get(&format!("{url}/healthz")).0, 200);
    assert!(server.alive());
}

#[test]
fn a_token_guards_every_route_but_health_and_a_slow_request_times_out() {
    let tmp = tempfile::tempdir().unwrap();
    bundle(tmp.path());
    let token = tmp.path().join("token");
    std::fs::write(&token, "0123456789abcdef-secret\n").unwrap();
    let server = Server::start(
        &tmp.path().join("bundle"),
        &["--token-file", token.to_str().unwrap(), "--request-timeout-s", "0.5"],
    );
    let url = &server.url;
    assert_eq!(get(&format!("{url}/healthz")).0, 200);
    refused("no token", get(&format!("{url}/v1/info")), 401);
    let wrong = read(agent().get(format!("{url}/v1/info")).header("Authorization", "Bearer nope").call());
    refused("wrong token", wrong, 401);
    let right = read(
        agent()
            .get(format!("{url}/v1/info"))
            .header("Authorization", "Bearer 0123456789abcdef-secret")
            .call(),
    );
    assert_eq!(right.0, 200);
    // A client that stops sending its body is cut off at the time limit.
    let mut stream = TcpStream::connect(&server.addr).unwrap();
    write!(
        stream,
        "POST /v1/sessions HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer 0123456789abcdef-secret\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"task\""
    )
    .unwrap();
    let reply = http_reply(stream);
    assert!(reply.starts_with("HTTP/1.1 503"), "{reply}");
    assert!(reply.contains("\"timeout\""), "{reply}");
    assert_eq!(get(&format!("{url}/healthz")).0, 200);
}

#[test]
fn sigterm_finishes_the_request_in_flight_and_every_request_is_logged() {
    let tmp = tempfile::tempdir().unwrap();
    bundle(tmp.path());
    let mut server = Server::start(&tmp.path().join("bundle"), &[]);
    let id = open(&server.url, json!({ "task": "vln", "instruction": "go to the door" }));
    let png = encode(&frame(1, 96, 96), image::ImageFormat::Png);
    let body = multipart(&[("json", br#"{"seq": 0}"#), ("front", &png)]);
    let mut stream = TcpStream::connect(&server.addr).unwrap();
    write!(
        stream,
        "POST /v1/sessions/{id}/step HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {}\r\n\r\n",
        body.len()
    )
    .unwrap();
    stream.write_all(&body[..body.len() / 2]).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let pid = server.child.id().to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    std::thread::sleep(Duration::from_millis(300));
    stream.write_all(&body[body.len() / 2..]).unwrap();
    let reply = http_reply(stream);
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    assert!(reply.contains("\"waypoints\""), "{reply}");
    let status = server.child.wait().unwrap();
    assert!(status.success(), "{status:?}");
    let log = server.stderr();
    let step_line = log.lines().find(|l| l.contains("/step")).unwrap_or_else(|| panic!("{log}"));
    assert!(
        step_line.contains(&id) && step_line.contains("status=200") && step_line.contains("latency_ms="),
        "{step_line}"
    );
    assert!(
        log.lines().any(|l| l.contains("POST") && l.contains("/v1/sessions") && l.contains("status=201")),
        "{log}"
    );
}

#[test]
fn the_compatibility_routes_answer_the_peers_clients() {
    let tmp = tempfile::tempdir().unwrap();
    bundle(tmp.path());
    // StreamVLN's client: a 640 × 480 JPEG (BGR pixels) and {"reset": true} first.
    let server = Server::start(
        &tmp.path().join("bundle"),
        &["--compat", "streamvln", "--instruction", "go to the door"],
    );
    let jpeg = encode(&frame(2, 640, 480), image::ImageFormat::Jpeg);
    for reset in [true, false, false] {
        let json = json!({ "reset": reset }).to_string();
        let (status, reply) = post_multipart(
            &format!("{}/eval_vln", server.url),
            &multipart(&[("json", json.as_bytes()), ("image", &jpeg)]),
        );
        assert_eq!(status, 200, "{reply}");
        let actions = reply["action"].as_array().unwrap();
        assert!(!actions.is_empty() && actions.len() <= 4, "{reply}");
        assert!(actions.iter().all(|a| a.as_u64().is_some_and(|a| a <= 3)), "{reply}");
    }
    refused(
        "no image",
        post_multipart(&format!("{}/eval_vln", server.url), &multipart(&[("json", b"{}")])),
        400,
    );
    drop(server);

    // InternNav's client: RGB JPEG, a 16-bit depth PNG, {"reset", "idx"}.
    let server = Server::start(
        &tmp.path().join("bundle"),
        &["--compat", "internnav", "--instruction", "go to the door"],
    );
    let depth = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(640, 480, image::Luma([12_000]));
    let mut depth_png = std::io::Cursor::new(Vec::new());
    depth.write_to(&mut depth_png, image::ImageFormat::Png).unwrap();
    let json = json!({ "reset": true, "idx": -1 }).to_string();
    let body = multipart(&[("json", json.as_bytes()), ("image", &jpeg), ("depth", depth_png.get_ref())]);
    let (status, reply) = post_multipart(&format!("{}/eval_dual", server.url), &body);
    assert_eq!(status, 200, "{reply}");
    match reply.get("trajectory") {
        Some(path) => {
            let path = path.as_array().unwrap();
            assert_eq!(path.len(), 33);
            assert_eq!(path[0], json!([0.0, 0.0]));
        }
        None => assert_eq!(reply["discrete_action"], json!([0]), "{reply}"),
    }
}
