//! The simulated autopilot's own flight modes: what a stock PX4 or ArduPilot does on its own, so a
//! user can arm, take off, hold, and land with no companion. It also enforces the offboard and guided
//! rules of the real firmware. It is pure logic: no MAVLink, no sockets, no clock. The server
//! translates messages into these calls.
//!
//! It runs to about 680 lines because a stock autopilot's modes, arming, failsafes and landing
//! detection are one state machine, whose transitions read best in one place. It is checked
//! through the SITL's MAVLink tests (`tests/sitl_mavlink.rs`) and, rule by rule, against the real
//! PX4 (`tests/conformance/`).

use crate::autopilot::AttitudeTarget;
use crate::plant::Plant;
use crate::{Quat, Vec3};
use nalgebra::{Matrix3, Rotation3};
use serde::{Deserialize, Serialize};
pub use slungload_core::thrust::ThrustCurve;

const E3: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// Which autopilot the SITL imitates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Flavor {
    /// PX4: OFFBOARD mode, COM_OF_LOSS_T failsafe.
    Px4,
    /// ArduPilot Copter: GUIDED mode, GUID_OPTIONS and GUID_TIMEOUT.
    Ardupilot,
}

/// What the vehicle does, whatever the flavor calls it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// PX4 POSCTL, ArduPilot STABILIZE. With no RC sticks in the SITL, both hold position.
    Manual,
    /// PX4 AUTO.LOITER, ArduPilot LOITER: hold position.
    Hold,
    /// PX4 AUTO.TAKEOFF: climb to the takeoff altitude, then hold.
    Takeoff,
    /// PX4 AUTO.LAND, ArduPilot LAND: descend, and disarm on touchdown.
    Land,
    /// PX4 OFFBOARD, ArduPilot GUIDED: follow the companion's setpoints.
    External,
    /// PX4 AUTO.RTL, ArduPilot RTL: back over home at the current height, then land there. PX4's
    /// offboard-loss failsafe with no RC (COM_OBL_RC_ACT 0, Position, needs sticks).
    Return,
}

/// MAVLink's landed states.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandedState {
    /// On the ground.
    OnGround,
    /// Flying.
    InAir,
    /// Taking off.
    Takeoff,
    /// Landing.
    Landing,
}

/// The autopilot's parameters (a subset of PX4's and ArduPilot's, by their names).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StockParams {
    /// PX4 COM_OF_LOSS_T: offboard setpoint loss timeout, s.
    pub com_of_loss_t_s: f64,
    /// ArduPilot GUID_OPTIONS (bit 3, value 8: SET_ATTITUDE_TARGET thrust is thrust, not climb rate).
    pub guid_options: u32,
    /// ArduPilot GUID_TIMEOUT: guided attitude target timeout, s.
    pub guid_timeout_s: f64,
    /// ArduPilot ATC_ANGLE_BOOST: divide thrust by cos(tilt).
    pub angle_boost: bool,
    /// PX4 MIS_TAKEOFF_ALT: default takeoff altitude above home, m.
    pub takeoff_altitude_m: f64,
    /// Climb speed of takeoff and of ArduPilot's climb-rate thrust, m/s.
    pub climb_speed_mps: f64,
    /// Landing descent speed, m/s.
    pub land_speed_mps: f64,
    /// Largest tilt of the stock position controller, rad.
    pub max_tilt_rad: f64,
}

impl Default for StockParams {
    fn default() -> Self {
        Self {
            com_of_loss_t_s: 1.0,
            guid_options: 0,
            guid_timeout_s: 3.0,
            angle_boost: true,
            takeoff_altitude_m: 2.5,
            climb_speed_mps: 1.5,
            land_speed_mps: 0.7,
            max_tilt_rad: 35f64.to_radians(),
        }
    }
}

/// A companion's SET_ATTITUDE_TARGET, in SI units (the MAVLink edge has applied `type_mask`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExternalTarget {
    /// Attitude, body FRD to NED (`None`: ATTITUDE_IGNORE, rate control).
    pub attitude: Option<Quat>,
    /// Body rates, FRD, rad/s: feed-forward with an attitude, the command without one.
    pub body_rates_frd_radps: Option<Vec3>,
    /// Normalized thrust 0..1 (`None`: THROTTLE_IGNORE).
    pub thrust: Option<f64>,
    /// Only some body rates given (ArduPilot drops such targets).
    pub partial_rates: bool,
    /// `|q|` as sent, before normalization.
    pub quaternion_norm: f64,
}

/// Why a target was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetRejection {
    /// A NaN or an infinity in it.
    NonFinite,
    /// The quaternion is off unit length by more than 1e-3.
    QuaternionNotUnit,
    /// THROTTLE_IGNORE: it cannot keep the vehicle up, so it cannot keep offboard alive (PX4 #27622).
    ThrottleIgnored,
    /// Only some body rates (ArduPilot falls back to its own hold).
    PartialRates,
    /// Thrust outside 0..1.
    ThrustOutOfRange,
}

/// A message for the ground station (STATUSTEXT).
#[derive(Debug, Clone, PartialEq)]
pub struct Notice {
    /// How much it matters.
    pub severity: Severity,
    /// The text (at most 50 characters on the wire).
    pub text: String,
}

/// A notice's severity, as MAVLink's MAV_SEVERITY has it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    /// MAV_SEVERITY_INFO.
    Info,
    /// MAV_SEVERITY_WARNING.
    Warning,
    /// MAV_SEVERITY_CRITICAL: PX4's failsafes.
    Critical,
}

/// The simulated stock autopilot.
#[derive(Debug, Clone)]
pub struct StockAutopilot {
    flavor: Flavor,
    /// Its parameters; the server's parameter protocol reads and writes them.
    pub params: StockParams,
    curve: ThrustCurve,
    vehicle_mass_kg: f64,
    gravity_mps2: f64,
    ground_down_m: f64,
    mode: Mode,
    /// The mode the operator chose last. PX4 flies a failsafe over it and keeps it: when the cause
    /// goes (the stream comes back), it returns to it by itself, and after landing it reads it again.
    intended: Mode,
    /// PX4: a failsafe is flying over the intended mode.
    failsafe: bool,
    /// Where the vehicle was armed, NED, m: what RTL returns to.
    home_ned_m: Vec3,
    armed: bool,
    landed: LandedState,
    hold_position_ned_m: Vec3,
    hold_yaw_rad: f64,
    takeoff_down_m: f64,
    velocity_integral: Vec3,
    last_target: Option<(f64, ExternalTarget)>,
    stream_start_s: Option<f64>,
    rate_reference: Option<Quat>,
    touchdown_since_s: Option<f64>,
    /// ArduPilot, after GUID_TIMEOUT: the altitude (NED down, m) being held.
    timeout_hold_down_m: Option<f64>,
    notices: Vec<Notice>,
}

/// Why a command was refused; the text goes into the STATUSTEXT that explains the DENIED ack.
pub type Refusal = &'static str;

impl StockAutopilot {
    /// A disarmed autopilot on the ground at `ground_down_m`, in its default mode.
    pub fn new(
        flavor: Flavor,
        params: StockParams,
        curve: ThrustCurve,
        vehicle_mass_kg: f64,
        gravity_mps2: f64,
        ground_down_m: f64,
    ) -> Self {
        Self {
            flavor,
            params,
            curve,
            vehicle_mass_kg,
            gravity_mps2,
            ground_down_m,
            mode: match flavor {
                Flavor::Px4 => Mode::Hold,
                Flavor::Ardupilot => Mode::Manual,
            },
            intended: match flavor {
                Flavor::Px4 => Mode::Hold,
                Flavor::Ardupilot => Mode::Manual,
            },
            failsafe: false,
            home_ned_m: Vec3::new(0.0, 0.0, ground_down_m),
            armed: false,
            landed: LandedState::OnGround,
            hold_position_ned_m: Vec3::new(0.0, 0.0, ground_down_m),
            hold_yaw_rad: 0.0,
            takeoff_down_m: ground_down_m,
            velocity_integral: Vec3::zeros(),
            last_target: None,
            stream_start_s: None,
            rate_reference: None,
            touchdown_since_s: None,
            timeout_hold_down_m: None,
            notices: Vec::new(),
        }
    }

    /// The flavor.
    pub fn flavor(&self) -> Flavor {
        self.flavor
    }
    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Whether a failsafe flies over the operator's mode now (PX4's system status is CRITICAL then).
    pub fn failsafe(&self) -> bool {
        self.failsafe
    }
    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }
    /// The landed state.
    pub fn landed_state(&self) -> LandedState {
        self.landed
    }
    /// The thrust curve.
    pub fn thrust_curve(&self) -> &ThrustCurve {
        &self.curve
    }
    /// Messages since the last call.
    pub fn take_notices(&mut self) -> Vec<Notice> {
        std::mem::take(&mut self.notices)
    }

    fn notice(&mut self, severity: Severity, text: impl Into<String>) {
        self.notices.push(Notice {
            severity,
            text: text.into(),
        });
    }

    fn hold_here(&mut self, plant: &Plant) {
        let s = plant.state();
        self.hold_position_ned_m = s.vehicle_position_ned_m;
        self.hold_yaw_rad = s.vehicle_attitude.euler_angles().2;
    }

    /// Arms or disarms. Arming needs the vehicle on the ground; disarming in the air needs `force`.
    pub fn arm(
        &mut self,
        arm: bool,
        force: bool,
        now_s: f64,
        plant: &Plant,
    ) -> Result<(), Refusal> {
        if arm == self.armed {
            return Ok(());
        }
        if arm {
            if self.landed != LandedState::OnGround {
                return Err("Arming denied: not landed");
            }
            if self.flavor == Flavor::Px4
                && self.mode == Mode::External
                && !self.stream_alive(now_s)
            {
                return Err("Arming denied: no offboard setpoints");
            }
            self.armed = true;
            self.velocity_integral = Vec3::zeros();
            self.hold_here(plant);
            self.home_ned_m = self.hold_position_ned_m;
            self.notice(Severity::Info, "Armed");
        } else {
            if self.landed != LandedState::OnGround && !force {
                return Err("Disarming denied: in air");
            }
            self.armed = false;
            self.notice(Severity::Info, "Disarmed");
        }
        Ok(())
    }

    /// Switches mode. PX4 refuses OFFBOARD unless setpoints have streamed for more than 1 s at 2 Hz or
    /// faster; a companion's request for a mode the flavor lacks is refused.
    pub fn set_mode(&mut self, mode: Mode, now_s: f64, plant: &Plant) -> Result<(), Refusal> {
        match (self.flavor, mode) {
            (Flavor::Px4, Mode::External) => {
                let streamed = self.stream_start_s.map_or(0.0, |t| now_s - t);
                if !(self.stream_alive(now_s) && streamed > 1.0) {
                    return Err("Offboard denied: stream setpoints for 1 s first");
                }
            }
            (Flavor::Ardupilot, Mode::Takeoff) => return Err("Mode not available"),
            _ => {}
        }
        self.switch(mode, now_s, plant);
        if mode == Mode::Takeoff {
            self.takeoff_down_m = self.ground_down_m - self.params.takeoff_altitude_m;
        }
        // The operator's choice: it ends a failsafe, and it is what PX4 returns to.
        self.intended = mode;
        self.failsafe = false;
        Ok(())
    }

    /// Flies `mode` from here on, without changing what the operator intends.
    fn switch(&mut self, mode: Mode, now_s: f64, plant: &Plant) {
        if mode != self.mode {
            self.hold_here(plant);
            self.rate_reference = None;
            if mode == Mode::External {
                // A fresh GUIDED or OFFBOARD session: old targets must not carry over.
                self.last_target = self.last_target.filter(|(t, _)| now_s - t < 0.5);
            }
        }
        self.mode = mode;
    }

    /// MAV_CMD_NAV_TAKEOFF to `altitude_m` above home (`None`: the default). PX4 flies it in
    /// AUTO.TAKEOFF; ArduPilot only in GUIDED.
    pub fn takeoff(
        &mut self,
        altitude_m: Option<f64>,
        now_s: f64,
        plant: &Plant,
    ) -> Result<(), Refusal> {
        if !self.armed {
            return Err("Takeoff denied: disarmed");
        }
        let altitude = altitude_m
            .filter(|a| a.is_finite() && *a > 0.5)
            .unwrap_or(self.params.takeoff_altitude_m);
        match self.flavor {
            Flavor::Px4 => {
                self.set_mode(Mode::Takeoff, now_s, plant)?;
            }
            Flavor::Ardupilot => {
                if self.mode != Mode::External {
                    return Err("Takeoff denied: not in GUIDED");
                }
                self.last_target = None;
            }
        }
        self.hold_here(plant);
        self.takeoff_down_m = self.ground_down_m - altitude;
        self.hold_position_ned_m.z = self.takeoff_down_m;
        self.landed = LandedState::Takeoff;
        Ok(())
    }

    /// MAV_CMD_NAV_LAND. PX4 lands without changing the intended mode (after the disarm it reads it
    /// again); ArduPilot switches to LAND.
    pub fn land(&mut self, now_s: f64, plant: &Plant) -> Result<(), Refusal> {
        match self.flavor {
            Flavor::Px4 => {
                self.switch(Mode::Land, now_s, plant);
                Ok(())
            }
            Flavor::Ardupilot => self.set_mode(Mode::Land, now_s, plant),
        }
    }

    fn stream_alive(&self, now_s: f64) -> bool {
        self.last_target.is_some_and(|(t, _)| now_s - t < 0.5)
    }

    /// A companion's SET_ATTITUDE_TARGET at `now_s`. Valid targets feed the setpoint stream
    /// (and, in OFFBOARD or GUIDED, fly the vehicle); invalid ones are refused and counted by the caller.
    pub fn external_target(
        &mut self,
        target: ExternalTarget,
        now_s: f64,
    ) -> Result<(), TargetRejection> {
        let finite = target
            .attitude
            .is_none_or(|q| q.coords.iter().all(|x| x.is_finite()))
            && target
                .body_rates_frd_radps
                .is_none_or(|w| w.iter().all(|x| x.is_finite()))
            && target.thrust.is_none_or(f64::is_finite)
            && target.quaternion_norm.is_finite();
        if !finite {
            return Err(TargetRejection::NonFinite);
        }
        if target.attitude.is_some() && (target.quaternion_norm - 1.0).abs() > 1e-3 {
            return Err(TargetRejection::QuaternionNotUnit);
        }
        let Some(thrust) = target.thrust else {
            return Err(TargetRejection::ThrottleIgnored);
        };
        if !(0.0..=1.0).contains(&thrust) {
            return Err(TargetRejection::ThrustOutOfRange);
        }
        if self.flavor == Flavor::Ardupilot && target.partial_rates {
            return Err(TargetRejection::PartialRates);
        }
        if !self.stream_alive(now_s) {
            self.stream_start_s = Some(now_s);
        }
        if target.attitude.is_some() {
            self.rate_reference = None;
        }
        self.timeout_hold_down_m = None;
        self.last_target = Some((now_s, target));
        Ok(())
    }

    /// One step of the autopilot's own logic at `now_s`: failsafes, mode transitions, and the attitude
    /// target for the attitude loop.
    pub fn update(&mut self, now_s: f64, dt_s: f64, plant: &Plant) -> AttitudeTarget {
        self.update_landed(now_s, plant);
        // PX4: the offboard-loss failsafe ends by itself once setpoints stream again.
        if self.failsafe && self.intended == Mode::External && self.stream_alive(now_s) {
            self.failsafe = false;
            self.switch(Mode::External, now_s, plant);
        }
        if self.mode == Mode::External {
            if let Some(target) = self.external_attitude(now_s, dt_s, plant) {
                return target;
            }
        }
        self.own_control(dt_s, plant)
    }

    fn update_landed(&mut self, now_s: f64, plant: &Plant) {
        let s = plant.state();
        let height = self.ground_down_m - s.vehicle_position_ned_m.z;
        match self.landed {
            LandedState::OnGround if self.armed && height > 0.2 => self.landed = LandedState::InAir,
            LandedState::Takeoff
                if height > 0.2
                    && (s.vehicle_position_ned_m.z - self.takeoff_down_m).abs() < 0.3 =>
            {
                self.landed = LandedState::InAir;
                if self.mode == Mode::Takeoff {
                    self.mode = Mode::Hold;
                    self.intended = Mode::Hold;
                    self.notice(Severity::Info, "Takeoff complete, holding");
                }
            }
            LandedState::InAir | LandedState::Landing if self.descending() => {
                self.landed = LandedState::Landing
            }
            _ => {}
        }
        // Touchdown: on the ground and still for 1 s in LAND, or at any time the rotors cannot lift it.
        let still = height < 0.05 && s.vehicle_velocity_ned_mps.norm() < 0.2;
        if still
            && matches!(self.landed, LandedState::Landing | LandedState::InAir)
            && self.descending()
        {
            let since = *self.touchdown_since_s.get_or_insert(now_s);
            if now_s - since > 1.0 {
                self.landed = LandedState::OnGround;
                self.armed = false;
                self.touchdown_since_s = None;
                self.failsafe = false;
                // PX4 reads the intended mode again; ArduPilot stays in LAND.
                self.mode = match self.flavor {
                    Flavor::Px4 => self.intended,
                    Flavor::Ardupilot => Mode::Land,
                };
                self.notice(Severity::Info, "Landing detected, disarmed");
            }
        } else {
            self.touchdown_since_s = None;
        }
    }

    /// The companion's target, if it may fly the vehicle now; applies the setpoint-loss rules.
    fn external_attitude(
        &mut self,
        now_s: f64,
        dt_s: f64,
        plant: &Plant,
    ) -> Option<AttitudeTarget> {
        let (received_s, target) = self.last_target?;
        let age = now_s - received_s;
        match self.flavor {
            // Disarmed (after a landing PX4 reads OFFBOARD again) no failsafe flies.
            Flavor::Px4 if self.armed && age > self.params.com_of_loss_t_s => {
                // COM_OBL_RC_ACT 0 (Position) needs RC; without it PX4 falls back to RTL.
                self.switch(Mode::Return, now_s, plant);
                self.failsafe = true;
                self.notice(Severity::Critical, "Failsafe activated");
                return None;
            }
            Flavor::Ardupilot if age > self.params.guid_timeout_s => {
                // GUIDED: level the vehicle and hold altitude.
                return Some(self.level_and_hold_altitude(dt_s, plant));
            }
            _ => {}
        }
        if !self.armed {
            return Some(self.idle(plant));
        }
        let s = plant.state();
        let attitude = match target.attitude {
            Some(q) => q,
            None => {
                // Rate control: integrate the commanded rates into an attitude reference.
                let w = target.body_rates_frd_radps.unwrap_or_else(Vec3::zeros);
                let reference = self.rate_reference.unwrap_or(s.vehicle_attitude);
                let next = reference * Quat::from_scaled_axis(w * dt_s);
                self.rate_reference = Some(next);
                next
            }
        };
        let thrust_cmd = target.thrust.unwrap_or(0.0);
        let thrust_n = match self.flavor {
            Flavor::Ardupilot if self.params.guid_options & 8 == 0 => {
                // Climb-rate interpretation: 0.5 holds height, 0 and 1 are full descent and climb.
                let climb = (thrust_cmd - 0.5) * 2.0 * self.params.climb_speed_mps;
                self.vertical_thrust_for_climb(climb, dt_s, plant, &attitude)
            }
            Flavor::Ardupilot => self.boosted(self.curve.newtons(thrust_cmd), &attitude),
            Flavor::Px4 => self.curve.newtons(thrust_cmd),
        };
        Some(AttitudeTarget {
            attitude,
            thrust_n,
            body_rate_ff_radps: target.body_rates_frd_radps,
        })
    }

    fn boosted(&self, thrust_n: f64, attitude: &Quat) -> f64 {
        if self.params.angle_boost {
            thrust_n / (attitude * E3).z.max(0.5)
        } else {
            thrust_n
        }
    }

    fn idle(&self, plant: &Plant) -> AttitudeTarget {
        let yaw = plant.state().vehicle_attitude.euler_angles().2;
        AttitudeTarget {
            attitude: Quat::from_euler_angles(0.0, 0.0, yaw),
            thrust_n: 0.0,
            body_rate_ff_radps: None,
        }
    }

    /// Whether the vehicle is coming down to land: LAND, or RTL over home.
    fn descending(&self) -> bool {
        self.mode == Mode::Land
            || (self.mode == Mode::Return && self.landed == LandedState::Landing)
    }

    /// The thrust that gives a climb rate (up positive), for the given attitude.
    fn vertical_thrust_for_climb(
        &mut self,
        climb_mps: f64,
        dt_s: f64,
        plant: &Plant,
        attitude: &Quat,
    ) -> f64 {
        let s = plant.state();
        let error = -climb_mps - s.vehicle_velocity_ned_mps.z;
        self.velocity_integral.z = (self.velocity_integral.z + error * dt_s * 2.0).clamp(-8.0, 8.0);
        let accel_down = 4.0 * error + self.velocity_integral.z;
        let vertical = self.vehicle_mass_kg * (self.gravity_mps2 - accel_down);
        vertical.max(0.0) / (attitude * E3).z.max(0.5)
    }

    fn level_and_hold_altitude(&mut self, dt_s: f64, plant: &Plant) -> AttitudeTarget {
        let s = plant.state();
        let yaw = s.vehicle_attitude.euler_angles().2;
        let attitude = Quat::from_euler_angles(0.0, 0.0, yaw);
        let hold = *self
            .timeout_hold_down_m
            .get_or_insert(s.vehicle_position_ned_m.z);
        let climb = (s.vehicle_position_ned_m.z - hold)
            .clamp(-self.params.climb_speed_mps, self.params.climb_speed_mps);
        let thrust_n = self.vertical_thrust_for_climb(climb, dt_s, plant, &attitude);
        AttitudeTarget {
            attitude,
            thrust_n,
            body_rate_ff_radps: None,
        }
    }

    /// The autopilot's own position controller: P on position, PI on velocity (the integral finds the
    /// hover thrust, load included), tilt-limited, as PX4's `mc_pos_control`.
    fn own_control(&mut self, dt_s: f64, plant: &Plant) -> AttitudeTarget {
        if !self.armed || (self.landed == LandedState::OnGround && self.mode != Mode::Takeoff) {
            self.velocity_integral = Vec3::zeros();
            let mut idle = self.idle(plant);
            if self.armed {
                idle.thrust_n = 0.05 * self.curve.max_thrust_n; // spinning at idle
            }
            return idle;
        }
        let s = plant.state();
        let p = s.vehicle_position_ned_m;
        let v = s.vehicle_velocity_ned_mps;
        if self.mode == Mode::Return {
            // Back over home at the height it has, then land there.
            let home = Vec3::new(self.home_ned_m.x, self.home_ned_m.y, p.z);
            self.hold_position_ned_m = home;
            let over_home = (home - p).norm() < 0.5;
            if over_home && self.landed == LandedState::InAir {
                self.landed = LandedState::Landing;
            }
        }
        let mut target = self.hold_position_ned_m;
        let mut velocity_sp = (target - p) * 1.0;
        if self.mode == Mode::Land
            || (self.mode == Mode::Return && self.landed == LandedState::Landing)
        {
            target = Vec3::new(self.hold_position_ned_m.x, self.hold_position_ned_m.y, p.z);
            velocity_sp = (target - p) * 1.0;
            velocity_sp.z = self.params.land_speed_mps;
        }
        let horizontal = Vec3::new(velocity_sp.x, velocity_sp.y, 0.0);
        let h = horizontal.norm();
        if h > 3.0 {
            velocity_sp.x *= 3.0 / h;
            velocity_sp.y *= 3.0 / h;
        }
        velocity_sp.z = velocity_sp.z.clamp(
            -self.params.climb_speed_mps,
            self.params.land_speed_mps.max(1.0),
        );
        let error = velocity_sp - v;
        self.velocity_integral =
            (self.velocity_integral + error * (2.0 * dt_s)).map(|x| x.clamp(-8.0, 8.0));
        let accel = error * 4.0 + self.velocity_integral;
        let mut thrust_vector = (E3 * self.gravity_mps2 - accel) * self.vehicle_mass_kg;
        // Tilt limit, keeping the vertical part.
        thrust_vector.z = thrust_vector
            .z
            .max(0.1 * self.vehicle_mass_kg * self.gravity_mps2);
        let horizontal = Vec3::new(thrust_vector.x, thrust_vector.y, 0.0);
        let max_h = thrust_vector.z * self.params.max_tilt_rad.tan();
        if horizontal.norm() > max_h {
            let scaled = horizontal * (max_h / horizontal.norm());
            thrust_vector.x = scaled.x;
            thrust_vector.y = scaled.y;
        }
        let thrust_n = thrust_vector.norm().min(self.curve.max_thrust_n);
        AttitudeTarget {
            attitude: attitude_with_axis(
                &(thrust_vector / thrust_vector.norm()),
                self.hold_yaw_rad,
            ),
            thrust_n,
            body_rate_ff_radps: None,
        }
    }
}

/// The attitude whose body z axis is `axis` (NED) at heading `yaw_rad`.
fn attitude_with_axis(axis: &Vec3, yaw_rad: f64) -> Quat {
    let heading = Vec3::new(-yaw_rad.sin(), yaw_rad.cos(), 0.0);
    let x = heading.cross(axis).normalize();
    let y = axis.cross(&x);
    Quat::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        x, y, *axis,
    ])))
}
