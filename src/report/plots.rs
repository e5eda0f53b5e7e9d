//! SVG figures (plotters' SVG backend: no system fonts needed), each written with its
//! data as CSV beside it.

use crate::error::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(23, 190, 207),
];

fn plot_err<E: std::fmt::Debug>(path: &Path) -> impl Fn(E) -> Error + '_ {
    move |e| Error::Plot(format!("{}: {e:?}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::log_spaced;

    #[test]
    fn log_spaced_keeps_the_ends_and_at_most_max() {
        assert_eq!(log_spaced(5, 10), vec![0, 1, 2, 3, 4]);
        for n in [11, 1000, 112_351] {
            let i = log_spaced(n, 400);
            assert!(i.len() <= 401 && i.len() > 10, "{n}: {}", i.len());
            assert_eq!((i[0], *i.last().unwrap()), (0, n - 1));
            assert!(i.windows(2).all(|w| w[0] < w[1]), "{n}: increasing");
        }
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!(super::tick(9.999999999e-6), "1e-5");
        assert_eq!(super::tick(250.0), "250");
        assert_eq!(super::tick(0.125), "0.125");
        assert_eq!(super::tick(2.5e6), "2.5e6");
    }
}

/// One named series of (x, y) points.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// At most `max` (>= 2) indices of `0..n` for a plot of a long run: all of them when
/// `n <= max`, else log-spaced ones (the first and the last included), so that a
/// figure on a log or linear iteration axis keeps every decade's shape without every
/// point (IV-C's L-BFGS runs 112 000 iterations in 120 s).
pub fn log_spaced(n: usize, max: usize) -> Vec<usize> {
    if n <= max.max(2) {
        return (0..n).collect();
    }
    let step = (n as f64).ln() / (max - 1) as f64;
    let mut out: Vec<usize> = (0..max)
        .map(|k| (((k as f64 * step).exp()).round() as usize).clamp(1, n) - 1)
        .collect();
    out.dedup();
    if out.last() != Some(&(n - 1)) {
        out.push(n - 1);
    }
    out
}

fn bounds(series: &[Series], log_y: bool) -> (f64, f64, f64, f64) {
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0));
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 1.0, 10.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 * 1.1 + 1e-12;
    }
    if log_y {
        (x0, x1, y0 / 1.2, y1 * 1.2)
    } else {
        let pad = 0.05 * (y1 - y0);
        (x0, x1, y0 - pad, y1 + pad)
    }
}

/// A line chart of several series, optionally with a logarithmic y axis; also writes
/// `path` with extension `.csv` (series, x, y).
pub fn line_chart(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Series], log_y: bool) -> Result<()> {
    chart(path, title, x_label, y_label, series, false, log_y)
}

/// As [`line_chart`], with a logarithmic x axis as well when `log_x`.
pub fn chart(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Series], log_x: bool, log_y: bool) -> Result<()> {
    write_series_csv(&path.with_extension("csv"), x_label, y_label, series)?;
    let root = SVGBackend::new(path, (860, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err(path))?;
    let (mut x0, mut x1, y0, y1) = bounds(series, log_y);
    if log_x {
        let xs = series
            .iter()
            .flat_map(|s| s.points.iter().map(|p| p.0))
            .filter(|x| *x > 0.0 && x.is_finite());
        let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
        (x0, x1) = if lo.is_finite() { (lo / 1.2, hi * 1.2) } else { (1.0, 10.0) };
    }
    // The legend goes into the upper corner with fewer points under it.
    let frac = |v: f64, lo: f64, hi: f64, log: bool| {
        if log {
            (v.ln() - lo.ln()) / (hi.ln() - lo.ln())
        } else {
            (v - lo) / (hi - lo)
        }
    };
    let (mut left, mut right) = (0, 0);
    for &(x, y) in series.iter().flat_map(|s| s.points.iter()) {
        let (fx, fy) = (frac(x, x0, x1, log_x), frac(y, y0, y1, log_y));
        if fy > 0.6 {
            left += usize::from(fx < 0.35);
            right += usize::from(fx > 0.65);
        }
    }
    let legend_at = if right > left {
        SeriesLabelPosition::UpperLeft
    } else {
        SeriesLabelPosition::UpperRight
    };
    let draw = |root: &DrawingArea<SVGBackend, Shift>| -> std::result::Result<(), String> {
        let mut b = ChartBuilder::on(root);
        b.caption(title, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(48)
            .y_label_area_size(80);
        macro_rules! finish {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc(x_label)
                    .y_desc(y_label)
                    .x_labels(if log_x { 5 } else { 10 })
                    .y_labels(10)
                    .max_light_lines(4)
                    .x_label_formatter(&|v| tick(*v))
                    .y_label_formatter(&|v| tick(*v))
                    .label_style(("sans-serif", 14))
                    .draw()
                    .map_err(|e| format!("{e:?}"))?;
                for (i, s) in series.iter().enumerate() {
                    let color = PALETTE[i % PALETTE.len()];
                    let pts: Vec<(f64, f64)> = s
                        .points
                        .iter()
                        .copied()
                        .filter(|(x, y)| x.is_finite() && y.is_finite() && (!log_y || *y > 0.0))
                        .collect();
                    chart
                        .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                        .map_err(|e| format!("{e:?}"))?
                        .label(s.name.clone())
                        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2)));
                }
                chart
                    .configure_series_labels()
                    .label_font(("sans-serif", 15))
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .position(legend_at.clone())
                    .draw()
                    .map_err(|e| format!("{e:?}"))?;
            }};
        }
        match (log_x, log_y) {
            (false, true) => finish!(b.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(|e| format!("{e:?}"))?),
            (false, false) => finish!(b.build_cartesian_2d(x0..x1, y0..y1).map_err(|e| format!("{e:?}"))?),
            (true, true) => finish!(b
                .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
                .map_err(|e| format!("{e:?}"))?),
            (true, false) => finish!(b.build_cartesian_2d((x0..x1).log_scale(), y0..y1).map_err(|e| format!("{e:?}"))?),
        }
        Ok(())
    };
    draw(&root).map_err(|e| Error::Plot(format!("{}: {e}", path.display())))?;
    root.present().map_err(plot_err(path))
}

/// A short tick label: `1e-5` rather than `9.999999999e-6`, `250` rather than `250.0`.
fn tick(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if !(1e-2..1e5).contains(&a) {
        let s = format!("{v:.1e}");
        return s.replace(".0e", "e");
    }
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

fn write_series_csv(path: &Path, x_label: &str, y_label: &str, series: &[Series]) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(["series", x_label, y_label])?;
    for s in series {
        for (x, y) in &s.points {
            w.write_record([s.name.clone(), format!("{x:?}"), format!("{y:?}")])?;
        }
    }
    let bytes = w.into_inner().map_err(|e| Error::Plot(format!("csv buffer: {e}")))?;
    crate::problem::gain_file::write_atomic(path, &bytes)
}

/// One robot team's motion in the plane: positions `robots x steps+1` of (x, y).
#[derive(Clone, Debug)]
pub struct Motion {
    pub name: String,
    /// `paths[i][k]` = (x, y) of robot i at step k.
    pub paths: Vec<Vec<(f64, f64)>>,
}

/// The formation plot of paper Fig. 1: each start's centroid path, its polygon drawn
/// every `every` steps, and the goal polygon; writes the positions as CSV beside it.
pub fn formation_plot(
    path: &Path,
    title: &str,
    motions: &[Motion],
    edges: &[(usize, usize)],
    goal: &[(f64, f64)],
    every: usize,
) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(["motion", "step", "robot", "x", "y"])?;
    for m in motions {
        for (i, p) in m.paths.iter().enumerate() {
            for (k, (x, y)) in p.iter().enumerate() {
                w.write_record([m.name.clone(), k.to_string(), i.to_string(), format!("{x:?}"), format!("{y:?}")])?;
            }
        }
    }
    let bytes = w.into_inner().map_err(|e| Error::Plot(format!("csv buffer: {e}")))?;
    crate::problem::gain_file::write_atomic(&path.with_extension("csv"), &bytes)?;

    let all = motions.iter().flat_map(|m| m.paths.iter().flatten()).chain(goal.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    let pad = 0.08 * (x1 - x0).max(y1 - y0).max(1e-6);
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    // Equal axis scales: widen the shorter range.
    let (cx, cy, half) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0, (x1 - x0).max(y1 - y0) / 2.0);
    let root = SVGBackend::new(path, (760, 760)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err(path))?;
    let draw = || -> std::result::Result<(), String> {
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(14)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
            .map_err(|e| format!("{e:?}"))?;
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc("y [m]")
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| format!("{e:?}"))?;
        let polygon = |pts: &[(f64, f64)]| -> Vec<((f64, f64), (f64, f64))> { edges.iter().map(|&(i, j)| (pts[i], pts[j])).collect() };
        for (mi, m) in motions.iter().enumerate() {
            let color = PALETTE[mi % PALETTE.len()];
            let steps = m.paths.first().map_or(0, |p| p.len());
            let centroid: Vec<(f64, f64)> = (0..steps)
                .map(|k| {
                    let n = m.paths.len() as f64;
                    (
                        m.paths.iter().map(|p| p[k].0).sum::<f64>() / n,
                        m.paths.iter().map(|p| p[k].1).sum::<f64>() / n,
                    )
                })
                .collect();
            chart
                .draw_series(LineSeries::new(centroid, color.stroke_width(2)))
                .map_err(|e| format!("{e:?}"))?
                .label(m.name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(2)));
            for k in (0..steps).step_by(every.max(1)) {
                let pts: Vec<(f64, f64)> = m.paths.iter().map(|p| p[k]).collect();
                for (a, b) in polygon(&pts) {
                    chart
                        .draw_series(std::iter::once(PathElement::new(vec![a, b], color.mix(0.55).stroke_width(1))))
                        .map_err(|e| format!("{e:?}"))?;
                }
            }
        }
        for (a, b) in polygon(goal) {
            chart
                .draw_series(std::iter::once(PathElement::new(vec![a, b], BLACK.stroke_width(3))))
                .map_err(|e| format!("{e:?}"))?;
        }
        chart
            .draw_series(std::iter::once(PathElement::new(vec![goal[0], goal[0]], BLACK.stroke_width(3))))
            .map_err(|e| format!("{e:?}"))?
            .label("goal formation")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK.stroke_width(3)));
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 15))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| format!("{e:?}"))?;
        Ok(())
    };
    draw().map_err(|e| Error::Plot(format!("{}: {e}", path.display())))?;
    root.present().map_err(plot_err(path))
}
