//! Alignment: one flight's pose, rotor-speed and target streams put on the uniform grid, with the
//! derived velocities, Euler angles and body rates, and the in-flight filter (the choices are
//! in the parent module's doc).

use super::*;
use blackbird::frames::slerp;
use blackbird::RotorSpeeds;

pub(super) fn build_flight(
    dir: &Path,
    flight: &Flight,
    cfg: &DatasetConfig,
) -> Result<(FlightSummary, Vec<Segment>), DatasetError> {
    let too_short =
        |reason: String| DatasetError::TooShort { flight: flight.name.clone(), dir: dir.to_owned(), reason };
    let rpm = match &flight.rpm {
        Some(r) if !r.is_empty() => r,
        _ => return Err(DatasetError::NoRpm { flight: flight.name.clone(), dir: dir.to_owned() }),
    };
    let rpm_t: Vec<i64> = rpm.iter().map(|r| r.t_us + cfg.rpm_shift_us).collect();
    let rpm_v: Vec<[f64; 4]> = rpm.iter().map(|r| r.rpm.map(f64::from)).collect();
    // The targets as control channels (position, velocity, cos and sin of the heading).
    let targets = flight.targets.as_deref().unwrap_or_default();
    if cfg.control == ControlLayout::PositionTarget && targets.is_empty() {
        return Err(DatasetError::NoTargets { flight: flight.name.clone(), dir: dir.to_owned() });
    }
    let target_t: Vec<i64> = targets.iter().map(|t| t.t_us).collect();
    let target_v: Vec<[f64; 8]> = targets.iter().map(|t| TargetControl::from_target(t).to_array()).collect();
    let poses = &flight.poses;
    if poses.len() < 3 {
        return Err(too_short(format!("{} poses; at least 3 are needed for central differences", poses.len())));
    }

    // The grid: pose-stream start, only where rpm covers the whole step [t, t + dt].
    let t0 = poses[0].t_us;
    let t_end = poses[poses.len() - 1].t_us.min(rpm_t[rpm_t.len() - 1] - cfg.dt_us);
    let k_first = if rpm_t[0] > t0 { (rpm_t[0] - t0 + cfg.dt_us - 1) / cfg.dt_us } else { 0 };
    if t_end < t0 + k_first * cfg.dt_us {
        return Err(too_short(
            "the pose and rotor-rpm streams do not overlap in time; check that both files belong to the same flight"
                .into(),
        ));
    }
    let k_last = (t_end - t0) / cfg.dt_us;
    let n = (k_last - k_first + 1) as usize;

    // Poses on the grid, with a validity flag where the bracketing poses are close enough.
    let mut grid_poses = Vec::with_capacity(n);
    let mut valid = Vec::with_capacity(n);
    for k in 0..n {
        let t = t0 + (k_first + k as i64) * cfg.dt_us;
        let (pose, ok) = interpolate_pose(poses, t, cfg.max_pose_gap_us);
        grid_poses.push(pose);
        valid.push(ok);
    }
    // The loader already sign-aligned the source, and slerp between aligned neighbours keeps
    // the sign, so this normally changes nothing; it makes the guarantee hold here regardless.
    blackbird::align_quaternion_signs(&mut grid_poses);
    let velocities = blackbird::velocities_ned(&grid_poses);
    let rates = blackbird::body_rates(&grid_poses);

    let mut samples = Vec::with_capacity(n);
    let mut yaw_prev: Option<(f64, f64)> = None; // (wrapped, unwrapped)
    for k in 0..n {
        let p = &grid_poses[k];
        let euler = blackbird::frames::quat_to_euler(p.q_body_to_ned);
        let yaw_unwrapped = match yaw_prev {
            None => euler[2],
            Some((w, u)) => u + wrap_pi(euler[2] - w),
        };
        yaw_prev = Some((euler[2], yaw_unwrapped));
        let (a, b) = (p.t_us, p.t_us + cfg.dt_us);
        let rpm_avg = average(&rpm_v, &rpm_t, a, b);
        let target = covered(&target_t, a, b).then(|| TargetControl::from_array(average(&target_v, &target_t, a, b)));
        samples.push(Sample {
            t_us: p.t_us,
            position_ned: p.position_ned,
            velocity_ned: velocities[k],
            quaternion: p.q_body_to_ned,
            euler,
            yaw_unwrapped,
            body_rates: rates[k],
            rpm: RotorSpeeds(rpm_avg),
            target,
        });
    }
    // A step is usable when its pose was interpolated within a short gap, the neighbours used
    // by the central differences were too, every rotor is above the in-flight threshold, and
    // the step has the control its layout needs.
    let usable: Vec<bool> = (0..n)
        .map(|k| {
            let neighbours_ok = (k == 0 || valid[k - 1]) && (k + 1 == n || valid[k + 1]);
            let has_control = cfg.control == ControlLayout::RotorSpeeds || samples[k].target.is_some();
            valid[k] && neighbours_ok && has_control && samples[k].rpm.iter().all(|&r| r > cfg.min_rpm)
        })
        .collect();
    let in_flight_steps = usable.iter().filter(|&&u| u).count();
    let (first, last) = match (usable.iter().position(|&u| u), usable.iter().rposition(|&u| u)) {
        (Some(a), Some(b)) => (a, b),
        _ => {
            return Err(too_short(format!(
                "no step has all four rotors above {} rpm; the rotors never spin up in this recording",
                cfg.min_rpm
            )))
        }
    };

    // Split the in-flight span by time, with gaps between blocks.
    let span = last + 1 - first;
    let gaps = 2 * cfg.gap_steps;
    let need = gaps + 3 * 2;
    if span < need {
        return Err(too_short(format!(
            "the in-flight span is {span} steps of {} ms; with gaps of {} steps between the splits at least {need} are needed; pass a longer flight or lower the gap",
            cfg.dt_us as f64 / 1000.0,
            cfg.gap_steps
        )));
    }
    let usable_span = (span - gaps) as f64;
    let total: f64 = cfg.fractions.iter().sum();
    let n_train = ((cfg.fractions[0] / total) * usable_span).round() as usize;
    let n_val = ((cfg.fractions[1] / total) * usable_span).round() as usize;
    let train = (first, first + n_train);
    let val = (train.1 + cfg.gap_steps, train.1 + cfg.gap_steps + n_val);
    let test = (val.1 + cfg.gap_steps, last + 1);
    let ranges = [train, val, test];

    let mut segments = Vec::new();
    let mut split_steps = [0usize; 3];
    for (i, (split, &(a, b))) in Split::ALL.iter().zip(&ranges).enumerate() {
        let mut k = a;
        while k < b {
            if !usable[k] {
                k += 1;
                continue;
            }
            let start = k;
            while k < b && usable[k] {
                k += 1;
            }
            // a single step makes no transition; nothing can be learnt or evaluated from it
            if k - start >= 2 {
                split_steps[i] += k - start;
                segments.push(Segment {
                    flight: flight.name.clone(),
                    split: *split,
                    first_step: start,
                    samples: samples[start..k].to_vec(),
                });
            }
        }
    }
    if split_steps.contains(&0) {
        return Err(too_short(format!(
            "a split is empty (train/validation/test steps {split_steps:?}); the flight is too short or too broken up for a time split"
        )));
    }
    let summary = FlightSummary {
        name: flight.name.clone(),
        dir: dir.to_owned(),
        grid_steps: n,
        in_flight_steps,
        split_steps,
        split_ranges: ranges,
    };
    Ok((summary, segments))
}

/// Pose at `t_us` by linear interpolation of position and slerp of attitude between the
/// bracketing poses; the flag is false where those are more than `max_gap_us` apart.
fn interpolate_pose(poses: &[Pose], t_us: i64, max_gap_us: i64) -> (Pose, bool) {
    let j = poses.partition_point(|p| p.t_us <= t_us);
    if j == 0 {
        return (Pose { t_us, ..poses[0] }, false);
    }
    if j == poses.len() {
        let last = poses[j - 1];
        return (Pose { t_us, ..last }, last.t_us == t_us);
    }
    let (a, b) = (&poses[j - 1], &poses[j]);
    let span = b.t_us - a.t_us;
    let s = (t_us - a.t_us) as f64 / span as f64;
    let pos = [0, 1, 2].map(|i| a.position_ned[i] + s * (b.position_ned[i] - a.position_ned[i]));
    let q = slerp(a.q_body_to_ned, b.q_body_to_ned, s);
    (Pose { t_us, position_ned: pos, q_body_to_ned: q }, span <= max_gap_us)
}

/// Whether samples at `t` bracket `[a, b]`, each side within [`MAX_TARGET_GAP_US`].
fn covered(t: &[i64], a: i64, b: i64) -> bool {
    let before = t.partition_point(|&x| x <= a);
    let after = t.partition_point(|&x| x < b);
    before > 0 && after < t.len() && a - t[before - 1] <= MAX_TARGET_GAP_US && t[after] - b <= MAX_TARGET_GAP_US
}

/// Time average over `[a, b]` of the piecewise-linear interpolant of the samples `v` at `t`
/// (held constant beyond the first and last sample; the grid keeps `[a, b]` inside the rpm
/// stream, and [`covered`] inside the targets').
fn average<const N: usize>(v: &[[f64; N]], t: &[i64], a: i64, b: i64) -> [f64; N] {
    let value = |tq: i64| -> [f64; N] {
        let j = t.partition_point(|&x| x <= tq);
        if j == 0 {
            return v[0];
        }
        if j == t.len() {
            return v[j - 1];
        }
        let (ta, tb) = (t[j - 1], t[j]);
        let s = if tb > ta { (tq - ta) as f64 / (tb - ta) as f64 } else { 0.0 };
        let (ra, rb) = (v[j - 1], v[j]);
        std::array::from_fn(|i| ra[i] + s * (rb[i] - ra[i]))
    };
    // breakpoints: the ends and every sample strictly inside; the interpolant is linear between
    // consecutive breakpoints, so the trapezoid rule is exact
    let mut knots = vec![a];
    let lo = t.partition_point(|&x| x <= a);
    let hi = t.partition_point(|&x| x < b);
    knots.extend_from_slice(&t[lo..hi.max(lo)]);
    knots.push(b);
    let mut acc = [0.0; N];
    let mut prev = value(knots[0]);
    for w in knots.windows(2) {
        let next = value(w[1]);
        let h = (w[1] - w[0]) as f64;
        for i in 0..N {
            acc[i] += 0.5 * h * (prev[i] + next[i]);
        }
        prev = next;
    }
    let len = (b - a) as f64;
    acc.map(|v| v / len)
}

#[cfg(test)]
mod tests {
    use super::*;
    use blackbird::frames::euler_to_quat;

    #[test]
    fn rpm_average_of_linear_signal_is_its_midpoint_value() {
        // samples at irregular times of r(t) = 1000 + t/10 (t in µs): the average over any
        // interval inside is the value at its midpoint
        let ts = [0i64, 4_000, 9_500, 15_000, 21_000, 26_000];
        let rpm: Vec<[f64; 4]> = ts.iter().map(|&t| [1000.0 + t as f64 / 10.0; 4]).collect();
        let avg = average(&rpm, &ts, 3_000, 13_000);
        assert!((avg[0] - (1000.0 + 8_000.0 / 10.0)).abs() < 1e-9, "{avg:?}");
    }

    #[test]
    fn slerp_halfway_and_wrap() {
        let a = euler_to_quat([0.0, 0.0, 0.0]);
        let b = euler_to_quat([0.0, 0.0, 1.0]);
        let m = slerp(a, b.map(|c| -c), 0.5);
        assert!((blackbird::frames::quat_to_euler(m)[2] - 0.5).abs() < 1e-12);
        // 3π is π or -π depending on rounding; either is the same angle
        assert!((wrap_pi(3.0 * std::f64::consts::PI).abs() - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-7.0) - (-7.0 + 2.0 * std::f64::consts::PI)).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-15);
    }
}
