//! Exact ray–triangle arithmetic: every input is an f32, so every quantity of the test is
//! a rational number that integers hold exactly. Each f32 is `m · 2^e` with a 24-bit
//! integer `m`; scaled by `2^-e_min` of the values of one ray and one triangle, they are
//! integers, and the edge functions
//!
//! `E_i = d · ((p_i − o) × (p_{i+1} − o))`  (i = 0, 1, 2, indices mod 3)
//!
//! and the plane distance `t = N / D`, `N = n · (p_0 − o)`, `D = n · d`,
//! `n = (p_1 − p_0) × (p_2 − p_0)`, are integer polynomials of them. Their signs are decided
//! by an f64 evaluation wherever its error bound clears zero, and by big integers
//! ([`num_bigint`]) elsewhere (Shewchuk's adaptive idea, with a one-step filter); `t` is a
//! ratio of big integers, compared exactly between triangles and rounded correctly to f32.
//!
//! `E_0 + E_1 + E_2 = D` (the area vector's identity), so the ray meets the closed triangle
//! exactly when no two edge functions have opposite signs and `D ≠ 0` (a ray in the
//! triangle's plane meets it in no single point), and meets its boundary when one is zero.

use glam::Vec3;
use num_bigint::BigInt;
use num_traits::{Signed, ToPrimitive, Zero};
use std::cmp::Ordering;

/// `m · 2^e` of a finite f32, exactly (`m` signed, at most 24 bits).
fn split(x: f32) -> (i64, i32) {
    let b = x.to_bits();
    let (exp, frac) = ((b >> 23) & 0xff, (b & 0x7f_ffff) as i64);
    let (m, e) = if exp == 0 {
        (frac, -149)
    } else {
        (frac | 1 << 23, exp as i32 - 150)
    };
    (if b >> 31 == 1 { -m } else { m }, e)
}

type V3 = [BigInt; 3];

fn sub(a: &V3, b: &V3) -> V3 {
    [&a[0] - &b[0], &a[1] - &b[1], &a[2] - &b[2]]
}

fn cross(a: &V3, b: &V3) -> V3 {
    [
        &a[1] * &b[2] - &a[2] * &b[1],
        &a[2] * &b[0] - &a[0] * &b[2],
        &a[0] * &b[1] - &a[1] * &b[0],
    ]
}

fn dot(a: &V3, b: &V3) -> BigInt {
    &a[0] * &b[0] + &a[1] * &b[1] + &a[2] * &b[2]
}

/// The ray and one triangle as integers on one scale (`2^-e_min`); ratios and signs are
/// those of the f32 values.
struct Scaled {
    o: V3,
    d: V3,
    p: [V3; 3],
}

impl Scaled {
    fn new(o: Vec3, d: Vec3, tri: &[Vec3; 3]) -> Scaled {
        let vals = [o, d, tri[0], tri[1], tri[2]];
        let emin = vals
            .iter()
            .flat_map(|v| v.to_array())
            .map(|x| split(x).1)
            .min()
            .unwrap_or(0);
        let int = |v: Vec3| -> V3 {
            v.to_array().map(|x| {
                let (m, e) = split(x);
                BigInt::from(m) << (e - emin) as usize
            })
        };
        Scaled {
            o: int(o),
            d: int(d),
            p: [int(tri[0]), int(tri[1]), int(tri[2])],
        }
    }
}

/// `t = num / den` exactly, `den > 0`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Ratio {
    pub num: BigInt,
    pub den: BigInt,
}

impl Ratio {
    fn new(num: BigInt, den: BigInt) -> Ratio {
        if den.is_negative() {
            Ratio {
                num: -num,
                den: -den,
            }
        } else {
            Ratio { num, den }
        }
    }

    /// The ratio of a finite f32.
    pub fn of_f32(x: f32) -> Ratio {
        let (m, e) = split(x);
        if e >= 0 {
            Ratio::new(BigInt::from(m) << e as usize, BigInt::from(1))
        } else {
            Ratio::new(BigInt::from(m), BigInt::from(1) << (-e) as usize)
        }
    }

    /// Exact comparison (`den`s are positive).
    pub fn cmp_exact(&self, o: &Ratio) -> Ordering {
        (&self.num * &o.den).cmp(&(&o.num * &self.den))
    }

    /// Compared with an f32 bound, `+∞` above every ratio.
    pub fn cmp_f32(&self, x: f32) -> Ordering {
        if x == f32::INFINITY {
            Ordering::Less
        } else if x == f32::NEG_INFINITY {
            Ordering::Greater
        } else {
            self.cmp_exact(&Ratio::of_f32(x))
        }
    }

    /// The nearest f32, ties to even (IEEE round-to-nearest); `±∞` past f32's range.
    pub fn to_f32(&self) -> f32 {
        if self.num.is_zero() {
            return 0.0;
        }
        let neg = self.num.is_negative();
        let (n, d) = (self.num.abs(), &self.den);
        // 2^k ≤ n/d < 2^(k+1): start from the bit lengths, correct by one.
        let mut k = n.bits() as i64 - d.bits() as i64;
        let ge_pow = |k: i64| {
            if k >= 0 {
                n >= (d << k as usize)
            } else {
                (&n << (-k) as usize) >= *d
            }
        };
        if !ge_pow(k) {
            k -= 1;
        }
        // 24 significant bits at exponent k (fewer below f32's normal range).
        let lsb = (k - 23).max(-149);
        if k > 127 {
            return if neg {
                f32::NEG_INFINITY
            } else {
                f32::INFINITY
            };
        }
        // q = floor(n / (d · 2^lsb)), r the remainder: round half to even on it.
        let (num, den) = if lsb >= 0 {
            (n.clone(), d << lsb as usize)
        } else {
            (&n << (-lsb) as usize, d.clone())
        };
        let q = &num / &den;
        let r = &num - &q * &den;
        let twice = &r << 1usize;
        let mut q = q.to_u64().expect("24 bits");
        match twice.cmp(&den) {
            Ordering::Greater => q += 1,
            Ordering::Equal if q & 1 == 1 => q += 1,
            _ => {}
        }
        // q < 2^25 here; q · 2^lsb is exact in f64, and so is its conversion to f32 (a
        // carry to 2^24 or to f32::MAX's next power gives the right power of two or ∞).
        let v = (q as f64) * 2f64.powi(lsb as i32);
        let v = v as f32;
        if neg {
            -v
        } else {
            v
        }
    }

    pub fn to_f64(&self) -> f64 {
        // Good to a few ulps of f64: for margins and reports only, never for a decision.
        // Each side to at most 62 significant bits, its shift kept as a power of two.
        let top = |x: &BigInt| {
            let s = x.bits() as i64 - 62;
            let v = if s > 0 {
                x >> s as usize
            } else {
                x << (-s) as usize
            };
            (v.to_f64().unwrap_or(f64::NAN), s)
        };
        if self.num.is_zero() {
            return 0.0;
        }
        let ((n, sn), (d, sd)) = (top(&self.num), top(&self.den));
        let e = (sn - sd).clamp(-2000, 2000) as i32;
        // Two steps, so that 2^e itself neither overflows nor underflows on the way.
        n / d * 2f64.powi(e / 2) * 2f64.powi(e - e / 2)
    }
}

/// Where the ray meets a closed triangle's plane point, against the triangle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Inside {
    Outside,
    /// On an edge or a vertex exactly (some edge function is zero).
    Boundary,
    Interior,
}

/// The exact answer of one ray against one triangle.
#[derive(Clone, Debug)]
pub struct TriTest {
    pub inside: Inside,
    /// The plane's t; `None` when the ray is parallel to the plane (`D = 0`).
    pub t: Option<Ratio>,
    /// The signed distance, in the plane normal to `d`, from the ray to the nearest edge
    /// line (positive inside; outside, the most negative over the edges, a bound on the
    /// distance to the triangle from below), in f64: how far the ray passes from changing
    /// the answer.
    pub margin: f64,
}

/// f64 edge functions with a bound on their error: a sign whose value clears the bound is
/// exact. Each `p_i − o` is one rounding (`u = 2⁻⁵³`) off, each cross term two more, the dot
/// three more: `|E − Ê| ≤ 8u · P`, `P` the same sum over absolute values (`γ₇ < 8u`), and
/// 16u leaves room.
fn edges_f64(o: Vec3, d: Vec3, tri: &[Vec3; 3]) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let f = |v: Vec3| [v.x as f64, v.y as f64, v.z as f64];
    let (of, df) = (f(o), f(d));
    let a: Vec<[f64; 3]> = tri
        .iter()
        .map(|p| {
            let p = f(*p);
            [p[0] - of[0], p[1] - of[1], p[2] - of[2]]
        })
        .collect();
    let mut e = [0.0; 3];
    let mut bound = [0.0; 3];
    let mut len = [0.0; 3];
    for i in 0..3 {
        let (p, q) = (a[i], a[(i + 1) % 3]);
        let c = [
            p[1] * q[2] - p[2] * q[1],
            p[2] * q[0] - p[0] * q[2],
            p[0] * q[1] - p[1] * q[0],
        ];
        let ca = [
            (p[1] * q[2]).abs() + (p[2] * q[1]).abs(),
            (p[2] * q[0]).abs() + (p[0] * q[2]).abs(),
            (p[0] * q[1]).abs() + (p[1] * q[0]).abs(),
        ];
        e[i] = df[0] * c[0] + df[1] * c[1] + df[2] * c[2];
        bound[i] = 16.0
            * f64::EPSILON
            * 0.5
            * (df[0].abs() * ca[0] + df[1].abs() * ca[1] + df[2].abs() * ca[2]);
        // ‖(q − p) × d‖: the edge's length across the ray, for the margin.
        let ed = [q[0] - p[0], q[1] - p[1], q[2] - p[2]];
        let x = [
            ed[1] * df[2] - ed[2] * df[1],
            ed[2] * df[0] - ed[0] * df[2],
            ed[0] * df[1] - ed[1] * df[0],
        ];
        len[i] = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
    }
    (e, bound, len)
}

/// The exact test of one ray against one triangle: exact signs, exact `t`, and the margin.
pub fn test(o: Vec3, d: Vec3, tri: &[Vec3; 3]) -> TriTest {
    let (e, bound, len) = edges_f64(o, d, tri);
    let mut s: Option<Scaled> = None;
    let mut sign = [0i8; 3];
    for i in 0..3 {
        sign[i] = if e[i] > bound[i] {
            1
        } else if e[i] < -bound[i] {
            -1
        } else {
            let sc = s.get_or_insert_with(|| Scaled::new(o, d, tri));
            let (p, q) = (sub(&sc.p[i], &sc.o), sub(&sc.p[(i + 1) % 3], &sc.o));
            let v = dot(&sc.d, &cross(&p, &q));
            v.signum().to_i8().expect("a sign")
        };
    }
    let (pos, neg) = (sign.contains(&1), sign.contains(&-1));
    // Inside is where the edge functions take the sign of D = E_0 + E_1 + E_2.
    let sum = e[0] + e[1] + e[2];
    let orient = if sum < 0.0 || (sum == 0.0 && neg && !pos) {
        -1.0
    } else {
        1.0
    };
    let margin = (0..3)
        .map(|i| {
            if len[i] > 0.0 {
                orient * e[i] / len[i]
            } else {
                f64::INFINITY
            }
        })
        .fold(f64::INFINITY, f64::min);
    if pos && neg || !pos && !neg {
        // Opposite signs: outside. All zero: the ray lies in the plane (D = 0).
        return TriTest {
            inside: Inside::Outside,
            t: None,
            margin,
        };
    }
    let sc = s.get_or_insert_with(|| Scaled::new(o, d, tri));
    let n = cross(&sub(&sc.p[1], &sc.p[0]), &sub(&sc.p[2], &sc.p[0]));
    let den = dot(&n, &sc.d);
    debug_assert!(
        !den.is_zero(),
        "D = ΣE ≠ 0 when the signs agree and one is not 0"
    );
    let num = dot(&n, &sub(&sc.p[0], &sc.o));
    TriTest {
        inside: if sign.contains(&0) {
            Inside::Boundary
        } else {
            Inside::Interior
        },
        t: Some(Ratio::new(num, den)),
        margin,
    }
}

/// The plane's exact t for any ray not parallel to it, inside the triangle or not.
pub fn plane_t(o: Vec3, d: Vec3, tri: &[Vec3; 3]) -> Option<Ratio> {
    let sc = Scaled::new(o, d, tri);
    let n = cross(&sub(&sc.p[1], &sc.p[0]), &sub(&sc.p[2], &sc.p[0]));
    let den = dot(&n, &sc.d);
    (!den.is_zero()).then(|| Ratio::new(dot(&n, &sub(&sc.p[0], &sc.o)), den))
}

/// Barycentrics `(u, v)` (the weights of `p_1` and `p_2`) of the ray's crossing of the
/// triangle's plane, in f64: `u = E_2 / D`, `v = E_0 / D`.
pub fn barycentrics(o: Vec3, d: Vec3, tri: &[Vec3; 3]) -> (f64, f64) {
    let sc = Scaled::new(o, d, tri);
    let e = |i: usize| {
        let (p, q) = (sub(&sc.p[i], &sc.o), sub(&sc.p[(i + 1) % 3], &sc.o));
        dot(&sc.d, &cross(&p, &q))
    };
    let (e0, e2) = (e(0), e(2));
    let den = &e0 + &e(1) + &e2;
    (
        Ratio::new(e2, den.clone()).to_f64(),
        Ratio::new(e0, den).to_f64(),
    )
}

/// Distance of two f32 values in ulps: how many representable floats lie between them
/// (0 when equal; ±0 are one value).
pub fn ulps(a: f32, b: f32) -> u64 {
    let key = |x: f32| {
        let b = x.to_bits() as i64;
        if b < 0 || x.is_sign_negative() {
            -(b & 0x7fff_ffff)
        } else {
            b
        }
    };
    (key(a) - key(b)).unsigned_abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_is_exact() {
        for x in [1.0f32, -0.75, 3.0e-40, f32::MAX, f32::MIN_POSITIVE, 123.456] {
            let (m, e) = split(x);
            assert_eq!(m as f64 * 2f64.powi(e), x as f64);
        }
    }

    /// Correct rounding: ratios just either side of a halfway point between two floats,
    /// and exactly on it (ties to even), against f64 arithmetic where it is exact.
    #[test]
    fn ratios_round_to_the_nearest_f32() {
        let one = BigInt::from(1);
        let r = |n: i64, d: i64| Ratio::new(BigInt::from(n), BigInt::from(d)).to_f32();
        assert_eq!(r(1, 3), (1.0f64 / 3.0) as f32);
        assert_eq!(r(-2, 7), (-2.0f64 / 7.0) as f32);
        assert_eq!(r(10, 1), 10.0);
        // 1 + 2^-24 is halfway between 1 and 1 + 2^-23: ties to even gives 1.
        let half = Ratio::new((BigInt::from(1) << 24usize) + 1, &one << 24usize);
        assert_eq!(half.to_f32(), 1.0);
        // 1 + 3·2^-24 is halfway between 1 + 2^-23 and 1 + 2^-22: even is 1 + 2^-22.
        let half = Ratio::new((BigInt::from(1) << 24usize) + 3, &one << 24usize);
        assert_eq!(half.to_f32(), 1.0 + 2.0 * f32::EPSILON);
        // Just above the first halfway point: up.
        let up = Ratio::new(
            (BigInt::from(1) << 60usize) + (1i64 << 36) + 1,
            &one << 60usize,
        );
        assert_eq!(up.to_f32(), 1.0 + f32::EPSILON);
        // Subnormal and overflowing results.
        assert_eq!(Ratio::of_f32(1e-42).to_f32(), 1e-42);
        assert_eq!(
            Ratio::new(BigInt::from(1) << 200usize, one).to_f32(),
            f32::INFINITY
        );
        for x in [0.1f32, 7.5e-3, 3.4e38, -2.5, 1e-40] {
            assert_eq!(Ratio::of_f32(x).to_f32(), x);
            assert_eq!(Ratio::of_f32(x).to_f64(), x as f64);
        }
        // Far apart in size: no shift loses the smaller side.
        let r = Ratio::new(BigInt::from(3), BigInt::from(1) << 300usize);
        assert_eq!(r.to_f64(), 3.0 * 2f64.powi(-300));
    }

    fn tri() -> [Vec3; 3] {
        [
            Vec3::new(0.0, 0.0, 2.0),
            Vec3::new(1.0, 0.0, 2.0),
            Vec3::new(0.0, 1.0, 2.0),
        ]
    }

    /// Inside, exactly on an edge, on a vertex, one ulp outside: the exact classes, and
    /// t exactly 2 wherever the plane is met.
    #[test]
    fn edges_and_vertices_are_decided_exactly() {
        let at = |x: f32, y: f32| test(Vec3::new(x, y, 0.0), Vec3::Z, &tri());
        let two = Ratio::of_f32(2.0);
        let h = at(0.25, 0.25);
        assert_eq!(h.inside, Inside::Interior);
        assert_eq!(h.t.unwrap().cmp_exact(&two), Ordering::Equal);
        assert_eq!(at(0.5, 0.5).inside, Inside::Boundary, "on the hypotenuse");
        assert_eq!(at(0.0, 0.0).inside, Inside::Boundary, "on a vertex");
        assert_eq!(at(0.3, 0.0).inside, Inside::Boundary, "on the x edge");
        let out = 0.5 + f32::EPSILON * 0.5;
        assert_eq!(
            at(out, 0.5).inside,
            Inside::Outside,
            "one ulp past the hypotenuse"
        );
        assert_eq!(at(0.3, -1e-30).inside, Inside::Outside);
        assert!(at(0.3, -1e-30).margin < 0.0);
        // From the other side (D < 0), 0.01 outside the x edge: the margin is -0.01.
        let back = test(Vec3::new(0.3, -0.01, 4.0), -Vec3::Z, &tri());
        assert_eq!(back.inside, Inside::Outside);
        assert!((back.margin + 0.01).abs() < 1e-9, "{}", back.margin);
        // In the plane: never a hit.
        let flat = test(Vec3::new(-1.0, 0.25, 2.0), Vec3::X, &tri());
        assert_eq!(flat.inside, Inside::Outside);
    }

    /// A ray from far away, one ulp either side of an edge and on it (where the f64 value
    /// is zero and the big integers decide).
    #[test]
    fn far_origins_are_decided_exactly() {
        let o = Vec3::new(0.5, 0.5 + 2.0 * f32::EPSILON, -1.0e7);
        let h = test(o, Vec3::Z, &tri());
        assert_eq!(h.inside, Inside::Outside);
        let o = Vec3::new(0.5, 0.5 - f32::EPSILON * 0.5, -1.0e7);
        assert_eq!(test(o, Vec3::Z, &tri()).inside, Inside::Interior);
        let o = Vec3::new(0.5, 0.5, -1.0e7);
        assert_eq!(test(o, Vec3::Z, &tri()).inside, Inside::Boundary);
    }

    #[test]
    fn barycentrics_weigh_the_second_and_third_vertex() {
        let (u, v) = barycentrics(Vec3::new(0.25, 0.5, 0.0), Vec3::Z, &tri());
        assert!(
            (u - 0.25).abs() < 1e-15 && (v - 0.5).abs() < 1e-15,
            "{u} {v}"
        );
    }

    #[test]
    fn ulps_count_the_floats_between() {
        assert_eq!(ulps(1.0, 1.0), 0);
        assert_eq!(ulps(1.0, 1.0 + f32::EPSILON), 1);
        assert_eq!(ulps(-0.0, 0.0), 0);
        assert_eq!(ulps(f32::from_bits(1), -f32::from_bits(1)), 2);
    }
}
