//! Forward-mode automatic differentiation for element kernels.
//!
//! A kernel written once over [`Scalar`] gives the residual with `f64` and
//! the residual plus its exact Jacobian with [`Dual<M>`], seeded with one
//! derivative direction per element unknown (M = element dofs). That keeps
//! the Newton tangent consistent with every term of the residual, including
//! the stabilisation parameters that depend on the velocity.

use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub, SubAssign};

/// What a kernel needs of its number type.
pub trait Scalar:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
{
    fn from_f64(v: f64) -> Self;
    fn value(&self) -> f64;
    fn sqrt(self) -> Self;
    fn powf(self, e: f64) -> Self;
}

impl Scalar for f64 {
    #[inline]
    fn from_f64(v: f64) -> Self {
        v
    }
    #[inline]
    fn value(&self) -> f64 {
        *self
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn powf(self, e: f64) -> Self {
        f64::powf(self, e)
    }
}

/// A value and its derivatives with respect to M independent variables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dual<const M: usize> {
    pub v: f64,
    pub d: [f64; M],
}

impl<const M: usize> Dual<M> {
    /// The independent variable number `k` with value `v`.
    #[inline]
    pub fn variable(v: f64, k: usize) -> Self {
        let mut d = [0.0; M];
        d[k] = 1.0;
        Dual { v, d }
    }
}

impl<const M: usize> Scalar for Dual<M> {
    #[inline]
    fn from_f64(v: f64) -> Self {
        Dual { v, d: [0.0; M] }
    }
    #[inline]
    fn value(&self) -> f64 {
        self.v
    }
    #[inline]
    fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        let f = 0.5 / s;
        let mut d = self.d;
        for x in &mut d {
            *x *= f;
        }
        Dual { v: s, d }
    }
    #[inline]
    fn powf(self, e: f64) -> Self {
        let p = self.v.powf(e);
        let f = e * self.v.powf(e - 1.0);
        let mut d = self.d;
        for x in &mut d {
            *x *= f;
        }
        Dual { v: p, d }
    }
}

impl<const M: usize> Add for Dual<M> {
    type Output = Self;
    #[inline]
    fn add(mut self, o: Self) -> Self {
        self += o;
        self
    }
}

impl<const M: usize> AddAssign for Dual<M> {
    #[inline]
    fn add_assign(&mut self, o: Self) {
        self.v += o.v;
        for k in 0..M {
            self.d[k] += o.d[k];
        }
    }
}

impl<const M: usize> Sub for Dual<M> {
    type Output = Self;
    #[inline]
    fn sub(mut self, o: Self) -> Self {
        self -= o;
        self
    }
}

impl<const M: usize> SubAssign for Dual<M> {
    #[inline]
    fn sub_assign(&mut self, o: Self) {
        self.v -= o.v;
        for k in 0..M {
            self.d[k] -= o.d[k];
        }
    }
}

impl<const M: usize> Mul for Dual<M> {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        let mut d = [0.0; M];
        for k in 0..M {
            d[k] = self.d[k] * o.v + self.v * o.d[k];
        }
        Dual { v: self.v * o.v, d }
    }
}

impl<const M: usize> Div for Dual<M> {
    type Output = Self;
    #[inline]
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.v;
        let q = self.v * inv;
        let mut d = [0.0; M];
        for k in 0..M {
            d[k] = (self.d[k] - q * o.d[k]) * inv;
        }
        Dual { v: q, d }
    }
}

impl<const M: usize> Neg for Dual<M> {
    type Output = Self;
    #[inline]
    fn neg(mut self) -> Self {
        self.v = -self.v;
        for x in &mut self.d {
            *x = -*x;
        }
        self
    }
}

impl<const M: usize> Add<f64> for Dual<M> {
    type Output = Self;
    #[inline]
    fn add(mut self, o: f64) -> Self {
        self.v += o;
        self
    }
}

impl<const M: usize> Sub<f64> for Dual<M> {
    type Output = Self;
    #[inline]
    fn sub(mut self, o: f64) -> Self {
        self.v -= o;
        self
    }
}

impl<const M: usize> Mul<f64> for Dual<M> {
    type Output = Self;
    #[inline]
    fn mul(mut self, o: f64) -> Self {
        self.v *= o;
        for x in &mut self.d {
            *x *= o;
        }
        self
    }
}

impl<const M: usize> Div<f64> for Dual<M> {
    type Output = Self;
    #[inline]
    fn div(self, o: f64) -> Self {
        self * (1.0 / o)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f<T: Scalar>(x: T, y: T) -> T {
        (x * y + x / (y + 2.0)).sqrt() * 3.0 - y * y + x.powf(1.0 / 3.0)
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let (x, y) = (0.7, 1.3);
        let r = f(Dual::<2>::variable(x, 0), Dual::<2>::variable(y, 1));
        assert!((r.v - f(x, y)).abs() < 1e-15);
        let h = 1e-6;
        let dx = (f(x + h, y) - f(x - h, y)) / (2.0 * h);
        let dy = (f(x, y + h) - f(x, y - h)) / (2.0 * h);
        assert!((r.d[0] - dx).abs() < 1e-8, "{} vs {dx}", r.d[0]);
        assert!((r.d[1] - dy).abs() < 1e-8, "{} vs {dy}", r.d[1]);
    }
}
