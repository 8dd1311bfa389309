//! The fault sweep's report: `sweep.json`, the markdown table of the grid and the margin, and the
//! two plots (the grid's heat map of tracking, the tracking against the loop delay).

use super::{Outcome, SweepError, SweepReport, BOUNDS};
use plotters::prelude::*;
use std::path::Path;

/// Writes the report under `out`: `sweep.json`, the markdown table and the two plots.
pub(super) fn write(out: &Path, report: &SweepReport) -> Result<(), SweepError> {
    let fail = |path: &Path, e: &dyn std::fmt::Display| SweepError::Output {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(out).map_err(|e| fail(out, &e))?;
    for (name, rows) in [
        ("faults.csv", &report.grid),
        ("margin.csv", &report.margin_scan),
    ] {
        let path = out.join(name);
        let mut w = csv::Writer::from_path(&path).map_err(|e| fail(&path, &e))?;
        for row in rows {
            w.serialize(row).map_err(|e| fail(&path, &e))?;
        }
        w.flush().map_err(|e| fail(&path, &e))?;
    }
    let path = out.join("faults.md");
    std::fs::write(&path, markdown(report)).map_err(|e| fail(&path, &e))?;
    let path = out.join("faults.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(report).map_err(|e| fail(&path, &e))?,
    )
    .map_err(|e| fail(&path, &e))?;
    let path = out.join("faults_heatmap.png");
    heat_map(&path, &report.grid).map_err(|e| fail(&path, &e))?;
    if !report.margin_scan.is_empty() {
        let path = out.join("margin.png");
        margin_plot(&path, &report.margin_scan).map_err(|e| fail(&path, &e))?;
    }
    Ok(())
}

/// The tables of `docs/robustness.md` section 1, as measured: the grid (one table per dropout
/// setting, loss by latency), the margins, and the margin scan.
pub(super) fn markdown(report: &SweepReport) -> String {
    use std::fmt::Write;
    let or_dash = |x: Option<f64>, f: &dyn Fn(f64) -> String| x.map_or("-".into(), f);
    let verdict = |o: &Outcome| if o.inside_bounds { "in" } else { "**out**" };
    let mut md = String::new();
    let latencies = dedup(report.grid.iter().map(|o| o.latency_ms));
    let losses = dedup(report.grid.iter().map(|o| o.loss));
    for dropouts in [false, true] {
        let cells: Vec<&Outcome> = report
            .grid
            .iter()
            .filter(|o| o.dropouts == dropouts)
            .collect();
        if cells.is_empty() {
            continue;
        }
        let title = if dropouts {
            "Load-tracker dropouts: 150 ms every 3 s."
        } else {
            "No load-tracker dropouts."
        };
        let _ = writeln!(md, "**{title}** Each cell: tracking RMS / largest swing / max \\|f̂ − f\\| / max compliance error / hold setpoints while flying / verdict.\n");
        let _ = write!(md, "| loss \\ one-way latency (loop) |");
        for l in &latencies {
            let loop_ms = cells
                .iter()
                .find(|o| o.latency_ms == *l)
                .map_or(2.0 * l, |o| o.loop_delay_ms);
            let _ = write!(md, " {l:.0} ms ({loop_ms:.0} ms) |");
        }
        let _ = writeln!(md, "\n|---|{}", "---|".repeat(latencies.len()));
        for loss in &losses {
            let _ = write!(md, "| {:.0} % |", 100.0 * loss);
            for l in &latencies {
                match cells.iter().find(|o| o.loss == *loss && o.latency_ms == *l) {
                    Some(o) => {
                        let _ = write!(
                            md,
                            " {} / {} / {} / {} / {} / {} |",
                            or_dash(o.tracking_rms_m, &|x| format!("{x:.3} m")),
                            or_dash(o.max_swing_deg, &|x| format!("{x:.0}°")),
                            or_dash(o.estimation_error_n, &|x| format!("{x:.2} N")),
                            or_dash(o.compliance_error, &|x| format!("{:.1} %", 100.0 * x)),
                            o.failsafe_setpoints,
                            verdict(o)
                        );
                    }
                    None => md.push_str(" - |"),
                }
            }
            md.push('\n');
        }
        md.push('\n');
    }
    if report.margin_scan.is_empty() {
        return md;
    }
    let margin = |m: Option<f64>| m.map_or("none".into(), |m| format!("**{m:.0} ms**"));
    let _ = writeln!(
        md,
        "| | latency margin (loop delay added) |\n|---|---|\n| prediction off | {} |\n| prediction on (default gains, default `[prediction]`) | {} |\n",
        margin(report.margin_without_prediction_ms),
        margin(report.margin_with_prediction_ms)
    );
    md.push_str("| loop delay added | prediction | tracking RMS | largest swing | max \\|f̂ − f\\| | max compliance error | hold setpoints | inside |\n|---|---|---|---|---|---|---|---|\n");
    for o in &report.margin_scan {
        let _ = writeln!(
            md,
            "| {:.0} ms | {} | {} | {} | {} | {} | {} | {} |",
            o.loop_delay_ms,
            if o.prediction { "on" } else { "off" },
            or_dash(o.tracking_rms_m, &|x| format!("{x:.3} m")),
            or_dash(o.max_swing_deg, &|x| format!("{x:.0}°")),
            or_dash(o.estimation_error_n, &|x| format!("{x:.2} N")),
            or_dash(o.compliance_error, &|x| format!("{:.1} %", 100.0 * x)),
            o.failsafe_setpoints,
            if o.inside_bounds { "yes" } else { "**no**" }
        );
    }
    md
}

/// Green at 0, red at the tracking bound and beyond.
fn shade(rms_m: f64) -> RGBColor {
    let x = (rms_m / BOUNDS.tracking_rms_m).clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| (a + (b - a) * x) as u8;
    RGBColor(lerp(46.0, 214.0), lerp(160.0, 39.0), lerp(67.0, 40.0))
}

/// Tracking RMS per cell, latency across and loss down, one panel without and one with dropouts.
/// Each cell says its RMS and largest swing; a cell outside its bounds is crossed out, and one in
/// which a failsafe fired is marked FS.
fn heat_map(path: &Path, grid: &[Outcome]) -> Result<(), Box<dyn std::error::Error>> {
    let root = crate::plots::canvas(path, (1200, 560));
    root.fill(&WHITE)?;
    let root = root.titled(
        "paper flight through SITL + bridge: tracking RMS (m) and largest swing (deg) per fault cell",
        ("sans-serif", 20),
    )?;
    let panels = root.split_evenly((1, 2));
    let latencies: Vec<f64> = dedup(grid.iter().map(|o| o.latency_ms));
    let losses: Vec<f64> = dedup(grid.iter().map(|o| o.loss));
    for (panel, dropouts) in panels.iter().zip([false, true]) {
        let caption = if dropouts {
            "with load-tracker dropouts (150 ms every 3 s)"
        } else {
            "no dropouts"
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(
                -0.5..latencies.len().max(1) as f64 - 0.5,
                -0.5..losses.len().max(1) as f64 - 0.5,
            )?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(latencies.len().max(1))
            .y_labels(losses.len().max(1))
            .x_label_formatter(&|x| {
                index(*x)
                    .and_then(|i| latencies.get(i))
                    .map_or(String::new(), |l| format!("{l:.0}"))
            })
            .y_label_formatter(&|y| {
                index(*y)
                    .and_then(|i| losses.get(i))
                    .map_or(String::new(), |l| format!("{:.0} %", 100.0 * l))
            })
            .x_desc("added one-way latency, ms (each direction, plus up to 20 % at random)")
            .y_desc("packet loss (each direction)")
            .draw()?;
        for o in grid.iter().filter(|o| o.dropouts == dropouts) {
            let (Some(i), Some(j)) = (
                latencies.iter().position(|&l| l == o.latency_ms),
                losses.iter().position(|&l| l == o.loss),
            ) else {
                continue;
            };
            let (x, y) = (i as f64, j as f64);
            let color = o.tracking_rms_m.map_or(RGBColor(120, 120, 120), shade);
            chart.draw_series([Rectangle::new(
                [(x - 0.47, y - 0.47), (x + 0.47, y + 0.47)],
                color.filled(),
            )])?;
            let text = match (o.tracking_rms_m, o.max_swing_deg) {
                (Some(r), Some(s)) => format!("{r:.3} m  {s:.0}°"),
                _ => "failed".into(),
            };
            let flags = format!(
                "{}{}",
                if o.inside_bounds { "" } else { "OUT " },
                if o.failsafe_setpoints > 0 { "FS" } else { "" }
            );
            let style = ("sans-serif", 15).into_font().color(&WHITE);
            chart.draw_series([
                Text::new(text, (x - 0.4, y + 0.15), style.clone()),
                Text::new(flags, (x - 0.4, y - 0.15), style),
            ])?;
        }
    }
    root.present()?;
    Ok(())
}

/// Tracking RMS against the loop delay, prediction off and on, with the bound.
fn margin_plot(path: &Path, scan: &[Outcome]) -> Result<(), Box<dyn std::error::Error>> {
    let root = crate::plots::canvas(path, (900, 500));
    root.fill(&WHITE)?;
    let max_delay = scan.iter().map(|o| o.loop_delay_ms).fold(10.0, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "latency margin: tracking RMS against the loop's added delay (SITL + bridge)",
            ("sans-serif", 18),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_delay * 1.05, 0.0..0.3)?;
    chart
        .configure_mesh()
        .x_desc("loop delay added (uplink + downlink), ms")
        .y_desc("tracking RMS, m (clipped at 0.3)")
        .draw()?;
    chart
        .draw_series(LineSeries::new(
            [
                (0.0, BOUNDS.tracking_rms_m),
                (max_delay * 1.05, BOUNDS.tracking_rms_m),
            ],
            BLACK.stroke_width(1),
        ))?
        .label("bound (0.15 m)")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
    for (prediction, color, label) in [
        (false, RGBColor(214, 39, 40), "without prediction"),
        (true, RGBColor(31, 119, 180), "with prediction"),
    ] {
        let points: Vec<(f64, f64)> = scan
            .iter()
            .filter(|o| o.prediction == prediction)
            .map(|o| (o.loop_delay_ms, o.tracking_rms_m.unwrap_or(0.3).min(0.3)))
            .collect();
        chart
            .draw_series(LineSeries::new(points.clone(), color.stroke_width(2)))?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
        chart.draw_series(
            points
                .iter()
                .zip(scan.iter().filter(|o| o.prediction == prediction))
                .map(|(&p, o)| {
                    let style = if o.inside_bounds {
                        color.filled()
                    } else {
                        color.stroke_width(2)
                    };
                    Circle::new(p, 5, style)
                }),
        )?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// The grid index an axis position names, if it is one (the mesh's labels fall on whole numbers).
fn index(x: f64) -> Option<usize> {
    ((x - x.round()).abs() < 1e-6 && x >= -1e-6).then(|| x.round() as usize)
}

/// The distinct values, in increasing order.
fn dedup(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}
