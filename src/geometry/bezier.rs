//! Bicubic Bézier patches (Dolezal §5): `Q(u,v) = Σᵢ Σⱼ P_ij B_i(u) B_j(v)` with the cubic
//! Bernstein basis `B_i(t) = C(3,i) tⁱ (1−t)³⁻ⁱ`.

use glam::Vec3;
use num_traits::Float;

/// The cubic Bernstein basis `[B0, B1, B2, B3]` at `t`, in f32 (the tessellation) or f64
/// (the direct patches' root finder): the same operations in the same order for either.
/// Exact at `t = 0` and `t = 1` (the basis is then a unit vector), so patch corners equal
/// their corner control points.
#[inline]
pub fn bernstein<T: Float>(t: T) -> [T; 4] {
    let (s, three) = (T::one() - t, num::<T>(3.0));
    [s * s * s, three * t * s * s, three * t * t * s, t * t * t]
}

/// Derivatives of the cubic Bernstein basis at `t` (f32 or f64, as [`bernstein`]).
#[inline]
pub fn bernstein_deriv<T: Float>(t: T) -> [T; 4] {
    let s = T::one() - t;
    let (three, six) = (num::<T>(3.0), num::<T>(6.0));
    [
        -three * s * s,
        three * s * s - six * t * s,
        six * t * s - three * t * t,
        three * t * t,
    ]
}

/// A small integer constant as `T` (exact in f32 and f64).
#[inline(always)]
fn num<T: Float>(x: f64) -> T {
    T::from(x).expect("a small integer is a float")
}

/// The quadratic Bernstein basis `[B0, B1, B2]` at `t` (of the derivative's control points).
#[inline]
pub fn bernstein2(t: f32) -> [f32; 3] {
    let s = 1.0 - t;
    [s * s, 2.0 * t * s, t * t]
}

/// A cubic Bézier curve `C(t) = Σ c_i B_i(t)`.
#[inline]
pub fn curve(c: &[Vec3; 4], t: f32) -> Vec3 {
    let b = bernstein(t);
    c[0] * b[0] + c[1] * b[1] + c[2] * b[2] + c[3] * b[3]
}

/// A bicubic patch; `p[4 * i + j]` is `P_ij`, `i` along `u`, `j` along `v`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Patch {
    pub p: [Vec3; 16],
}

impl Patch {
    #[inline]
    pub fn cp(&self, i: usize, j: usize) -> Vec3 {
        self.p[4 * i + j]
    }

    /// `Σᵢ bu_i (Σⱼ P_ij bv_j)` for two sets of basis weights.
    #[inline]
    fn combine(&self, bu: [f32; 4], bv: [f32; 4]) -> Vec3 {
        let mut q = Vec3::ZERO;
        for (i, w) in bu.iter().enumerate() {
            let row = self.cp(i, 0) * bv[0]
                + self.cp(i, 1) * bv[1]
                + self.cp(i, 2) * bv[2]
                + self.cp(i, 3) * bv[3];
            q += row * *w;
        }
        q
    }

    /// The point `Q(u, v)`.
    pub fn eval(&self, u: f32, v: f32) -> Vec3 {
        self.combine(bernstein(u), bernstein(v))
    }

    /// `(∂Q/∂u, ∂Q/∂v)` at `(u, v)`, in the difference form of the derivative:
    /// `∂Q/∂u = 3 Σᵢ Σⱼ (P_{i+1,j} − P_ij) B²ᵢ(u) B³ⱼ(v)`, and likewise along `v`. Along a
    /// collapsed patch edge (all its control points one point P) the differences are exactly
    /// zero, so the derivative across it is exactly zero; the basis-derivative form
    /// `Σ B'ⱼ(v) P` sums to a residual of a few ulps times P instead, a bogus tangent along
    /// P that made the pole normals of the teapot's lid knob point sideways (a pinwheel).
    pub fn derivs(&self, u: f32, v: f32) -> (Vec3, Vec3) {
        let (bu3, bv3) = (bernstein(u), bernstein(v));
        let (bu2, bv2) = (bernstein2(u), bernstein2(v));
        let (mut du, mut dv) = (Vec3::ZERO, Vec3::ZERO);
        for i in 0..4 {
            for j in 0..4 {
                if i < 3 {
                    du += (self.cp(i + 1, j) - self.cp(i, j)) * (bu2[i] * bv3[j]);
                }
                if j < 3 {
                    dv += (self.cp(i, j + 1) - self.cp(i, j)) * (bu3[i] * bv2[j]);
                }
            }
        }
        (du * 3.0, dv * 3.0)
    }

    /// Unit normal `∂Q/∂u × ∂Q/∂v`. Where that vanishes (a collapsed patch edge, as at the
    /// teapot's lid knob and bottom centre), the limit normal is taken by stepping towards
    /// the patch centre until the cross product is well defined; a fully collapsed patch
    /// (all control points equal) has no normal and gets `+Z`.
    pub fn normal(&self, u: f32, v: f32) -> Vec3 {
        let scale = self.extent().max(f32::MIN_POSITIVE);
        let mut step = 0.0f32;
        for _ in 0..12 {
            let (uu, vv) = (u + (0.5 - u) * step, v + (0.5 - v) * step);
            let (du, dv) = self.derivs(uu, vv);
            let n = du.cross(dv);
            if n.length() > 1e-7 * scale * scale {
                return n.normalize();
            }
            step = if step == 0.0 { 1e-4 } else { step * 4.0 };
        }
        Vec3::Z
    }

    /// Largest extent of the control-point box.
    pub fn extent(&self) -> f32 {
        let (mn, mx) = self
            .p
            .iter()
            .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
                (a.min(*p), b.max(*p))
            });
        (mx - mn).max_element()
    }

    /// The boundary curve `e` (0: u = 0, 1: u = 1, 2: v = 0, 3: v = 1) as control points,
    /// parameterised by the other coordinate.
    pub fn edge(&self, e: usize) -> [Vec3; 4] {
        match e {
            0 => [self.cp(0, 0), self.cp(0, 1), self.cp(0, 2), self.cp(0, 3)],
            1 => [self.cp(3, 0), self.cp(3, 1), self.cp(3, 2), self.cp(3, 3)],
            2 => [self.cp(0, 0), self.cp(1, 0), self.cp(2, 0), self.cp(3, 0)],
            _ => [self.cp(0, 3), self.cp(1, 3), self.cp(2, 3), self.cp(3, 3)],
        }
    }

    pub fn map(&self, f: impl Fn(Vec3) -> Vec3) -> Patch {
        Patch { p: self.p.map(f) }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A patch over `[0, 3] × [0, 3.6]` with uneven heights (the sub-patch tests take it
    /// too).
    pub(crate) fn wavy() -> Patch {
        let mut p = [Vec3::ZERO; 16];
        for i in 0..4 {
            for j in 0..4 {
                let h = ((i * 7 + j * 3) % 5) as f32 * 0.3 - 0.6;
                p[4 * i + j] = Vec3::new(i as f32, h, j as f32 * 1.2);
            }
        }
        Patch { p }
    }

    #[test]
    fn bernstein_is_a_partition_of_unity() {
        for k in 0..=100 {
            let t = k as f32 / 100.0;
            let b = bernstein(t);
            assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-6);
            assert!(b.iter().all(|x| *x >= 0.0));
            assert!(bernstein_deriv(t).iter().sum::<f32>().abs() < 1e-5);
        }
        assert_eq!(bernstein(0.0), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(bernstein(1.0), [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn corners_equal_corner_control_points_exactly() {
        let p = wavy();
        assert_eq!(p.eval(0.0, 0.0), p.cp(0, 0));
        assert_eq!(p.eval(1.0, 0.0), p.cp(3, 0));
        assert_eq!(p.eval(0.0, 1.0), p.cp(0, 3));
        assert_eq!(p.eval(1.0, 1.0), p.cp(3, 3));
    }

    #[test]
    fn analytic_derivatives_match_finite_differences() {
        let p = wavy();
        let h = 1e-3f32;
        for (u, v) in [(0.3, 0.6), (0.1, 0.9), (0.5, 0.5), (0.8, 0.2)] {
            let (du, dv) = p.derivs(u, v);
            let fu = (p.eval(u + h, v) - p.eval(u - h, v)) / (2.0 * h);
            let fv = (p.eval(u, v + h) - p.eval(u, v - h)) / (2.0 * h);
            assert!(
                (du - fu).length() < 2e-2 * du.length().max(1.0),
                "{du} {fu}"
            );
            assert!(
                (dv - fv).length() < 2e-2 * dv.length().max(1.0),
                "{dv} {fv}"
            );
            let n = p.normal(u, v);
            assert!((n - fu.cross(fv).normalize()).length() < 1e-2);
        }
    }

    /// A patch whose `u = 0` row collapses to one point (like the teapot's lid top): the
    /// normal there is finite, unit, and the limit of the normals nearby.
    /// Across a collapsed edge (all four control points one point, far from the origin so
    /// that rounding would show) the derivative is exactly zero, and the normal there is
    /// the patch's, not a residual's: with the first row of control points level with the
    /// pole (a smooth pole, as the knob's top), it is the axis.
    #[test]
    fn derivative_across_a_collapsed_edge_is_exactly_zero() {
        let pole = Vec3::new(0.1, 3.15, -7.3);
        let mut p = [Vec3::ZERO; 16];
        for i in 0..4 {
            for j in 0..4 {
                let a = j as f32 * 0.5;
                let r = i as f32 * 0.4;
                p[4 * i + j] = pole
                    + Vec3::new(
                        r * a.cos(),
                        -0.1 * (i * i.saturating_sub(1)) as f32,
                        r * a.sin(),
                    );
            }
        }
        let patch = Patch { p };
        for v in [0.0, 0.13, 0.3, 0.71, 1.0] {
            let (_, dv) = patch.derivs(0.0, v);
            assert_eq!(dv, Vec3::ZERO, "v = {v}");
            let n = patch.normal(0.0, v);
            assert!(
                n.y.abs() > 0.999,
                "the pole's normal is the axis: {n} at v = {v}"
            );
        }
    }

    #[test]
    fn degenerate_edge_normal_is_the_limit_normal() {
        let mut p = [Vec3::ZERO; 16];
        for i in 0..4 {
            for j in 0..4 {
                let r = i as f32 / 3.0;
                let a = j as f32 * 0.5;
                p[4 * i + j] = Vec3::new(r * a.cos(), r * a.sin(), 1.0 - 0.5 * r * r);
            }
        }
        let patch = Patch { p };
        let (du, dv) = patch.derivs(0.0, 0.4);
        assert!(
            du.cross(dv).length() < 1e-6,
            "the test patch must be degenerate at u = 0"
        );
        let n0 = patch.normal(0.0, 0.4);
        assert!(n0.is_finite() && (n0.length() - 1.0).abs() < 1e-5);
        let near = patch.normal(0.01, 0.4);
        assert!(n0.dot(near) > 0.99, "{n0} vs {near}");
        // all-equal control points: no NaN either
        let flat = Patch { p: [Vec3::ONE; 16] };
        assert!(flat.normal(0.3, 0.3).is_finite());
    }
}
