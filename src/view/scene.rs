//! The flight at one instant as Foxglove's own schemas draw it: a 3D scene in NED, the frame
//! transforms that stand it upright, and the series a plot panel wants. Pure: a row in, messages
//! out.
//!
//! The scene's data stay in NED (`frame_id = "ned"`, metres, z down). Foxglove's 3D panel draws
//! z up, so the transform `world -> ned` turns NED into ENU (x east, y north, z up): the vehicle
//! flies above the ground there, as an operator sees it.

use crate::record::Row;
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, FrameTransform, FrameTransforms, LinePrimitive, Point3,
    Pose, PoseInFrame, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, Vector3,
};
use serde::Serialize;
use slungload_core::{Quat, Vec3};

/// The frame the scene's data are in: the autopilot's local NED.
pub const NED_FRAME: &str = "ned";
/// The display frame: ENU, z up.
pub const WORLD_FRAME: &str = "world";
/// The vehicle's body frame, FRD, as the controller knows it (the bridge, the sim).
pub const BODY_FRAME: &str = "body_frd";
/// The vehicle's body frame in the SITL's ground truth: beside the bridge's in the demo's view, so
/// a frame of its own.
pub const TRUTH_BODY_FRAME: &str = "truth_body_frd";

/// An arrow this long per newton of force, m/N.
const ARROW_M_PER_N: f64 = 0.25;

/// A timestamp of `ns` nanoseconds.
pub fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn vector(v: &Vec3) -> Vector3 {
    Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn point(v: &Vec3) -> Point3 {
    Point3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn quaternion(q: &Quat) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn pose(position: &Vec3, orientation: &Quat) -> Pose {
    Pose {
        position: Some(vector(position)),
        orientation: Some(quaternion(orientation)),
    }
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

/// The rotation taking NED's axes onto ENU's: 180 deg about (1, 1, 0)/sqrt 2, which swaps north
/// and east and turns down into up.
pub fn ned_to_enu() -> Quat {
    Quat::from_quaternion(nalgebra::Quaternion::new(
        0.0,
        std::f64::consts::FRAC_1_SQRT_2,
        std::f64::consts::FRAC_1_SQRT_2,
        0.0,
    ))
}

/// An arrow from `at` along `force` (N), `ARROW_M_PER_N` long per newton; none under 10 mN.
fn force_arrow(at: &Vec3, force: &Vec3, rgba: Color) -> Option<ArrowPrimitive> {
    let length = force.norm() * ARROW_M_PER_N;
    if length < 0.01 * ARROW_M_PER_N {
        return None;
    }
    // Foxglove's arrow points along its pose's +x.
    let along = Quat::rotation_between(&Vec3::x(), force)
        .unwrap_or_else(|| Quat::from_axis_angle(&Vec3::z_axis(), std::f64::consts::PI));
    Some(ArrowPrimitive {
        pose: Some(pose(at, &along)),
        shaft_length: 0.8 * length,
        shaft_diameter: 0.03,
        head_length: 0.2 * length,
        head_diameter: 0.07,
        color: Some(rgba),
    })
}

fn sphere(at: &Vec3, diameter_m: f64, rgba: Color) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(pose(at, &Quat::identity())),
        size: Some(Vector3 {
            x: diameter_m,
            y: diameter_m,
            z: diameter_m,
        }),
        color: Some(rgba),
    }
}

fn entity(id: &str, ns: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(timestamp(ns)),
        frame_id: NED_FRAME.into(),
        id: id.into(),
        frame_locked: true,
        ..Default::default()
    }
}

/// The scene of `row`: the vehicle (a box at its attitude), the cable, the load, the reference
/// `p_ref` (grey), the compliant target `p_des` (green), the estimated force `f_hat` (blue arrow at
/// the load) and, where the writer knew it, the true force `f_ext` (red arrow).
pub fn scene(row: &Row, ns: u64) -> SceneUpdate {
    let vehicle = row.vehicle_position();
    let load = row.load_position();
    let mut body = entity("vehicle", ns);
    body.cubes.push(CubePrimitive {
        pose: Some(pose(&vehicle, &row.attitude())),
        size: Some(Vector3 {
            x: 0.5,
            y: 0.5,
            z: 0.12,
        }),
        color: Some(color(0.2, 0.2, 0.25, 1.0)),
    });
    let mut cable = entity("cable", ns);
    cable.lines.push(LinePrimitive {
        r#type: foxglove::messages::line_primitive::Type::LineStrip as i32,
        pose: Some(pose(&Vec3::zeros(), &Quat::identity())),
        thickness: 0.02,
        points: vec![point(&vehicle), point(&load)],
        color: Some(color(0.9, 0.8, 0.3, 1.0)),
        ..Default::default()
    });
    let mut payload = entity("load", ns);
    payload
        .spheres
        .push(sphere(&load, 0.2, color(0.85, 0.45, 0.1, 1.0)));
    let mut entities = vec![body, cable, payload];
    if let Some(reference) = row.reference() {
        let mut e = entity("p_ref", ns);
        e.spheres
            .push(sphere(&reference, 0.12, color(0.6, 0.6, 0.6, 0.6)));
        entities.push(e);
    }
    if let Some(desired) = row.desired() {
        let mut e = entity("p_des", ns);
        e.spheres
            .push(sphere(&desired, 0.14, color(0.2, 0.8, 0.3, 0.6)));
        entities.push(e);
    }
    // Every scene has both arrow entities, empty when there is no force to draw, so that an arrow
    // of the last scene does not stay on screen.
    let mut estimate = entity("f_hat", ns);
    estimate.arrows.extend(
        row.force_estimate()
            .and_then(|f| force_arrow(&load, &f, color(0.2, 0.4, 1.0, 1.0))),
    );
    entities.push(estimate);
    let mut truth = entity("f_ext", ns);
    truth.arrows.extend(
        row.force_true()
            .and_then(|f| force_arrow(&load, &f, color(0.9, 0.15, 0.15, 1.0))),
    );
    entities.push(truth);
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

/// The frames of `row`: `world -> ned` (NED shown upright) and `ned -> body_frame` (the vehicle).
pub fn transforms(row: &Row, ns: u64, body_frame: &str) -> FrameTransforms {
    let frame = |parent: &str, child: &str, at: &Vec3, q: &Quat| FrameTransform {
        timestamp: Some(timestamp(ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(vector(at)),
        rotation: Some(quaternion(q)),
    };
    FrameTransforms {
        transforms: vec![
            frame(WORLD_FRAME, NED_FRAME, &Vec3::zeros(), &ned_to_enu()),
            frame(
                NED_FRAME,
                body_frame,
                &row.vehicle_position(),
                &row.attitude(),
            ),
        ],
    }
}

/// The load's pose in NED (its orientation is not measured: identity).
pub fn load_pose(row: &Row, ns: u64) -> PoseInFrame {
    PoseInFrame {
        timestamp: Some(timestamp(ns)),
        frame_id: NED_FRAME.into(),
        pose: Some(pose(&row.load_position(), &Quat::identity())),
    }
}

/// A vector with its norm, for a plot panel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Xyz {
    /// North, m or N.
    pub x: f64,
    /// East.
    pub y: f64,
    /// Down.
    pub z: f64,
    /// Its length.
    pub norm: f64,
}

impl From<Vec3> for Xyz {
    fn from(v: Vec3) -> Self {
        Xyz {
            x: v.x,
            y: v.y,
            z: v.z,
            norm: v.norm(),
        }
    }
}

/// The series of one instant, in SI units and NED (absent: `null`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Series {
    /// Time of the row, s.
    pub t_s: f64,
    /// `p_L - p_des`, m: the load's error from its compliant target.
    pub load_error_ned_m: Option<Xyz>,
    /// The estimated external force on the load, N.
    pub f_hat_ned_n: Option<Xyz>,
    /// The true external force, N (the simulator and the SITL only).
    pub f_ext_ned_n: Option<Xyz>,
    /// `p_des - p_ref`, m: how far the admittance filter has moved the target.
    pub compliant_offset_ned_m: Option<Xyz>,
    /// Thrust commanded, N.
    pub thrust_setpoint_n: f64,
    /// The vehicle's tilt, deg: the angle of body z from down.
    pub tilt_deg: f64,
    /// The cable's angle from down, deg.
    pub cable_angle_deg: f64,
    /// Cable tension, N.
    pub tension_n: f64,
    /// The load mass the controller flies with, kg.
    pub m_l_hat_kg: Option<f64>,
    /// Thrust made per newton commanded, identified.
    pub thrust_scale_hat: Option<f64>,
}

/// The series of `row`.
pub fn series(row: &Row) -> Series {
    let body_z = row.attitude() * Vec3::z();
    let desired = row.desired();
    Series {
        t_s: row.t,
        load_error_ned_m: desired.map(|d| (row.load_position() - d).into()),
        f_hat_ned_n: row.force_estimate().map(Xyz::from),
        f_ext_ned_n: row.force_true().map(Xyz::from),
        compliant_offset_ned_m: desired.zip(row.reference()).map(|(d, r)| (d - r).into()),
        thrust_setpoint_n: row.sp_thrust_n,
        tilt_deg: body_z.z.clamp(-1.0, 1.0).acos().to_degrees(),
        cable_angle_deg: row.cable_dir().z.clamp(-1.0, 1.0).acos().to_degrees(),
        tension_n: row.tension_n,
        m_l_hat_kg: row.m_l_hat_kg,
        thrust_scale_hat: row.thrust_scale_hat,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::RowParts;

    fn row(force_estimate: Option<Vec3>) -> Row {
        let attitude = Quat::from_axis_angle(&Vec3::x_axis(), 0.3);
        let zero = Vec3::zeros();
        Row::from(RowParts {
            t: 2.5,
            load_position: &Vec3::new(1.0, 2.0, -3.0),
            load_velocity: &zero,
            vehicle_position: &Vec3::new(1.0, 2.0, -4.2),
            vehicle_velocity: &zero,
            cable_dir: &Vec3::z(),
            cable_rate: &zero,
            attitude: &attitude,
            reference: Some(&Vec3::new(1.0, 2.0, -3.0)),
            desired: Some(&Vec3::new(1.5, 2.0, -3.0)),
            force_true: None,
            force_estimate: force_estimate.as_ref(),
            thrust_n: 20.0,
            setpoint_attitude: &attitude,
            setpoint_thrust_n: 21.0,
            tension_n: 5.0,
            mode: "engaged",
            cable_dir_desired: None,
            saturated: false,
        })
    }

    #[test]
    fn ned_is_shown_upright_north_and_east_swapped_and_down_turned_up() {
        let q = ned_to_enu();
        let close = |a: Vec3, b: Vec3| (a - b).norm() < 1e-12;
        assert!(close(q * Vec3::x(), Vec3::y()), "north is ENU's y");
        assert!(close(q * Vec3::y(), Vec3::x()), "east is ENU's x");
        assert!(close(q * Vec3::z(), -Vec3::z()), "down is ENU's -z");
    }

    #[test]
    fn the_force_arrow_points_along_the_force_and_scales_with_it() {
        let f = Vec3::new(0.0, -2.0, 0.0);
        let arrow = force_arrow(&Vec3::zeros(), &f, color(0.0, 0.0, 1.0, 1.0)).unwrap();
        let o = arrow.pose.unwrap().orientation.unwrap();
        let q = Quat::from_quaternion(nalgebra::Quaternion::new(o.w, o.x, o.y, o.z));
        assert!((q * Vec3::x() - f.normalize()).norm() < 1e-9);
        let length = arrow.shaft_length + arrow.head_length;
        assert!((length - 2.0 * ARROW_M_PER_N).abs() < 1e-12);
        // Straight against +x, where the shortest rotation is not unique.
        let back = force_arrow(&Vec3::zeros(), &(-Vec3::x()), color(0.0, 0.0, 1.0, 1.0)).unwrap();
        let o = back.pose.unwrap().orientation.unwrap();
        let q = Quat::from_quaternion(nalgebra::Quaternion::new(o.w, o.x, o.y, o.z));
        assert!((q * Vec3::x() + Vec3::x()).norm() < 1e-9);
        assert!(force_arrow(
            &Vec3::zeros(),
            &Vec3::new(0.0, 0.0, 1e-3),
            color(0.0, 0.0, 1.0, 1.0)
        )
        .is_none());
    }

    #[test]
    fn the_scene_holds_every_body_and_clears_an_arrow_with_no_force() {
        let ids = |u: &SceneUpdate| u.entities.iter().map(|e| e.id.clone()).collect::<Vec<_>>();
        let with = scene(&row(Some(Vec3::new(1.0, 0.0, 0.0))), 7);
        assert_eq!(
            ids(&with),
            ["vehicle", "cable", "load", "p_ref", "p_des", "f_hat", "f_ext"]
        );
        let arrows = |u: &SceneUpdate, id: &str| {
            u.entities.iter().find(|e| e.id == id).unwrap().arrows.len()
        };
        assert_eq!(arrows(&with, "f_hat"), 1);
        assert_eq!(
            arrows(&with, "f_ext"),
            0,
            "the bridge does not know the true force"
        );
        let without = scene(&row(None), 8);
        assert_eq!(arrows(&without, "f_hat"), 0);
        let cable = &with.entities[1].lines[0].points;
        assert_eq!((cable[0].z, cable[1].z), (-4.2, -3.0));
        assert!(with.entities.iter().all(|e| e.frame_id == NED_FRAME));
    }

    #[test]
    fn the_transforms_stand_ned_in_the_world_and_put_the_vehicle_in_its_own_frame() {
        let t = transforms(&row(None), 5, TRUTH_BODY_FRAME).transforms;
        let names: Vec<(&str, &str)> = t
            .iter()
            .map(|f| (f.parent_frame_id.as_str(), f.child_frame_id.as_str()))
            .collect();
        assert_eq!(
            names,
            [(WORLD_FRAME, NED_FRAME), (NED_FRAME, TRUTH_BODY_FRAME)]
        );
        let at = t[1].translation.unwrap();
        assert_eq!((at.x, at.y, at.z), (1.0, 2.0, -4.2));
    }

    #[test]
    fn the_series_are_the_errors_the_offset_and_the_tilt_of_the_row() {
        let s = series(&row(Some(Vec3::new(1.0, 0.0, 0.0))));
        let offset = s.compliant_offset_ned_m.unwrap();
        assert!((offset.x - 0.5).abs() < 1e-12 && offset.norm == offset.x);
        let error = s.load_error_ned_m.unwrap();
        assert!((error.x + 0.5).abs() < 1e-12);
        assert!((s.tilt_deg - 0.3f64.to_degrees()).abs() < 1e-9);
        assert_eq!(s.cable_angle_deg, 0.0);
        assert_eq!(s.thrust_setpoint_n, 21.0);
        assert!(s.f_ext_ned_n.is_none());
    }
}
