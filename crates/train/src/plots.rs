//! SVG plots of an evaluation (Figs 6.1–6.3 of the thesis) and of the training curves.

use std::path::Path;

use plotters::prelude::*;

use crate::TrainError;
use crate::eval::Record;
use crate::trainer::{EmaMetrics, EpochMetrics};

type Band = (f64, f64, f64, f64, f64);

fn plot_error(path: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Plot {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

/// The `q`-quantile of `values` (sorted in place), linear interpolation.
fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let pos = q * (values.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    values[lo] + (values[hi] - values[lo]) * (pos - lo as f64)
}

/// Per-bin 68 % and 95 % intervals of the signed error, drawn around the diagonal.
fn bands(points: &[(f64, f64)], lo: f64, hi: f64, bins: usize, wrap: Option<f64>) -> Vec<Band> {
    let width = (hi - lo) / bins as f64;
    (0..bins)
        .filter_map(|b| {
            let (x0, x1) = (lo + b as f64 * width, lo + (b + 1) as f64 * width);
            let mut errors: Vec<f64> = points
                .iter()
                .filter(|(x, _)| *x >= x0 && *x < x1)
                .map(|(x, y)| match wrap {
                    Some(period) => (y - x + period / 2.0).rem_euclid(period) - period / 2.0,
                    None => y - x,
                })
                .collect();
            if errors.len() < 3 {
                return None;
            }
            let c = 0.5 * (x0 + x1);
            Some((
                c,
                c + quantile(&mut errors, 0.16),
                c + quantile(&mut errors, 0.84),
                c + quantile(&mut errors, 0.025),
                c + quantile(&mut errors, 0.975),
            ))
        })
        .collect()
}

/// Estimated vs true with the identity line and 68/95 % bands of the error.
fn estimate_vs_truth(
    path: &Path,
    title: &str,
    unit: &str,
    points: &[(f64, f64)],
    range: (f64, f64),
    wrap: Option<f64>,
) -> Result<(), TrainError> {
    let root = SVGBackend::new(path, (640, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let (lo, hi) = range;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(lo..hi, lo..hi)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc(format!("true ({unit})"))
        .y_desc(format!("estimated ({unit})"))
        .draw()
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(
            points
                .iter()
                .map(|&(x, y)| Circle::new((x, y), 2, BLUE.mix(0.35).filled())),
        )
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(LineSeries::new([(lo, lo), (hi, hi)], BLACK.stroke_width(1)))
        .map_err(|e| plot_error(path, e))?
        .label("identity")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 16, y)], BLACK));
    let b = bands(points, lo, hi, 12, wrap);
    for (pick, color, label) in [
        (0usize, RED.mix(1.0), "68 % band"),
        (1, RED.mix(0.5), "95 % band"),
    ] {
        let lower = b.iter().map(|t| (t.0, if pick == 0 { t.1 } else { t.3 }));
        let upper = b.iter().map(|t| (t.0, if pick == 0 { t.2 } else { t.4 }));
        let style = color.stroke_width(2);
        chart
            .draw_series(LineSeries::new(lower, style))
            .map_err(|e| plot_error(path, e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], style));
        chart
            .draw_series(LineSeries::new(upper, style))
            .map_err(|e| plot_error(path, e))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// The insertion plane coloured by `value` (0 green → 1 red, clamped), hole radius drawn.
fn plane(
    path: &Path,
    records: &[Record],
    r_max: f64,
    threshold: f64,
    title: &str,
    value: &dyn Fn(&Record) -> f64,
) -> Result<(), TrainError> {
    let root = SVGBackend::new(path, (600, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let lim = r_max * 1.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-lim..lim, -lim..lim)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("x (mm)")
        .y_desc("y (mm)")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(records.iter().map(|r| {
            let t = (r.alpha_true_deg as f64).to_radians();
            let (x, y) = (r.r_true_mm as f64 * t.cos(), r.r_true_mm as f64 * t.sin());
            let e = value(r).clamp(0.0, 1.0);
            let color = RGBColor((255.0 * e) as u8, (200.0 * (1.0 - e)) as u8, 40);
            Circle::new((x, y), 3, color.filled())
        }))
        .map_err(|e| plot_error(path, e))?;
    let circle = (0..=100).map(|i| {
        let t = i as f64 / 100.0 * std::f64::consts::TAU;
        (threshold * t.cos(), threshold * t.sin())
    });
    chart
        .draw_series(LineSeries::new(circle, BLACK.stroke_width(1)))
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// Training curves: losses on the left axis, validation MAEs on the right.
fn training(path: &Path, history: &[EpochMetrics]) -> Result<(), TrainError> {
    let root = SVGBackend::new(path, (720, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let epochs = history.len().max(2) as f64;
    let max_loss = history
        .iter()
        .flat_map(|m| {
            [
                m.train_loss,
                m.val_loss,
                m.ema.map_or(f64::NAN, |e| e.val_loss),
            ]
        })
        .filter(|v| v.is_finite())
        .fold(1e-3, f64::max);
    let max_mae = history
        .iter()
        .flat_map(|m| {
            [
                m.val_angle_mae_deg / 10.0,
                m.val_radius_mae_mm,
                m.ema.map_or(f64::NAN, |e| e.val_angle_mae_deg / 10.0),
                m.ema.map_or(f64::NAN, |e| e.val_radius_mae_mm),
            ]
        })
        .filter(|v| v.is_finite())
        .fold(1e-3, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption("training", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .right_y_label_area_size(60)
        .build_cartesian_2d(1.0..epochs, 0.0..max_loss * 1.05)
        .map_err(|e| plot_error(path, e))?
        .set_secondary_coord(1.0..epochs, 0.0..max_mae * 1.05);
    chart
        .configure_mesh()
        .x_desc("epoch")
        .y_desc("loss")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_secondary_axes()
        .y_desc("val MAE (angle deg / 10, radius mm)")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    let series = |f: fn(&EpochMetrics) -> f64| -> Vec<(f64, f64)> {
        history.iter().map(|m| (m.epoch as f64, f(m))).collect()
    };
    for (data, color, label) in [
        (series(|m| m.train_loss), BLUE, "train loss"),
        (series(|m| m.val_loss), RED, "val loss"),
    ] {
        chart
            .draw_series(LineSeries::new(data, color.stroke_width(2)))
            .map_err(|e| plot_error(path, e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], color));
    }
    for (data, color, label) in [
        (
            series(|m| m.val_angle_mae_deg / 10.0),
            GREEN,
            "val angle MAE / 10",
        ),
        (series(|m| m.val_radius_mae_mm), MAGENTA, "val radius MAE"),
    ] {
        chart
            .draw_secondary_series(LineSeries::new(data, color.stroke_width(2)))
            .map_err(|e| plot_error(path, e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], color));
    }
    // With a weight average (the model the run keeps): its validation figures, dashed.
    if history.iter().all(|m| m.ema.is_some()) {
        let ema = |f: fn(&EmaMetrics) -> f64| -> Vec<(f64, f64)> {
            history
                .iter()
                .filter_map(|m| m.ema.as_ref().map(|e| (m.epoch as f64, f(e))))
                .collect()
        };
        let dashed = |data: Vec<(f64, f64)>, color: RGBColor| {
            DashedLineSeries::new(data, 6, 4, color.stroke_width(2))
        };
        chart
            .draw_series(dashed(ema(|e| e.val_loss), RED))
            .map_err(|e| plot_error(path, e))?
            .label("val loss, weight average")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 6, y)], RED));
        for (data, color, label) in [
            (
                ema(|e| e.val_angle_mae_deg / 10.0),
                GREEN,
                "val angle MAE / 10, average",
            ),
            (
                ema(|e| e.val_radius_mae_mm),
                MAGENTA,
                "val radius MAE, average",
            ),
        ] {
            chart
                .draw_secondary_series(dashed(data, color))
                .map_err(|e| plot_error(path, e))?
                .label(label)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 6, y)], color));
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// Every plot of a run's report: the thesis's figures ([`thesis_figures`]) and the training
/// curves. Returns the file names.
pub fn write_all(
    dir: &Path,
    records: &[Record],
    history: &[EpochMetrics],
    r_max_mm: f32,
    threshold_mm: f32,
) -> Result<Vec<&'static str>, TrainError> {
    let mut files = thesis_figures(dir, records, r_max_mm, threshold_mm)?;
    training(&dir.join("training.svg"), history)?;
    files.push("training.svg");
    Ok(files)
}

/// The plots of the thesis's Figs 6.1–6.3 for one model, into `dir`: estimated vs true angle
/// and radius (6.1), the angle error against the true radius with the in/out call right (dark)
/// or wrong (light), true in red and true out blue, and the in/out accuracy per radius bin
/// (6.2), the angle and radius errors over the insertion plane (6.3). Returns the file names.
pub fn thesis_figures(
    dir: &Path,
    records: &[Record],
    r_max_mm: f32,
    threshold_mm: f32,
) -> Result<Vec<&'static str>, TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
    let (r_max, threshold) = (r_max_mm as f64, threshold_mm as f64);
    let angle: Vec<(f64, f64)> = records
        .iter()
        .map(|r| (r.alpha_true_deg as f64, r.alpha_deg as f64))
        .collect();
    let radius: Vec<(f64, f64)> = records
        .iter()
        .map(|r| (r.r_true_mm as f64, r.r_mm as f64))
        .collect();
    estimate_vs_truth(
        &dir.join("angle.svg"),
        "angle: estimated vs true",
        "deg",
        &angle,
        (0.0, 360.0),
        Some(360.0),
    )?;
    estimate_vs_truth(
        &dir.join("radius.svg"),
        "radius: estimated vs true",
        "mm",
        &radius,
        (0.0, r_max),
        None,
    )?;
    angle_error_inout(
        &dir.join("angle_error_vs_radius.svg"),
        records,
        r_max,
        threshold_mm,
    )?;
    inout_bars(&dir.join("inout.svg"), records, r_max, threshold_mm)?;
    plane(
        &dir.join("plane_angle.svg"),
        records,
        r_max,
        threshold,
        "angle error over the insertion plane (green 0, red >= 30 deg)",
        &|r| r.angle_error_deg() as f64 / 30.0,
    )?;
    let scale = (2.0 * threshold).max(1e-3);
    plane(
        &dir.join("plane_radius.svg"),
        records,
        r_max,
        threshold,
        "radius error over the insertion plane (green 0, red >= 2x threshold)",
        &|r| r.radius_error_mm() as f64 / scale,
    )?;
    Ok(vec![
        "angle.svg",
        "radius.svg",
        "angle_error_vs_radius.svg",
        "inout.svg",
        "plane_angle.svg",
        "plane_radius.svg",
    ])
}

/// Fig 6.2 left: angle error against the true radius; red = truly in, blue = truly out;
/// dark = the in/out call was right, light = wrong.
fn angle_error_inout(
    path: &Path,
    records: &[Record],
    r_max: f64,
    threshold: f32,
) -> Result<(), TrainError> {
    let max_err = records
        .iter()
        .map(|r| r.angle_error_deg() as f64)
        .fold(10.0, f64::max)
        .min(180.0);
    let root = SVGBackend::new(path, (640, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "angle error vs radius (red: in, blue: out; light: in/out call wrong)",
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..r_max, 0.0..max_err)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("true radius (mm)")
        .y_desc("angle error (deg)")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(records.iter().map(|r| {
            let truly_in = r.r_true_mm <= threshold;
            let right = truly_in == (r.r_mm <= threshold);
            let base = if truly_in { RED } else { BLUE };
            let color = if right { base.mix(0.8) } else { base.mix(0.25) };
            Circle::new(
                (r.r_true_mm as f64, r.angle_error_deg() as f64),
                2,
                color.filled(),
            )
        }))
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// Fig 6.2 right: the share of right in/out calls per true-radius bin (0.5 mm wide), red bars
/// where the truth is in, blue where it is out.
fn inout_bars(
    path: &Path,
    records: &[Record],
    r_max: f64,
    threshold: f32,
) -> Result<(), TrainError> {
    let width = 0.5;
    let bins = (r_max / width).ceil().max(1.0) as usize;
    let mut right = vec![0usize; bins];
    let mut total = vec![0usize; bins];
    for r in records {
        let b = ((r.r_true_mm as f64 / width) as usize).min(bins - 1);
        total[b] += 1;
        right[b] += usize::from((r.r_true_mm <= threshold) == (r.r_mm <= threshold));
    }
    let root = SVGBackend::new(path, (640, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "in/out calls right, per true radius (red: truly in, blue: truly out)",
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..r_max, 0.0..100.0)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("true radius (mm)")
        .y_desc("right (%)")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series((0..bins).filter(|&b| total[b] > 0).map(|b| {
            let x0 = b as f64 * width;
            let color = if x0 + 0.5 * width <= threshold as f64 {
                RED
            } else {
                BLUE
            };
            let pct = 100.0 * right[b] as f64 / total[b] as f64;
            Rectangle::new(
                [(x0 + 0.05 * width, 0.0), (x0 + 0.95 * width, pct)],
                color.mix(0.7).filled(),
            )
        }))
        .map_err(|e| plot_error(path, e))?;
    // Each bar's share and scene count ("0%/43"), so a bin with no right call shows too.
    chart
        .draw_series((0..bins).filter(|&b| total[b] > 0).map(|b| {
            let pct = 100.0 * right[b] as f64 / total[b] as f64;
            Text::new(
                format!("{pct:.0}%/{}", total[b]),
                (b as f64 * width + 0.05 * width, (pct + 2.0).min(96.0)),
                ("sans-serif", 9),
            )
        }))
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

/// Reliability diagram: per confidence bin, the share of estimates within the tolerance
/// (bars at the bins' mean confidence) against the diagonal of a calibrated confidence.
pub fn reliability(
    path: &Path,
    bins: &[crate::reproduce::CalibrationBin],
    tolerance_deg: f64,
) -> Result<(), TrainError> {
    let root = SVGBackend::new(path, (560, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    let caption = format!("reliability: share within {tolerance_deg} deg per confidence bin");
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("confidence (bin mean)")
        .y_desc(format!("share with angle error <= {tolerance_deg} deg"))
        .draw()
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(LineSeries::new(
            [(0.0, 0.0), (1.0, 1.0)],
            BLACK.stroke_width(1),
        ))
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(LineSeries::new(
            bins.iter().map(|b| (b.mean_confidence, b.within)),
            BLUE.stroke_width(2),
        ))
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(
            bins.iter()
                .map(|b| Circle::new((b.mean_confidence, b.within), 4, BLUE.filled())),
        )
        .map_err(|e| plot_error(path, e))?;
    root.present().map_err(|e| plot_error(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_by_hand() {
        let mut v = vec![4.0, 1.0, 3.0, 2.0, 5.0];
        assert_eq!(quantile(&mut v, 0.5), 3.0);
        assert_eq!(quantile(&mut v, 0.25), 2.0);
        assert_eq!(quantile(&mut v, 0.1), 1.4);
    }

    #[test]
    fn angle_bands_wrap_errors() {
        // Estimates of 359° for a true 1° are -2° errors, not +358°.
        let points: Vec<(f64, f64)> = (0..10).map(|i| (1.0 + i as f64 * 0.1, 359.0)).collect();
        let b = bands(&points, 0.0, 30.0, 1, Some(360.0));
        assert_eq!(b.len(), 1);
        assert!(b[0].1 < 15.0 && b[0].1 > 10.0, "{:?}", b[0]);
    }
}
