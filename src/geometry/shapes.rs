//! Tessellated analytic shapes: spheres and planes/quads (the tracer sees triangles only).

use super::mesh::TriMesh;
use glam::Vec3;

/// A UV sphere of `rings` latitude bands and `segments` longitude slices, welded (poles and
/// the seam share vertices, so it is closed and watertight), wound outward, with analytic
/// normals.
pub fn sphere(center: Vec3, radius: f32, rings: u32, segments: u32) -> TriMesh {
    let rings = rings.max(2);
    let segments = segments.max(3);
    let mut m = TriMesh::default();
    let dir = |r: u32, s: u32| {
        let th = std::f32::consts::PI * r as f32 / rings as f32;
        let ph = std::f32::consts::TAU * (s % segments) as f32 / segments as f32;
        Vec3::new(th.sin() * ph.cos(), th.cos(), -th.sin() * ph.sin())
    };
    m.positions.push(center + Vec3::Y * radius);
    m.normals.push(Vec3::Y);
    for r in 1..rings {
        for s in 0..segments {
            let d = dir(r, s);
            m.positions.push(center + d * radius);
            m.normals.push(d);
        }
    }
    m.positions.push(center - Vec3::Y * radius);
    m.normals.push(-Vec3::Y);
    let south = m.positions.len() as u32 - 1;
    let ring = |r: u32, s: u32| 1 + (r - 1) * segments + s % segments;
    for s in 0..segments {
        m.tris.push([0, ring(1, s), ring(1, s + 1)]);
    }
    for r in 1..rings - 1 {
        for s in 0..segments {
            let (a, b, c, d) = (
                ring(r, s),
                ring(r + 1, s),
                ring(r + 1, s + 1),
                ring(r, s + 1),
            );
            m.tris.push([a, b, c]);
            m.tris.push([a, c, d]);
        }
    }
    for s in 0..segments {
        m.tris
            .push([ring(rings - 1, s), south, ring(rings - 1, s + 1)]);
    }
    m
}

/// A quad `p0 p1 p2 p3` (counter-clockwise seen from the front) split into two triangles,
/// subdivided into `steps × steps` cells.
pub fn quad(p: [Vec3; 4], steps: u32) -> TriMesh {
    let steps = steps.max(1);
    let n = (p[1] - p[0]).cross(p[3] - p[0]).normalize_or(Vec3::Y);
    let mut m = TriMesh::default();
    for a in 0..=steps {
        for b in 0..=steps {
            let (s, t) = (a as f32 / steps as f32, b as f32 / steps as f32);
            let q = p[0] * (1.0 - s) * (1.0 - t)
                + p[1] * s * (1.0 - t)
                + p[2] * s * t
                + p[3] * (1.0 - s) * t;
            m.positions.push(q);
            m.normals.push(n);
        }
    }
    let id = |a: u32, b: u32| a * (steps + 1) + b;
    for a in 0..steps {
        for b in 0..steps {
            m.tris.push([id(a, b), id(a + 1, b), id(a + 1, b + 1)]);
            m.tris.push([id(a, b), id(a + 1, b + 1), id(a, b + 1)]);
        }
    }
    m
}

/// A square plane of side `size` in the xz plane at y = 0, facing +y.
pub fn plane(size: f32, steps: u32) -> TriMesh {
    let h = size * 0.5;
    quad(
        [
            Vec3::new(-h, 0.0, h),
            Vec3::new(h, 0.0, h),
            Vec3::new(h, 0.0, -h),
            Vec3::new(-h, 0.0, -h),
        ],
        steps,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_is_closed_and_wound_outward() {
        let m = sphere(Vec3::new(1.0, 2.0, 3.0), 2.0, 8, 12);
        // Every edge is shared by exactly two triangles, in opposite directions.
        let mut edges = std::collections::HashMap::new();
        for t in &m.tris {
            for k in 0..3 {
                *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
            }
        }
        for (&(a, b), &c) in &edges {
            assert_eq!(c, 1);
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge {a}-{b} is open");
        }
        for i in 0..m.tris.len() {
            let p = m.triangle(i);
            let n = (p[1] - p[0]).cross(p[2] - p[0]);
            let c = (p[0] + p[1] + p[2]) / 3.0 - Vec3::new(1.0, 2.0, 3.0);
            assert!(n.dot(c) > 0.0, "triangle {i} faces inward");
        }
    }

    #[test]
    fn plane_faces_up() {
        let m = plane(2.0, 3);
        assert_eq!(m.tris.len(), 18);
        for i in 0..m.tris.len() {
            let p = m.triangle(i);
            assert!((p[1] - p[0]).cross(p[2] - p[0]).y > 0.0);
        }
    }
}
