//! Procedural object families. `build(family, seed)` samples one instance: sizes, handle
//! shape and thickness, colours. Frames: origin at the centre of the footprint on the table,
//! z up; a tool's handle or a vessel's handle points along +x.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{BodyKind, Geom, ObjectSpec, Part, Prim};
use crate::math::Iso;

/// The family names files may use (`config` validates against this list; `build` covers
/// each of them, tested).
pub use crate::config::FAMILIES;

fn at(x: f64, y: f64, z: f64) -> Iso {
    Iso::translation(x, y, z)
}

fn rot(x: f64, y: f64, z: f64, axis: Vector3<f64>, angle: f64) -> Iso {
    Iso::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_scaled_axis(axis * angle))
}

fn part(name: &str, affordances: &[&str], geoms: Vec<Geom>, color: [f32; 3], density: f64) -> Part {
    Part { name: name.into(), affordances: affordances.iter().map(|s| s.to_string()).collect(), regions: Vec::new(), geoms, color, density }
}

fn colour(rng: &mut ChaCha8Rng, palette: &[[f32; 3]]) -> [f32; 3] {
    let c = palette[rng.random_range(0..palette.len())];
    let j = rng.random_range(0.9..1.1f32);
    c.map(|x| (x * j).clamp(0.0, 1.0))
}

const HANDLES: &[[f32; 3]] = &[[0.15, 0.15, 0.15], [0.45, 0.28, 0.15], [0.7, 0.15, 0.1], [0.15, 0.3, 0.6], [0.2, 0.5, 0.25]];
const STEEL: [f32; 3] = [0.72, 0.74, 0.77];

/// A tool lying on the table along x: a `handle_len` handle ([hold]) on +x, of square-ish
/// section `handle_w` x `handle_h`, and the head geometry (already in the object frame) on -x.
fn tool(family: &str, name: String, handle_len: f64, handle_w: f64, handle_h: f64, handle_c: [f32; 3], head: Part) -> ObjectSpec {
    let handle = part(
        "handle",
        &["hold"],
        vec![Geom::both(Prim::Box { half: [handle_len / 2.0, handle_w / 2.0, handle_h / 2.0] }, at(handle_len / 2.0, 0.0, handle_h / 2.0))],
        handle_c,
        700.0,
    );
    ObjectSpec { family: family.into(), name, parts: vec![handle, head], friction: 0.7, kind: BodyKind::Dynamic }
}

const CERAMIC: &[[f32; 3]] = &[[0.85, 0.2, 0.2], [0.2, 0.45, 0.8], [0.95, 0.85, 0.3], [0.3, 0.65, 0.35], [0.9, 0.9, 0.88], [0.55, 0.3, 0.6]];
const BRIGHT: &[[f32; 3]] = &[[0.95, 0.5, 0.1], [0.1, 0.7, 0.8], [0.9, 0.15, 0.5], [0.4, 0.8, 0.2], [0.95, 0.9, 0.2]];

/// A hollow upright cylinder as `n` wall boxes from z0 to z1 (so particles can sit inside).
fn ring(radius: f64, thickness: f64, z0: f64, z1: f64, n: usize) -> Vec<Geom> {
    let half_w = radius * (PI / n as f64).tan() + thickness / 2.0;
    (0..n)
        .map(|k| {
            let a = TAU * k as f64 / n as f64;
            let c = radius + thickness / 2.0;
            let pose = rot(c * a.cos(), c * a.sin(), (z0 + z1) / 2.0, Vector3::z(), a);
            Geom::both(Prim::Box { half: [thickness / 2.0, half_w, (z1 - z0) / 2.0] }, pose)
        })
        .collect()
}

/// An open vessel's walls: a floor disk and a ring of wall boxes up to `height - rim`, and the
/// top `rim` of the ring as a separate part's geometry. Returns (body, rim).
fn vessel(radius: f64, t: f64, height: f64, rim: f64, n: usize) -> (Vec<Geom>, Vec<Geom>) {
    let mut body = vec![Geom::both(Prim::Cylinder { radius: radius + t, length: 0.008 }, at(0.0, 0.0, 0.004))];
    body.extend(ring(radius, t, 0.008, height - rim, n));
    (body, ring(radius, t, height - rim, height, n))
}

/// A D-shaped handle on the +x side of a vessel wall at x = `wall`: two arms of length
/// `reach` and a vertical outer bar of height `bar` centred at height `cz`, section of
/// half-width `half` across (y) and half-depth `depth` along x (a strap when deeper than wide). Flat faces and a tall bar give the pads a large contact patch (so a
/// hanging mug does not pivot out of the grasp); `rounded` draws capsules instead of boxes.
pub fn handle_d(wall: f64, cz: f64, reach: f64, bar: f64, half: f64, depth: f64, rounded: bool) -> Vec<Geom> {
    let x_bar = wall + reach - depth;
    let arm_len = reach;
    let pieces = [
        (Prim::Box { half: [depth, half, bar / 2.0 + half] }, at(x_bar, 0.0, cz)),
        (Prim::Box { half: [arm_len / 2.0, half, half] }, at(wall + arm_len / 2.0 - half, 0.0, cz + bar / 2.0)),
        (Prim::Box { half: [arm_len / 2.0, half, half] }, at(wall + arm_len / 2.0 - half, 0.0, cz - bar / 2.0)),
    ];
    let mut g: Vec<Geom> = pieces.iter().map(|(p, pose)| Geom { prim: *p, pose: *pose, collide: true, render: !rounded }).collect();
    if rounded {
        g.push(Geom::render_only(Prim::Capsule { radius: half, length: bar }, at(x_bar, 0.0, cz)));
        for z in [cz + bar / 2.0, cz - bar / 2.0] {
            g.push(Geom::render_only(Prim::Capsule { radius: half, length: arm_len }, rot(wall + arm_len / 2.0 - half, 0.0, z, Vector3::y(), FRAC_PI_2)));
        }
    }
    g
}

/// An open vessel of `sides` wall segments with a strap handle (pitchers, jugs), radius and
/// height drawn from `size`.
fn strap_vessel(family: &str, name: String, r: &mut ChaCha8Rng, size: (std::ops::Range<f64>, std::ops::Range<f64>), sides: usize) -> ObjectSpec {
    let (radius, height, t) = (r.random_range(size.0), r.random_range(size.1), 0.006);
    let (reach, half) = (r.random_range(0.036..0.042), r.random_range(0.006..0.007));
    let bar = r.random_range(0.45..0.55) * height;
    let depth = r.random_range(0.009..0.011);
    let c = colour(r, BRIGHT);
    let (body, rim) = vessel(radius, t, height, 0.015, sides);
    ObjectSpec {
        family: family.into(),
        name,
        parts: vec![
            part("body", &["contain"], body, c, 250.0),
            part("rim", &["pour"], rim, c, 250.0),
            part("handle", &["hold"], handle_d(radius + t, height * 0.55, reach, bar, half, depth, false), c, 250.0),
        ],
        friction: 0.8,
        kind: BodyKind::Dynamic,
    }
}

/// Samples instance `seed` of `family`; `None` for an unknown family.
pub fn build(family: &str, seed: u64) -> Option<ObjectSpec> {
    let salt = family.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    let mut rng = ChaCha8Rng::seed_from_u64(salt ^ seed);
    let name = format!("{family}#{seed}");
    let r = &mut rng;
    let spec = match family {
        "mug" => {
            let (radius, height, t) = (r.random_range(0.034..0.044), r.random_range(0.08..0.105), 0.006);
            let (reach, half) = (r.random_range(0.034..0.042), r.random_range(0.0055..0.007));
            let bar = r.random_range(0.5..0.65) * height;
            let rounded = r.random_bool(0.5);
            let c = colour(r, CERAMIC);
            let (body, rim) = vessel(radius, t, height, 0.012, 12);
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![
                    part("body", &["contain"], body, c, 550.0),
                    part("rim", &["pour"], rim, c, 550.0),
                    part("handle", &["hold"], handle_d(radius + t, height * 0.52, reach, bar, half, half, rounded), c, 550.0),
                ],
                friction: 0.8,
                kind: BodyKind::Dynamic,
            }
        }
        "teapot" => {
            let (radius, height) = (r.random_range(0.05..0.06), r.random_range(0.075..0.09));
            let (reach, half) = (r.random_range(0.036..0.042), r.random_range(0.006..0.007));
            let bar = r.random_range(0.5..0.6) * height;
            let c = colour(r, CERAMIC);
            let lid_c = colour(r, CERAMIC);
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![
                    part("body", &["contain"], vec![Geom::both(Prim::Cylinder { radius, length: height }, at(0.0, 0.0, height / 2.0))], c, 350.0),
                    part(
                        "lid",
                        &[],
                        vec![
                            Geom::both(Prim::Cylinder { radius: radius * 0.7, length: 0.012 }, at(0.0, 0.0, height + 0.006)),
                            Geom::both(Prim::Sphere { radius: 0.01 }, at(0.0, 0.0, height + 0.018)),
                        ],
                        lid_c,
                        350.0,
                    ),
                    part(
                        "spout",
                        &["pour"],
                        vec![Geom::both(Prim::Capsule { radius: 0.01, length: 0.06 }, rot(-radius - 0.015, 0.0, height * 0.6, Vector3::y(), -0.9))],
                        c,
                        350.0,
                    ),
                    part("handle", &["hold"], handle_d(radius, height * 0.52, reach, bar, half, half, true), c, 350.0),
                ],
                friction: 0.8,
                kind: BodyKind::Dynamic,
            }
        }
        // A strap handle as deep as the pads are wide: the pads' contact patch then resists the
        // full vessel's turn about the pinch axis when it tilts to pour.
        "pitcher" => strap_vessel(family, name, r, (0.04..0.048, 0.12..0.15), 12),
        // Hexagonal: an open vessel of a shape no other family has (pour's never-seen novel
        // category).
        "jug" => strap_vessel(family, name, r, (0.042..0.05, 0.1..0.125), 6),
        "bowl" => {
            let (radius, height, t) = (r.random_range(0.06..0.075), r.random_range(0.04..0.055), 0.006);
            let c = colour(r, CERAMIC);
            let (body, rim) = vessel(radius, t, height, 0.008, 16);
            ObjectSpec {
                family: family.into(),
                name,
                // "bowl" names it as a target (`Prompts::targets`): "contain" is a vessel's too.
                parts: vec![part("body", &["contain", "bowl"], body, c, 1500.0), part("rim", &["stir"], rim, c, 1500.0)],
                friction: 0.9,
                kind: BodyKind::Dynamic,
            }
        }
        "ball" => {
            let radius = r.random_range(0.028..0.04);
            let c = colour(r, BRIGHT);
            let density = r.random_range(120.0..250.0);
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![part("ball", &["kick"], vec![Geom::both(Prim::Sphere { radius }, at(0.0, 0.0, radius))], c, density)],
                friction: 0.6,
                kind: BodyKind::Dynamic,
            }
        }
        "can" => {
            // Lying on its side with its axis along y, so it rolls along x.
            let (radius, length) = (r.random_range(0.028..0.034), r.random_range(0.09..0.12));
            let c = colour(r, BRIGHT);
            ObjectSpec {
                family: family.into(),
                name,
                // Collides as a capsule: rapier's lying cylinder creeps and rolls off on its own.
                parts: vec![part(
                    "body",
                    &["kick"],
                    vec![
                        Geom::render_only(Prim::Cylinder { radius, length }, rot(0.0, 0.0, radius, Vector3::x(), FRAC_PI_2)),
                        Geom::collide_only(Prim::Capsule { radius, length: length - 2.0 * radius }, rot(0.0, 0.0, radius, Vector3::x(), FRAC_PI_2)),
                    ],
                    c,
                    300.0,
                )],
                friction: 0.6,
                kind: BodyKind::Dynamic,
            }
        }
        "knife" | "cleaver" => {
            let (hl, hw, hh): (f64, f64, f64) = (r.random_range(0.09..0.12), r.random_range(0.018..0.024), r.random_range(0.018..0.024));
            let (bl, bw) = if family == "knife" { (r.random_range(0.1..0.14), r.random_range(0.018..0.026)) } else { (r.random_range(0.1..0.13), r.random_range(0.05..0.07)) };
            let t = 0.003;
            let blade = part(
                "blade",
                &["cut_with"],
                // The blade stands on its edge, as a knife lies in a block or is held to cut.
                vec![Geom::both(Prim::Box { half: [bl / 2.0, t / 2.0, bw / 2.0] }, at(-bl / 2.0, 0.0, bw / 2.0))],
                STEEL,
                7800.0,
            );
            tool(family, name, hl, hw, hh.max(bw * 0.6), colour(r, HANDLES), blade)
        }
        "brush" | "broom" => {
            let broom = family == "broom";
            let (hl, hw) = if broom { (r.random_range(0.16..0.2), 0.022) } else { (r.random_range(0.09..0.12), r.random_range(0.02..0.026)) };
            let (bx, by, bz) = if broom { (r.random_range(0.04..0.05), r.random_range(0.12..0.16), 0.03) } else { (r.random_range(0.04..0.05), r.random_range(0.06..0.075), 0.025) };
            let bristles = part(
                "bristles",
                &["sweep", "brush_with"],
                vec![Geom::both(Prim::Box { half: [bx / 2.0, by / 2.0, bz / 2.0] }, at(-bx / 2.0, 0.0, bz / 2.0))],
                colour(r, BRIGHT),
                300.0,
            );
            tool(family, name, hl, hw, 0.022, colour(r, HANDLES), bristles)
        }
        "spoon" | "spatula" | "ladle" => {
            let hl = r.random_range(0.1..0.14);
            let head = match family {
                "spoon" => {
                    let rad = r.random_range(0.018..0.024);
                    vec![Geom::both(Prim::Cylinder { radius: rad, length: 0.012 }, at(-rad, 0.0, 0.006))]
                }
                "spatula" => {
                    let (l, w) = (r.random_range(0.05..0.07), r.random_range(0.04..0.055));
                    vec![Geom::both(Prim::Box { half: [l / 2.0, w / 2.0, 0.003] }, at(-l / 2.0, 0.0, 0.003))]
                }
                _ => {
                    let rad = r.random_range(0.028..0.035);
                    let (body, rim) = vessel(rad, 0.004, 0.03, 0.006, 10);
                    body.into_iter().chain(rim).map(|g| Geom { pose: at(-rad - 0.004, 0.0, 0.0) * g.pose, ..g }).collect()
                }
            };
            let scoop = part("scoop", &["stir", "scoop"], head, STEEL, 2000.0);
            tool(family, name, hl, 0.016, 0.016, colour(r, HANDLES), scoop)
        }
        "particle" => {
            // A bead to pour or stir (6 mm radius).
            let radius = 0.006;
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![part("bead", &[], vec![Geom::both(Prim::Sphere { radius }, at(0.0, 0.0, radius))], colour(r, BRIGHT), 1200.0)],
                friction: 0.3,
                kind: BodyKind::Dynamic,
            }
        }
        "food" => {
            // Half of a loaf or a block of cheese: the cut task glues two halves face to face
            // at x = 0 of the first (its +x face) and a blade separates them.
            let h = [r.random_range(0.018..0.024), r.random_range(0.025..0.032), r.random_range(0.018..0.024)];
            let c = colour(r, &[[0.85, 0.65, 0.35], [0.95, 0.85, 0.4], [0.75, 0.45, 0.3]]);
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![part("body", &["cut", "food"], vec![Geom::both(Prim::Box { half: h }, at(-h[0], 0.0, h[2]))], c, 600.0)],
                friction: 0.8,
                kind: BodyKind::Dynamic,
            }
        }
        "debris" => {
            // A crumb to sweep: a small irregular-ish box.
            let h = [r.random_range(0.006..0.009), r.random_range(0.006..0.009), r.random_range(0.005..0.007)];
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![part("crumb", &["debris"], vec![Geom::both(Prim::Box { half: h }, at(0.0, 0.0, h[2]))], colour(r, BRIGHT), 500.0)],
                friction: 0.5,
                kind: BodyKind::Dynamic,
            }
        }
        "goal" => {
            // Kick's goal: the zone with a low wall behind and at the sides (open towards -x,
            // where the ball comes from), which stops a rolling ball as a net does (a ball on
            // this table rolls on for many seconds).
            // Wider than sweep's zone: a can lying across the push is up to 12 cm long.
            let half = r.random_range(0.075..0.085);
            let (h, t) = (0.03, 0.006);
            let wall = |x: f64, y: f64, hx: f64, hy: f64| Geom::both(Prim::Box { half: [hx, hy, h / 2.0] }, at(x, y, h / 2.0));
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![
                    part("zone", &["goal"], vec![Geom::render_only(Prim::Box { half: [half, half, 0.001] }, at(0.0, 0.0, 0.001))], [0.25, 0.75, 0.3], 1.0),
                    part(
                        "wall",
                        &[],
                        vec![wall(half + t, 0.0, t, half + 2.0 * t), wall(0.0, half + t, half, t), wall(0.0, -half - t, half, t)],
                        [0.9, 0.9, 0.9],
                        500.0,
                    ),
                ],
                friction: 0.05,
                kind: BodyKind::Fixed,
            }
        }
        "goal_zone" => {
            let half = r.random_range(0.06..0.07);
            ObjectSpec {
                family: family.into(),
                name,
                parts: vec![part("zone", &["goal"], vec![Geom::render_only(Prim::Box { half: [half, half, 0.001] }, at(0.0, 0.0, 0.001))], [0.25, 0.75, 0.3], 1.0)],
                friction: 0.5,
                kind: BodyKind::Fixed,
            }
        }
        _ => return None,
    };
    Some(spec)
}
