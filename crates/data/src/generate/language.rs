//! Instructions and QA in natural language, generated from the scene and the executed path.

use crate::camera::CameraSpec;
use crate::grid::GridSpec;
use crate::occupancy::OccupancyGrid;
use crate::pose::{Pose2, wrap_angle};
use crate::rng::Rng;
use crate::world::{ObjectInfo, VoxelWorld};

fn pick<'a>(rng: &mut Rng, options: &[&'a str]) -> &'a str {
    options[rng.below(options.len() as u64) as usize]
}

fn side(y: f64) -> &'static str {
    if y >= 0.0 { "left" } else { "right" }
}

fn capitalise(text: &str) -> String {
    let mut chars = text.chars();
    chars.next().map(|c| c.to_uppercase().chain(chars).collect()).unwrap_or_default()
}

/// A point-goal instruction: the goal in the start frame, as coordinates or as distance and
/// bearing, in one of several phrasings.
pub fn pointgoal_instruction(start: &Pose2, goal: [f64; 2], rng: &mut Rng) -> String {
    let [x, y] = start.inverse_transform_point(goal);
    let distance = x.hypot(y);
    let bearing = y.atan2(x).to_degrees();
    match rng.below(3) {
        0 => format!(
            "Go to the point ({x:.1}, {y:.1}) in metres, with x forward and y to the left of where you start."
        ),
        1 => format!(
            "Navigate to the goal {distance:.1} m away, {:.0} degrees to your {}.",
            bearing.abs(),
            side(y)
        ),
        _ => {
            let along = if x >= 0.0 { "forward" } else { "back" };
            format!(
                "Move {:.1} metres {along} and {:.1} metres to the {}, then stop.",
                x.abs(),
                y.abs(),
                side(y)
            )
        }
    }
}

/// The goal restated at one step of a goal-conditioned episode: `goal` in the robot's current
/// frame (metres, x forward, y left) as distance, signed bearing and words, for example
/// "Goal: 2.4 m, 35 degrees left, ahead to your left."
pub fn goal_update(goal: [f64; 2]) -> String {
    let [x, y] = goal;
    let bearing = y.atan2(x).to_degrees();
    format!(
        "Goal: {:.1} m, {:.0} degrees {}, {}.",
        x.hypot(y),
        bearing.abs(),
        side(y),
        bearing_words(bearing)
    )
}

/// Words for a bearing in degrees (counter-clockwise, 0 = ahead).
fn bearing_words(degrees: f64) -> String {
    let a = degrees.abs();
    let side = if degrees >= 0.0 { "left" } else { "right" };
    match a {
        a if a < 20.0 => "straight ahead".to_owned(),
        a if a < 70.0 => format!("ahead to your {side}"),
        a if a < 110.0 => format!("to your {side}"),
        a if a < 160.0 => format!("behind you to the {side}"),
        _ => "behind you".to_owned(),
    }
}

/// An urban instruction: a target given by direction and distance, along the sidewalks, with
/// the street crossing when the route uses one.
pub fn urban_instruction(
    world: &VoxelWorld,
    start: &Pose2,
    goal: [f64; 2],
    path: &[Pose2],
    rng: &mut Rng,
) -> String {
    let [x, y] = start.inverse_transform_point(goal);
    let (distance, bearing) = (x.hypot(y), y.atan2(x).to_degrees());
    let crossing = crate::world::material("crossing paint");
    let crossing_gap = crate::world::material("crossing asphalt");
    let crosses = path.iter().any(|p| match (world.x.cell_of(p.x), world.y.cell_of(p.y)) {
        (Some(ix), Some(iy)) => [crossing, crossing_gap].contains(&world.ground(ix, iy)),
        _ => false,
    });
    let target = format!("the spot {distance:.0} metres {}", bearing_words(bearing));
    let via = if crosses {
        pick(rng, &["cross the street at the zebra crossing and ", "use the crossing, then "])
    } else {
        ""
    };
    match rng.below(3) {
        0 => capitalise(&format!("{via}walk to {target} along the sidewalk.")),
        1 => {
            capitalise(&format!("{via}reach {target}, keeping to the sidewalk and minding the pedestrians."))
        }
        _ => capitalise(&format!(
            "{via}go {distance:.0} m {}, staying on the pavement.",
            bearing_words(bearing)
        )),
    }
}

/// Index of the room holding `p`, if any.
pub fn room_at(world: &VoxelWorld, p: [f64; 2]) -> Option<usize> {
    world
        .rooms
        .iter()
        .position(|r| p[0] >= r.bounds[0] && p[0] < r.bounds[2] && p[1] >= r.bounds[1] && p[1] < r.bounds[3])
}

/// Distance from a point to an object's footprint, metres.
fn distance_to(object: &ObjectInfo, p: [f64; 2]) -> f64 {
    let [x0, y0, _, x1, y1, _] = object.bounds;
    let dx = (x0 - p[0]).max(p[0] - x1).max(0.0);
    let dy = (y0 - p[1]).max(p[1] - y1).max(0.0);
    dx.hypot(dy)
}

/// Objects the path passes within `within` metres of, in the order it first gets that close.
pub fn objects_passed(world: &VoxelWorld, path: &[Pose2], within: f64) -> Vec<usize> {
    let mut passed: Vec<(usize, usize)> = world
        .objects
        .iter()
        .enumerate()
        .filter_map(|(k, o)| path.iter().position(|p| distance_to(o, [p.x, p.y]) < within).map(|i| (i, k)))
        .collect();
    passed.sort();
    passed.into_iter().map(|(_, k)| k).collect()
}

fn describe(object: &ObjectInfo) -> String {
    format!("the {} {}", object.colour, object.name)
}

/// A route instruction from the executed path: the rooms it leaves and enters, up to two
/// objects it passes, and where it stops.
pub fn vln_instruction(world: &VoxelWorld, path: &[Pose2], rng: &mut Rng) -> String {
    let mut rooms: Vec<usize> = Vec::new();
    for p in path {
        if let Some(r) = room_at(world, [p.x, p.y])
            && rooms.last() != Some(&r)
        {
            rooms.push(r);
        }
    }
    let end = *path.last().expect("a path has poses");
    let landmark = world
        .objects
        .iter()
        .enumerate()
        .filter(|(_, o)| distance_to(o, [end.x, end.y]) < 1.2)
        .min_by(|a, b| distance_to(a.1, [end.x, end.y]).total_cmp(&distance_to(b.1, [end.x, end.y])))
        .map(|(k, _)| k);
    let mut passed: Vec<usize> = objects_passed(world, &path[..path.len() * 4 / 5], 1.0)
        .into_iter()
        .filter(|&k| Some(k) != landmark && distance_to(&world.objects[k], [path[0].x, path[0].y]) > 1.0)
        .collect();
    // Two objects that read the same ("the white cabinet") would make a confusing instruction.
    passed.dedup_by(|a, b| describe(&world.objects[*a]) == describe(&world.objects[*b]));
    passed.truncate(2);
    let name = |r: usize| world.rooms[r].kind.clone();
    let mut parts = Vec::new();
    if rooms.len() > 1 {
        parts.push(format!("{} the {}", pick(rng, &["leave", "exit", "walk out of"]), name(rooms[0])));
    }
    for &k in &passed {
        parts.push(format!("{} {}", pick(rng, &["walk past", "go by", "pass"]), describe(&world.objects[k])));
    }
    for &r in rooms.iter().skip(1).take(2) {
        parts.push(format!("{} the {}", pick(rng, &["enter", "go into", "head into"]), name(r)));
    }
    let stop = match landmark {
        Some(k) => format!(
            "{} {}",
            pick(rng, &["stop by", "wait next to", "stop near"]),
            describe(&world.objects[k])
        ),
        None => match rooms.last() {
            Some(&r) => format!("stop in the {}", name(r)),
            None => "stop there".to_owned(),
        },
    };
    parts.push(stop);
    let last = parts.pop().expect("a stop part");
    let text = if parts.is_empty() { last } else { format!("{} and {last}", parts.join(", ")) };
    format!("{}.", capitalise(&text))
}

/// Objects whose centre `camera` sees from `robot`: its pixel is in the image and the surface
/// the rendered depth puts there lies in the object's box (give or take 0.1 m), so it is not
/// hidden behind something else. Returns object indices with their centres in the robot frame.
pub fn visible_objects(
    world: &VoxelWorld,
    camera: &CameraSpec,
    robot: &Pose2,
    depth: &[f32],
) -> Vec<(usize, [f64; 2])> {
    world
        .objects
        .iter()
        .enumerate()
        .filter_map(|(k, o)| {
            let [x0, y0, z0, x1, y1, z1] = o.bounds;
            let centre = [(x0 + x1) / 2.0, (y0 + y1) / 2.0];
            let body = robot.inverse_transform_point(centre);
            let z = ((z0 + z1) / 2.0).min(z0 + 0.4);
            let [u, v, _] = camera.project([body[0], body[1], z])?;
            if !camera.in_image(u, v) {
                return None;
            }
            let seen = f64::from(depth[v as usize * camera.width as usize + u as usize]);
            let (ray, origin) = (camera.ray(u, v), camera.origin());
            let hit_body = [origin[0] + seen * ray[0], origin[1] + seen * ray[1]];
            let hit_z = origin[2] + seen * ray[2];
            let [hx, hy] = robot.transform_point(hit_body);
            let m = 0.1;
            let inside = (x0 - m..x1 + m).contains(&hx)
                && (y0 - m..y1 + m).contains(&hy)
                && (z0 - m..z1 + m).contains(&hit_z);
            (seen.is_finite() && inside).then_some((k, body))
        })
        .collect()
}

/// English plural of an object name.
fn plural(name: &str) -> String {
    if let Some(stem) = name.strip_suffix("f") {
        format!("{stem}ves")
    } else if name.ends_with('x') || name.ends_with("ch") {
        format!("{name}es")
    } else {
        format!("{name}s")
    }
}

fn number(n: usize) -> String {
    ["zero", "one", "two", "three", "four", "five"].get(n).map_or_else(|| n.to_string(), |s| (*s).to_owned())
}

/// An image question about what one frame shows, with its short answer.
pub fn image_qa(
    world: &VoxelWorld,
    visible: &[(usize, [f64; 2])],
    occupancy: Option<&OccupancyGrid>,
    grid: &GridSpec,
    rng: &mut Rng,
) -> Option<(String, String)> {
    let kind = rng.below(5);
    let object = |i: usize| &world.objects[visible[i].0];
    match kind {
        0 if !visible.is_empty() => {
            let o = object(rng.below(visible.len() as u64) as usize);
            Some((format!("What colour is the {}?", o.name), o.colour.clone()))
        }
        1 if !visible.is_empty() => {
            let name = object(rng.below(visible.len() as u64) as usize).name.clone();
            let n = visible.iter().filter(|(k, _)| world.objects[*k].name == name).count();
            Some((format!("How many {} can you see?", plural(&name)), number(n)))
        }
        2 if !visible.is_empty() => {
            let i = rng.below(visible.len() as u64) as usize;
            let o = object(i);
            let answer = side(visible[i].1[1]).to_owned();
            Some((format!("Is {} on your left or on your right?", describe(o)), answer))
        }
        3 if visible.len() >= 2 => {
            let (a, b) = (0, 1 + rng.below(visible.len() as u64 - 1) as usize);
            let dist = |i: usize| visible[i].1[0].hypot(visible[i].1[1]);
            let nearer = if dist(a) <= dist(b) { a } else { b };
            let q = format!("Which is nearer, {} or {}?", describe(object(a)), describe(object(b)));
            Some((q, describe(object(nearer)).trim_start_matches("the ").to_owned()))
        }
        _ => {
            let occupancy = occupancy?;
            // Blocked: something below 0.7 m within 1 m ahead, in the robot's width.
            let blocked = (0..grid.shape_zxy()[0]).any(|z| {
                let zc = grid.z.center_of(z);
                zc < 0.7
                    && (0..grid.x.cells()).any(|x| {
                        let xc = grid.x.center_of(x);
                        (0.3..1.3).contains(&xc)
                            && (0..grid.y.cells()).any(|y| {
                                grid.y.center_of(y).abs() < 0.25
                                    && occupancy.get(crate::grid::Voxel { x, y, z })
                            })
                    })
            });
            Some(("Is the way ahead blocked?".to_owned(), if blocked { "yes" } else { "no" }.to_owned()))
        }
    }
}

/// A video question about a clip of poses: which way the robot turned, or what it passed.
pub fn video_qa(world: &VoxelWorld, clip: &[Pose2], rng: &mut Rng) -> Option<(String, String)> {
    let (first, last) = (clip.first()?, clip.last()?);
    if rng.chance(0.5) {
        let turn = wrap_angle(last.yaw - first.yaw);
        let answer = if turn > 0.3 {
            "left"
        } else if turn < -0.3 {
            "right"
        } else {
            "straight"
        };
        return Some(("Which way did you turn?".to_owned(), answer.to_owned()));
    }
    let passed = objects_passed(world, clip, 0.8);
    let k = *passed.first()?;
    Some(("What did you pass?".to_owned(), describe(&world.objects[k])))
}
