//! Where a relative load sample's instant lies on the vehicle's attitude, measured from the samples
//! themselves ([`Alignment`]): the relative form's one estimate of its own.

use slungload_core::Vec3;
use std::collections::VecDeque;

/// How many relative samples the alignment's high-pass spans (90 ms at 100 Hz): each sample's
/// cable vector less the window's mean, at the window's middle.
const ALIGNMENT_WINDOW: usize = 9;

/// A window of relative samples spread wider than this (s) has a gap: it is not used.
const ALIGNMENT_MAX_SPAN_S: f64 = 0.15;

/// The alignment's memory, s: old samples count less, with this time constant, so that it follows
/// an alignment that moves (PX4 SITL's moved by 6 ms in mid-flight; with a memory of 5 s, the
/// 4 s it took put a push's estimate 2.7 N off).
const ALIGNMENT_MEMORY_S: f64 = 1.0;

/// What the alignment knows without samples, as `sum |hp(w x c)|^2`, m^2/s^2: a second of samples
/// at 100 Hz of a vehicle turning at 0.02 rad/s with the load 1.2 m below; the paper flight on PX4
/// gives 20 times as much a second. At first it is of no shift (the stamps as they come); what the
/// memory forgets is given back at the shift of the moment, so that a hover or a calm hold, which
/// tell nothing, keep the shift measured before rather than going back to none.
const ALIGNMENT_PRIOR_M2PS2: f64 = 0.06;

/// The largest shift the alignment takes, s, either way.
const MAX_ALIGNMENT_S: f64 = 0.025;

/// The alignment takes a window only while the cable keeps its length within this, m (an encoder
/// at the hook reads angles only, and gives the cable's length as configured) ...
const ALIGNMENT_LENGTH_TOLERANCE_M: f64 = 0.02;

/// ... and hangs within 60 degrees of straight down (the cosine) ...
const HANGING_COS: f64 = 0.5;

/// ... and its high-pass moves across the vehicle's turn by at most this, m ...
const ALIGNMENT_MAX_ACROSS_M: f64 = 0.003;

/// ... while the vehicle turns the cable's end at this much at least, `|hp(w x c)|`, m/s.
const ALIGNMENT_MIN_TURN_MPS: f64 = 0.02;

/// Where a relative load sample's instant lies on the vehicle's attitude: the shift `s` such that
/// the attitude the vehicle reported at `t + s` is the one of the load sample stamped `t`.
///
/// The relative form needs the vehicle's turn at the sample's own instant: the load's velocity
/// `v_V + R (v_rel + w x r)` is the difference of two fast terms (the vehicle turns at 2-10 Hz
/// under its attitude loop, and the sensor on it sees the cable turn the other way), and a
/// mismatch `s` between them leaves `s R (dw/dt x r)`: an error of the load's velocity that
/// follows the vehicle's angular acceleration. Through the estimator's `k_I m_L` it goes into the
/// thrust, whose turn the firmware's stiff attitude loop answers with more angular acceleration: a
/// loop. On PX4 SITL, that error added to motion capture's (absolute, exact) samples made the
/// flight unstable for a mismatch of 2 ms (0.53 m of tracking) and left it as it was for 0.6 ms
/// (0.037 m). The stamps alone do not give it: against the truth, PX4's ODOMETRY attitude was
/// 2 ms late on the load tracker's stamps in some flights and 4 ms early in others (TIMESYNC reads
/// a lockstep clock to its 4-ms frame), and moved by 6 ms within one; its body rates were 4 ms
/// later still.
///
/// So it is measured, from the samples: the cable vector `c = R(t + s) r` moves smoothly (the
/// pendulum), while the vehicle's turn moves fast; with the wrong shift, `c` carries
/// `(s - s_true) w x c`. `s` is the least-squares shift that takes out of `c`'s high-pass what
/// is along `w x c`'s, over about the last second ([`ALIGNMENT_MEMORY_S`]).
#[derive(Debug, Clone)]
pub(super) struct Alignment {
    /// The last samples: time, `c`, `dc/ds = w x c` (NED), and the shift they were made with.
    window: VecDeque<(f64, Vec3, Vec3, f64)>,
    /// `sum (|hp(u)|^2 s - hp(c) . hp(u))` and `sum |hp(u)|^2`, fading with [`ALIGNMENT_MEMORY_S`],
    /// with the prior's share given back at the shift of the moment.
    weighted: f64,
    information: f64,
    /// The shift, s.
    pub(super) shift_s: f64,
}

impl Default for Alignment {
    fn default() -> Self {
        Self {
            window: VecDeque::with_capacity(ALIGNMENT_WINDOW),
            weighted: 0.0,
            information: ALIGNMENT_PRIOR_M2PS2,
            shift_s: 0.0,
        }
    }
}

impl Alignment {
    /// Takes the relative sample at `t_s`, whose cable vector `c` (NED) was made with the attitude
    /// at `t_s + shift_s` and turns as `u = w x c` there.
    pub(super) fn take(&mut self, t_s: f64, c: Vec3, u: Vec3, shift_s: f64) {
        if let Some(&(last_s, ..)) = self.window.back() {
            if t_s <= last_s {
                self.window.clear();
            }
        }
        if self.window.len() == ALIGNMENT_WINDOW {
            self.window.pop_front();
        }
        self.window.push_back((t_s, c, u, shift_s));
        let (Some(first), Some(last)) = (self.window.front(), self.window.back()) else {
            return;
        };
        if self.window.len() < ALIGNMENT_WINDOW || last.0 - first.0 > ALIGNMENT_MAX_SPAN_S {
            return;
        }
        // The premise is a load that hangs on its cable: below the vehicle, a constant length
        // away. One on the ground beside a landed vehicle moves as the vehicle rocks on its legs
        // (it put the shift at its bound after a landing).
        let lengths = self.window.iter().map(|w| w.1.norm());
        let (shortest, longest) = lengths.fold((f64::INFINITY, 0.0f64), |(lo, hi), l| {
            (lo.min(l), hi.max(l))
        });
        let hangs = |c: &Vec3| c.z > HANGING_COS * c.norm();
        if longest - shortest > ALIGNMENT_LENGTH_TOLERANCE_M
            || !self.window.iter().all(|w| hangs(&w.1))
        {
            return;
        }
        let n = ALIGNMENT_WINDOW as f64;
        let mean_c = self.window.iter().map(|w| w.1).sum::<Vec3>() / n;
        let mean_u = self.window.iter().map(|w| w.2).sum::<Vec3>() / n;
        let (_, c_mid, u_mid, s_mid) = self.window[ALIGNMENT_WINDOW / 2];
        let (hc, hu) = (c_mid - mean_c, u_mid - mean_u);
        // A vehicle that barely turns tells little, and what it tells is more of the cable's own
        // motion than of the shift (the windows that moved the shift at a landing turned at
        // 0.003-0.008 m/s; a hover at 0.006, the paper flight at 0.11, median).
        let turning = hu.norm_squared();
        if turning < ALIGNMENT_MIN_TURN_MPS * ALIGNMENT_MIN_TURN_MPS {
            return;
        }
        // A shift moves `c` along `u` only. What moves it across, or along by more than any
        // shift could, is not the vehicle's turn (the load touching the ground, a hand, a jerk of
        // the cable: 3-14 mm at a landing, against 1.3 mm at most in flight) and tells nothing of
        // the shift.
        let along = hc.dot(&hu) / turning;
        if (hc - hu * along).norm() > ALIGNMENT_MAX_ACROSS_M
            || (s_mid - along).abs() > 2.0 * MAX_ALIGNMENT_S
        {
            return;
        }
        let fade = (-(last.0 - self.window[ALIGNMENT_WINDOW - 2].0) / ALIGNMENT_MEMORY_S).exp();
        let prior = (1.0 - fade) * ALIGNMENT_PRIOR_M2PS2;
        self.weighted = fade * self.weighted + prior * self.shift_s + turning * (s_mid - along);
        self.information = fade * self.information + prior + turning;
        let shift = self.weighted / self.information;
        if shift.is_finite() {
            self.shift_s = shift.clamp(-MAX_ALIGNMENT_S, MAX_ALIGNMENT_S);
        }
    }
}
