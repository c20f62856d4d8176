//! Tests of `render/shade.rs`.
use super::*;

fn mat() -> Material {
    Material {
        ks: 0.0,
        ..Material::default()
    }
}

#[test]
fn lambert_follows_n_dot_l() {
    let m = mat();
    let n = Vec3::Y;
    let v = Vec3::Y;
    for deg in [0.0f32, 30.0, 60.0, 85.0] {
        let a = deg.to_radians();
        let l = Vec3::new(a.sin(), a.cos(), 0.0);
        let c = direct(&m, Vec3::ONE, n, v, l, Vec3::ONE);
        assert!((c.x - m.kd * a.cos()).abs() < 1e-6, "{deg}");
    }
    assert_eq!(direct(&m, Vec3::ONE, n, v, -Vec3::Y, Vec3::ONE), Vec3::ZERO);
}

#[test]
fn specular_peaks_at_mirror_direction() {
    let m = Material {
        kd: 0.0,
        ks: 1.0,
        shininess: 20.0,
        ..Material::default()
    };
    let l = Vec3::new(1.0, 1.0, 0.0).normalize();
    let mirror = Vec3::new(-1.0, 1.0, 0.0).normalize();
    let peak = direct(&m, Vec3::ONE, Vec3::Y, mirror, l, Vec3::ONE).x;
    let off = direct(&m, Vec3::ONE, Vec3::Y, Vec3::Y, l, Vec3::ONE).x;
    assert!((peak - 1.0).abs() < 1e-5 && off < 0.01);
}

fn surf(entering: bool) -> Surface {
    Surface {
        p: Vec3::ZERO,
        p_err: Vec3::ZERO,
        ng: Vec3::Y,
        ns: Vec3::Y,
        entering,
        material: 0,
        color: Vec3::ONE,
    }
}

#[test]
fn total_internal_reflection_moves_transmission_to_reflection() {
    let m = Material {
        kr: 0.1,
        kt: 0.8,
        ior: 1.5,
        ..Material::default()
    };
    // Leaving glass at 60° (critical angle ≈ 41.8°).
    let a = 60f32.to_radians();
    let d = Vec3::new(a.sin(), -a.cos(), 0.0);
    let b = bounce(&m, &surf(false), d);
    assert!(b.refract.is_none());
    let (r, k) = b.reflect.unwrap();
    assert!((k - 0.9).abs() < 1e-6);
    assert!(r.y > 0.0);
    // At 30° it refracts, bending away from the normal.
    let a = 30f32.to_radians();
    let b = bounce(&m, &surf(false), Vec3::new(a.sin(), -a.cos(), 0.0));
    let (t, k) = b.refract.unwrap();
    assert!((k - 0.8).abs() < 1e-6);
    assert!((t.x - 1.5 * a.sin()).abs() < 1e-5);
}

/// The lane form of the light test and the direct term against the scalar path it
/// replaced (`wavefront::shade` before `direct_lanes`), bit for bit, on hits that
/// reach every branch: lights behind the surface, at the hit point, at infinity, lobes
/// facing away, zero and non-finite weights, materials with and without specular terms.
#[test]
fn direct_lanes_is_the_scalar_light_loop_bit_for_bit() {
    let mut r = crate::math::rng::SplitMix(5);
    let unit = |r: &mut crate::math::rng::SplitMix| {
        Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5).normalize_or(Vec3::Y)
    };
    let (mut queued, mut dropped) = (0, 0);
    for round in 0..4000 {
        let n = 1 + round % LANES;
        let block: Vec<TestHit> = (0..n)
            .map(|_| {
                let ng = unit(&mut r);
                let ns = (ng + 0.3 * unit(&mut r)).normalize();
                let w = match r.next_u64() % 16 {
                    0 => Vec3::ZERO,
                    1 => Vec3::splat(f32::INFINITY),
                    2 => Vec3::splat(f32::MAX),
                    _ => Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()),
                };
                TestHit {
                    origin: Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 4.0,
                    ng,
                    ns,
                    v: unit(&mut r),
                    color: Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()),
                    weight: w,
                    kd: r.next_f32(),
                    ks: [0.0, 0.5, 1.0][(r.next_u64() % 3) as usize],
                    shininess: [0.0, 1.0, 20.0, 200.0][(r.next_u64() % 4) as usize],
                }
            })
            .collect();
        // Some lanes of the block are left out (misses in the shading stage).
        let filled = ((1u64 << n) - 1) as u32 & !((r.next_u64() as u32) & 0x1111_1111);
        let lanes = test_lanes(&block, filled);
        let pos = match round % 7 {
            0 => block[0].origin,
            1 => Vec3::splat(f32::INFINITY),
            _ => Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 8.0 - 2.0,
        };
        let light = Vec3::new(0.8, 0.7, 1.0);
        let got = direct_lanes(&lanes, pos, light);
        for (j, h) in block.iter().enumerate() {
            if filled >> j & 1 == 0 {
                assert_eq!((got.queued >> j & 1, got.nonfinite >> j & 1), (0, 0));
                continue;
            }
            // The scalar loop of the shading stage, verbatim.
            let m = Material {
                kd: h.kd,
                ks: h.ks,
                shininess: h.shininess,
                ..Material::default()
            };
            let (mut q, mut bad, mut rad) = (false, false, Vec3::ZERO);
            let to_light = pos - h.origin;
            let dist = to_light.length();
            if dist != 0.0 && dist.is_finite() {
                let ld = to_light / dist;
                if ld.dot(h.ng) > 0.0 || ld.dot(h.ng).is_nan() {
                    let c = direct(&m, h.color, h.ns, h.v, ld, light);
                    let wc = h.weight * c;
                    if c == Vec3::ZERO || !wc.is_finite() {
                        bad = !wc.is_finite();
                    } else {
                        (q, rad) = (true, wc);
                    }
                }
            }
            assert_eq!(got.queued >> j & 1 == 1, q, "round {round} lane {j}");
            assert_eq!(got.nonfinite >> j & 1 == 1, bad, "round {round} lane {j}");
            if q {
                assert_eq!(
                    got.radiance.lane(j).to_array().map(f32::to_bits),
                    rad.to_array().map(f32::to_bits)
                );
            }
            queued += q as u32;
            dropped += bad as u32;
        }
        assert_eq!(got.queued >> n, 0);
        assert_eq!(got.nonfinite >> n, 0);
    }
    assert!(
        queued > 1000 && dropped > 100,
        "queued {queued}, dropped {dropped}"
    );
}

/// The lane form of `bounce` against the scalar one, bit for bit: entering and
/// leaving, total internal reflection, shading normals tilted past the geometric one,
/// Fresnel and not, lanes left out of the mask.
#[test]
fn bounce_lanes_is_bounce_bit_for_bit() {
    let mut r = crate::math::rng::SplitMix(9);
    let unit = |r: &mut crate::math::rng::SplitMix| {
        Vec3::new(r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5).normalize_or(Vec3::Y)
    };
    let (mut tir, mut refracted, mut reflected, mut flipped) = (0, 0, 0, 0);
    for _ in 0..3000 {
        let cases: Vec<(Material, Surface, Vec3)> = (0..LANES)
            .map(|_| {
                let ng = unit(&mut r);
                let ns = (ng + 0.6 * unit(&mut r)).normalize();
                let ns = if ns.dot(ng) < 0.0 { -ns } else { ns };
                // Mostly against the normal, as a hit's ray arrives.
                let d = (unit(&mut r) - ng * (0.2 + r.next_f32())).normalize();
                let m = Material {
                    kr: [0.0, 0.05, 0.9][(r.next_u64() % 3) as usize],
                    kt: [0.0, 0.9][(r.next_u64() % 2) as usize],
                    ior: [1.0, 1.33, 1.5, 2.4][(r.next_u64() % 4) as usize],
                    fresnel: r.next_u64() & 1 == 0,
                    ..Material::default()
                };
                let s = Surface {
                    ng,
                    ns,
                    entering: r.next_u64() & 1 == 0,
                    ..surf(true)
                };
                (m, s, d)
            })
            .collect();
        let col = |f: &dyn Fn(&(Material, Surface, Vec3)) -> f32| {
            F32s::new(std::array::from_fn(|j| f(&cases[j])))
        };
        let v3 = |f: &dyn Fn(&(Material, Surface, Vec3)) -> Vec3| {
            Vec3s::new(col(&|c| f(c).x), col(&|c| f(c).y), col(&|c| f(c).z))
        };
        let flags = |f: &dyn Fn(&(Material, Surface, Vec3)) -> bool| {
            (0..LANES).fold(0u32, |b, j| b | (f(&cases[j]) as u32) << j)
        };
        let mask = (r.next_u64() as u32 | 0x8000_0001) & ((1u64 << LANES) - 1) as u32;
        let got = bounce_lanes(
            &BounceIn {
                d: v3(&|c| c.2),
                ns: v3(&|c| c.1.ns),
                ng: v3(&|c| c.1.ng),
                kr: col(&|c| c.0.kr),
                kt: col(&|c| c.0.kt),
                ior: col(&|c| c.0.ior),
                entering: flags(&|c| c.1.entering),
                fresnel: flags(&|c| c.0.fresnel),
            },
            mask,
        );
        let bits3 = |v: Vec3| v.to_array().map(f32::to_bits);
        for (j, (m, s, d)) in cases.iter().enumerate() {
            if mask >> j & 1 == 0 {
                assert_eq!((got.reflect >> j & 1, got.refract >> j & 1), (0, 0));
                continue;
            }
            let want = bounce(m, s, *d);
            assert_eq!(
                got.reflect >> j & 1 == 1,
                want.reflect.is_some(),
                "lane {j}"
            );
            assert_eq!(
                got.refract >> j & 1 == 1,
                want.refract.is_some(),
                "lane {j}"
            );
            if let Some((dir, k)) = want.reflect {
                assert_eq!(bits3(got.reflect_dir.lane(j)), bits3(dir));
                assert_eq!(got.kr.to_array()[j].to_bits(), k.to_bits());
                reflected += 1;
                flipped += (reflect(*d, s.ns).dot(s.ng) <= 0.0) as u32;
            }
            if let Some((dir, k)) = want.refract {
                assert_eq!(bits3(got.refract_dir.lane(j)), bits3(dir));
                assert_eq!(got.kt.to_array()[j].to_bits(), k.to_bits());
                refracted += 1;
            } else if m.kt > 0.0 {
                tir += 1;
            }
        }
    }
    assert!(
        tir > 500 && refracted > 500 && reflected > 500 && flipped > 50,
        "{tir} {refracted} {reflected} {flipped}"
    );
}

/// `spec_pow` against the power in f64: correctly rounded for whole exponents (the
/// f64 squaring's error is far below half an f32 ulp), equal to `powf` within one ulp
/// (glibc's is correctly rounded in nearly all cases), and `powf` itself otherwise; the
/// lanes form is the scalar one bit for bit.
#[test]
fn spec_pow_is_the_correctly_rounded_power() {
    let mut r = crate::math::rng::SplitMix(17);
    let ulps = |a: f32, b: f32| (a.to_bits() as i64 - b.to_bits() as i64).abs();
    let mut same_as_powf = 0;
    let total = 20_000;
    for i in 0..total {
        let x = match i % 5 {
            0 => 1.0 - r.next_f32() * 1e-3,
            _ => r.next_f32(),
        };
        let n = [0.0, 1.0, 2.0, 5.0, 20.0, 80.0, 200.0, 300.0, 1000.0][i % 9];
        let got = spec_pow(x, n);
        let exact = (x as f64).powf(n as f64);
        let rounded = exact as f32;
        // Double rounding aside (f64 product, then f32), the nearest f32.
        assert!(ulps(got, rounded) <= 1, "{x}^{n}: {got} against {rounded}");
        assert!(
            ((got as f64 - exact).abs() <= exact * 6.0e-8) || exact < 1e-37,
            "{x}^{n}: {got} against {exact}"
        );
        assert!(ulps(got, x.powf(n)) <= 1, "{x}^{n}: {got} against powf");
        same_as_powf += (got.to_bits() == x.powf(n).to_bits()) as u32;
    }
    assert!(same_as_powf as f64 > 0.99 * total as f64, "{same_as_powf}");
    for (x, n) in [
        (0.5f32, 2.5f32),
        (0.9, -1.0),
        (0.3, 1e6),
        (0.0, 0.0),
        (f32::NAN, 3.0),
    ] {
        let (a, b) = (spec_pow(x, n), x.powf(n));
        assert!(
            a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
            "{x}^{n}"
        );
    }
    for _ in 0..2000 {
        let x: [f32; LANES] = std::array::from_fn(|_| r.next_f32());
        let n: [f32; LANES] = std::array::from_fn(|_| {
            [0.0, 3.0, 80.0, 300.0, 2.5, 65535.0][(r.next_u64() % 6) as usize]
        });
        let want = r.next_u64() as u32 & ((1u64 << LANES) - 1) as u32;
        let got = spec_pow_lanes(&x, &n, want);
        for j in 0..LANES {
            let w = if want >> j & 1 == 1 {
                spec_pow(x[j], n[j])
            } else {
                0.0
            };
            assert_eq!(got[j].to_bits(), w.to_bits(), "{}^{}", x[j], n[j]);
        }
    }
}

/// One hit of [`LitLanes`].
struct TestHit {
    origin: Vec3,
    ng: Vec3,
    ns: Vec3,
    v: Vec3,
    color: Vec3,
    weight: Vec3,
    kd: f32,
    ks: f32,
    shininess: f32,
}

/// The hits in lanes, lane `j` for hit `j`; lanes past the hits hold zeros.
fn test_lanes(block: &[TestHit], filled: u32) -> LitLanes {
    let col = |f: &dyn Fn(&TestHit) -> f32| {
        F32s::new(std::array::from_fn(|j| block.get(j).map_or(0.0, f)))
    };
    let v3 = |f: &dyn Fn(&TestHit) -> Vec3| {
        Vec3s::new(col(&|h| f(h).x), col(&|h| f(h).y), col(&|h| f(h).z))
    };
    LitLanes {
        origin: v3(&|h| h.origin),
        ng: v3(&|h| h.ng),
        ns: v3(&|h| h.ns),
        v: v3(&|h| h.v),
        color: v3(&|h| h.color),
        weight: v3(&|h| h.weight),
        kd: col(&|h| h.kd),
        ks: col(&|h| h.ks),
        shininess: col(&|h| h.shininess),
        filled,
    }
}

#[test]
fn offset_scales_with_magnitude() {
    for s in [1e-4f32, 1.0, 1e4, 1e6] {
        let p = Vec3::splat(s);
        let err = GAMMA7 * p.abs() * 3.0;
        let o = offset_origin(p, Vec3::Y, err);
        let moved = o.y - p.y;
        assert!(moved > err.y, "scale {s}: must clear the error bound");
        assert!(moved <= s * 1e-5, "scale {s}: moved {moved}");
        assert_eq!(o.x, p.x);
    }
}
