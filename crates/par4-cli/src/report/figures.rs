//! SVG figures of the reports, drawn with plotters into strings so that they can be written
//! as files and inlined in HTML alike.

use plotters::prelude::*;

const SIZE: (u32, u32) = (760, 420);

/// Errors of plotting are programming errors of the figure code, never of the data, but they
/// must not abort a run that has already computed its results: a figure that cannot be drawn
/// becomes an SVG that says so.
fn or_message(result: Result<String, String>) -> String {
    result.unwrap_or_else(|e| {
        format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"60\"><text x=\"10\" y=\"30\">figure unavailable: {}</text></svg>",
            SIZE.0,
            html_escape(&e)
        )
    })
}

pub fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Tick labels of an axis of indices (pairs, singular values): whole numbers, and no label
/// at a fractional tick, which plotters places on short axes and which would read as a
/// rounded duplicate of its neighbour.
fn index_label(x: &f64) -> String {
    if x.fract() == 0.0 {
        format!("{x:.0}")
    } else {
        String::new()
    }
}

fn finite_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
            (l.min(v), h.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9 * hi.abs().max(lo.abs()).max(1e-12));
    (lo - pad, hi + pad)
}

/// The paper's Fig. 7/8: the error D^n - D^r of each pair, before (blue dots) and after (red
/// crosses) calibration. With very different scales the "after" series is also drawn alone.
pub fn distance_errors(before: &[f64], after: &[f64], title: &str) -> String {
    // All pairs of a large campaign (600 points give 179,700) would make a figure of tens of
    // megabytes: beyond MAX_MARKERS, every k-th pair is drawn and the caption says so.
    const MAX_MARKERS: usize = 5000;
    let count = before.len().max(after.len());
    if count > MAX_MARKERS {
        let stride = count.div_ceil(MAX_MARKERS);
        let thin = |v: &[f64]| v.iter().step_by(stride).copied().collect::<Vec<f64>>();
        return distance_errors(
            &thin(before),
            &thin(after),
            &format!("{title} (every {stride}th of {count} pairs)"),
        );
    }
    or_message((|| {
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (SIZE.0, SIZE.1 * 2)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let (top, bottom) = root.split_vertically(SIZE.1);
            let n = before.len().max(after.len()).max(1) as f64;
            let (lo, hi) = finite_range(before.iter().chain(after).copied());
            // Headroom above the data for the legend, which would otherwise cover points.
            let hi = hi + 0.25 * (hi - lo);
            let mut chart = ChartBuilder::on(&top)
                .caption(title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(70)
                .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("pair")
                .x_label_formatter(&index_label)
                .y_desc("Dn - Dr (mm)")
                .draw()
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(
                    // A pair with a row the nominal cannot assemble has no error before.
                    before
                        .iter()
                        .enumerate()
                        .filter(|(_, v)| v.is_finite())
                        .map(|(i, &v)| Circle::new((i as f64, v), 3, BLUE.filled())),
                )
                .map_err(|e| e.to_string())?
                .label("before calibration")
                .legend(|(x, y)| Circle::new((x, y), 3, BLUE.filled()));
            chart
                .draw_series(
                    after
                        .iter()
                        .enumerate()
                        .filter(|(_, v)| v.is_finite())
                        .map(|(i, &v)| Cross::new((i as f64, v), 4, RED.stroke_width(2))),
                )
                .map_err(|e| e.to_string())?
                .label("after calibration")
                .legend(|(x, y)| Cross::new((x, y), 4, RED.stroke_width(2)));
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())?;

            let (lo, hi) = finite_range(after.iter().copied());
            let mut zoom = ChartBuilder::on(&bottom)
                .caption("after calibration (zoom)", ("sans-serif", 16))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(70)
                .build_cartesian_2d(-0.5..n - 0.5, lo..hi)
                .map_err(|e| e.to_string())?;
            zoom.configure_mesh()
                .x_desc("pair")
                .x_label_formatter(&index_label)
                .y_desc("Dn - Dr (mm)")
                .draw()
                .map_err(|e| e.to_string())?;
            zoom.draw_series(
                after
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| Cross::new((i as f64, v), 4, RED.stroke_width(2))),
            )
            .map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    })())
}

/// A histogram of `values` with `bins` bins.
pub fn histogram(values: &[f64], bins: usize, title: &str, x_label: &str) -> String {
    or_message((|| {
        let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
        let (lo, hi) = finite_range(finite.iter().copied());
        let width = (hi - lo) / bins as f64;
        let mut counts = vec![0u32; bins];
        for v in &finite {
            let b = (((v - lo) / width) as usize).min(bins - 1);
            counts[b] += 1;
        }
        let top = counts.iter().copied().max().unwrap_or(1).max(1);
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(50)
                .build_cartesian_2d(lo..hi, 0u32..top + top / 10 + 1)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc("count")
                .draw()
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(counts.iter().enumerate().map(|(b, &c)| {
                    let x0 = lo + b as f64 * width;
                    Rectangle::new([(x0, 0), (x0 + width, c)], BLUE.mix(0.6).filled())
                }))
                .map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    })())
}

/// The singular values of the scaled Jacobian on a log scale: the identifiability spectrum.
pub fn spectrum(singular_values: &[f64], title: &str) -> String {
    or_message((|| {
        let logs: Vec<f64> = singular_values
            .iter()
            .map(|s| s.max(1e-300).log10())
            .collect();
        let (lo, hi) = finite_range(logs.iter().copied());
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let n = logs.len().max(1) as f64;
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(60)
                .build_cartesian_2d(-0.5..n - 0.5, lo.min(hi - 1.0)..hi)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("index")
                .x_label_formatter(&index_label)
                .y_desc("log10 singular value")
                .draw()
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(
                    logs.iter()
                        .enumerate()
                        .map(|(i, &v)| Circle::new((i as f64, v), 4, BLUE.filled())),
                )
                .map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    })())
}

/// The correlation matrix as a heat map (blue -1, white 0, red +1), labelled with the names,
/// with a title and the colour scale beside it.
pub fn correlation_heatmap(names: &[String], correlation: &[Vec<f64>]) -> String {
    let n = names.len();
    let cell = 22usize;
    let left = 90usize;
    let top = 110usize;
    let scale_x = left + n * cell + 24;
    let size = scale_x + 60;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{size}\" height=\"{}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{}\" y=\"20\" text-anchor=\"middle\" font-size=\"16\">Correlation of the identified parameters</text>\n",
        top + n * cell + 20,
        size / 2
    );
    // The colour scale: +1 red at the top, 0 white, -1 blue at the bottom.
    let scale_height = (n * cell).max(60);
    svg.push_str(&format!(
        "<defs><linearGradient id=\"rho-scale\" x1=\"0\" y1=\"0\" x2=\"0\" y2=\"1\"><stop offset=\"0\" stop-color=\"rgb(255,0,0)\"/><stop offset=\"0.5\" stop-color=\"white\"/><stop offset=\"1\" stop-color=\"rgb(0,0,255)\"/></linearGradient></defs>\n<rect x=\"{scale_x}\" y=\"{top}\" width=\"14\" height=\"{scale_height}\" fill=\"url(#rho-scale)\" stroke=\"#999\"/>\n"
    ));
    for (label, at) in [("+1", 0.0), ("0", 0.5), ("-1", 1.0)] {
        let y = top as f64 + at * scale_height as f64 + 4.0;
        svg.push_str(&format!(
            "<text x=\"{}\" y=\"{y}\">{label}</text>\n",
            scale_x + 18
        ));
    }
    svg.push_str(&format!(
        "<text x=\"{}\" y=\"{}\">rho</text>\n",
        scale_x,
        top - 8
    ));
    for (i, name) in names.iter().enumerate() {
        let y = top + i * cell + cell / 2 + 4;
        svg.push_str(&format!(
            "<text x=\"{}\" y=\"{y}\" text-anchor=\"end\">{}</text>\n",
            left - 4,
            html_escape(name)
        ));
        let x = left + i * cell + cell / 2 + 4;
        svg.push_str(&format!(
            "<text x=\"{x}\" y=\"{}\" transform=\"rotate(-60 {x} {})\">{}</text>\n",
            top - 4,
            top - 4,
            html_escape(name)
        ));
    }
    for (i, row) in correlation.iter().enumerate() {
        for (j, &rho) in row.iter().enumerate() {
            let r = if rho.is_finite() {
                rho.clamp(-1.0, 1.0)
            } else {
                0.0
            };
            let (red, green, blue) = if r >= 0.0 {
                (255.0, 255.0 * (1.0 - r), 255.0 * (1.0 - r))
            } else {
                (255.0 * (1.0 + r), 255.0 * (1.0 + r), 255.0)
            };
            svg.push_str(&format!(
                "<rect x=\"{}\" y=\"{}\" width=\"{cell}\" height=\"{cell}\" fill=\"rgb({},{},{})\" stroke=\"#ddd\"><title>{} / {}: {:.3}</title></rect>\n",
                left + j * cell,
                top + i * cell,
                red as u8,
                green as u8,
                blue as u8,
                html_escape(&names[i]),
                html_escape(&names[j]),
                rho
            ));
        }
    }
    svg.push_str("</svg>\n");
    svg
}

/// The outlier statistic of every shot (log scale, row on the x axis) with the threshold as a
/// red line: shots in the fit as blue dots, shots left out as red crosses.
pub fn shot_statistics(
    statistic: &[f64],
    left_out: &[bool],
    threshold: f64,
    title: &str,
) -> String {
    or_message((|| {
        let log = |v: f64| v.max(1e-6).log10();
        let (lo, hi) = finite_range(
            statistic
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .map(log)
                .chain([log(threshold)]),
        );
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let n = statistic.len().max(1) as f64;
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(60)
                .build_cartesian_2d(0.5..n + 0.5, lo.min(hi - 1.0)..hi)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("row")
                .x_label_formatter(&index_label)
                .y_desc("log10 statistic")
                .draw()
                .map_err(|e| e.to_string())?;
            let points = |out: bool| {
                statistic
                    .iter()
                    .enumerate()
                    .filter(move |&(k, v)| v.is_finite() && left_out.get(k) == Some(&out))
                    .map(move |(k, &v)| ((k + 1) as f64, log(v)))
            };
            chart
                .draw_series(points(false).map(|p| Circle::new(p, 3, BLUE.filled())))
                .map_err(|e| e.to_string())?
                .label("in the fit")
                .legend(|(x, y)| Circle::new((x + 10, y), 3, BLUE.filled()));
            chart
                .draw_series(points(true).map(|p| Cross::new(p, 5, RED.stroke_width(2))))
                .map_err(|e| e.to_string())?
                .label("left out")
                .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(2)));
            chart
                .draw_series(LineSeries::new(
                    [(0.5, log(threshold)), (n + 0.5, log(threshold))],
                    RED.stroke_width(1),
                ))
                .map_err(|e| e.to_string())?
                .label(format!("threshold {threshold}"))
                .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    })())
}
