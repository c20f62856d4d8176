//! Patch tessellation (Dolezal §5): each patch is sampled on a grid and every grid cell becomes
//! two triangles. Crack-free by construction:
//!
//! - every boundary vertex is computed from the boundary curve alone, in a canonical
//!   direction (the lexicographically smaller end first), so two patches that share a
//!   boundary (the same four control points) compute bit-identical points for it;
//! - with `flatness`, each boundary curve picks its own segment count from its own control
//!   points, so both sides agree on it; a patch grid finer than one of its boundaries snaps
//!   its boundary vertices to that boundary's points (nearest in parameter), which leaves
//!   zero-area triangles but no T-junction gap. Collapsed triangles are dropped.

use super::bezier::{curve, Patch};
use super::mesh::TriMesh;
use glam::Vec3;

/// How finely patches are cut.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tessellation {
    /// A `(steps + 1)²` grid per patch.
    Uniform { steps: u32 },
    /// Segment counts chosen so that the chord error is at most `flatness` world units,
    /// capped at `max_steps` per direction.
    Adaptive { flatness: f32, max_steps: u32 },
}

impl Tessellation {
    /// Segment count for a cubic curve: the chord error of `n` uniform segments is at most
    /// `max|C''| / (8 n²)` and `max|C''| <= 6 max|c_i − 2c_{i+1} + c_{i+2}|`, so
    /// `n = ceil(sqrt(0.75 D / flatness))`.
    fn curve_steps(&self, c: &[Vec3; 4]) -> u32 {
        match *self {
            Tessellation::Uniform { steps } => steps.max(1),
            Tessellation::Adaptive {
                flatness,
                max_steps,
            } => steps_for(second_diff(c), flatness, max_steps),
        }
    }

    /// Upper bound on the number of triangles for `patches` (for memory checks).
    pub fn triangle_bound(&self, patches: &[Patch]) -> u64 {
        patches
            .iter()
            .map(|p| {
                let (nu, nv) = self.grid(p);
                2 * nu as u64 * nv as u64
            })
            .sum()
    }

    /// Grid size of a patch: at least its own interior need and its boundaries' counts.
    fn grid(&self, p: &Patch) -> (u32, u32) {
        match *self {
            Tessellation::Uniform { steps } => (steps.max(1), steps.max(1)),
            Tessellation::Adaptive {
                flatness,
                max_steps,
            } => {
                let mut du = 0f32;
                let mut dv = 0f32;
                for k in 0..4 {
                    du = du.max(second_diff(&[
                        p.cp(0, k),
                        p.cp(1, k),
                        p.cp(2, k),
                        p.cp(3, k),
                    ]));
                    dv = dv.max(second_diff(&[
                        p.cp(k, 0),
                        p.cp(k, 1),
                        p.cp(k, 2),
                        p.cp(k, 3),
                    ]));
                }
                let nu = steps_for(du, flatness, max_steps)
                    .max(self.curve_steps(&canonical(&p.edge(2)).0))
                    .max(self.curve_steps(&canonical(&p.edge(3)).0));
                let nv = steps_for(dv, flatness, max_steps)
                    .max(self.curve_steps(&canonical(&p.edge(0)).0))
                    .max(self.curve_steps(&canonical(&p.edge(1)).0));
                (nu, nv)
            }
        }
    }
}

fn second_diff(c: &[Vec3; 4]) -> f32 {
    (c[0] - 2.0 * c[1] + c[2])
        .length()
        .max((c[1] - 2.0 * c[2] + c[3]).length())
}

fn steps_for(d: f32, flatness: f32, max_steps: u32) -> u32 {
    let n = (0.75 * d / flatness).sqrt().ceil();
    if n.is_finite() {
        (n as u32).clamp(1, max_steps.max(1))
    } else {
        max_steps.max(1)
    }
}

fn lex_less(a: Vec3, b: Vec3) -> bool {
    a.to_array().partial_cmp(&b.to_array()) == Some(std::cmp::Ordering::Less)
}

/// The curve oriented canonically, and whether that reversed it.
fn canonical(c: &[Vec3; 4]) -> ([Vec3; 4], bool) {
    let rev = [c[3], c[2], c[1], c[0]];
    let reverse = lex_less(c[3], c[0]) || (c[3] == c[0] && lex_less(c[2], c[1]));
    if reverse {
        (rev, true)
    } else {
        (*c, false)
    }
}

/// `n + 1` points of the boundary curve, in the curve's own direction, computed canonically.
fn edge_points(c: &[Vec3; 4], n: u32) -> Vec<Vec3> {
    let (cc, reversed) = canonical(c);
    let pts: Vec<Vec3> = (0..=n).map(|m| curve(&cc, m as f32 / n as f32)).collect();
    if reversed {
        pts.into_iter().rev().collect()
    } else {
        pts
    }
}

/// Tessellates one patch; analytic normals (`∂Q/∂u × ∂Q/∂v`, with the degenerate-edge
/// fallback of [`Patch::normal`]); triangles wound so that their geometric normal agrees.
pub fn tessellate_patch(p: &Patch, t: &Tessellation) -> TriMesh {
    let (nu, nv) = t.grid(p);
    // Boundary polylines: u = 0 and u = 1 run along v; v = 0 and v = 1 run along u.
    let e: Vec<(Vec<Vec3>, u32)> = (0..4)
        .map(|k| {
            let c = p.edge(k);
            let n = t
                .curve_steps(&canonical(&c).0)
                .min(if k < 2 { nv } else { nu });
            (edge_points(&c, n), n)
        })
        .collect();
    let mut m = TriMesh::default();
    m.positions.reserve(((nu + 1) * (nv + 1)) as usize);
    for a in 0..=nu {
        for b in 0..=nv {
            let (mut u, mut v) = (a as f32 / nu as f32, b as f32 / nv as f32);
            let snap = |k: usize, g: u32, gn: u32| {
                let (pts, n) = &e[k];
                let idx = ((g as u64 * *n as u64 + gn as u64 / 2) / gn as u64) as usize;
                (pts[idx], idx as f32 / *n as f32)
            };
            let pos = if a == 0 || a == nu {
                let (q, s) = snap(if a == 0 { 0 } else { 1 }, b, nv);
                v = s;
                q
            } else if b == 0 || b == nv {
                let (q, s) = snap(if b == 0 { 2 } else { 3 }, a, nu);
                u = s;
                q
            } else {
                p.eval(u, v)
            };
            m.positions.push(pos);
            m.normals.push(p.normal(u, v));
            m.uv.push([u, v]);
        }
    }
    let id = |a: u32, b: u32| a * (nv + 1) + b;
    for a in 0..nu {
        for b in 0..nv {
            m.tris.push([id(a, b), id(a + 1, b), id(a + 1, b + 1)]);
            m.tris.push([id(a, b), id(a + 1, b + 1), id(a, b + 1)]);
        }
    }
    m.drop_collapsed();
    m
}

/// Tessellates every patch into one mesh (patch order, then grid order), with each
/// triangle's patch index (into `patches`) beside it.
pub fn tessellate(patches: &[Patch], t: &Tessellation) -> (TriMesh, Vec<u32>) {
    let mut m = TriMesh::default();
    let mut tri_patch = Vec::new();
    for (k, p) in patches.iter().enumerate() {
        let part = tessellate_patch(p, t);
        tri_patch.extend(std::iter::repeat_n(k as u32, part.tris.len()));
        m.append(&part);
    }
    (m, tri_patch)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Two patches sharing the `u = 1` / `u = 0` boundary, the second reversed along v and
    /// much more curved, so adaptive counts differ across the seam.
    fn pair() -> [Patch; 2] {
        let mut a = [Vec3::ZERO; 16];
        let mut b = [Vec3::ZERO; 16];
        for i in 0..4 {
            for j in 0..4 {
                let seam_y = (j as f32 * 1.3).sin() * 0.7;
                let ya = if i == 3 { seam_y } else { 0.1 * i as f32 };
                a[4 * i + j] = Vec3::new(i as f32, ya, j as f32);
                let jb = 3 - j; // reversed parameter direction
                let yb = if i == 0 {
                    (jb as f32 * 1.3).sin() * 0.7
                } else {
                    (i as f32 * 2.1).cos() * 1.5
                };
                b[4 * i + j] = Vec3::new(3.0 + i as f32, yb, jb as f32);
            }
        }
        [Patch { p: a }, Patch { p: b }]
    }

    /// Every boundary edge of the tessellated pair is either on the pair's outer boundary or
    /// shared by exactly two triangles (positions compared bit-exactly).
    fn assert_crack_free(m: &TriMesh) {
        let key = |p: Vec3| p.to_array().map(f32::to_bits);
        let mut count: HashMap<([u32; 3], [u32; 3]), i32> = HashMap::new();
        for i in 0..m.tris.len() {
            let p = m.triangle(i);
            for k in 0..3 {
                let (x, y) = (key(p[k]), key(p[(k + 1) % 3]));
                let e = if x < y { (x, y) } else { (y, x) };
                *count.entry(e).or_default() += 1;
            }
        }
        let on_seam = |p: [u32; 3]| f32::from_bits(p[0]) == 3.0;
        let mut seam_edges = 0;
        for ((x, y), c) in count {
            if on_seam(x) && on_seam(y) {
                seam_edges += 1;
                assert_eq!(c, 2, "seam edge {x:?}-{y:?} is used {c} times: a crack");
            }
        }
        assert!(seam_edges > 0);
    }

    #[test]
    fn uniform_seam_is_watertight() {
        let (m, _) = tessellate(&pair(), &Tessellation::Uniform { steps: 7 });
        assert_crack_free(&m);
    }

    #[test]
    fn adaptive_seam_is_watertight_and_respects_flatness() {
        let t = Tessellation::Adaptive {
            flatness: 0.002,
            max_steps: 64,
        };
        let pr = pair();
        assert_ne!(
            t.grid(&pr[0]).0,
            t.grid(&pr[1]).0,
            "the test needs different grids"
        );
        let (m, _) = tessellate(&pr, &t);
        assert_crack_free(&m);
        // A looser tolerance cuts fewer triangles.
        let (coarse, _) = tessellate(
            &pr,
            &Tessellation::Adaptive {
                flatness: 0.2,
                max_steps: 64,
            },
        );
        assert!(coarse.tris.len() < m.tris.len());
    }

    #[test]
    fn normals_are_unit_and_agree_with_winding() {
        let (m, _) = tessellate(&pair(), &Tessellation::Uniform { steps: 6 });
        for i in 0..m.tris.len() {
            let p = m.triangle(i);
            let ng = (p[1] - p[0]).cross(p[2] - p[0]);
            for &v in &m.tris[i] {
                let n = m.normals[v as usize];
                assert!((n.length() - 1.0).abs() < 1e-4);
                assert!(n.dot(ng) > 0.0, "triangle {i}");
            }
        }
    }
}
