//! A scalar with its first four time derivatives, for exact flat references.
//!
//! Flatness needs the desired trajectory up to its 4th derivative (snap). Rather than
//! differentiate formulas by hand, references are written once with [`Jet`] arithmetic and
//! every derivative follows exactly from Leibniz's rule.

use core::ops::{Add, Mul, Neg, Sub};
use num_traits::Float;

/// `[f, f', f'', f''', f'''']` of one function of time at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jet(pub [f64; 5]);

const BINOMIAL: [[f64; 5]; 5] = [
    [1.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 1.0, 0.0, 0.0, 0.0],
    [1.0, 2.0, 1.0, 0.0, 0.0],
    [1.0, 3.0, 3.0, 1.0, 0.0],
    [1.0, 4.0, 6.0, 4.0, 1.0],
];

impl Jet {
    /// A constant.
    pub fn constant(c: f64) -> Self {
        Jet([c, 0.0, 0.0, 0.0, 0.0])
    }

    /// `a + b t`, evaluated at `t`.
    pub fn linear(a: f64, b: f64, t: f64) -> Self {
        Jet([a + b * t, b, 0.0, 0.0, 0.0])
    }

    /// `sin` and `cos` of a jet whose argument is linear in time (`f'' = 0`), the only case needed.
    pub fn sin_cos_of_linear(self) -> (Jet, Jet) {
        debug_assert!(self.0[2] == 0.0 && self.0[3] == 0.0 && self.0[4] == 0.0);
        let (s, c) = Float::sin_cos(self.0[0]);
        let w = self.0[1];
        let (w2, w3, w4) = (w * w, w * w * w, w * w * w * w);
        (
            Jet([s, w * c, -w2 * s, -w3 * c, w4 * s]),
            Jet([c, -w * s, -w2 * c, w3 * s, w4 * c]),
        )
    }

    /// A polynomial `sum c_k x^k` of a jet (Horner's scheme).
    pub fn polynomial(self, coefficients: &[f64]) -> Jet {
        coefficients
            .iter()
            .rev()
            .fold(Jet::constant(0.0), |acc, &c| acc * self + Jet::constant(c))
    }

    /// The value.
    pub fn value(&self) -> f64 {
        self.0[0]
    }
}

impl Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        Jet(core::array::from_fn(|k| self.0[k] + o.0[k]))
    }
}

impl Sub for Jet {
    type Output = Jet;
    fn sub(self, o: Jet) -> Jet {
        Jet(core::array::from_fn(|k| self.0[k] - o.0[k]))
    }
}

impl Neg for Jet {
    type Output = Jet;
    fn neg(self) -> Jet {
        Jet(self.0.map(|x| -x))
    }
}

impl Mul for Jet {
    type Output = Jet;
    /// Leibniz: `(fg)^(n) = sum_k C(n,k) f^(k) g^(n-k)`.
    fn mul(self, o: Jet) -> Jet {
        Jet(core::array::from_fn(|n| {
            (0..=n)
                .map(|k| BINOMIAL[n][k] * self.0[k] * o.0[n - k])
                .sum()
        }))
    }
}

impl Mul<f64> for Jet {
    type Output = Jet;
    fn mul(self, c: f64) -> Jet {
        Jet(self.0.map(|x| x * c))
    }
}

/// The smooth step `S(x)` on [0, 1] whose first four derivatives vanish at both ends, as a jet of
/// `x = (t - t0)/duration`; 0 before, 1 after.
pub fn smooth_step(t: f64, t0: f64, duration: f64) -> Jet {
    if t <= t0 {
        return Jet::constant(0.0);
    }
    if t >= t0 + duration {
        return Jet::constant(1.0);
    }
    let x = Jet::linear(-t0 / duration, 1.0 / duration, t);
    // S(x) = x^5 (126 - 420 x + 540 x^2 - 315 x^3 + 70 x^4)
    x.polynomial(&[0.0, 0.0, 0.0, 0.0, 0.0, 126.0, -420.0, 540.0, -315.0, 70.0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Central finite difference of the k-th derivative, to check the (k+1)-th.
    fn fd(f: impl Fn(f64) -> Jet, t: f64, k: usize) -> f64 {
        let h = 1e-5;
        (f(t + h).0[k] - f(t - h).0[k]) / (2.0 * h)
    }

    proptest! {
        #[test]
        fn derivatives_agree_with_finite_differences(t in 0.05f64..0.95, w in -3.0f64..3.0) {
            let f = |t: f64| {
                let (s, c) = Jet::linear(0.3, w, t).sin_cos_of_linear();
                smooth_step(t, 0.0, 1.0) * s + c * Jet::linear(1.0, 2.0, t)
            };
            for k in 0..4 {
                let scale = 1.0 + f(t).0[k + 1].abs();
                prop_assert!((fd(f, t, k) - f(t).0[k + 1]).abs() < 1e-4 * scale * 100.0, "k {k}");
            }
        }
    }

    #[test]
    fn smooth_step_is_flat_at_both_ends() {
        let start = smooth_step(1e-12, 0.0, 1.0);
        let end = smooth_step(1.0 - 1e-12, 0.0, 1.0);
        for k in 1..5 {
            assert!(
                start.0[k].abs() < 1e-5,
                "start derivative {k}: {}",
                start.0[k]
            );
            assert!(end.0[k].abs() < 1e-4, "end derivative {k}: {}", end.0[k]);
        }
        assert!((smooth_step(0.5, 0.0, 1.0).value() - 0.5).abs() < 1e-12);
    }
}
