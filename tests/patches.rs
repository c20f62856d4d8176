//! Bézier patches on the seed's own object: normals at the poles of the teapot (the lid
//! knob's top, where four patches each collapse an edge to one point).

mod common;
use glam::Vec3;
use packtrace::scene::{load, Limits};

/// (largest angle between the normals of the vertices at the knob's top pole, largest
/// angle between a pole vertex's normal and a neighbouring vertex's), degrees.
fn pole_normals(steps: u32) -> (f32, f32) {
    let s = load(
        &common::scenes_dir().join("teapot.toml"),
        &Limits {
            steps_override: Some(steps),
            ..Limits::default()
        },
    )
    .unwrap();
    let m = &s.mesh;
    let top = m
        .positions
        .iter()
        .copied()
        .fold(Vec3::splat(f32::NEG_INFINITY), |a, b| {
            if b.y > a.y {
                b
            } else {
                a
            }
        });
    let at: Vec<usize> = (0..m.positions.len())
        .filter(|&i| m.positions[i] == top)
        .collect();
    assert!(
        at.len() >= 4,
        "four patches meet at the knob's top: {} vertices",
        at.len()
    );
    let angle = |a: Vec3, b: Vec3| a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
    let mut spread = 0.0f32;
    for &i in &at {
        for &j in &at {
            spread = spread.max(angle(m.normals[i], m.normals[j]));
        }
    }
    let mut neighbour = 0.0f32;
    for t in &m.tris {
        for &p in t.iter().filter(|&&p| at.contains(&(p as usize))) {
            for &q in t.iter().filter(|&&q| !at.contains(&(q as usize))) {
                neighbour = neighbour.max(angle(m.normals[p as usize], m.normals[q as usize]));
            }
        }
    }
    (spread, neighbour)
}

/// Every patch meeting at the pole gives its vertices one normal there (the knob's axis),
/// and the fan of triangles around the pole shades smoothly: the neighbours' normals lean
/// away from it by about the surface's turn over one grid step. The normals at the pole
/// once pointed sideways and opposite (spread 180°: a pinwheel of light and dark wedges),
/// from a derivative across the collapsed edge that was a rounding residual, not zero.
#[test]
fn the_knob_pole_has_one_upright_normal_and_smooth_neighbours() {
    for (steps, max_neighbour) in [(6, 20.0), (12, 8.0), (64, 1.5)] {
        let (spread, neighbour) = pole_normals(steps);
        assert!(
            spread < 0.1,
            "steps {steps}: normals at the pole spread {spread}°"
        );
        assert!(
            neighbour < max_neighbour,
            "steps {steps}: a neighbour leans {neighbour}°"
        );
    }
}
