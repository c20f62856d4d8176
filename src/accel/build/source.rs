//! Where a build reads its triangles: a list of corners, or an indexed mesh read in
//! place, so that a build over a scene's mesh holds no second copy of it (36 bytes a
//! triangle: 151 MB of the 4.2 M-triangle teapot's peak).

use glam::Vec3;

/// Triangles by index, `0 .. len()`: prim `i` of every hit is `tri(i)`.
pub trait Triangles: Sync {
    /// Number of triangles.
    fn len(&self) -> usize;
    /// The corners of triangle `i < len()`.
    fn tri(&self, i: usize) -> [Vec3; 3];
    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Triangles for [[Vec3; 3]] {
    #[inline(always)]
    fn len(&self) -> usize {
        <[_]>::len(self)
    }
    #[inline(always)]
    fn tri(&self, i: usize) -> [Vec3; 3] {
        self[i]
    }
}

impl Triangles for Vec<[Vec3; 3]> {
    #[inline(always)]
    fn len(&self) -> usize {
        Vec::len(self)
    }
    #[inline(always)]
    fn tri(&self, i: usize) -> [Vec3; 3] {
        self[i]
    }
}

/// An indexed mesh's triangles, read in place: triangle `i` is the positions that face `i`
/// names. Invariant (checked by [`Indexed::new`]): every index is below the positions'
/// length.
#[derive(Clone, Copy, Debug)]
pub struct Indexed<'a> {
    positions: &'a [Vec3],
    faces: &'a [[u32; 3]],
}

impl<'a> Indexed<'a> {
    /// The triangles of `faces` over `positions`; `None` if a face names a position that
    /// is not there.
    pub fn new(positions: &'a [Vec3], faces: &'a [[u32; 3]]) -> Option<Self> {
        let n = positions.len();
        faces
            .iter()
            .all(|f| f.iter().all(|&v| (v as usize) < n))
            .then_some(Self { positions, faces })
    }
}

impl Triangles for Indexed<'_> {
    #[inline(always)]
    fn len(&self) -> usize {
        self.faces.len()
    }
    #[inline(always)]
    fn tri(&self, i: usize) -> [Vec3; 3] {
        self.faces[i].map(|v| self.positions[v as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indexed_triangles_are_the_faces_corners_and_bad_indices_are_refused() {
        let p = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
        let f = [[0, 1, 2], [3, 2, 1]];
        let m = Indexed::new(&p, &f).expect("indices in range");
        assert_eq!(m.len(), 2);
        assert_eq!(m.tri(1), [Vec3::Z, Vec3::Y, Vec3::X]);
        let list: &[[Vec3; 3]] = &[m.tri(0), m.tri(1)];
        assert_eq!(Triangles::len(list), 2);
        assert_eq!(list.tri(0), m.tri(0));
        assert!(Indexed::new(&p, &[[0, 1, 4]]).is_none());
    }
}
