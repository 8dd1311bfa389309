//! PNG plots of a formation's flight: the load against its reference, every vehicle's position,
//! the formation seen from above, and the cables' tensions against their shares.

use crate::formation_sim::FormationRow;
use crate::plots::{canvas, draw_time_series, Panel, PlotError, Series, DESIRED, SOLID, THIRD};
use plotters::prelude::*;
use std::path::Path;

/// One colour per vehicle, none of them the load's, its reference's or `p_des`'s.
const VEHICLE_COLORS: [RGBColor; 4] = [
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];
const VEHICLE_LABELS: [&str; 4] = ["vehicle 1", "vehicle 2", "vehicle 3", "vehicle 4"];
const SHARE_LABELS: [&str; 4] = ["share 1", "share 2", "share 3", "share 4"];
const AXES: [&str; 3] = ["north [m]", "east [m]", "down [m]"];

/// A labelled, coloured path of (east, north) points.
type PathLine<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

fn points(rows: &[FormationRow], f: impl Fn(&FormationRow) -> Option<f64>) -> Vec<(f64, f64)> {
    rows.iter().filter_map(|r| Some((r.t, f(r)?))).collect()
}

/// Writes every figure of the flight into `dir`; returns the files written.
pub fn write_all(dir: &Path, rows: &[FormationRow]) -> Result<Vec<String>, PlotError> {
    let count = rows.first().map_or(0, |r| r.vehicles.len());
    let load: Vec<Panel<'_>> = (0..3)
        .map(|a| Panel {
            y_label: AXES[a],
            series: vec![
                Series {
                    label: "actual p_L",
                    points: points(rows, |r| Some(r.load_position[a])),
                    color: SOLID,
                    dashed: false,
                },
                Series {
                    label: "desired p_des",
                    points: points(rows, |r| Some(r.desired[a])),
                    color: DESIRED,
                    dashed: true,
                },
                Series {
                    label: "reference p_ref",
                    points: points(rows, |r| Some(r.reference[a])),
                    color: THIRD,
                    dashed: true,
                },
            ],
        })
        .collect();
    let vehicles: Vec<Panel<'_>> = (0..3)
        .map(|a| Panel {
            y_label: AXES[a],
            series: (0..count)
                .map(|i| Series {
                    label: VEHICLE_LABELS[i],
                    points: points(rows, |r| Some(r.vehicles[i].position[a])),
                    color: VEHICLE_COLORS[i],
                    dashed: false,
                })
                .collect(),
        })
        .collect();
    let tensions = vec![Panel {
        y_label: "tension [N]",
        series: (0..count)
            .flat_map(|i| {
                [
                    Series {
                        label: VEHICLE_LABELS[i],
                        points: points(rows, |r| Some(r.vehicles[i].tension_n)),
                        color: VEHICLE_COLORS[i],
                        dashed: false,
                    },
                    Series {
                        label: SHARE_LABELS[i],
                        points: points(rows, |r| Some(r.vehicles[i].share_tension_n)),
                        color: VEHICLE_COLORS[i],
                        dashed: true,
                    },
                ]
            })
            .collect(),
    }];
    let figures = [
        (
            "load_position.png",
            "Load position: actual, compliant desired p_des, reference p_ref",
            load,
        ),
        (
            "vehicle_positions.png",
            "Every vehicle's position",
            vehicles,
        ),
        (
            "tensions.png",
            "Cable tensions in the plant (solid) and the allocation's shares (dashed)",
            tensions,
        ),
    ];
    let mut written = Vec::new();
    for (name, title, panels) in figures {
        draw_time_series(&dir.join(name), title, &panels)?;
        written.push(name.to_string());
    }
    draw_top_view(&dir.join("top_view.png"), rows)?;
    written.push("top_view.png".to_string());
    Ok(written)
}

/// The formation from above (east to the right, north up): the load's and the vehicles' paths,
/// and the cables every 3 s.
fn draw_top_view(path: &Path, rows: &[FormationRow]) -> Result<(), PlotError> {
    let err = |e: &dyn std::fmt::Display| PlotError {
        file: path.display().to_string(),
        message: e.to_string(),
    };
    let all = rows.iter().flat_map(|r| {
        core::iter::once(r.load_position)
            .chain(core::iter::once(r.reference))
            .chain(r.vehicles.iter().map(|v| v.position))
    });
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in all {
        lo = lo.min(p.x).min(p.y);
        hi = hi.max(p.x).max(p.y);
    }
    if !lo.is_finite() {
        return Err(err(&"no rows"));
    }
    let (lo, hi) = (lo - 0.2, hi + 0.2);
    let root = canvas(path, (900, 900));
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Top view: load, reference and vehicles; cables every 3 s",
            ("sans-serif", 20),
        )
        .margin(20)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(lo..hi, lo..hi)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("east [m]")
        .y_desc("north [m]")
        .draw()
        .map_err(|e| err(&e))?;
    let east_north = |p: &slungload_sitl::Vec3| (p.y, p.x);
    let mut lines: Vec<PathLine<'_>> = vec![
        (
            "reference p_ref",
            THIRD,
            rows.iter().map(|r| east_north(&r.reference)).collect(),
        ),
        (
            "load p_L",
            SOLID,
            rows.iter().map(|r| east_north(&r.load_position)).collect(),
        ),
    ];
    let count = rows.first().map_or(0, |r| r.vehicles.len());
    for i in 0..count {
        lines.push((
            VEHICLE_LABELS[i],
            VEHICLE_COLORS[i],
            rows.iter()
                .map(|r| east_north(&r.vehicles[i].position))
                .collect(),
        ));
    }
    for (label, color, points) in lines {
        chart
            .draw_series(LineSeries::new(
                points,
                ShapeStyle::from(&color).stroke_width(2),
            ))
            .map_err(|e| err(&e))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    let snapshots = rows
        .iter()
        .filter(|r| (r.t / 3.0 - (r.t / 3.0).round()).abs() < 1e-6);
    for r in snapshots {
        for (i, v) in r.vehicles.iter().enumerate() {
            chart
                .draw_series(LineSeries::new(
                    [east_north(&v.position), east_north(&r.load_position)],
                    ShapeStyle::from(&VEHICLE_COLORS[i].mix(0.5)).stroke_width(1),
                ))
                .map_err(|e| err(&e))?;
        }
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .background_style(WHITE.mix(0.8))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))
}
