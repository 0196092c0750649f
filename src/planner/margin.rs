//! Uniform margins: the smallest margin by which every obstacle of a route can be inflated
//! so that the route's plan passes a judge.
//!
//! The margin reference ([`crate::plan::MissionPlanner::margin_reference`]) judges with an
//! independent Monte Carlo, and the Dubins planner, where a route's loop fails, judges with
//! its validator ([`crate::plan::MissionPlanner::plan`]). Both search the same way: the
//! route's plan without a margin (unless it is known to fail), then a doubling ladder up to
//! the largest margin, then bisection between the last rung that failed and the first that
//! passed. Where no rung
//! passes, a rung that closed the route (or whose plan cost at least `ceiling`) above the
//! last failure takes the place of the passing one: a smaller margin between them may
//! still pass. A plan that already costs at least `ceiling` ends the ladder: a larger
//! margin only keeps the path farther out, at a higher cost (exactly for a convex problem;
//! sequential convexification is local, so this is the usual case rather than a
//! guarantee).

use super::Candidate;

/// What [`smallest_safe_margin`] found: the margin, its plan, and the judge's verdict on it.
#[derive(Debug, Clone)]
pub struct MarginPlan<J> {
    pub margin: f64,
    pub candidate: Candidate,
    pub verdict: J,
}

/// How [`smallest_safe_margin`] searches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarginSearch {
    /// The ladder's top rung.
    pub max_margin: f64,
    /// Rungs of the doubling ladder: the lowest is `max_margin / 2^(rungs - 1)`.
    pub rungs: i32,
    /// Bisection stops once the bracket is this narrow.
    pub tolerance: f64,
    /// A plan costing at least this is no use (the best plan found elsewhere).
    pub ceiling: f64,
    /// The route's plan without a margin is already known to fail (the planner's loop
    /// validated it first): the ladder starts at its lowest rung.
    pub zero_fails: bool,
}

/// The smallest margin up to `search.max_margin`, to within its tolerance, whose plan
/// (`plan(margin)`, `None` where the inflated obstacles close the route) `judge` passes
/// (`Some` verdict), and that plan; `None` when no margin does, or when the route's plans
/// cost at least the ceiling before they pass (see the module documentation). Of the plans
/// that passed, the cheapest is returned: sequential convexification is local, and a
/// smaller margin's plan can settle in a dearer optimum.
pub fn smallest_safe_margin<J>(
    plan: &dyn Fn(f64) -> Option<Candidate>,
    judge: &mut dyn FnMut(&Candidate) -> Option<J>,
    search: &MarginSearch,
) -> Option<MarginPlan<J>> {
    let MarginSearch { max_margin, rungs, tolerance, ceiling, zero_fails } = *search;
    let mut try_margin = |margin: f64| -> Tried<J> {
        match plan(margin) {
            None => Tried::Closed,
            Some(c) if c.cost >= ceiling => Tried::Dearer,
            Some(c) => match judge(&c) {
                Some(verdict) => Tried::Passed(MarginPlan { margin, candidate: c, verdict }),
                None => Tried::Failed,
            },
        }
    };
    // `lo`: the largest margin known to fail; `upper`: the smallest above it that closed the
    // route or was dearer, when none passed.
    let (mut lo, mut upper) = (0.0, None);
    let mut found: Option<MarginPlan<J>> = None;
    let zero = (!zero_fails).then_some(0.0);
    let ladder = zero.into_iter().chain((0..rungs).rev().map(|k| max_margin / f64::powi(2.0, k)));
    for margin in ladder {
        match try_margin(margin) {
            Tried::Passed(p) => {
                found = Some(p);
                break;
            }
            Tried::Failed => {
                lo = margin;
                upper = None;
            }
            Tried::Closed | Tried::Dearer if margin == 0.0 => return None,
            // Sequential convexification may fail from its guess at one margin and not at
            // the next: the ladder goes on.
            Tried::Closed => {
                upper.get_or_insert(margin);
            }
            Tried::Dearer => {
                upper.get_or_insert(margin);
                break;
            }
        }
    }
    let mut hi = found.as_ref().map(|f| f.margin).or(upper)?;
    while hi - lo > tolerance {
        let mid = 0.5 * (lo + hi);
        match try_margin(mid) {
            Tried::Passed(p) => {
                if found.as_ref().is_none_or(|f| p.candidate.cost < f.candidate.cost) {
                    found = Some(p);
                }
                hi = mid;
            }
            Tried::Failed => lo = mid,
            // Between a failure and a pass, a margin that closes the route or costs too much
            // counts as a failure (the pass lies above it); with no pass yet, as the upper
            // end (one may lie beneath it).
            Tried::Closed | Tried::Dearer if found.is_some() => lo = mid,
            Tried::Closed | Tried::Dearer => hi = mid,
        }
    }
    found
}

enum Tried<J> {
    Passed(MarginPlan<J>),
    Failed,
    /// The inflated obstacles close the route.
    Closed,
    /// The plan costs at least the ceiling.
    Dearer,
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    fn search(ceiling: f64) -> MarginSearch {
        MarginSearch { max_margin: 0.64, rungs: 6, tolerance: 1e-3, ceiling, zero_fails: false }
    }

    /// A plan whose cost is its margin (plus one) and that closes beyond `closes`.
    fn plan_up_to(closes: f64) -> impl Fn(f64) -> Option<Candidate> {
        move |m| {
            (m <= closes).then(|| Candidate {
                controls: vec![DVector::from_element(1, m)],
                states: Vec::new(),
                planned_states: None,
                positions: Vec::new(),
                cost: 1.0 + m,
                qp_solves: 1,
            })
        }
    }

    #[test]
    fn the_search_finds_the_threshold_margin_to_within_the_tolerance() {
        let mut tried = Vec::new();
        let found = smallest_safe_margin(
            &plan_up_to(1.0),
            &mut |c: &Candidate| {
                tried.push(c.controls[0][0]);
                (c.controls[0][0] >= 0.137).then_some(())
            },
            &search(f64::INFINITY),
        )
        .unwrap();
        assert!(found.margin >= 0.137 && found.margin - 0.137 <= 1e-3, "{}", found.margin);
        assert_eq!(found.candidate.cost, 1.0 + found.margin);
        // no margin, then the ladder 0.02, 0.04, 0.08, 0.16: it stops at the first that passes
        assert_eq!(&tried[..5], &[0.0, 0.02, 0.04, 0.08, 0.16]);
    }

    #[test]
    fn a_route_safe_without_a_margin_needs_one_plan() {
        let mut judged = 0;
        let found = smallest_safe_margin(
            &plan_up_to(1.0),
            &mut |_: &Candidate| {
                judged += 1;
                Some(())
            },
            &search(f64::INFINITY),
        )
        .unwrap();
        assert_eq!((found.margin, judged), (0.0, 1));
        // Known to fail without one, it starts at the ladder's lowest rung, and bisects
        // below it, never planning with no margin.
        let mut tried = Vec::new();
        let search = MarginSearch { zero_fails: true, ..search(f64::INFINITY) };
        let found = smallest_safe_margin(
            &plan_up_to(1.0),
            &mut |c: &Candidate| {
                tried.push(c.controls[0][0]);
                Some(())
            },
            &search,
        )
        .unwrap();
        assert_eq!(tried[0], 0.02);
        assert!(tried.iter().all(|&m| m > 0.0) && found.margin <= 1e-3, "{tried:?}");
    }

    #[test]
    fn a_margin_that_closes_the_route_bounds_the_search_from_above() {
        // 0.16 closes the route; 0.12 passes.
        let found = smallest_safe_margin(
            &plan_up_to(0.15),
            &mut |c: &Candidate| (c.controls[0][0] >= 0.12).then_some(()),
            &search(f64::INFINITY),
        )
        .unwrap();
        assert!((0.12..=0.121).contains(&found.margin), "{}", found.margin);
    }

    #[test]
    fn a_margin_the_generator_fails_at_does_not_end_the_ladder() {
        // Sequential convexification fails between 0.03 and 0.05 alone (the rung 0.04);
        // 0.1 passes.
        let hole = |m: f64| plan_up_to(1.0)(m).filter(|_| !(0.03..0.05).contains(&m));
        let found = smallest_safe_margin(
            &hole,
            &mut |c: &Candidate| (c.controls[0][0] >= 0.1).then_some(()),
            &search(f64::INFINITY),
        )
        .unwrap();
        assert!((0.1..=0.101).contains(&found.margin), "{}", found.margin);
    }

    #[test]
    fn a_closed_route_or_a_dearer_plan_ends_the_search_empty() {
        // It closes before it passes.
        let closed = smallest_safe_margin(
            &plan_up_to(0.1),
            &mut |c: &Candidate| (c.controls[0][0] >= 0.3).then_some(()),
            &search(f64::INFINITY),
        );
        assert!(closed.is_none());
        // The plan that passes would cost 1.32, above the ceiling of 1.2.
        let mut judged = Vec::new();
        let dearer = smallest_safe_margin(
            &plan_up_to(1.0),
            &mut |c: &Candidate| {
                judged.push(c.cost);
                (c.controls[0][0] >= 0.3).then_some(())
            },
            &search(1.2),
        );
        assert!(dearer.is_none());
        assert!(judged.iter().all(|&c| c < 1.2), "{judged:?}");
    }
}
