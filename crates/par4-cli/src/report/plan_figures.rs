//! SVG figures of plans and of the predicted accuracy: poses coloured by theta, predicted
//! standard deviations against random designs, and maps of the predicted position accuracy.

use plotters::prelude::*;

const SIZE: (u32, u32) = (760, 420);

fn unavailable(e: &str) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"60\"><text x=\"10\" y=\"30\">figure unavailable: {}</text></svg>",
        SIZE.0,
        super::html_escape(e)
    )
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

/// Blue (low) to red (high) through white, for t in [0, 1].
fn colour(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.5 {
        let s = 2.0 * t;
        (s, s, 1.0)
    } else {
        let s = 2.0 * (1.0 - t);
        (1.0, s, s)
    };
    RGBColor((255.0 * r) as u8, (255.0 * g) as u8, (255.0 * b) as u8)
}

/// Poses in one view (`axes` picks two of x, y, z), coloured by theta from blue (lowest) to
/// red (highest).
pub fn poses_view(
    poses: &[[f64; 4]],
    axes: (usize, usize),
    labels: (&str, &str),
    title: &str,
) -> String {
    let draw = || -> Result<String, String> {
        let (x0, x1) = range(poses.iter().map(|p| p[axes.0]));
        let (y0, y1) = range(poses.iter().map(|p| p[axes.1]));
        let (t0, t1) = range(poses.iter().map(|p| p[3]));
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    format!("{title} (theta {t0:.0} deg blue to {t1:.0} deg red)"),
                    ("sans-serif", 16),
                )
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(60)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc(labels.0)
                .y_desc(labels.1)
                .draw()
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(poses.iter().map(|p| {
                    let t = (p[3] - t0) / (t1 - t0).max(1e-12);
                    Circle::new((p[axes.0], p[axes.1]), 5, colour(t).filled())
                }))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(
                    poses
                        .iter()
                        .map(|p| Circle::new((p[axes.0], p[axes.1]), 5, BLACK.stroke_width(1))),
                )
                .map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    };
    draw().unwrap_or_else(|e| unavailable(&e))
}

/// The predicted standard deviation of each parameter (log scale): the plan (red) and random
/// designs of the same N (blue).
pub fn std_against_random(names: &[String], planned: &[f64], random: &[f64], unit: &str) -> String {
    let draw = || -> Result<String, String> {
        let logs = planned
            .iter()
            .chain(random)
            .filter(|v| **v > 0.0)
            .map(|v| v.log10());
        let (lo, hi) = range(logs);
        let n = names.len().max(1) as f64;
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    "predicted std: plan (red) and random poses (blue)",
                    ("sans-serif", 16),
                )
                .margin(12)
                .x_label_area_size(60)
                .y_label_area_size(60)
                .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
                .map_err(|e| e.to_string())?;
            let label = |x: &f64| {
                let i = x.round();
                if (x - i).abs() < 1e-9 && i >= 0.0 {
                    names.get(i as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            };
            chart
                .configure_mesh()
                .x_labels(names.len())
                .x_label_formatter(&label)
                .y_desc(format!("log10 std ({unit})"))
                .draw()
                .map_err(|e| e.to_string())?;
            for (values, style) in [(random, BLUE), (planned, RED)] {
                chart
                    .draw_series(
                        values
                            .iter()
                            .enumerate()
                            .filter(|(_, v)| **v > 0.0)
                            .map(|(i, v)| Circle::new((i as f64, v.log10()), 5, style.filled())),
                    )
                    .map_err(|e| e.to_string())?;
            }
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    };
    draw().unwrap_or_else(|e| unavailable(&e))
}

/// A map of values on a grid (`values[iy][ix]` at `xs[ix]`, `ys[iy]`, NaN outside the
/// workspace, drawn grey), blue (lowest) to red (highest).
pub fn accuracy_map(xs: &[f64], ys: &[f64], values: &[Vec<f64>], title: &str) -> String {
    let draw = || -> Result<String, String> {
        if xs.len() < 2 || ys.len() < 2 {
            return Err("a grid of fewer than 2 x 2 points".to_owned());
        }
        let (v0, v1) = range(values.iter().flatten().copied());
        let (dx, dy) = (xs[1] - xs[0], ys[1] - ys[0]);
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let mut chart = ChartBuilder::on(&root)
                .caption(
                    format!("{title} ({:.4} mm blue to {:.4} mm red)", v0.max(0.0), v1),
                    ("sans-serif", 16),
                )
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(60)
                .build_cartesian_2d(
                    xs[0] - 0.5 * dx..xs[xs.len() - 1] + 0.5 * dx,
                    ys[0] - 0.5 * dy..ys[ys.len() - 1] + 0.5 * dy,
                )
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("x (mm)")
                .y_desc("y (mm)")
                .draw()
                .map_err(|e| e.to_string())?;
            let mut cells = Vec::new();
            for (iy, row) in values.iter().enumerate() {
                for (ix, v) in row.iter().enumerate() {
                    let style = if v.is_finite() {
                        colour((v - v0) / (v1 - v0).max(1e-12)).filled()
                    } else {
                        RGBColor(220, 220, 220).filled()
                    };
                    let (x, y) = (xs[ix], ys[iy]);
                    cells.push(Rectangle::new(
                        [(x - 0.5 * dx, y - 0.5 * dy), (x + 0.5 * dx, y + 0.5 * dy)],
                        style,
                    ));
                }
            }
            chart.draw_series(cells).map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    };
    draw().unwrap_or_else(|e| unavailable(&e))
}
