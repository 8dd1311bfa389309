//! PNG plots of a flight, matching the paper's Figs. 2-12.

use crate::record::Row;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use thiserror::Error;

/// The one font of every plot, shipped with the binary (DejaVu Sans, its licence beside it in
/// `assets/fonts/`): text is rendered without the system's fontconfig and freetype, which a
/// minimal companion-computer image does not have.
const FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// A PNG canvas of `size` pixels at `path`, with the plots' font registered.
pub(crate) fn canvas(path: &Path, size: (u32, u32)) -> DrawingArea<BitMapBackend<'_>, Shift> {
    static FONT_REGISTERED: std::sync::Once = std::sync::Once::new();
    FONT_REGISTERED.call_once(|| {
        // The bytes are the font's: a failure here is a broken build, caught by every plot test.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
    BitMapBackend::new(path, size).into_drawing_area()
}

/// A plot could not be drawn or written.
#[derive(Debug, Error)]
#[error("plot {file}: {message}")]
pub struct PlotError {
    pub(crate) file: String,
    pub(crate) message: String,
}

/// One line of a panel.
pub(crate) struct Series<'a> {
    pub(crate) label: &'a str,
    pub(crate) points: Vec<(f64, f64)>,
    pub(crate) color: RGBColor,
    pub(crate) dashed: bool,
}

/// One panel (one y axis) of a time-series figure.
pub(crate) struct Panel<'a> {
    pub(crate) y_label: &'a str,
    pub(crate) series: Vec<Series<'a>>,
}

pub(crate) const SOLID: RGBColor = RGBColor(31, 119, 180);
pub(crate) const DESIRED: RGBColor = RGBColor(214, 39, 40);
pub(crate) const THIRD: RGBColor = RGBColor(44, 160, 44);

fn series<'a>(
    rows: &[Row],
    label: &'a str,
    color: RGBColor,
    dashed: bool,
    f: impl Fn(&Row) -> Option<f64>,
) -> Series<'a> {
    Series {
        label,
        points: rows.iter().filter_map(|r| Some((r.t, f(r)?))).collect(),
        color,
        dashed,
    }
}

pub(crate) fn draw_time_series(
    path: &Path,
    title: &str,
    panels: &[Panel<'_>],
) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError {
        file: path.display().to_string(),
        message: e.to_string(),
    };
    let height = 260 * panels.len() as u32 + 40;
    let root = canvas(path, (1000, height));
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let areas = root.split_evenly((panels.len(), 1));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let all = panel.series.iter().flat_map(|s| s.points.iter());
        let (mut t0, mut t1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(t, y) in all {
            t0 = t0.min(t);
            t1 = t1.max(t);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !t0.is_finite() {
            continue;
        }
        let pad = ((y1 - y0) * 0.08).max(1e-3);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(t0..t1.max(t0 + 1e-9), (y0 - pad)..(y1 + pad))
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(panel.y_label)
            .draw()
            .map_err(|e| err(&e))?;
        for s in &panel.series {
            let style = ShapeStyle::from(&s.color).stroke_width(2);
            let color = s.color;
            if s.dashed {
                chart
                    .draw_series(DashedLineSeries::new(s.points.iter().copied(), 6, 4, style))
                    .map_err(|e| err(&e))?
                    .label(s.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            } else {
                chart
                    .draw_series(LineSeries::new(s.points.iter().copied(), style))
                    .map_err(|e| err(&e))?
                    .label(s.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))
}

/// A labelled vector quantity of a row, per axis (`None` where it does not exist).
type Quantity<'a> = (&'a str, fn(&Row) -> [Option<f64>; 3]);

/// Three panels (x, y, z) comparing an actual and a desired vector.
fn xyz_panels<'a>(
    rows: &[Row],
    labels: [&'a str; 3],
    actual: Quantity<'a>,
    desired: Quantity<'a>,
    third: Option<Quantity<'a>>,
) -> Vec<Panel<'a>> {
    (0..3)
        .map(|i| {
            let mut s = vec![
                series(rows, actual.0, SOLID, false, |r| actual.1(r)[i]),
                series(rows, desired.0, DESIRED, true, |r| desired.1(r)[i]),
            ];
            if let Some((label, f)) = third {
                s.push(series(rows, label, THIRD, true, |r| f(r)[i]));
            }
            Panel {
                y_label: labels[i],
                series: s,
            }
        })
        .collect()
}

fn some3(v: [f64; 3]) -> [Option<f64>; 3] {
    v.map(Some)
}

/// Euler angles (roll, pitch, yaw) in degrees, ZYX as PX4 logs them.
fn euler_deg(q: &slungload_core::Quat) -> [Option<f64>; 3] {
    let (r, p, y) = q.euler_angles();
    [
        Some(r.to_degrees()),
        Some(p.to_degrees()),
        Some(y.to_degrees()),
    ]
}

/// Writes every figure of the flight into `dir`; returns the files written.
pub fn write_all(dir: &Path, rows: &[Row]) -> Result<Vec<String>, PlotError> {
    let mut written = Vec::new();
    let mut out = |name: &str, title: &str, panels: Vec<Panel<'_>>| -> Result<(), PlotError> {
        draw_time_series(&dir.join(name), title, &panels)?;
        written.push(name.to_string());
        Ok(())
    };
    out(
        "force.png",
        "External force on the load: actual and estimated (Fig. 2)",
        xyz_panels(
            rows,
            ["F_x [N]", "F_y [N]", "F_z [N]"],
            ("estimated f_hat", |r| [r.f_hat_x, r.f_hat_y, r.f_hat_z]),
            ("actual f_ext", |r| [r.f_ext_x, r.f_ext_y, r.f_ext_z]),
            None,
        ),
    )?;
    out(
        "load_position.png",
        "Load position: actual, compliant desired p_des, reference p_ref (Figs. 3, 9)",
        xyz_panels(
            rows,
            ["north [m]", "east [m]", "down [m]"],
            ("actual p_L", |r| some3([r.p_l_x, r.p_l_y, r.p_l_z])),
            ("desired p_des", |r| [r.p_des_x, r.p_des_y, r.p_des_z]),
            Some(("reference p_ref", |r| [r.p_ref_x, r.p_ref_y, r.p_ref_z])),
        ),
    )?;
    out(
        "cable_direction.png",
        "Cable direction q (vehicle to load): actual and commanded (Figs. 4, 10)",
        xyz_panels(
            rows,
            ["q_x", "q_y", "q_z"],
            ("actual q", |r| some3([r.q_x, r.q_y, r.q_z])),
            ("commanded q_d", |r| [r.q_d_x, r.q_d_y, r.q_d_z]),
            None,
        ),
    )?;
    out(
        "attitude.png",
        "Vehicle attitude: actual and setpoint, Euler ZYX (Figs. 6, 11)",
        xyz_panels(
            rows,
            ["roll [deg]", "pitch [deg]", "yaw [deg]"],
            ("actual", |r| euler_deg(&r.attitude())),
            ("setpoint", |r| euler_deg(&r.setpoint_attitude())),
            None,
        ),
    )?;
    out(
        "cable_thrust.png",
        "Cable thrust vector on the load, T_L q (Fig. 7)",
        xyz_panels(
            rows,
            ["T_L q_x [N]", "T_L q_y [N]", "T_L q_z [N]"],
            ("T_L q", |r| {
                some3([
                    r.tension_n * r.q_x,
                    r.tension_n * r.q_y,
                    r.tension_n * r.q_z,
                ])
            }),
            ("|T_L|", |r| [None, None, Some(r.tension_n)]),
            None,
        ),
    )?;
    out(
        "vehicle_thrust.png",
        "Vehicle thrust: applied and setpoint (Fig. 8)",
        vec![Panel {
            y_label: "thrust [N]",
            series: vec![
                series(rows, "applied", SOLID, false, |r| Some(r.thrust_n)),
                series(rows, "setpoint", DESIRED, true, |r| Some(r.sp_thrust_n)),
            ],
        }],
    )?;
    draw_path_3d(&dir.join("path_3d.png"), rows)?;
    written.push("path_3d.png".to_string());
    Ok(written)
}

/// The 3D path of reference, load and vehicle (Figs. 5, 12), drawn with height up.
fn draw_path_3d(path: &Path, rows: &[Row]) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError {
        file: path.display().to_string(),
        message: e.to_string(),
    };
    // Plotters' 3D axes are (x, y-up, z): north, height (= -down), east.
    type Path3 = fn(&Row) -> Option<(f64, f64, f64)>;
    let paths: [(&str, RGBColor, Path3); 3] = [
        ("reference p_ref", THIRD, |r| {
            r.reference().map(|p| (p.x, -p.z, p.y))
        }),
        ("load p_L", SOLID, |r| Some((r.p_l_x, -r.p_l_z, r.p_l_y))),
        ("vehicle p_V", DESIRED, |r| {
            Some((r.p_v_x, -r.p_v_z, r.p_v_y))
        }),
    ];
    let points = || paths.iter().flat_map(|(_, _, f)| rows.iter().filter_map(f));
    let (mut lo, mut hi, mut h_lo, mut h_hi) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (n, h, e) in points() {
        lo = lo.min(n).min(e);
        hi = hi.max(n).max(e);
        h_lo = h_lo.min(h);
        h_hi = h_hi.max(h);
    }
    if !lo.is_finite() {
        return Err(PlotError {
            file: path.display().to_string(),
            message: "no rows".into(),
        });
    }
    let root = canvas(path, (900, 800));
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "3D path: reference, load, vehicle (Figs. 5, 12); axes north, up, east [m]",
            ("sans-serif", 20),
        )
        .margin(20)
        .build_cartesian_3d(
            (lo - 0.2)..(hi + 0.2),
            (h_lo - 0.2)..(h_hi + 0.2),
            (lo - 0.2)..(hi + 0.2),
        )
        .map_err(|e| err(&e))?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.7;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart
        .configure_axes()
        .x_labels(5)
        .y_labels(5)
        .z_labels(5)
        .draw()
        .map_err(|e| err(&e))?;
    for (label, color, f) in paths {
        chart
            .draw_series(LineSeries::new(
                rows.iter().filter_map(f),
                ShapeStyle::from(&color).stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}

/// One panel of a histogram figure: the values of one figure over many runs.
pub struct HistogramPanel<'a> {
    /// What the values are, with units.
    pub x_label: &'a str,
    /// The values.
    pub values: Vec<f64>,
    /// A bound to mark, if the figure has one.
    pub bound: Option<f64>,
}

/// Histograms, two panels a row, 30 bins each; a bound is a dashed red line.
pub fn write_histograms(
    path: &Path,
    title: &str,
    panels: &[HistogramPanel<'_>],
) -> Result<(), PlotError> {
    const BINS: usize = 30;
    let err = |e: &dyn std::fmt::Display| PlotError {
        file: path.display().to_string(),
        message: e.to_string(),
    };
    let rows = panels.len().div_ceil(2).max(1);
    let root = canvas(path, (1000, 280 * rows as u32 + 40));
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| err(&e))?;
    let areas = root.split_evenly((rows, 2));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let (lo, hi) = panel
            .values
            .iter()
            .chain(panel.bound.iter())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if !lo.is_finite() {
            continue;
        }
        let width = ((hi - lo) / BINS as f64).max(1e-12);
        let mut counts = [0usize; BINS];
        for v in &panel.values {
            counts[(((v - lo) / width) as usize).min(BINS - 1)] += 1;
        }
        let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64 * 1.1;
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(lo..(lo + width * BINS as f64), 0.0..top)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc(panel.x_label)
            .y_desc("runs")
            .x_labels(6)
            .draw()
            .map_err(|e| err(&e))?;
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &n)| {
                let x0 = lo + i as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width, n as f64)], SOLID.filled())
            }))
            .map_err(|e| err(&e))?;
        if let Some(b) = panel.bound {
            let style = ShapeStyle::from(&DESIRED).stroke_width(2);
            chart
                .draw_series(DashedLineSeries::new([(b, 0.0), (b, top)], 6, 4, style))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))
}
