//! Mission files: the paper's benchmark loads with the right values, the obstacle forms
//! agree, and every kind of bad file is rejected with its file, line and field.

use laplass_problem::mission::{self, AxisBox, MissionError, ModelSpec};
use laplass_problem::obstacle::Ellipsoid;
use laplass_problem::settings::RiskMethod;
use nalgebra::DVector;
use std::path::{Path, PathBuf};

/// A path relative to the workspace root, where `missions/` and `models/` are.
fn repo(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(relative)
}

#[test]
#[allow(clippy::approx_constant, reason = "3.14159 is the file's heading bound, not pi")]
fn paper_dubins_mission_loads_with_its_values() {
    let path = repo("missions/dubins.yaml");
    let m = mission::load(&path).unwrap();
    assert_eq!(m.name, "dubins-paper");
    assert_eq!(m.origin, path.display().to_string());
    assert_eq!(m.model, ModelSpec::Dubins { dt: 0.1, noise_v: (-0.1, 0.1), noise_theta: (-0.1, 0.1) });
    assert_eq!((m.model.state_dim(), m.model.control_dim()), (2, 2));
    assert_eq!(m.model.position_indices(), &[0, 1]);
    assert_eq!(m.start.mean, vec![0.0, 0.0]);
    assert_eq!(m.start.uniform_halfwidth, vec![0.1, 0.1]);
    assert_eq!(m.goal.aabb, AxisBox { min: vec![0.95, 0.45], max: vec![1.05, 0.55] });
    assert!(m.goal.region.contains(&DVector::from_vec(vec![1.0, 0.5])));
    assert!(!m.goal.region.contains(&DVector::from_vec(vec![1.0, 0.6])));
    assert!(!m.goal.region.contains(&DVector::from_vec(vec![0.9, 0.5])));
    assert_eq!(m.horizon, 20);
    assert_eq!(m.risk_bound, 0.1);
    assert_eq!(m.obstacles.len(), 2);
    assert_eq!(m.obstacles[0].name, None);
    assert_eq!(m.obstacles[0].ellipsoid, Ellipsoid::planar([0.5, 0.25], [0.12, 0.06], 26.57f64.to_radians()));
    assert_eq!(m.obstacles[1].ellipsoid, Ellipsoid::planar([0.62, 0.48], [0.08, 0.08], 0.0));
    assert_eq!(m.state_bounds, AxisBox { min: vec![-0.5, -0.5], max: vec![1.5, 1.0] });
    assert_eq!(m.control_bounds, AxisBox { min: vec![0.0, -3.14159], max: vec![2.0, 3.14159] });
    assert_eq!(m.control_weights, vec![1.0, 1.0]);
    let p = m.planner;
    assert_eq!((p.samples, p.beta0, p.max_iterations), (10_000, 4.6, 20));
    // Not in the file: the defaults.
    assert_eq!((p.beta_growth, p.seed, p.risk_method, p.mc_samples), (1.5, 0, RiskMethod::Exact, 100_000));
}

/// The paper's mission with the `obstacles`, `cost` and `planner` sections replaced.
fn mission_with(obstacles: &str, rest: &str) -> String {
    format!(
        "name: test\n\
         model: {{kind: dubins, dt: 0.1, noise: {{v: [-0.1, 0.1], theta: [-0.1, 0.1]}}}}\n\
         start: {{mean: [0.0, 0.0], uniform_halfwidth: [0.1, 0.1]}}\n\
         goal: {{box: {{min: [0.95, 0.45], max: [1.05, 0.55]}}}}\n\
         horizon: 20\n\
         risk_bound: 0.1\n\
         obstacles:\n{obstacles}\
         bounds:\n\
         \x20 state: {{min: [-0.5, -0.5], max: [1.5, 1.0]}}\n\
         \x20 control: {{min: [0.0, -3.0], max: [2.0, 3.0]}}\n\
         {rest}"
    )
}

#[test]
fn matrix_obstacle_equals_its_semi_axes_form() {
    let planar = Ellipsoid::planar([0.5, 0.25], [0.12, 0.06], 26.57f64.to_radians());
    let q = &planar.shape;
    let obstacles = format!(
        "  - {{name: axes, center: [0.5, 0.25], semi_axes: [0.12, 0.06], angle_deg: 26.57}}\n  \
         - {{name: matrix, center: [0.5, 0.25], matrix: [[{:?}, {:?}], [{:?}, {:?}]]}}\n",
        q[(0, 0)],
        q[(0, 1)],
        q[(1, 0)],
        q[(1, 1)]
    );
    let m = mission::parse(&mission_with(&obstacles, ""), "inline").unwrap();
    assert_eq!(m.obstacles[0].name.as_deref(), Some("axes"));
    assert_eq!(m.obstacles[1].name.as_deref(), Some("matrix"));
    let (a, b) = (&m.obstacles[0].ellipsoid, &m.obstacles[1].ellipsoid);
    assert_eq!(a.center, b.center);
    assert!((&a.shape - &b.shape).amax() < 1e-12 * a.shape.amax(), "{} vs {}", a.shape, b.shape);
    let (la, _) = a.axes();
    let (lb, _) = b.axes();
    assert!((la - lb).amax() < 1e-12);
}

#[test]
fn optional_sections_take_their_defaults() {
    let m = mission::parse(&mission_with("  []\n", ""), "inline").unwrap();
    assert!(m.obstacles.is_empty());
    assert_eq!(m.control_weights, vec![1.0, 1.0]);
    assert_eq!(m.planner, laplass_problem::settings::PlannerSettings::default());
    let m = mission::parse(
        &mission_with("  []\n", "planner: {beta_growth: 2.0, seed: 7, risk_method: ltz, mc_samples: 500}\n"),
        "inline",
    )
    .unwrap();
    assert_eq!(
        (m.planner.beta_growth, m.planner.seed, m.planner.risk_method, m.planner.mc_samples),
        (2.0, 7, RiskMethod::Ltz, 500)
    );
    assert_eq!(m.planner.samples, 10_000);
}

#[test]
fn planner_settings_are_checked() {
    let err = mission::parse(&mission_with("  []\n", "planner: {beta_growth: 1.0}\n"), "inline").unwrap_err();
    assert!(err.to_string().starts_with("inline:12: planner.beta_growth: is 1; must be > 1"), "{err}");
    let err = mission::parse(&mission_with("  []\n", "planner: {samples: 1}\n"), "inline").unwrap_err();
    assert!(err.to_string().starts_with("inline:12: planner.samples: is 1; must be at least 2"), "{err}");
    let err = mission::parse(&mission_with("  []\n", "planner: {risk_method: chebyshev}\n"), "inline").unwrap_err();
    assert!(err.to_string().starts_with("inline:12: planner.risk_method: "), "{err}");
    assert!(err.to_string().contains("`exact`"), "{err}");
    let err = mission::parse(&mission_with("  []\n", "planner: {refine_min_gain: -0.1}\n"), "inline").unwrap_err();
    assert!(err.to_string().starts_with("inline:12: planner.refine_min_gain: is -0.1; must be at least 0"), "{err}");
}

#[test]
fn model_kind_comes_first() {
    let text = mission_with("  []\n", "").replace("{kind: dubins, dt: 0.1,", "{dt: 0.1, kind: dubins,");
    let err = mission::parse(&text, "inline").unwrap_err();
    assert!(err.to_string().starts_with("inline:2: model: the first key of `model` must be `kind`"), "{err}");
}

#[test]
fn a_missing_file_names_the_path() {
    let path = repo("missions/no-such-mission.yaml");
    let err = mission::load(&path).unwrap_err();
    assert!(matches!(err, MissionError::Read { .. }));
    assert!(err.to_string().starts_with(&format!("{}: cannot read the mission file: ", path.display())), "{err}");
}

/// Loads a bad fixture and checks that its error names the file, the line and the field, and
/// says what is wrong.
fn assert_rejected(file: &str, line: u64, field: &str, says: &str) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/missions").join(file);
    let err = mission::load(&path).expect_err(file);
    match &err {
        MissionError::Invalid { origin, line: l, field: f, .. } => {
            assert_eq!(origin, &path.display().to_string(), "{err}");
            assert_eq!((*l, f.as_str()), (line, field), "{err}");
        }
        MissionError::Read { .. } => panic!("{err}"),
    }
    let text = err.to_string();
    assert!(text.starts_with(&format!("{}:{line}: {field}: ", path.display())), "{text}");
    assert!(text.contains(says), "{text}\n  should say: {says}");
}

#[test]
fn unknown_top_level_key() {
    assert_rejected("unknown_key.yaml", 16, "horizn", "unknown key; the keys allowed here are `name`");
}

#[test]
fn unknown_key_in_an_obstacle() {
    assert_rejected("unknown_key_nested.yaml", 23, "obstacles[0].colour", "unknown key");
}

#[test]
fn unknown_key_in_the_model() {
    assert_rejected("unknown_key_model.yaml", 9, "model.noise.omega", "allowed here are `v`, `theta`");
}

#[test]
fn refinement_switch_that_is_not_a_boolean() {
    assert_rejected("refine_not_bool.yaml", 35, "planner.refine", "boolean");
}

#[test]
fn refinement_with_no_candidates() {
    assert_rejected(
        "refine_iterations_zero.yaml",
        35,
        "planner.refine_iterations",
        "is 0; must be at least 1 (`refine: false` switches refinement off)",
    );
}

#[test]
fn refinement_can_be_switched_off() {
    let m =
        mission::parse(&mission_with("  []\n", "planner: {refine: false, refine_iterations: 2}\n"), "inline").unwrap();
    assert_eq!((m.planner.refine, m.planner.refine_iterations), (false, 2));
    let m = mission::parse(&mission_with("  []\n", "planner: {refine_min_gain: 0.05}\n"), "inline").unwrap();
    assert_eq!((m.planner.refine, m.planner.refine_min_gain), (true, 0.05));
    assert!(laplass_problem::settings::PlannerSettings::default().refine);
}

#[test]
fn unknown_key_in_the_planner() {
    assert_rejected("unknown_key_planner.yaml", 35, "planner.seeds", "`seed`");
}

#[test]
fn unknown_model_kind() {
    assert_rejected(
        "unknown_model_kind.yaml",
        4,
        "model",
        "unknown model kind `unicycle` (known kinds: dubins, learned)",
    );
}

#[test]
fn start_mean_of_the_wrong_dimension() {
    assert_rejected("start_mean_dim.yaml", 10, "start.mean", "has 3 entries but the dubins state has 2 (x, y)");
}

#[test]
fn state_bounds_of_different_lengths() {
    assert_rejected("bounds_length_mismatch.yaml", 29, "bounds.state.max", "has 3 entries");
}

#[test]
fn obstacle_of_the_wrong_dimension() {
    assert_rejected("obstacle_dim.yaml", 20, "obstacles[0].center", "a dubins position has 2 (x, y)");
}

#[test]
fn matrix_not_symmetric() {
    assert_rejected("matrix_not_symmetric.yaml", 25, "obstacles[1].matrix", "not symmetric");
}

#[test]
fn matrix_not_positive_definite() {
    assert_rejected(
        "matrix_not_positive_definite.yaml",
        25,
        "obstacles[1].matrix",
        "not positive definite (eigenvalues -1, 3)",
    );
}

#[test]
fn semi_axis_not_positive() {
    assert_rejected(
        "semi_axes_not_positive.yaml",
        21,
        "obstacles[0].semi_axes",
        "semi_axes[1] is -0.06; semi-axis lengths must be > 0",
    );
}

#[test]
fn obstacle_with_both_forms() {
    assert_rejected("obstacle_both_forms.yaml", 23, "obstacles[1]", "exactly one of `semi_axes`");
}

#[test]
fn empty_goal() {
    assert_rejected("goal_empty.yaml", 14, "goal.box", "min is above max in y (0.55 > 0.45)");
}

#[test]
fn goal_outside_the_state_bounds() {
    assert_rejected("goal_outside_bounds.yaml", 14, "goal.box", "lies entirely outside bounds.state");
}

#[test]
fn risk_bound_outside_zero_one() {
    assert_rejected("risk_bound_out_of_range.yaml", 17, "risk_bound", "is 1.5; must lie strictly between 0 and 1");
}

#[test]
fn zero_horizon() {
    assert_rejected("horizon_zero.yaml", 16, "horizon", "must be at least 1");
}

#[test]
fn start_inside_an_obstacle() {
    assert_rejected("start_in_obstacle.yaml", 10, "start.mean", "lies inside obstacle `rock` (obstacles[0])");
}

#[test]
fn bounds_with_min_above_max() {
    assert_rejected("bounds_min_above_max.yaml", 31, "bounds.control", "min is above max in v (2 > 0)");
}

#[test]
fn noise_of_negative_width() {
    assert_rejected("noise_negative_width.yaml", 8, "model.noise.theta", "negative width");
}

#[test]
fn time_step_not_positive() {
    assert_rejected("dt_not_positive.yaml", 5, "model.dt", "is 0; the time step must be > 0");
}

#[test]
fn yaml_syntax_error() {
    assert_rejected("syntax_error.yaml", 24, "obstacles[1]", "YAML syntax error");
}

#[test]
fn string_where_a_number_goes() {
    assert_rejected("wrong_type.yaml", 20, "obstacles[0].center[1]", "expected a number");
}

#[test]
fn missing_required_key() {
    assert_rejected("missing_key.yaml", 2, "risk_bound", "required key missing from the top level");
}

/// The error of `mission_with("  []\n", rest)`, as text.
fn rejected(rest: &str) -> String {
    mission::parse(&mission_with("  []\n", rest), "inline").unwrap_err().to_string()
}

#[test]
fn null_is_an_error_not_the_default() {
    for (rest, field) in [
        ("planner: {samples: null}\n", "planner.samples"),
        ("planner: {refine: ~}\n", "planner.refine"),
        ("planner: {risk_method: null}\n", "planner.risk_method"),
        ("cost: {control_weights: null}\n", "cost.control_weights"),
        ("cost: null\n", "cost"),
        ("planner: null\n", "planner"),
    ] {
        let err = rejected(rest);
        assert!(err.starts_with(&format!("inline:12: {field}")), "{rest}: {err}");
    }
    let text = mission_with("  - {name: null, center: [0.5, 0.25], semi_axes: [0.1, 0.1]}\n", "");
    let err = mission::parse(&text, "inline").unwrap_err().to_string();
    assert!(err.starts_with("inline:8: obstacles") && err.contains("`null`"), "{err}");
    let err = mission::parse(&mission_with(" null\n", ""), "inline").unwrap_err().to_string();
    assert!(err.starts_with("inline:8: obstacles: `null`"), "{err}");
}

#[test]
fn sizes_are_limited_before_anything_is_allocated() {
    use mission::limits;
    for (rest, says) in [
        ("planner: {samples: 1000000000000}\n", "planner.samples: is 1000000000000; must be at least 2"),
        ("planner: {mc_samples: 1000000000000}\n", "planner.mc_samples: is 1000000000000"),
        ("planner: {max_iterations: 1000000000}\n", "planner.max_iterations: is 1000000000"),
        ("planner: {refine_iterations: 1000000}\n", "planner.refine_iterations: is 1000000"),
        ("planner: {screening_samples: 10000000}\n", "planner.screening_samples: is 10000000"),
        ("planner: {risk_method: {mc: {samples: 1000000000000, seed: 1}}}\n", "planner.risk_method.mc.samples"),
    ] {
        let err = rejected(rest);
        assert!(err.starts_with(&format!("inline:12: {says}")), "{rest}: {err}");
    }
    let text = mission_with("  []\n", "planner: {samples: 1000000}\n").replace("horizon: 20", "horizon: 100");
    let err = mission::parse(&text, "inline").unwrap_err().to_string();
    assert!(err.starts_with("inline:12: planner.samples: planner.samples x (horizon + 1) is 1000000 x 101"), "{err}");
    let text = mission_with("  []\n", "").replace("horizon: 20", "horizon: 1000000000");
    let err = mission::parse(&text, "inline").unwrap_err().to_string();
    assert!(err.starts_with("inline:5: horizon: is 1000000000"), "{err}");
    // The largest settings each alone are accepted.
    let m = mission::parse(&mission_with("  []\n", &format!("planner: {{mc_samples: {}}}\n", limits::MC_SAMPLES)), "x");
    assert_eq!(m.unwrap().planner.mc_samples, limits::MC_SAMPLES);
    let many: String = (0..=limits::OBSTACLES)
        .map(|k| format!("  - {{center: [{}, 0.9], semi_axes: [0.001, 0.001]}}\n", k as f64 * 0.003))
        .collect();
    let err = mission::parse(&mission_with(&many, ""), "inline").unwrap_err().to_string();
    assert!(err.contains("obstacles: has 101 obstacles; a mission may have at most 100"), "{err}");
}

#[test]
fn numbers_too_large_to_compute_with_are_rejected() {
    let text = mission_with("  []\n", "").replace("uniform_halfwidth: [0.1, 0.1]", "uniform_halfwidth: [1e308, 0.1]");
    let err = mission::parse(&text, "inline").unwrap_err().to_string();
    assert!(
        err.starts_with("inline:3: start.uniform_halfwidth: the x entry is 1e308; every number must be finite"),
        "{err}"
    );
    let text = mission_with("  []\n", "").replace("v: [-0.1, 0.1]", "v: [-1e308, 1e308]");
    let err = mission::parse(&text, "inline").unwrap_err().to_string();
    assert!(err.starts_with("inline:2: model.noise.v: [-1e308, 1e308]: every number must be finite"), "{err}");
}

#[test]
fn names_are_kept_with_control_characters_escaped() {
    let text = mission_with("  - {name: \"pil\\e[2Jlar\", center: [0.5, 0.25], semi_axes: [0.1, 0.1]}\n", "")
        .replace("name: test", "name: \"red\\e[31m\\nmission\"");
    let m = mission::parse(&text, "inline").unwrap();
    assert_eq!(m.name, "red\\u{1b}[31m\\nmission");
    assert_eq!(m.obstacles[0].name.as_deref(), Some("pil\\u{1b}[2Jlar"));
    assert!(!m.name.chars().any(char::is_control));
}

#[test]
fn a_mission_path_that_is_not_a_regular_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let err = mission::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("not a regular file"), "{err}");
    let big = dir.path().join("big.yaml");
    std::fs::write(&big, vec![b'#'; (mission::limits::FILE_BYTES + 1) as usize]).unwrap();
    let err = mission::load(&big).unwrap_err().to_string();
    assert!(err.starts_with(&format!("{}: cannot read the mission file: 1048577 bytes", big.display())), "{err}");
    #[cfg(unix)]
    {
        let err = mission::load(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(err.contains("/dev/zero") && err.contains("not a regular file"), "{err}");
    }
}

#[test]
fn a_stopping_tail_is_refused_for_a_model_that_cannot_be_told_to_hold() {
    let defaults = mission::parse(&mission_with("  []\n", ""), "inline").unwrap();
    assert_eq!(defaults.planner.stopping_tail, 0);
    let err =
        mission::parse(&mission_with("  []\n", "planner: {stopping_tail: 5}\n"), "inline").unwrap_err().to_string();
    assert!(err.contains("planner.stopping_tail") && err.contains("cannot be told to hold"), "{err}");
    let none = mission::parse(&mission_with("  []\n", "planner: {stopping_tail: 0}\n"), "inline").unwrap();
    assert_eq!(none.planner.stopping_tail, 0);
}

#[test]
fn route_choice_settings_are_read_and_checked() {
    use laplass_problem::settings::{SafetyConstraints, SafetyForm};
    let m = mission::parse(
        &mission_with(
            "  []\n",
            "planner: {routes: 1, route_clearance: 0.1, safety_constraints: riskiest, safety_form: half_space, \
             margin_fallback: false}\n",
        ),
        "inline",
    )
    .unwrap();
    assert_eq!((m.planner.routes, m.planner.route_clearance), (1, 0.1));
    assert!(!m.planner.margin_fallback);
    assert_eq!(m.planner.safety_constraints, SafetyConstraints::Riskiest);
    assert_eq!(m.planner.safety_form, SafetyForm::HalfSpace);
    let defaults = mission::parse(&mission_with("  []\n", ""), "inline").unwrap();
    assert_eq!(defaults.planner.safety_constraints, SafetyConstraints::EveryRisky);
    assert_eq!(defaults.planner.safety_form, SafetyForm::Distance);
    assert!(defaults.planner.margin_fallback);
    for (rest, field) in [
        ("planner: {routes: 0}\n", "planner.routes"),
        ("planner: {routes: 65}\n", "planner.routes"),
        ("planner: {route_clearance: -0.1}\n", "planner.route_clearance"),
    ] {
        let err = mission::parse(&mission_with("  []\n", rest), "inline").unwrap_err().to_string();
        assert!(err.contains(field), "{rest}: {err}");
    }
    let err = mission::parse(&mission_with("  []\n", "planner: {safety_constraints: all}\n"), "inline")
        .unwrap_err()
        .to_string();
    assert!(err.contains("planner.safety_constraints"), "{err}");
    let err =
        mission::parse(&mission_with("  []\n", "planner: {safety_form: ball}\n"), "inline").unwrap_err().to_string();
    assert!(err.contains("planner.safety_form"), "{err}");
}
