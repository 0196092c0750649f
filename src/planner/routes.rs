//! Route choice: the distinct ways past the obstacles.
//!
//! Generate and test with a convex planner is local: the first candidate fixes the side of
//! each obstacle the path passes on, and safety constraints only push it further that way.
//! So the planner is started once per route: for every obstacle the obstacle-free path
//! crosses or passes within [`RouteSettings::clearance`] of, a side (left or right of the
//! path's direction there, in the horizontal plane), enforced by a *route constraint*: at the
//! step where the free path comes nearest the obstacle, the nominal position lies beyond the
//! obstacle's tangent plane on that side. A route constraint is a [`SafetyConstraint`] with
//! no offset from the obstacle ([`Construction::Route`]), so the generators take it as they
//! take the validator's, and refinement's scaling leaves it where it is.
//!
//! # How the number of routes is bounded
//!
//! `k` obstacles that matter give `2^k` side choices. At most [`MAX_CHOICES`] obstacles
//! (the nearest the free path) get a choice, a side whose waypoint (beside the obstacle,
//! `clearance` out or halfway to the next obstacle) is outside the state bounds is not
//! offered, and the choices are ranked by the length of the polyline from the start through their
//! waypoints to the goal, those whose polyline runs through an obstacle last (threading
//! between two obstacles that touch, say), except that the two routes round every obstacle on
//! one side come right after the shortest. The planner takes them in batches, prunes by cost,
//! and stops after the first batch with a safe plan, at most [`super::ROUTE_BATCHES`] batches
//! (see [`super::generate_and_test_routes`]): planning costs at most that many batches of
//! single starts however many obstacles there are, and usually far less.

use crate::validator::{Construction, SafetyConstraint};
use laplass_problem::obstacle::Ellipsoid;
use nalgebra::DVector;

/// Obstacles that get a side choice, at most (the nearest the free path): `2^10` polylines
/// are cheap to rank, and the planner tries only the best `max_routes` anyway.
pub const MAX_CHOICES: usize = 10;

/// A route's waypoint lies this share of the clearance beside its obstacle: a first guess
/// far out settles sequential convexification into a wide detour. On `laplass bench dubins`
/// (50 trials) the median cost was 12.09 at 0, 11.27 at 0.1, 11.52 at 0.25, 12.74 at 0.5,
/// and a third dearer at 1.
const WAYPOINT_SHARE: f64 = 0.1;

/// How routes are chosen (the mission's `planner.routes` and `planner.route_clearance`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouteSettings {
    /// Routes to return, at most; 1 is the paper's single start (the free route).
    pub max_routes: usize,
    /// An obstacle the free path passes within this distance [position units] of gets a side
    /// choice; a route's waypoints lie this far beside the obstacles.
    pub clearance: f64,
}

/// Which side of the path's direction an obstacle is passed on (in the horizontal plane:
/// left is anticlockwise from the direction of travel seen from `+z`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

/// One obstacle's part of a route.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Passage {
    pub obstacle: usize,
    /// The step the route constraint applies at: where the free path is nearest the obstacle.
    pub step: usize,
    pub side: Side,
}

/// A way past the obstacles that matter.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pub passages: Vec<Passage>,
    /// One route constraint per passage.
    pub constraints: Vec<SafetyConstraint>,
    /// The start, a point beside each obstacle passed (in the order the free path meets
    /// them), and the free path's end: a first guess for a generator that wants one.
    pub waypoints: Vec<DVector<f64>>,
    /// Length of the waypoints' polyline.
    pub length: f64,
    /// Whether that polyline runs through an obstacle.
    pub blocked: bool,
}

impl Route {
    /// The route of the free path itself: no choice made.
    pub fn free(path: &[DVector<f64>]) -> Self {
        let ends = vec![path[0].clone(), path[path.len() - 1].clone()];
        Route {
            passages: Vec::new(),
            constraints: Vec::new(),
            length: polyline_length(&ends),
            waypoints: ends,
            blocked: false,
        }
    }
}

/// The routes past `obstacles` of the obstacle-free nominal positions `path` (`0..=T`),
/// best first (see the module docs), at most `settings.max_routes`. With `max_routes` 1, or
/// no obstacle near the path, the free route alone.
pub fn routes(
    path: &[DVector<f64>],
    obstacles: &[Ellipsoid],
    bounds: (&[f64], &[f64]),
    settings: &RouteSettings,
) -> Vec<Route> {
    let free = Route::free(path);
    if settings.max_routes <= 1 || path.len() < 2 {
        return vec![free];
    }
    let mut near: Vec<(usize, usize, f64)> = obstacles
        .iter()
        .enumerate()
        .filter_map(|(k, o)| {
            let (step, distance) =
                (1..path.len()).map(|t| (t, o.signed_distance(&path[t]))).min_by(|a, b| a.1.total_cmp(&b.1))?;
            (distance < settings.clearance).then_some((k, step, distance))
        })
        .collect();
    near.sort_by(|a, b| a.2.total_cmp(&b.2));
    near.truncate(MAX_CHOICES);
    // The sides each obstacle may be passed on, with their route constraint and how far
    // beside the tangent point the waypoint lies.
    let choices: Vec<Vec<(Passage, SafetyConstraint, f64)>> = near
        .iter()
        .map(|&(k, step, _)| {
            let across = across(path, step);
            [Side::Left, Side::Right]
                .into_iter()
                .filter_map(|side| {
                    let normal = if side == Side::Left { across.clone() } else { -&across };
                    let tangent = support_point(&obstacles[k], &normal);
                    let out = beside(&tangent, &normal, obstacles, WAYPOINT_SHARE * settings.clearance);
                    inside(&(&tangent + &normal * out), bounds).then(|| {
                        let constraint = SafetyConstraint {
                            step,
                            obstacle: k,
                            normal: normal.clone(),
                            point: tangent.clone(),
                            boundary_point: tangent,
                            beta: 0.0,
                            construction: Construction::Route,
                        };
                        (Passage { obstacle: k, step, side }, constraint, out)
                    })
                })
                .collect::<Vec<_>>()
        })
        .filter(|sides| !sides.is_empty())
        .collect();
    if choices.is_empty() {
        return vec![free];
    }
    let end = path[path.len() - 1].clone();
    // Route constraints this many steps apart or fewer may form a channel together.
    let window = (path.len() / 5).max(2);
    let mut all: Vec<Route> = Vec::new();
    let combinations: usize = choices.iter().map(Vec::len).product();
    for mut index in 0..combinations {
        let mut picked: Vec<&(Passage, SafetyConstraint, f64)> = choices
            .iter()
            .map(|sides| {
                let pick = &sides[index % sides.len()];
                index /= sides.len();
                pick
            })
            .collect();
        picked.sort_by_key(|(p, _, _)| p.step);
        let mut waypoints = vec![path[0].clone()];
        let mut open = true;
        for (p, c, out) in &picked {
            // The other route constraints near this step that face this one bound a
            // channel along its normal: the waypoint goes no farther than its middle.
            let mut out = *out;
            for (q, other, _) in &picked {
                let facing = other.normal.dot(&c.normal);
                if q.obstacle != p.obstacle && q.step.abs_diff(p.step) <= window && facing < -1e-9 {
                    let width = (other.normal.dot(&c.point) - other.offset()) / -facing;
                    open &= width >= 0.0;
                    out = out.min(0.5 * width.max(0.0));
                }
            }
            let w = push_out(&c.point + &c.normal * out, &c.normal, obstacles, settings.clearance);
            open &= inside(&w, bounds);
            waypoints.push(w);
        }
        waypoints.push(end.clone());
        all.push(Route {
            passages: picked.iter().map(|(p, _, _)| p.clone()).collect(),
            constraints: picked.iter().map(|(_, c, _)| c.clone()).collect(),
            length: polyline_length(&waypoints),
            blocked: !open || crosses(&waypoints, obstacles),
            waypoints,
        });
    }
    all.sort_by(|a, b| a.blocked.cmp(&b.blocked).then(a.length.total_cmp(&b.length)));
    // The two routes round every obstacle on one side come right after the shortest: no gap
    // between obstacles too narrow for the flow tube can close them, so among many
    // obstacles they are often the only safe ones, and the longest by polyline.
    for side in [Side::Left, Side::Right] {
        if let Some(i) = all.iter().position(|r| r.passages.iter().all(|p| p.side == side)) {
            let round = all.remove(i);
            all.insert(i.min(1), round);
        }
    }
    all.truncate(settings.max_routes);
    all
}

/// Whether `p` lies inside the box `bounds`.
fn inside(p: &DVector<f64>, bounds: (&[f64], &[f64])) -> bool {
    p.iter().zip(bounds.0.iter().zip(bounds.1)).all(|(v, (lo, hi))| v >= lo && v <= hi)
}

/// How far out along `normal` from an obstacle's tangent point its waypoint lies:
/// `clearance`, or halfway to the next obstacle that way when that is nearer (the middle of
/// a gap).
fn beside(tangent: &DVector<f64>, normal: &DVector<f64>, obstacles: &[Ellipsoid], clearance: f64) -> f64 {
    // The obstacle the tangent point is on touches the ray at 0: only entries beyond it count.
    let touching = 1e-9 * (1.0 + tangent.norm());
    let gap = obstacles
        .iter()
        .filter_map(|o| o.line_crossings(tangent, normal))
        .filter(|&(entry, _)| entry > touching)
        .map(|(entry, _)| entry)
        .fold(f64::INFINITY, f64::min);
    clearance.min(0.5 * gap)
}

/// `w` moved along `normal` until it is `clearance` out of every obstacle it lies in: the
/// waypoint beside one obstacle may lie in its neighbour, which the route then passes on
/// the same side.
fn push_out(mut w: DVector<f64>, normal: &DVector<f64>, obstacles: &[Ellipsoid], clearance: f64) -> DVector<f64> {
    for _ in 0..obstacles.len() {
        let Some((_, exit)) = obstacles.iter().filter(|o| o.contains(&w)).find_map(|o| o.line_crossings(&w, normal))
        else {
            break;
        };
        w += normal * (exit + clearance);
    }
    w
}

/// The unit vector across the path at `step`, to its left: the horizontal direction of
/// travel (from the neighbouring steps) turned a quarter anticlockwise. Where the path does
/// not move horizontally there, the direction from its start to its end stands in.
fn across(path: &[DVector<f64>], step: usize) -> DVector<f64> {
    let horizontal = |a: &DVector<f64>, b: &DVector<f64>| [b[0] - a[0], b[1] - a[1]];
    let (before, after) = (step.saturating_sub(1), (step + 1).min(path.len() - 1));
    let mut d = horizontal(&path[before], &path[after]);
    if d[0].hypot(d[1]) < 1e-9 {
        d = horizontal(&path[0], &path[path.len() - 1]);
    }
    if d[0].hypot(d[1]) < 1e-9 {
        d = [1.0, 0.0];
    }
    let mut n = DVector::zeros(path[0].len());
    let norm = d[0].hypot(d[1]);
    n[0] = -d[1] / norm;
    n[1] = d[0] / norm;
    n
}

/// The obstacle's boundary point farthest along the unit vector `n`, where its outward
/// normal is `n`: `c + E^-1 n / sqrt(n^T E^-1 n)`.
fn support_point(o: &Ellipsoid, n: &DVector<f64>) -> DVector<f64> {
    let inverse = o.shape.clone().try_inverse().expect("an obstacle's shape matrix is positive definite");
    let e = &inverse * n;
    &o.center + &e / n.dot(&e).sqrt()
}

fn polyline_length(points: &[DVector<f64>]) -> f64 {
    points.windows(2).map(|w| (&w[1] - &w[0]).norm()).sum()
}

/// Whether the polyline through `points` runs through the core of an obstacle (the
/// obstacle shrunk to 80 % of its size: a route's segments may graze the obstacles it
/// passes, which the planner then keeps clear of).
fn crosses(points: &[DVector<f64>], obstacles: &[Ellipsoid]) -> bool {
    const SAMPLES: usize = 32;
    points.windows(2).any(|w| {
        (0..=SAMPLES).any(|i| {
            let p = &w[0] + (&w[1] - &w[0]) * (i as f64 / SAMPLES as f64);
            obstacles.iter().any(|o| o.level(&p) < 0.64)
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(from: [f64; 2], to: [f64; 2], steps: usize) -> Vec<DVector<f64>> {
        (0..=steps)
            .map(|t| {
                let s = t as f64 / steps as f64;
                DVector::from_vec(vec![from[0] + s * (to[0] - from[0]), from[1] + s * (to[1] - from[1])])
            })
            .collect()
    }

    const BOUNDS: ([f64; 2], [f64; 2]) = ([-5.0, -5.0], [5.0, 5.0]);
    const SETTINGS: RouteSettings = RouteSettings { max_routes: 16, clearance: 0.2 };

    #[test]
    fn one_obstacle_on_the_path_gives_two_routes_whose_constraints_clear_it_on_either_side() {
        let path = straight([0.0, 0.0], [2.0, 0.0], 20);
        let obstacles = [Ellipsoid::planar([1.0, 0.05], [0.2, 0.3], 0.0)];
        let found = routes(&path, &obstacles, (&BOUNDS.0, &BOUNDS.1), &SETTINGS);
        assert_eq!(found.len(), 2);
        // The obstacle sits a little left of the path: passing right is shorter.
        assert_eq!(found[0].passages[0].side, Side::Right);
        assert_eq!(found[1].passages[0].side, Side::Left);
        for r in &found {
            let c = &r.constraints[0];
            assert_eq!(c.step, 10);
            // The tangent point lies on the boundary, and no obstacle point satisfies the
            // constraint strictly: the half-space is beyond the obstacle.
            assert!((obstacles[0].level(&c.point) - 1.0).abs() < 1e-9);
            assert!(!c.is_satisfied_by(&obstacles[0].center));
            assert!((c.offset().abs() - if r.passages[0].side == Side::Left { 0.35 } else { 0.25 }).abs() < 1e-9);
        }
    }

    #[test]
    fn far_obstacles_give_no_choice_and_one_route_is_the_papers_single_start() {
        let path = straight([0.0, 0.0], [2.0, 0.0], 20);
        let far = [Ellipsoid::planar([1.0, 1.0], [0.2, 0.2], 0.0)];
        let found = routes(&path, &far, (&BOUNDS.0, &BOUNDS.1), &SETTINGS);
        assert_eq!(found, vec![Route::free(&path)]);
        let near = [Ellipsoid::planar([1.0, 0.0], [0.2, 0.2], 0.0)];
        let single = RouteSettings { max_routes: 1, ..SETTINGS };
        assert_eq!(routes(&path, &near, (&BOUNDS.0, &BOUNDS.1), &single), vec![Route::free(&path)]);
    }

    #[test]
    fn a_side_outside_the_bounds_is_not_offered_and_the_routes_are_capped() {
        let path = straight([0.0, 0.0], [2.0, 0.0], 20);
        let obstacles = [Ellipsoid::planar([1.0, 0.0], [0.2, 0.2], 0.0)];
        // The right side's waypoint, a tenth of the clearance beside the obstacle, at -0.22.
        let narrow = routes(&path, &obstacles, (&[-5.0, -0.21], &[5.0, 5.0]), &SETTINGS);
        assert_eq!(narrow.len(), 1);
        assert_eq!(narrow[0].passages[0].side, Side::Left);
        // Three obstacles in a row: eight routes, of which the cap keeps three.
        let row: Vec<Ellipsoid> =
            (0..3).map(|i| Ellipsoid::planar([0.5 + 0.5 * i as f64, 0.0], [0.1, 0.1], 0.0)).collect();
        assert_eq!(routes(&path, &row, (&BOUNDS.0, &BOUNDS.1), &SETTINGS).len(), 8);
        let capped = RouteSettings { max_routes: 3, ..SETTINGS };
        assert_eq!(routes(&path, &row, (&BOUNDS.0, &BOUNDS.1), &capped).len(), 3);
    }

    #[test]
    fn threading_between_touching_obstacles_is_ranked_last() {
        // Two discs side by side across the path, touching: the routes between them (left of
        // one, right of the other) run through them and come after both routes round.
        let path = straight([0.0, 0.0], [2.0, 0.0], 20);
        let obstacles =
            [Ellipsoid::planar([1.0, 0.2], [0.2, 0.2], 0.0), Ellipsoid::planar([1.0, -0.2], [0.2, 0.2], 0.0)];
        let found = routes(&path, &obstacles, (&BOUNDS.0, &BOUNDS.1), &SETTINGS);
        assert_eq!(found.len(), 4);
        for r in &found[..2] {
            assert!(!r.blocked);
            assert_eq!(r.passages[0].side, r.passages[1].side, "{:?}", r.passages);
        }
        assert!(found[2].blocked && found[3].blocked);
    }
}
