//! One load, 2 to 4 vehicles (#25): the cable force the load needs, shared out as one cable
//! direction and one tension per vehicle, with the vehicles apart by construction.
//!
//! ## The demand
//! `F` is the total force the cables must put on the load, NED, N: what the single-vehicle
//! transfer asks of its one cable as `-T_L q` ([`crate::model`]: `q` from the vehicle to the load,
//! the cable pulls the load by `-T_L q`). Its direction as a cable, `d = -F/|F|`, is the one cable
//! that would do the job; a hanging load needs `F = -m_L g e3` (up), `d = e3`. Cable `i` pulls
//! the load by `-T_i q_i`, so the shares must give `sum_i T_i q_i = |F| d = -F`.
//!
//! ## The shape, and why the vehicles stay apart
//! The formation is a rigid shape: in its own frame, cable `i` is at the cone angle `alpha` from
//! the axis, vehicle `i` at azimuth `heading + 2 pi i / N` (north towards east),
//! `c_i = cos(alpha) e3 - sin(alpha) rho_i` with `rho_i` the horizontal unit vector of that
//! azimuth. The allocation only ever *rotates* that shape (`q_i = R c_i`), so the vehicles'
//! attachment points `p_L - l_i q_i` are always the same distances apart:
//! `|l_i c_i - l_j c_j|`, checked against `min_separation_m` once, when the allocator is built
//! ([`FormationConfig::separation_m`]). The rotation tilts the shape's axis `a = R e3` towards
//! `d`, by at most `max_tilt_rad` from the vertical; the cables are then at most
//! `alpha + max_tilt` from the vertical, which the config keeps within 80 deg, so every vehicle
//! is above the load.
//!
//! ## The tensions
//! - `N >= 3`: the axis leans straight towards `d`, by `min(angle(d, e3), max_tilt)`. The cables
//!   span space, so the tensions meet `F` exactly; of all the exact splits (one for `N = 3`, a
//!   line of them for `N = 4`) the one of least `sum T_i^2`, in closed form because the cables
//!   are evenly spread (`sum rho_i = 0`, `sum rho_i rho_i^T = N/2 (I - a a^T)` in the tilted frame):
//!   `T_i = a.f / (N cos alpha) - 2 r_i.f / (N sin alpha)`, `f = -F`, `r_i = R rho_i`. With the
//!   axis on `d` (a demand within the tilt), every `T_i = |F| / (N cos alpha)`.
//! - `N = 2`: two cables span only a plane, the one through the axis and the pair's line `h`.
//!   The pair must lean *across* its line until that plane holds `d` (an angle `phi`; beyond
//!   `max_tilt` it cannot: [`AllocationError::AcrossThePair`]). *Along* the line the split is
//!   underdetermined: leaning the pair and pulling one cable harder than the other both do it. The
//!   pair leans along its line as far as the tilt allows (total tilt `max_tilt`), and the
//!   tensions make up the rest: `T_i = a.f / (2 cos alpha) - r_i.f / (2 sin alpha)`.
//!
//! A share below `min_tension_n` (negative: the cable would have to push) is raised to it (a
//! cable must stay taut to be flown); the share says so, and [`Allocation::force_error_ned_n`]
//! what the cables then put on the load that was not asked for.
//!
//! ## When there is no split
//! A demand with no direction (zero), one that does not pull the load up, and one too near the
//! horizontal for the shape to reach (`angle(d, e3) >= alpha + max_tilt`, beyond every cable's
//! reach) are refused with an [`AllocationError`], as is a pair asked to lean across its line too
//! far. Vehicles nearly in line, the other degenerate geometry, are refused when the config is
//! checked: a cone narrower than 5 deg puts them nearly on one vertical line with the load (the
//! tensions across it grow as `1/sin alpha`), a cone and tilt beyond 80 deg nearly on one
//! horizontal line with it (the tensions grow as `1/cos`).

use crate::error::CoreError;
use crate::math::{rotation_vector_between, so3_exp};
use crate::{Mat3, Vec3, E3};
use num_traits::Float;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The most vehicles a formation has.
pub const MAX_VEHICLES: usize = 4;
/// The narrowest cone, rad (5 deg): below it the vehicles are nearly in line above the load.
pub const MIN_CONE_ANGLE_RAD: f64 = 5.0 * core::f64::consts::PI / 180.0;
/// The furthest a cable may be from the vertical, cone angle plus tilt, rad (80 deg).
pub const MAX_CABLE_ANGLE_RAD: f64 = 80.0 * core::f64::consts::PI / 180.0;
/// A demand smaller than this, N, has no direction to share out.
pub const MIN_FORCE_N: f64 = 1e-6;

/// The formation's shape and limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationConfig {
    /// The number of vehicles, 2 to [`MAX_VEHICLES`].
    pub count: usize,
    /// Each vehicle's cable length, m (those past `count` are ignored).
    pub cable_lengths_m: [f64; MAX_VEHICLES],
    /// The angle of every cable from the formation's axis, rad.
    pub cone_angle_rad: f64,
    /// Vehicle 0's azimuth from the load, rad from north towards east; vehicle `i` is at
    /// `heading + 2 pi i / count`.
    pub heading_rad: f64,
    /// The most the formation's axis leans from the vertical towards the demand, rad.
    pub max_tilt_rad: f64,
    /// The least tension a cable is given, N.
    pub min_tension_n: f64,
    /// The least distance between two vehicles' attachment points, m; the config is refused
    /// unless its shape keeps them this far apart.
    pub min_separation_m: f64,
}

impl FormationConfig {
    /// Cable `i`'s direction in the formation's own frame (axis `e3`), unit, from vehicle to load.
    fn shape(&self, i: usize) -> Vec3 {
        let (s, c) = Float::sin_cos(self.cone_angle_rad);
        Vec3::new(0.0, 0.0, c) - self.radial(i) * s
    }

    /// The horizontal unit vector of vehicle `i`'s azimuth, in the formation's own frame.
    fn radial(&self, i: usize) -> Vec3 {
        let azimuth = self.heading_rad + core::f64::consts::TAU * i as f64 / self.count as f64;
        let (s, c) = Float::sin_cos(azimuth);
        Vec3::new(c, s, 0.0)
    }

    /// The smallest distance between two vehicles' attachment points, m: `|l_i c_i - l_j c_j|`,
    /// the same whatever the demand, since the allocation only rotates the shape.
    pub fn separation_m(&self) -> f64 {
        let mut least = f64::INFINITY;
        for i in 0..self.count {
            for j in (i + 1)..self.count {
                let gap = self.shape(i) * self.cable_lengths_m[i]
                    - self.shape(j) * self.cable_lengths_m[j];
                least = least.min(gap.norm());
            }
        }
        least
    }

    /// Checks the ranges and that the shape keeps the vehicles `min_separation_m` apart.
    pub fn validate(&self) -> Result<(), CoreError> {
        let bad = |name, reason| Err(CoreError::InvalidParameter { name, reason });
        if !(2..=MAX_VEHICLES).contains(&self.count) {
            return bad("count", "a formation has 2 to 4 vehicles");
        }
        let lengths = &self.cable_lengths_m[..self.count];
        if !lengths.iter().all(|l| l.is_finite() && *l > 0.0) {
            return bad("cable_lengths_m", "must be positive and finite");
        }
        if !(self.cone_angle_rad.is_finite() && self.cone_angle_rad >= MIN_CONE_ANGLE_RAD) {
            return bad(
                "cone_angle_rad",
                "below 5 deg the vehicles are nearly in line above the load",
            );
        }
        if !(self.max_tilt_rad.is_finite() && self.max_tilt_rad >= 0.0) {
            return bad("max_tilt_rad", "must be non-negative and finite");
        }
        if self.cone_angle_rad + self.max_tilt_rad > MAX_CABLE_ANGLE_RAD {
            return bad(
                "max_tilt_rad",
                "cone angle plus tilt beyond 80 deg: the cables nearly horizontal, the vehicles nearly in line with the load",
            );
        }
        if !self.heading_rad.is_finite() {
            return bad("heading_rad", "must be finite");
        }
        if !(self.min_tension_n.is_finite() && self.min_tension_n >= 0.0) {
            return bad("min_tension_n", "must be non-negative and finite");
        }
        if !(self.min_separation_m.is_finite() && self.min_separation_m >= 0.0) {
            return bad("min_separation_m", "must be non-negative and finite");
        }
        if self.separation_m() < self.min_separation_m {
            return bad(
                "min_separation_m",
                "the cone angle and cable lengths put two vehicles closer than this",
            );
        }
        Ok(())
    }
}

/// Why a demand cannot be shared out.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum AllocationError {
    /// The demand held a NaN or an infinity.
    #[error("non-finite demanded cable force")]
    NonFinite,
    /// The demand is (nearly) zero: it has no direction.
    #[error("a demanded cable force of {magnitude_n} N has no direction to share out")]
    NoForce {
        /// `|F|`, N.
        magnitude_n: f64,
    },
    /// The demand does not pull the load up: the cables would have to push, or the vehicles fly
    /// below the load.
    #[error("the cables can only pull the load up; the demand is {angle_from_up_rad} rad from up")]
    NotUpward {
        /// The angle between `F` and straight up, rad.
        angle_from_up_rad: f64,
    },
    /// The demand is too near the horizontal: beyond every cable's reach.
    #[error(
        "the demand is {angle_from_up_rad} rad from up, beyond the formation's {limit_rad} rad"
    )]
    BeyondReach {
        /// The angle between `F` and straight up, rad.
        angle_from_up_rad: f64,
        /// Cone angle plus the largest tilt, rad.
        limit_rad: f64,
    },
    /// Two vehicles can meet a demand across their line only by leaning, and this one needs more
    /// than the largest tilt.
    #[error("the pair would lean {across_rad} rad across its line, more than {limit_rad} rad")]
    AcrossThePair {
        /// The lean across the line the demand needs, rad.
        across_rad: f64,
        /// The largest tilt, rad.
        limit_rad: f64,
    },
}

/// One vehicle's share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CableShare {
    /// The cable's direction `q_i`, unit, from the vehicle to the load, NED.
    pub cable_dir_ned: Vec3,
    /// The cable's tension `T_i`, N.
    pub tension_n: f64,
    /// Whether the tension was raised to the minimum (the exact split's was below it).
    pub clamped: bool,
}

/// The shares of one demand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Allocation {
    count: usize,
    shares: [CableShare; MAX_VEHICLES],
    cable_lengths_m: [f64; MAX_VEHICLES],
    /// The formation's axis `a`, unit, NED (down, from the vehicles' side to the load).
    pub axis_ned: Vec3,
    /// The axis' angle from the vertical, rad.
    pub tilt_rad: f64,
    /// The cables' force on the load less the demand, N, NED: zero (to rounding) unless a
    /// tension was clamped.
    pub force_error_ned_n: Vec3,
}

impl Allocation {
    /// One share per vehicle.
    pub fn shares(&self) -> &[CableShare] {
        &self.shares[..self.count]
    }

    /// Whether any tension was raised to the minimum (the demand is then not met exactly).
    pub fn clamped(&self) -> bool {
        self.shares().iter().any(|s| s.clamped)
    }

    /// The cables' total force on the load, `-sum T_i q_i`, N, NED.
    pub fn cable_force_ned_n(&self) -> Vec3 {
        -self
            .shares()
            .iter()
            .fold(Vec3::zeros(), |sum, s| sum + s.cable_dir_ned * s.tension_n)
    }

    /// Where vehicle `i`'s cable is attached, `p_L - l_i q_i`, for the load at
    /// `load_position_ned_m`, m, NED.
    pub fn attachment_ned_m(&self, load_position_ned_m: &Vec3, i: usize) -> Vec3 {
        load_position_ned_m - self.shares[i].cable_dir_ned * self.cable_lengths_m[i]
    }
}

/// Shares a demanded cable force out among the formation's vehicles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationAllocator {
    config: FormationConfig,
}

impl FormationAllocator {
    /// An allocator for a checked `config`.
    pub fn new(config: FormationConfig) -> Result<Self, CoreError> {
        config.validate()?;
        Ok(Self { config })
    }

    /// The config.
    pub fn config(&self) -> &FormationConfig {
        &self.config
    }

    /// Shares out `cable_force_ned_n`, the total force the cables must put on the load (N, NED;
    /// `-T_L q` of the single-vehicle transfer).
    pub fn allocate(&self, cable_force_ned_n: &Vec3) -> Result<Allocation, AllocationError> {
        let c = &self.config;
        if !cable_force_ned_n.iter().all(|x| x.is_finite()) {
            return Err(AllocationError::NonFinite);
        }
        let magnitude = cable_force_ned_n.norm();
        if magnitude < MIN_FORCE_N {
            return Err(AllocationError::NoForce {
                magnitude_n: magnitude,
            });
        }
        let d = -cable_force_ned_n / magnitude;
        let angle = Float::acos(d.z.clamp(-1.0, 1.0));
        if d.z <= 0.0 {
            return Err(AllocationError::NotUpward {
                angle_from_up_rad: angle,
            });
        }
        let reach = c.cone_angle_rad + c.max_tilt_rad;
        if angle >= reach {
            return Err(AllocationError::BeyondReach {
                angle_from_up_rad: angle,
                limit_rad: reach,
            });
        }
        let rotation = if c.count == 2 {
            self.lean_pair(&d)?
        } else {
            lean(&d, angle.min(c.max_tilt_rad))
        };
        let f = d * magnitude;
        let axis = rotation * E3;
        let n = c.count as f64;
        let (sin, cos) = Float::sin_cos(c.cone_angle_rad);
        // sum r_i r_i^T over the shape, in units of (I - a a^T) across the axis: N/2, or for a
        // pair, whose r_i are +/- one vector, 2 along its line (and f has nothing across it).
        let spread = if c.count == 2 { 2.0 } else { n / 2.0 };
        let mut shares = [CableShare {
            cable_dir_ned: E3,
            tension_n: 0.0,
            clamped: false,
        }; MAX_VEHICLES];
        for (i, share) in shares.iter_mut().enumerate().take(c.count) {
            let r = rotation * c.radial(i);
            let exact = axis.dot(&f) / (n * cos) - r.dot(&f) / (spread * sin);
            *share = CableShare {
                cable_dir_ned: rotation * c.shape(i),
                tension_n: exact.max(c.min_tension_n),
                clamped: exact < c.min_tension_n,
            };
        }
        let mut allocation = Allocation {
            count: c.count,
            shares,
            cable_lengths_m: c.cable_lengths_m,
            axis_ned: axis,
            tilt_rad: Float::acos(axis.z.clamp(-1.0, 1.0)),
            force_error_ned_n: Vec3::zeros(),
        };
        allocation.force_error_ned_n = allocation.cable_force_ned_n() - cable_force_ned_n;
        Ok(allocation)
    }

    /// A pair's rotation: across its line `h` until the plane of its cables holds `d`, then along
    /// it towards `d` as far as the largest tilt allows.
    fn lean_pair(&self, d: &Vec3) -> Result<Mat3, AllocationError> {
        let c = &self.config;
        let h = c.radial(0);
        // d has a downward part, so it is never along the horizontal h.
        let across_axis = (d - h * h.dot(d)).normalize();
        let across = Float::acos(across_axis.z.clamp(-1.0, 1.0));
        if across > c.max_tilt_rad {
            return Err(AllocationError::AcrossThePair {
                across_rad: across,
                limit_rad: c.max_tilt_rad,
            });
        }
        // About h (e3 and across_axis are both orthogonal to it), so h stays where it is.
        let across_rotation = so3_exp(&rotation_vector_between(&E3, &across_axis));
        // cos(total tilt) = cos(across) cos(along).
        let along_limit = Float::acos((Float::cos(c.max_tilt_rad) / Float::cos(across)).min(1.0));
        let along = Float::atan2(h.dot(d), across_axis.dot(d)).clamp(-along_limit, along_limit);
        let along_rotation = so3_exp(&(across_axis.cross(&h) * along));
        Ok(along_rotation * across_rotation)
    }
}

/// The rotation that leans `e3` by `tilt_rad` towards `d`, about a horizontal axis.
fn lean(d: &Vec3, tilt_rad: f64) -> Mat3 {
    let horizontal = Vec3::new(d.x, d.y, 0.0);
    let size = horizontal.norm();
    if size < 1e-12 {
        return Mat3::identity();
    }
    so3_exp(&(E3.cross(&(horizontal / size)) * tilt_rad))
}

#[cfg(test)]
mod tests;
