//! Eight f64 lanes as a plain array with element-wise operations, each a
//! loop over the eight lanes that the compiler turns into one or two vector
//! instructions (inside the `multiversion` functions that use it: AVX-512,
//! AVX2, SSE or NEON). A kernel written with it vectorises however long its
//! body is, where the compiler's own vectorisation of a long per-lane loop
//! body gives up; the lanes never mix, so the results do not depend on the
//! instruction set.

use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Sub, SubAssign};

/// Lanes per [`F8`].
pub(super) const W: usize = 8;

/// Eight f64 lanes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct F8(pub(super) [f64; W]);

impl F8 {
    /// Every lane `v`.
    #[inline(always)]
    pub(super) fn splat(v: f64) -> F8 {
        F8([v; W])
    }

    /// The lanes added in order `0, 1, ..., 7`.
    #[inline(always)]
    pub(super) fn sum(self) -> f64 {
        self.0.iter().sum()
    }

    /// The lanes multiplied in order.
    #[inline(always)]
    pub(super) fn product(self) -> f64 {
        self.0.iter().product()
    }

    /// Each lane clamped to `[0, 1]` (NaN stays NaN, as `f64::clamp`).
    #[inline(always)]
    pub(super) fn clamp01(self) -> F8 {
        self.map(|v| v.clamp(0.0, 1.0))
    }

    /// `self` where `mask > 0`, else 0.
    #[inline(always)]
    pub(super) fn where_positive(self, mask: F8) -> F8 {
        let mut out = [0.0; W];
        for q in 0..W {
            out[q] = if mask.0[q] > 0.0 { self.0[q] } else { 0.0 };
        }
        F8(out)
    }

    /// `f` of each lane.
    #[inline(always)]
    pub(super) fn map(self, f: impl Fn(f64) -> f64) -> F8 {
        let mut out = [0.0; W];
        for q in 0..W {
            out[q] = f(self.0[q]);
        }
        F8(out)
    }
}

impl std::ops::Neg for F8 {
    type Output = F8;
    #[inline(always)]
    fn neg(self) -> F8 {
        self.map(|v| -v)
    }
}

macro_rules! lanewise {
    ($tr:ident, $f:ident, $atr:ident, $af:ident, $op:tt) => {
        impl $tr for F8 {
            type Output = F8;
            #[inline(always)]
            fn $f(self, o: F8) -> F8 {
                let mut out = [0.0; W];
                for q in 0..W {
                    out[q] = self.0[q] $op o.0[q];
                }
                F8(out)
            }
        }
        impl $tr<f64> for F8 {
            type Output = F8;
            #[inline(always)]
            fn $f(self, o: f64) -> F8 {
                let mut out = [0.0; W];
                for q in 0..W {
                    out[q] = self.0[q] $op o;
                }
                F8(out)
            }
        }
        impl $atr for F8 {
            #[inline(always)]
            fn $af(&mut self, o: F8) {
                *self = *self $op o;
            }
        }
    };
}

lanewise!(Add, add, AddAssign, add_assign, +);
lanewise!(Sub, sub, SubAssign, sub_assign, -);
lanewise!(Mul, mul, MulAssign, mul_assign, *);
lanewise!(Div, div, DivAssign, div_assign, /);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_are_independent_and_ordered() {
        let a = F8([1.0, -2.0, 3.0, 0.0, f64::NAN, 5.0, -0.5, 2.0]);
        let b = F8::splat(2.0);
        assert_eq!((a * b).0[1], -4.0);
        assert_eq!((a - 1.0).0[2], 2.0);
        assert_eq!((a / b).0[6], -0.25);
        let c = a.clamp01();
        assert_eq!(c.0[..4], [1.0, 0.0, 1.0, 0.0]);
        assert!(c.0[4].is_nan());
        let z = b.where_positive(a);
        assert_eq!(z.0, [2.0, 0.0, 2.0, 0.0, 0.0, 2.0, 0.0, 2.0]);
        assert_eq!(F8([1.0; W]).sum(), 8.0);
        assert_eq!(F8::splat(0.5).product(), 0.5f64.powi(8));
    }
}
