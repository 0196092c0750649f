//! The stop when the vehicle leaves the flow tube, checked before it is commanded. Pure.
//!
//! A hold at the vehicle's position makes it brake straight ahead along its velocity, and at
//! speed that carries it a braking distance on, through whatever lies there (a hold at
//! 2.5 m/s once carried a vehicle through a pillar). The plan's own path is the one the
//! validator checked, so the other way to stop is along it ([`StopAlong`]): the plan's
//! reference slowed to rest at the braking rate. Both are predicted and their clearances
//! compared, and the one that keeps further from the obstacles is flown:
//! - in place: the straight line from the vehicle along its velocity, the braking distance
//!   `v^2 / (2 a)` long;
//! - along the plan: the reference's points from now to where the stop ends, less the
//!   vehicle's distance from the reference now (it is pulled back onto the path as it slows).
//!
//! `a` is [`BRAKING_MPS2`], a deceleration every multirotor this station flies reaches.

use laplass::reference::{Reference, StopAlong};
use serde::Serialize;

/// The deceleration a stop is predicted with, and the stop along the plan slows at [m/s²].
pub const BRAKING_MPS2: f64 = 2.0;
/// The shortest stop along the plan [s]: a vehicle nearly at rest still gets a smooth one.
const MIN_BRAKE_S: f64 = 0.3;
/// Points each predicted stop is checked at.
const CHECKS: usize = 25;

/// How the vehicle is stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopKind {
    /// Along the plan's path, slowed to rest.
    AlongPlan,
    /// Held where it is (it brakes straight ahead).
    InPlace,
}

/// The stop chosen, with both predictions' clearances [m] for the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stop {
    pub kind: StopKind,
    /// Where the vehicle comes to rest (NED).
    pub at: [f64; 3],
    pub along_plan_clearance_m: f64,
    pub in_place_clearance_m: f64,
    /// The stop along the plan, when that is the one flown.
    #[serde(skip)]
    pub along: Option<StopAlong>,
}

/// The stop for a vehicle at `p` moving at `v`, `t_s` seconds into `reference`, with
/// `clearance` the signed distance of a point to the nearest obstacle.
pub fn choose(reference: &Reference, t_s: f64, p: [f64; 3], v: [f64; 3], clearance: impl Fn([f64; 3]) -> f64) -> Stop {
    let norm = |x: [f64; 3]| x.iter().map(|c| c * c).sum::<f64>().sqrt();
    let speed = norm(v);
    let reach = speed * speed / (2.0 * BRAKING_MPS2);
    let in_place = (0..=CHECKS)
        .map(|i| {
            let s = reach * i as f64 / CHECKS as f64 / speed.max(1e-9);
            clearance(std::array::from_fn(|k| p[k] + v[k] * s))
        })
        .fold(f64::INFINITY, f64::min);
    let now = reference.at(t_s);
    let brake_s = (norm(now.v).max(speed) / BRAKING_MPS2).max(MIN_BRAKE_S);
    let along = StopAlong { t0: t_s, brake_s };
    let offset = norm(std::array::from_fn(|k| p[k] - now.p[k]));
    let along_plan = (0..=CHECKS)
        .map(|i| clearance(along.at(reference, t_s + along.brake_s * i as f64 / CHECKS as f64).p))
        .fold(f64::INFINITY, f64::min)
        - offset;
    if along_plan >= in_place {
        Stop {
            kind: StopKind::AlongPlan,
            at: along.at(reference, t_s + along.brake_s).p,
            along_plan_clearance_m: along_plan,
            in_place_clearance_m: in_place,
            along: Some(along),
        }
    } else {
        Stop {
            kind: StopKind::InPlace,
            at: p,
            along_plan_clearance_m: along_plan,
            in_place_clearance_m: in_place,
            along: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use laplass_problem::obstacle::Ellipsoid;
    use nalgebra::DVector;

    /// A plan north along y = 0 at 2.5 m/s that turns east before a pillar at (2, 0).
    fn turning() -> Reference {
        let mut knots: Vec<[f64; 3]> = (0..=6).map(|k| [0.25 * k as f64, 0.0, -1.5]).collect();
        knots.extend((1..=10).map(|k| [1.5 + 0.1 * k as f64, 0.25 * k as f64, -1.5]));
        Reference::new(knots, 0.1, [2.5, 0.0, 0.0])
    }

    fn pillar() -> Ellipsoid {
        Ellipsoid::from_semi_axes(DVector::from_vec(vec![2.2, 0.0]), &[0.3, 0.3], &nalgebra::DMatrix::identity(2, 2))
    }

    fn clearance(p: [f64; 3]) -> f64 {
        pillar().signed_distance(&DVector::from_column_slice(&p[..2]))
    }

    #[test]
    fn at_speed_before_a_pillar_it_stops_along_the_plan() {
        // At 0.4 s: 1 m north at 2.5 m/s, heading for the pillar 1.2 m ahead (0.9 from its
        // edge); braking straight ahead takes 1.56 m and would end inside it.
        let r = turning();
        let s = choose(&r, 0.4, [1.0, 0.0, -1.5], [2.5, 0.0, 0.0], clearance);
        assert!(s.in_place_clearance_m < 0.0, "{s:?}");
        assert!(s.along_plan_clearance_m > 0.0, "{s:?}");
        assert_eq!(s.kind, StopKind::AlongPlan);
        let along = s.along.unwrap();
        assert!((along.brake_s - 1.25).abs() < 1e-9, "{along:?}");
        // It comes to rest on the path, clear of the pillar.
        assert!(clearance(s.at) > 0.0, "{s:?}");
    }

    #[test]
    fn far_off_the_path_and_slow_it_holds_in_place() {
        // Slow, 0.6 m east of the path with nothing ahead of it: the path's clearance less the
        // offset is the smaller.
        let s = choose(&turning(), 0.4, [1.0, 0.6, -1.5], [0.0, 0.2, 0.0], clearance);
        assert_eq!(s.kind, StopKind::InPlace, "{s:?}");
        assert_eq!(s.at, [1.0, 0.6, -1.5]);
        assert!(s.along.is_none());
    }
}
