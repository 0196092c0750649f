//! Symmetry augmentation: the flights moved to other places and headings.
//!
//! Away from walls and the ground, a multirotor's dynamics do not depend on where it is in
//! the horizontal plane nor on which way it points: gravity is along the down axis, and the
//! rotors act in the body frame. An identification flight of a few minutes visits a few
//! places at a few headings, and a model that sees only those learns them as if they
//! mattered (a model of the embedded vehicle trained on one 158 s flight reconstructed its
//! training states to 9 cm and the held-out ones, at other places and headings, to 80 cm).
//! Training on every window moved by a random [`Symmetry`] teaches the model the invariance
//! instead.
//!
//! A [`Symmetry`] turns the whole window by one heading about the down axis and then moves
//! it horizontally, so that it starts at a point drawn uniformly over the horizontal extent
//! of the training positions ([`Area`]). Heights, body rates and rotor speeds are unchanged:
//! heights matter near the ground, and body-frame quantities do not turn. A position target
//! (the control of a model under the vehicle's controller) moves with the vehicle.

use super::{Sample, TargetControl};
use blackbird::frames::{quat_mul, wrap_pi};
use rand::Rng;

/// A horizontal rectangle [m]: north and east bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Area {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl Area {
    /// The horizontal extent of `samples`' positions; `None` without samples.
    pub fn of<'a>(samples: impl IntoIterator<Item = &'a Sample>) -> Option<Area> {
        samples.into_iter().fold(None, |area, s| {
            let p = [s.position_ned[0], s.position_ned[1]];
            Some(match area {
                None => Area { min: p, max: p },
                Some(a) => Area {
                    min: [a.min[0].min(p[0]), a.min[1].min(p[1])],
                    max: [a.max[0].max(p[0]), a.max[1].max(p[1])],
                },
            })
        })
    }
}

/// A turn by `yaw` [rad] about the down axis through the origin, then a horizontal move by
/// `shift` [m, north and east].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Symmetry {
    pub yaw: f64,
    pub shift: [f64; 2],
}

impl Symmetry {
    /// A heading drawn uniformly, and the move that then puts `start` at a point drawn
    /// uniformly over `area`.
    pub fn draw(rng: &mut impl Rng, start: &Sample, area: &Area) -> Symmetry {
        let yaw = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        let target = [0, 1].map(|i| {
            if area.max[i] > area.min[i] {
                rng.random_range(area.min[i]..=area.max[i])
            } else {
                area.min[i]
            }
        });
        let turned = turn(yaw, [start.position_ned[0], start.position_ned[1]]);
        Symmetry { yaw, shift: [target[0] - turned[0], target[1] - turned[1]] }
    }

    /// `s` as it would be had the flight been flown turned and moved by `self`.
    pub fn apply(&self, s: &Sample) -> Sample {
        let p = turn(self.yaw, [s.position_ned[0], s.position_ned[1]]);
        let v = turn(self.yaw, [s.velocity_ned[0], s.velocity_ned[1]]);
        let (half_s, half_c) = (0.5 * self.yaw).sin_cos();
        let mut out = *s;
        out.position_ned = [p[0] + self.shift[0], p[1] + self.shift[1], s.position_ned[2]];
        out.velocity_ned = [v[0], v[1], s.velocity_ned[2]];
        // body FRD -> NED: the turn acts on the NED side, so it multiplies from the left.
        out.quaternion = quat_mul([half_c, 0.0, 0.0, half_s], s.quaternion);
        out.euler[2] = wrap_pi(s.euler[2] + self.yaw);
        out.yaw_unwrapped = s.yaw_unwrapped + self.yaw;
        out.target = s.target.map(|t| {
            let p = turn(self.yaw, [t.position_ned[0], t.position_ned[1]]);
            let v = turn(self.yaw, [t.velocity_ned[0], t.velocity_ned[1]]);
            TargetControl {
                position_ned: [p[0] + self.shift[0], p[1] + self.shift[1], t.position_ned[2]],
                velocity_ned: [v[0], v[1], t.velocity_ned[2]],
                heading: turn(self.yaw, t.heading),
            }
        });
        out
    }
}

/// `v` turned by `yaw` about the down axis (north towards east for a positive yaw).
fn turn(yaw: f64, v: [f64; 2]) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use blackbird::frames::{euler_to_quat, quat_rotate, quat_to_euler};
    use rand::SeedableRng;

    fn sample() -> Sample {
        let euler = [0.2, -0.1, 0.7];
        Sample {
            t_us: 0,
            position_ned: [1.0, -2.0, -1.5],
            velocity_ned: [0.5, 1.0, -0.2],
            quaternion: euler_to_quat(euler),
            euler,
            yaw_unwrapped: 0.7 + 2.0 * std::f64::consts::PI,
            body_rates: [0.1, 0.2, 0.3],
            rpm: blackbird::RotorSpeeds([1.0, 2.0, 3.0, 4.0]),
            target: Some(TargetControl {
                position_ned: [2.0, -1.0, -1.8],
                velocity_ned: [0.3, -0.4, 0.1],
                heading: [0.6f64.cos(), 0.6f64.sin()],
            }),
        }
    }

    #[test]
    fn a_position_target_moves_with_the_vehicle() {
        let s = sample();
        let sym = Symmetry { yaw: -2.3, shift: [1.0, 5.0] };
        let t = sym.apply(&s);
        let (a, b) = (s.target.unwrap(), t.target.unwrap());
        // The target's offset from the vehicle, and its velocity, turn by the heading; the
        // distance and the height stay.
        let offset = |x: &Sample, g: &TargetControl| [0, 1, 2].map(|i| g.position_ned[i] - x.position_ned[i]);
        let (da, db) = (offset(&s, &a), offset(&t, &b));
        let heading = |v: [f64; 3]| v[1].atan2(v[0]);
        let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((wrap_pi(heading(db) - heading(da)) + 2.3).abs() < 1e-12);
        assert!((norm(db) - norm(da)).abs() < 1e-12 && (db[2] - da[2]).abs() < 1e-12);
        assert!((wrap_pi(heading(b.velocity_ned) - heading(a.velocity_ned)) + 2.3).abs() < 1e-12);
        assert!((b.heading[1].atan2(b.heading[0]) - wrap_pi(0.6 - 2.3)).abs() < 1e-12);
    }

    #[test]
    fn a_turn_keeps_the_body_frame_quantities_and_turns_the_rest_together() {
        let s = sample();
        let sym = Symmetry { yaw: 1.1, shift: [3.0, -4.0] };
        let t = sym.apply(&s);
        // The body's thrust axis turns with the velocity: both by the same heading.
        let down = |q| quat_rotate(q, [0.0, 0.0, -1.0]);
        let (a, b) = (down(s.quaternion), down(t.quaternion));
        let heading = |v: [f64; 3]| v[1].atan2(v[0]);
        assert!((wrap_pi(heading(b) - heading(a)) - 1.1).abs() < 1e-12);
        assert!((wrap_pi(heading(t.velocity_ned) - heading(s.velocity_ned)) - 1.1).abs() < 1e-12);
        assert!((a[2] - b[2]).abs() < 1e-12, "the tilt is unchanged");
        let e = quat_to_euler(t.quaternion);
        assert!((e[0] - 0.2).abs() < 1e-12 && (e[1] + 0.1).abs() < 1e-12);
        assert!((wrap_pi(e[2] - t.euler[2])).abs() < 1e-12, "euler yaw agrees with the quaternion");
        assert!((t.yaw_unwrapped - s.yaw_unwrapped - 1.1).abs() < 1e-12);
        assert_eq!((t.body_rates, t.rpm, t.position_ned[2], t.velocity_ned[2]), (s.body_rates, s.rpm, -1.5, -0.2));
        let speed = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>();
        assert!((speed(t.velocity_ned) - speed(s.velocity_ned)).abs() < 1e-12);
    }

    #[test]
    fn a_drawn_symmetry_starts_the_window_inside_the_area() {
        let area = Area { min: [-3.0, 1.0], max: [2.0, 1.5] };
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let s = sample();
        for _ in 0..200 {
            let p = Symmetry::draw(&mut rng, &s, &area).apply(&s).position_ned;
            assert!((-3.0..=2.0).contains(&p[0]) && (1.0..=1.5).contains(&p[1]), "{p:?}");
        }
        let flat = Area { min: [0.5, 0.5], max: [0.5, 0.5] };
        let p = Symmetry::draw(&mut rng, &s, &flat).apply(&s).position_ned;
        assert!((p[0] - 0.5).abs() < 1e-12 && (p[1] - 0.5).abs() < 1e-12);
    }
}
