//! Plots of a plan as SVG: obstacles, goal, the flow tube's confidence ellipses, the
//! candidate of every iteration and the safety constraints that made the plan bend.
//!
//! A [`Scene`] holds 2-D geometry in the plot's own coordinates; 3-D missions are drawn as
//! projections (top and side views) by the caller.

use crate::flow_tube::Gaussian;
use laplass_problem::obstacle::Ellipsoid;
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use plotters::prelude::*;

/// Chi-square quantile with 2 degrees of freedom at 90 %: `-2 ln(0.1)`.
const CHI2_2_90: f64 = 4.605_170_185_988_091;

/// A safety constraint as drawn: the half-space `normal^T x >= normal^T point`.
#[derive(Debug, Clone)]
pub struct HalfPlane {
    pub label: String,
    pub normal: [f64; 2],
    pub point: [f64; 2],
    /// The obstacle boundary point it was built from.
    pub anchor: [f64; 2],
}

/// Everything one view shows.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    pub title: String,
    pub axis_labels: (String, String),
    /// Plot window `(min, max)`, usually the mission's state bounds.
    pub window: ([f64; 2], [f64; 2]),
    pub obstacles: Vec<(String, Ellipsoid)>,
    pub goal_box: Option<([f64; 2], [f64; 2])>,
    pub start: Option<[f64; 2]>,
    /// Candidates of earlier iterations, oldest first.
    pub earlier_paths: Vec<Vec<[f64; 2]>>,
    pub path: Vec<[f64; 2]>,
    pub tube: Vec<Gaussian>,
    pub safety: Vec<HalfPlane>,
}

fn ellipse_points(center: &DVector<f64>, shape: &DMatrix<f64>) -> Vec<(f64, f64)> {
    // Boundary of {(x-c)^T E (x-c) <= 1}: c + E^{-1/2} (cos t, sin t).
    let eig = SymmetricEigen::new(shape.clone());
    let half = &eig.eigenvectors * DMatrix::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l.max(1e-300).sqrt()));
    (0..=72)
        .map(|i| {
            let t = i as f64 / 72.0 * std::f64::consts::TAU;
            let p = center + &half * DVector::from_vec(vec![t.cos(), t.sin()]);
            (p[0], p[1])
        })
        .collect()
}

/// The segment of the line `normal^T x = normal^T point` inside the window.
fn clip_line(h: &HalfPlane, (lo, hi): ([f64; 2], [f64; 2])) -> Option<((f64, f64), (f64, f64))> {
    let d = [-h.normal[1], h.normal[0]];
    let (mut s0, mut s1) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..2 {
        if d[k].abs() < 1e-15 {
            if h.point[k] < lo[k] || h.point[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((lo[k] - h.point[k]) / d[k], (hi[k] - h.point[k]) / d[k]);
        s0 = s0.max(a.min(b));
        s1 = s1.min(a.max(b));
    }
    (s0 < s1).then(|| {
        let at = |s: f64| (h.point[0] + s * d[0], h.point[1] + s * d[1]);
        (at(s0), at(s1))
    })
}

/// Renders the scenes side by side into one SVG document.
pub fn render(scenes: &[Scene]) -> Result<String, String> {
    let panel_h = 560u32;
    let widths: Vec<u32> = scenes
        .iter()
        .map(|s| {
            let (lo, hi) = s.window;
            let aspect = (hi[0] - lo[0]) / (hi[1] - lo[1]).max(1e-9);
            ((panel_h as f64 - 80.0) * aspect + 90.0).clamp(300.0, 1400.0) as u32
        })
        .collect();
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (widths.iter().sum::<u32>().max(1), panel_h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let mut rest = root;
        for (scene, &w) in scenes.iter().zip(&widths) {
            let (left, right) = rest.split_horizontally(w);
            draw_scene(&left, scene).map_err(|e| e.to_string())?;
            rest = right;
        }
        rest.present().map_err(|e| e.to_string())?;
    }
    Ok(out)
}

fn draw_scene<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    s: &Scene,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let (lo, hi) = s.window;
    let mut chart = ChartBuilder::on(area)
        .caption(&s.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(lo[0]..hi[0], lo[1]..hi[1])?;
    chart.configure_mesh().x_desc(&s.axis_labels.0).y_desc(&s.axis_labels.1).light_line_style(WHITE.mix(0.0)).draw()?;

    let obstacle_fill = RGBColor(170, 60, 60).mix(0.35);
    for (name, o) in &s.obstacles {
        let pts = ellipse_points(&o.center, &o.shape);
        chart.draw_series(std::iter::once(Polygon::new(pts.clone(), obstacle_fill)))?;
        chart.draw_series(std::iter::once(PathElement::new(pts, RGBColor(140, 30, 30).stroke_width(1))))?;
        chart.draw_series(std::iter::once(Text::new(name.clone(), (o.center[0], o.center[1]), ("sans-serif", 12))))?;
    }
    if let Some((gmin, gmax)) = s.goal_box {
        let green = RGBColor(40, 150, 60);
        chart.draw_series(std::iter::once(Rectangle::new(
            [(gmin[0], gmin[1]), (gmax[0], gmax[1])],
            green.mix(0.3).filled(),
        )))?;
        chart.draw_series(std::iter::once(Rectangle::new(
            [(gmin[0], gmin[1]), (gmax[0], gmax[1])],
            green.stroke_width(1),
        )))?;
    }
    let tube_color = RGBColor(60, 100, 200);
    for g in &s.tube {
        // 90 % confidence ellipse: {(x - mu)^T (chi2 Sigma)^{-1} (x - mu) <= 1}.
        if let Some(inv) = (&g.cov * CHI2_2_90).try_inverse() {
            chart.draw_series(std::iter::once(PathElement::new(
                ellipse_points(&g.mean, &inv),
                tube_color.mix(0.45).stroke_width(1),
            )))?;
        }
    }
    for (i, p) in s.earlier_paths.iter().enumerate() {
        let shade = 0.25 + 0.35 * (i as f64 + 1.0) / (s.earlier_paths.len() as f64 + 1.0);
        let pts: Vec<(f64, f64)> = p.iter().map(|q| (q[0], q[1])).collect();
        chart.draw_series(std::iter::once(PathElement::new(pts, BLACK.mix(shade).stroke_width(1))))?;
    }
    let orange = RGBColor(220, 120, 0);
    for h in &s.safety {
        if let Some((a, b)) = clip_line(h, s.window) {
            chart.draw_series(std::iter::once(PathElement::new(vec![a, b], orange.stroke_width(2))))?;
        }
        let tip = (h.point[0], h.point[1]);
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(h.anchor[0], h.anchor[1]), tip],
            orange.stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(Circle::new((h.anchor[0], h.anchor[1]), 3, orange.filled())))?;
        chart.draw_series(std::iter::once(Text::new(
            h.label.clone(),
            tip,
            ("sans-serif", 12).into_font().color(&orange),
        )))?;
    }
    let path: Vec<(f64, f64)> = s.path.iter().map(|q| (q[0], q[1])).collect();
    chart.draw_series(std::iter::once(PathElement::new(path.clone(), RGBColor(20, 40, 160).stroke_width(3))))?;
    chart.draw_series(path.iter().map(|&p| Circle::new(p, 2, RGBColor(20, 40, 160).filled())))?;
    if let Some(p) = s.start {
        chart.draw_series(std::iter::once(Circle::new((p[0], p[1]), 5, RGBColor(40, 150, 60).filled())))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipped_line_spans_the_window() {
        let h = HalfPlane { label: "s".into(), normal: [1.0, 0.0], point: [0.5, 0.2], anchor: [0.4, 0.2] };
        let ((x0, y0), (x1, y1)) = clip_line(&h, ([0.0, 0.0], [1.0, 1.0])).unwrap();
        assert!((x0 - 0.5).abs() < 1e-12 && (x1 - 0.5).abs() < 1e-12);
        assert!((y0.min(y1)).abs() < 1e-12 && (y0.max(y1) - 1.0).abs() < 1e-12);
        let outside = HalfPlane { point: [2.0, 0.2], ..h };
        assert!(clip_line(&outside, ([0.0, 0.0], [1.0, 1.0])).is_none());
    }

    #[test]
    fn render_draws_every_element() {
        let scene = Scene {
            title: "t".into(),
            window: ([0.0, 0.0], [1.0, 1.0]),
            obstacles: vec![("o1".into(), Ellipsoid::planar([0.5, 0.5], [0.1, 0.05], 0.3))],
            goal_box: Some(([0.9, 0.9], [1.0, 1.0])),
            path: vec![[0.0, 0.0], [0.5, 0.2], [0.95, 0.95]],
            tube: vec![Gaussian { mean: DVector::from_vec(vec![0.5, 0.2]), cov: DMatrix::identity(2, 2) * 1e-3 }],
            safety: vec![HalfPlane {
                label: "safety 1".into(),
                normal: [0.0, -1.0],
                point: [0.5, 0.3],
                anchor: [0.5, 0.45],
            }],
            ..Default::default()
        };
        let svg = render(&[scene]).unwrap();
        assert!(svg.starts_with("<svg"));
        assert!(svg.contains("o1") && svg.contains("safety 1"));
        assert!(svg.matches("<polygon").count() >= 1);
    }
}
