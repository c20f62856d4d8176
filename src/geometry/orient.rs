//! Consistent, outward winding of a triangle mesh (the teapot's patches come wound inward).
//!
//! 1. **Consistent:** triangles are joined across *manifold* edges (an edge, vertices welded
//!    by exact position, used by exactly two triangles). Two joined triangles agree when they
//!    run their shared edge in opposite directions; a breadth-first walk flips every
//!    neighbour that does not. Each connected set so reached is a *part*.
//! 2. **Outward:** a part whose every edge is manifold is closed, and its signed volume
//!    `Σ p0 · (p1 × p2) / 6` is positive exactly when it is wound outward. A part with open
//!    edges (the teapot's body has the lid's gap; spout and handle pierce it without sharing
//!    an edge) is decided by a vote of rays from outside: rays aimed at its triangles from
//!    far away, in many directions, first hit surfaces that face outward, so a part whose
//!    first hits are mostly back faces is wound inward. A part no ray reaches, or whose vote
//!    is near even (a flat sheet, seen equally from both sides), falls back to the sign of
//!    its signed volume, or stays as it is.
//!
//! Vertex normals follow: each is turned to the side of its triangles' summed face normal.
//! Knows nothing of the BVH: the caller passes the first-hit function for the vote.

use super::mesh::TriMesh;
use glam::{DVec3, Vec3};
use std::collections::HashMap;

/// What [`orient_outward`] found and did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Orientation {
    /// Connected parts (by manifold edges).
    pub parts: usize,
    /// Parts without an open or non-manifold edge.
    pub closed: usize,
    /// Triangles whose winding was reversed.
    pub flipped: usize,
}

/// A ray of the vote, from far outside towards a triangle of an open part.
#[derive(Clone, Copy, Debug)]
pub struct VoteRay {
    pub org: Vec3,
    pub dir: Vec3,
}

/// Directions of the vote (a Fibonacci sphere) and aim points per part.
const VOTE_DIRS: usize = 26;
const VOTE_AIMS: usize = 24;
/// A part is flipped by the vote when back-face hits outnumber front-face ones by this.
const VOTE_MARGIN: f64 = 1.5;

/// Winds every part of `m` consistently and outward. `first_hit` traces rays against `m` as
/// it stands when called (already consistent) and returns, per ray, the triangle first hit.
pub fn orient_outward(
    m: &mut TriMesh,
    first_hit: impl FnOnce(&TriMesh, &[VoteRay]) -> Vec<Option<u32>>,
) -> Orientation {
    let n = m.tris.len();
    if n == 0 {
        return Orientation::default();
    }
    let weld = weld(&m.positions);
    let (part, open) = consistent_parts(m, &weld);
    let parts = open.len();
    let mut flip = vec![false; parts];
    let volume = signed_volumes(m, &part, parts);
    let mut votes = vec![(0u32, 0u32); parts]; // (front, back)
    if open.iter().any(|&o| o) {
        let rays = vote_rays(m, &part, &open);
        let hits = first_hit(m, &rays);
        for (r, h) in rays.iter().zip(hits) {
            let Some(t) = h else { continue };
            let [a, b, c] = m.triangle(t as usize);
            let ng = (b - a).cross(c - a);
            let v = &mut votes[part[t as usize] as usize];
            if ng.dot(r.dir) < 0.0 {
                v.0 += 1;
            } else {
                v.1 += 1;
            }
        }
    }
    let mut closed = 0;
    for p in 0..parts {
        flip[p] = if !open[p] {
            closed += 1;
            volume[p] < 0.0
        } else {
            let (front, back) = (votes[p].0 as f64, votes[p].1 as f64);
            if back > VOTE_MARGIN * front {
                true
            } else if front > VOTE_MARGIN * back {
                false
            } else {
                // Unseen or even: the signed volume still tells a nearly closed part.
                volume[p] < 0.0 && front + back == 0.0
            }
        };
    }
    let mut flipped = 0;
    for (t, tri) in m.tris.iter_mut().enumerate() {
        if flip[part[t] as usize] {
            tri.swap(1, 2);
            flipped += 1;
        }
    }
    align_normals(m);
    Orientation {
        parts,
        closed,
        flipped,
    }
}

/// For each vertex, the index of the first vertex at the bit-identical position.
fn weld(pos: &[Vec3]) -> Vec<u32> {
    let mut first: HashMap<[u32; 3], u32> = HashMap::with_capacity(pos.len());
    pos.iter()
        .enumerate()
        .map(|(i, p)| {
            *first
                .entry(p.to_array().map(f32::to_bits))
                .or_insert(i as u32)
        })
        .collect()
}

/// Makes the winding consistent inside each part, in place. Returns the part of each
/// triangle and, per part, whether it has an open or non-manifold edge.
fn consistent_parts(m: &mut TriMesh, weld: &[u32]) -> (Vec<u32>, Vec<bool>) {
    let n = m.tris.len();
    // (lo, hi, triangle, runs lo → hi) for every edge use, sorted so uses of an edge meet.
    let mut uses: Vec<(u32, u32, u32, bool)> = Vec::with_capacity(3 * n);
    for (t, tri) in m.tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (weld[tri[k] as usize], weld[tri[(k + 1) % 3] as usize]);
            uses.push((a.min(b), a.max(b), t as u32, a < b));
        }
    }
    uses.sort_unstable();
    // Neighbours across manifold edges: (other triangle, same direction).
    let mut nb: Vec<[(u32, bool); 3]> = vec![[(u32::MAX, false); 3]; n];
    let mut nb_len = vec![0u8; n];
    let mut open_tri = vec![false; n];
    for g in uses.chunk_by(|x, y| (x.0, x.1) == (y.0, y.1)) {
        if g.len() == 2 && g[0].2 != g[1].2 {
            let same = g[0].3 == g[1].3;
            for (me, other) in [(g[0].2, g[1].2), (g[1].2, g[0].2)] {
                let k = &mut nb_len[me as usize];
                if (*k as usize) < 3 {
                    nb[me as usize][*k as usize] = (other, same);
                    *k += 1;
                }
            }
        } else {
            for u in g {
                open_tri[u.2 as usize] = true;
            }
        }
    }
    let mut part = vec![u32::MAX; n];
    let mut flip = vec![false; n];
    let mut open = Vec::new();
    let mut queue = Vec::new();
    for seed in 0..n {
        if part[seed] != u32::MAX {
            continue;
        }
        let id = open.len() as u32;
        let mut is_open = false;
        part[seed] = id;
        queue.push(seed as u32);
        while let Some(t) = queue.pop() {
            let t = t as usize;
            is_open |= open_tri[t];
            for &(o, same) in &nb[t][..nb_len[t] as usize] {
                let o = o as usize;
                if part[o] == u32::MAX {
                    part[o] = id;
                    // Same direction on the shared edge: exactly one of the two must turn.
                    flip[o] = flip[t] ^ same;
                    queue.push(o as u32);
                }
            }
        }
        open.push(is_open);
    }
    for (tri, f) in m.tris.iter_mut().zip(&flip) {
        if *f {
            tri.swap(1, 2);
        }
    }
    (part, open)
}

/// Six times the signed volume of each part, about its own first vertex (in f64, so that a
/// part far from the origin does not lose the sum to rounding).
fn signed_volumes(m: &TriMesh, part: &[u32], parts: usize) -> Vec<f64> {
    let mut origin = vec![None::<DVec3>; parts];
    let mut vol = vec![0.0f64; parts];
    for (t, &p) in part.iter().enumerate() {
        let [a, b, c] = m.triangle(t).map(|x| x.as_dvec3());
        let o = *origin[p as usize].get_or_insert(a);
        vol[p as usize] += (a - o).dot((b - o).cross(c - o));
    }
    vol
}

/// Rays from outside the mesh's bounding sphere, aimed at up to [`VOTE_AIMS`] triangle
/// centroids of each open part (spread evenly over the part), from [`VOTE_DIRS`] directions.
fn vote_rays(m: &TriMesh, part: &[u32], open: &[bool]) -> Vec<VoteRay> {
    let (lo, hi) = m
        .positions
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
            (a.min(*p), b.max(*p))
        });
    let radius = ((hi - lo).length() * 0.5).max(f32::MIN_POSITIVE);
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); open.len()];
    for (t, &p) in part.iter().enumerate() {
        if open[p as usize] {
            members[p as usize].push(t as u32);
        }
    }
    let dirs: Vec<Vec3> = (0..VOTE_DIRS).map(fibonacci_dir).collect();
    let mut rays = Vec::new();
    for tris in members.iter().filter(|m| !m.is_empty()) {
        let step = (tris.len() / VOTE_AIMS).max(1);
        for &t in tris.iter().step_by(step).take(VOTE_AIMS) {
            let [a, b, c] = m.triangle(t as usize);
            let aim = (a + b + c) / 3.0;
            for &d in &dirs {
                rays.push(VoteRay {
                    org: aim - d * (4.0 * radius),
                    dir: d,
                });
            }
        }
    }
    rays
}

/// Direction `i` of [`VOTE_DIRS`] spread evenly over the sphere (golden-angle spiral).
fn fibonacci_dir(i: usize) -> Vec3 {
    let z = 1.0 - (2.0 * i as f32 + 1.0) / VOTE_DIRS as f32;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = i as f32 * 2.399_963_1;
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// Turns each vertex normal to the side of its triangles' summed (area-weighted) normal.
fn align_normals(m: &mut TriMesh) {
    let mut acc = vec![Vec3::ZERO; m.positions.len()];
    for t in 0..m.tris.len() {
        let [a, b, c] = m.triangle(t);
        let ng = (b - a).cross(c - a);
        for &v in &m.tris[t] {
            acc[v as usize] += ng;
        }
    }
    for (n, a) in m.normals.iter_mut().zip(acc) {
        if n.dot(a) < 0.0 {
            *n = -*n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::shapes::sphere;

    /// Brute-force first hit (Möller–Trumbore, both sides), for the tests.
    fn brute(m: &TriMesh, rays: &[VoteRay]) -> Vec<Option<u32>> {
        rays.iter()
            .map(|r| {
                let mut best = (f32::INFINITY, None);
                for t in 0..m.tris.len() {
                    let [a, b, c] = m.triangle(t);
                    let (e1, e2) = (b - a, c - a);
                    let p = r.dir.cross(e2);
                    let det = e1.dot(p);
                    if det.abs() < 1e-12 {
                        continue;
                    }
                    let s = r.org - a;
                    let u = s.dot(p) / det;
                    let q = s.cross(e1);
                    let v = r.dir.dot(q) / det;
                    let tt = e2.dot(q) / det;
                    if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && tt > 0.0 && tt < best.0 {
                        best = (tt, Some(t as u32));
                    }
                }
                best.1
            })
            .collect()
    }

    fn outward_share(m: &TriMesh, center: Vec3) -> f32 {
        let out = (0..m.tris.len())
            .filter(|&t| {
                let [a, b, c] = m.triangle(t);
                (b - a).cross(c - a).dot((a + b + c) / 3.0 - center) > 0.0
            })
            .count();
        out as f32 / m.tris.len() as f32
    }

    /// A sphere with a scrambled winding (every third triangle reversed, then all) comes
    /// back closed, one part, outward, normals outward.
    #[test]
    fn a_scrambled_closed_sphere_is_wound_outward() {
        let c = Vec3::new(3.0, -1.0, 2.0);
        let mut m = sphere(c, 1.5, 8, 12);
        for (i, t) in m.tris.iter_mut().enumerate() {
            if i % 3 != 0 {
                t.swap(1, 2);
            }
        }
        let o = orient_outward(&mut m, |_, _| panic!("a closed part needs no vote"));
        assert_eq!((o.parts, o.closed), (1, 1));
        assert_eq!(outward_share(&m, c), 1.0);
        for (p, n) in m.positions.iter().zip(&m.normals) {
            assert!(n.dot(*p - c) > 0.0);
        }
    }

    /// An open hemisphere bowl, wound inward, is turned outward by the vote (its outside is
    /// what rays from far away mostly see), and its inside-out copy likewise.
    #[test]
    fn an_open_bowl_is_wound_outward_by_the_vote() {
        let c = Vec3::ZERO;
        let full = sphere(c, 1.0, 12, 16);
        let mut bowl = full.clone();
        bowl.tris.retain(|t| {
            let p = (full.positions[t[0] as usize]
                + full.positions[t[1] as usize]
                + full.positions[t[2] as usize])
                / 3.0;
            p.y < 0.3
        });
        for t in &mut bowl.tris {
            t.swap(1, 2); // inward
        }
        let o = orient_outward(&mut bowl, brute);
        assert_eq!((o.parts, o.closed), (1, 0));
        assert_eq!(outward_share(&bowl, c), 1.0);
        let again = orient_outward(&mut bowl, brute);
        assert_eq!(again.flipped, 0, "an outward bowl stays as it is");
    }

    /// Two parts touching at no edge are decided separately.
    #[test]
    fn parts_are_decided_separately() {
        let mut a = sphere(Vec3::new(-3.0, 0.0, 0.0), 1.0, 6, 8);
        let mut b = sphere(Vec3::new(3.0, 0.0, 0.0), 1.0, 6, 8);
        for t in &mut b.tris {
            t.swap(1, 2);
        }
        let na = a.tris.len();
        a.append(&b);
        let o = orient_outward(&mut a, |_, _| Vec::new());
        assert_eq!((o.parts, o.closed, o.flipped), (2, 2, b.tris.len()));
        let mut first = a.clone();
        first.tris.truncate(na);
        assert_eq!(outward_share(&first, Vec3::new(-3.0, 0.0, 0.0)), 1.0);
        b = a.clone();
        b.tris.drain(..na);
        assert_eq!(outward_share(&b, Vec3::new(3.0, 0.0, 0.0)), 1.0);
    }
}
