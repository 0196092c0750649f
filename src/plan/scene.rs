//! The plot of a plan: the views of a mission (the plane in 2-D; top and side views in 3-D)
//! and the scenes `laplass plan --svg` draws in them.

use super::*;

/// A view of a plan: a name, axis labels and the linear map `P` (2 x position dimension)
/// from positions to the plot's coordinates.
struct View {
    name: &'static str,
    axes: (String, String),
    projection: nalgebra::DMatrix<f64>,
}

impl View {
    fn point(&self, v: &[f64]) -> [f64; 2] {
        let p = &self.projection * DVector::from_column_slice(v);
        [p[0], p[1]]
    }

    /// `N(P mu, P S P^T)`: the marginal of a Gaussian in the view.
    fn gaussian(&self, g: &Gaussian) -> Gaussian {
        Gaussian { mean: &self.projection * &g.mean, cov: &self.projection * &g.cov * self.projection.transpose() }
    }

    /// The shadow of an ellipsoid `{(x - c)^T Q (x - c) <= 1}`: the ellipse of shape
    /// `(P Q^-1 P^T)^-1` about `P c`.
    fn ellipsoid(&self, o: &Ellipsoid) -> Ellipsoid {
        let inv = o.shape.clone().try_inverse().expect("an obstacle's shape is positive definite");
        let shape =
            (&self.projection * inv * self.projection.transpose()).try_inverse().expect("a projection of full rank");
        Ellipsoid::from_matrix(&self.projection * &o.center, shape)
    }

    /// The views of a mission: the plane itself in 2-D; for NED positions in 3-D a top view
    /// (east right, north up) and a side view (north right, altitude `-z` up).
    fn of(mission: &Mission) -> Vec<View> {
        let names = mission.model.state_names();
        if mission.model.position_dim() == 2 {
            return vec![View {
                name: "",
                axes: (names[0].to_string(), names[1].to_string()),
                projection: nalgebra::DMatrix::identity(2, 2),
            }];
        }
        vec![
            View {
                name: "top view",
                axes: ("east y [m]".to_string(), "north x [m]".to_string()),
                projection: nalgebra::DMatrix::from_row_slice(2, 3, &[0.0, 1.0, 0.0, 1.0, 0.0, 0.0]),
            },
            View {
                name: "side view",
                axes: ("north x [m]".to_string(), "altitude -z [m]".to_string()),
                projection: nalgebra::DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.0, 0.0, 0.0, -1.0]),
            },
        ]
    }
}

impl PlanReport {
    /// The plot of this plan: one top view for a planar mission, top and side views for a
    /// 3-D one.
    pub fn scenes(&self, mission: &Mission) -> Vec<crate::svg::Scene> {
        use crate::svg::{HalfPlane, Scene};
        let dim = mission.model.position_dim();
        let goal = &mission.goal.aabb;
        let bounds = &mission.state_bounds;
        View::of(mission)
            .into_iter()
            .map(|view| {
                let xy = |v: &[f64]| view.point(&v[..dim]);
                // The window and the goal box are the projections of the boxes' corners.
                let corners = |lo: &[f64], hi: &[f64]| -> ([f64; 2], [f64; 2]) {
                    let mut min = [f64::INFINITY; 2];
                    let mut max = [f64::NEG_INFINITY; 2];
                    for mask in 0..1usize << dim {
                        let c: Vec<f64> = (0..dim).map(|k| if mask >> k & 1 == 1 { hi[k] } else { lo[k] }).collect();
                        let p = view.point(&c);
                        for k in 0..2 {
                            min[k] = min[k].min(p[k]);
                            max[k] = max[k].max(p[k]);
                        }
                    }
                    (min, max)
                };
                let status = serde_json::to_value(self.status)
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default();
                let title = format!(
                    "{}{}{}: {} (risk {:.3} / bound {}, {} iterations)",
                    self.mission,
                    if view.name.is_empty() { "" } else { ", " },
                    view.name,
                    status,
                    self.risk.unwrap_or(f64::NAN),
                    self.risk_bound,
                    self.iterations
                );
                Scene {
                    title,
                    axis_labels: view.axes.clone(),
                    window: corners(&bounds.min[..dim], &bounds.max[..dim]),
                    obstacles: mission
                        .obstacles
                        .iter()
                        .enumerate()
                        .map(|(k, o)| {
                            (o.name.clone().unwrap_or_else(|| format!("obstacle {k}")), view.ellipsoid(&o.ellipsoid))
                        })
                        .collect(),
                    goal_box: Some(corners(&goal.min[..dim], &goal.max[..dim])),
                    start: self.states.first().map(|s| xy(s)),
                    // The loop's last candidate is the plan unless refinement replaced it.
                    earlier_paths: {
                        let replaced = self.refinement.as_ref().is_some_and(|r| r.scale != 1.0);
                        let shown = if replaced { self.history.len() } else { self.history.len().saturating_sub(1) };
                        self.history[..shown].iter().map(|h| h.positions.iter().map(|p| xy(p)).collect()).collect()
                    },
                    path: self.states.iter().map(|s| xy(s)).collect(),
                    tube: self
                        .flow_tube
                        .iter()
                        .skip(1)
                        .map(|t| {
                            view.gaussian(&Gaussian {
                                mean: DVector::from_column_slice(&t.mean),
                                cov: nalgebra::DMatrix::from_row_iterator(
                                    t.cov.len(),
                                    t.cov.len(),
                                    t.cov.iter().flatten().copied(),
                                ),
                            })
                        })
                        .collect(),
                    safety: self
                        .safety_constraints
                        .iter()
                        .filter_map(|c| {
                            // A plane seen edge-on only where its normal lies in the view.
                            let n = view.point(&c.normal);
                            let len = (n[0] * n[0] + n[1] * n[1]).sqrt();
                            (len > 0.3).then(|| HalfPlane {
                                label: match c.iteration {
                                    Some(i) => format!("#{} t={} β={:.1}", i + 1, c.step, c.beta),
                                    None => format!("route t={}", c.step),
                                },
                                normal: [n[0] / len, n[1] / len],
                                point: xy(&c.point),
                                anchor: xy(&c.boundary_point),
                            })
                        })
                        .collect(),
                }
            })
            .collect()
    }
}
