//! Indexed triangle meshes with per-vertex shading normals, and the Wavefront OBJ subset the
//! tool reads (v, f with any v/vt/vn form, negative indices, polygons as fans) and writes
//! (the export contract: `v x y z` and 1-based `f a b c`, shortest round-trip floats).

use glam::{Affine3A, Vec3};
use rustc_hash::FxHashMap;
use std::fmt::Write as _;

/// Triangles over shared vertices. Invariant: every index is `< positions.len()` and
/// `normals.len() == positions.len()`; normals are unit length; `uv` is empty or as long
/// as `positions`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub tris: Vec<[u32; 3]>,
    /// Each vertex's `(u, v)` on the patch it was tessellated from (empty for meshes that
    /// come from no patch; zeros for such vertices in a mesh appended to one that has them).
    pub uv: Vec<[f32; 2]>,
}

/// How shading normals are made.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NormalMode {
    /// From the surface itself (patch derivatives, sphere radius); meshes: as averaged.
    #[default]
    Analytic,
    /// Dolezal's method: average of the adjacent triangles' normals (area-weighted,
    /// vertices welded by exact position).
    Averaged,
    /// The triangle's own normal.
    Flat,
}

impl TriMesh {
    pub fn triangle(&self, i: usize) -> [Vec3; 3] {
        let t = self.tris[i];
        [
            self.positions[t[0] as usize],
            self.positions[t[1] as usize],
            self.positions[t[2] as usize],
        ]
    }

    /// Appends `other`, offsetting its indices.
    pub fn append(&mut self, other: &TriMesh) {
        let base = self.positions.len() as u32;
        if !self.uv.is_empty() || !other.uv.is_empty() {
            self.uv.resize(self.positions.len(), [0.0; 2]);
            self.uv.extend_from_slice(&other.uv);
            self.uv
                .resize(self.positions.len() + other.positions.len(), [0.0; 2]);
        }
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.tris
            .extend(other.tris.iter().map(|t| t.map(|i| i + base)));
    }

    /// Applies an affine transform: positions by it, normals by its inverse transpose.
    pub fn transform(&mut self, m: &Affine3A) {
        let nm = glam::Mat3::from(m.matrix3).inverse().transpose();
        for p in &mut self.positions {
            *p = m.transform_point3(*p);
        }
        for n in &mut self.normals {
            *n = (nm * *n).normalize_or(Vec3::Z);
        }
        if m.matrix3.determinant() < 0.0 {
            for t in &mut self.tris {
                t.swap(1, 2);
            }
        }
    }

    /// Removes triangles with two bit-identical vertex positions (zero area by
    /// construction, e.g. at a collapsed patch edge).
    pub fn drop_collapsed(&mut self) {
        let pos = &self.positions;
        self.tris.retain(|t| {
            let [a, b, c] = t.map(|i| pos[i as usize]);
            a != b && b != c && a != c
        });
    }

    /// Recomputes normals per `mode` (`Analytic` keeps the current ones).
    pub fn apply_normal_mode(&mut self, mode: NormalMode) {
        match mode {
            NormalMode::Analytic => {}
            NormalMode::Averaged => self.average_normals(),
            NormalMode::Flat => self.flatten(),
        }
    }

    /// Area-weighted average of face normals at each vertex, welding by exact position so
    /// that patch seams share their normals.
    pub fn average_normals(&mut self) {
        // Fx hashing and one allocation: with SipHash and the table's regrowth the weld
        // took 0.65-0.79 s of the 4.2 M-triangle teapot OBJ's parse, 0.45-0.62 s now.
        let mut weld: FxHashMap<[u32; 3], usize> = FxHashMap::default();
        weld.reserve(self.positions.len());
        let key = |p: Vec3| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
        let slot: Vec<usize> = self
            .positions
            .iter()
            .map(|p| {
                let n = weld.len();
                *weld.entry(key(*p)).or_insert(n)
            })
            .collect();
        let mut acc = vec![Vec3::ZERO; weld.len()];
        for t in &self.tris {
            let [a, b, c] = t.map(|i| self.positions[i as usize]);
            let n = (b - a).cross(c - a);
            for &i in t {
                acc[slot[i as usize]] += n;
            }
        }
        for (i, n) in self.normals.iter_mut().enumerate() {
            let a = acc[slot[i]];
            *n = if a.length_squared() > 0.0 {
                a.normalize()
            } else {
                *n
            };
        }
    }

    /// Gives each triangle its own three vertices carrying the face normal.
    pub fn flatten(&mut self) {
        let mut out = TriMesh::default();
        for i in 0..self.tris.len() {
            let p = self.triangle(i);
            let n = (p[1] - p[0]).cross(p[2] - p[0]).normalize_or(Vec3::Z);
            let base = out.positions.len() as u32;
            out.positions.extend_from_slice(&p);
            out.normals.extend_from_slice(&[n; 3]);
            if !self.uv.is_empty() {
                out.uv.extend(self.tris[i].map(|v| self.uv[v as usize]));
            }
            out.tris.push([base, base + 1, base + 2]);
        }
        *self = out;
    }
}

/// An OBJ error at a 1-based line and column.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjError {
    pub line: usize,
    pub col: usize,
    pub msg: String,
}

/// Parses OBJ text. Only positions and faces are read; other statements are skipped.
/// Normals are the area-weighted average of the faces.
pub fn parse_obj(text: &str) -> Result<TriMesh, ObjError> {
    let (mut m, mut idx) = (TriMesh::default(), Vec::new());
    parse_lines(text, 1, &mut m, &mut idx)?;
    Ok(with_normals(m))
}

/// An error of [`read_obj`]: the reader's, or the text's.
#[derive(Debug)]
pub enum ObjReadError {
    Io(std::io::Error),
    Parse(ObjError),
}

/// [`parse_obj`] of a stream, read in 1 MiB blocks: the text is never held whole (a
/// 174 MB OBJ of 4.2 M triangles took its size again in memory while it was parsed).
/// Bytes that are not UTF-8 are an error at their line.
pub fn read_obj(r: impl std::io::Read) -> Result<TriMesh, ObjReadError> {
    read_obj_with(r, true)
}

/// [`read_obj`], with the averaged normals only if `normals` (none: `normals` is empty).
pub fn read_obj_with(mut r: impl std::io::Read, normals: bool) -> Result<TriMesh, ObjReadError> {
    const BLOCK: usize = 1 << 20;
    let (mut m, mut idx) = (TriMesh::default(), Vec::new());
    let (mut buf, mut line) = (Vec::with_capacity(2 * BLOCK), 1usize);
    loop {
        let at = buf.len();
        buf.resize(at + BLOCK, 0);
        let n = loop {
            match r.read(&mut buf[at..]) {
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                other => break other.map_err(ObjReadError::Io)?,
            }
        };
        buf.truncate(at + n);
        // Whole lines only, but all of it at the end of the stream.
        let end = if n == 0 {
            buf.len()
        } else {
            match buf.iter().rposition(|&b| b == b'\n') {
                Some(i) => i + 1,
                None => continue,
            }
        };
        let text = std::str::from_utf8(&buf[..end]).map_err(|e| {
            let bad = line
                + buf[..e.valid_up_to()]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count();
            ObjReadError::Parse(ObjError {
                line: bad,
                col: 1,
                msg: "the line is not UTF-8 text".into(),
            })
        })?;
        parse_lines(text, line, &mut m, &mut idx).map_err(ObjReadError::Parse)?;
        line += text.bytes().filter(|&b| b == b'\n').count();
        buf.drain(..end);
        if n == 0 {
            return Ok(if normals { with_normals(m) } else { m });
        }
    }
}

/// The mesh with its averaged vertex normals.
fn with_normals(mut m: TriMesh) -> TriMesh {
    m.normals = vec![Vec3::Z; m.positions.len()];
    m.average_normals();
    m
}

fn parse_lines(
    text: &str,
    first_line: usize,
    m: &mut TriMesh,
    idx: &mut Vec<u32>,
) -> Result<(), ObjError> {
    // One line's tokens, reused from line to line.
    let mut line_toks: Vec<(usize, &str)> = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line_no = first_line + ln;
        let body = tokens(line, &mut line_toks);
        let mut toks = line_toks.iter().copied();
        let Some((_, kw)) = toks.next() else { continue };
        // Columns are counted in characters, only for a message.
        let at = |off: usize, msg: String| ObjError {
            line: line_no,
            col: body[..off].chars().count() + 1,
            msg,
        };
        match kw {
            "v" => {
                let mut c = [0f32; 3];
                for (k, slot) in c.iter_mut().enumerate() {
                    let (off, t) = toks.next().ok_or_else(|| {
                        at(
                            body.trim_end().len(),
                            format!("vertex needs 3 coordinates, found {k}"),
                        )
                    })?;
                    *slot = t
                        .parse::<f32>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| at(off, format!("'{t}' is not a finite number")))?;
                }
                m.positions.push(Vec3::from(c));
            }
            "f" => {
                idx.clear();
                for (off, t) in toks {
                    let first = t.split_once('/').map_or(t, |(first, _)| first);
                    let i: i64 = first
                        .parse()
                        .map_err(|_| at(off, format!("'{t}' is not a vertex index")))?;
                    let n = m.positions.len() as i64;
                    let abs = if i < 0 { n + i } else { i - 1 };
                    if i == 0 || abs < 0 || abs >= n {
                        return Err(at(
                            off,
                            format!("vertex index {i} is out of range (1..={n} defined so far)"),
                        ));
                    }
                    idx.push(abs as u32);
                }
                if idx.len() < 3 {
                    return Err(ObjError {
                        line: line_no,
                        col: 1,
                        msg: format!("a face needs at least 3 vertices, found {}", idx.len()),
                    });
                }
                for k in 1..idx.len() - 1 {
                    m.tris.push([idx[0], idx[k], idx[k + 1]]);
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// The whitespace-separated tokens (whitespace as `char::is_whitespace` has it) of `line`
/// up to its first `#`, with their byte offsets, into `out` (cleared first); returns that
/// body of the line. ASCII, which every OBJ line of our exports and of common tools is,
/// is split byte by byte in one pass; a line with other characters char by char.
fn tokens<'a>(line: &'a str, out: &mut Vec<(usize, &'a str)>) -> &'a str {
    out.clear();
    // The ASCII characters `char::is_whitespace` accepts.
    let ws = |b: u8| matches!(b, b' ' | b'\t' | b'\n' | 0x0b | 0x0c | b'\r');
    let b = line.as_bytes();
    let mut i = 0;
    let mut start = None;
    while i < b.len() && b[i] != b'#' {
        if b[i] >= 0x80 {
            return tokens_unicode(line, out);
        }
        match (ws(b[i]), start) {
            (true, Some(s)) => {
                out.push((s, &line[s..i]));
                start = None;
            }
            (false, None) => start = Some(i),
            _ => {}
        }
        i += 1;
    }
    if let Some(s) = start {
        out.push((s, &line[s..i]));
    }
    &line[..i]
}

/// [`tokens`] for a line with non-ASCII characters.
fn tokens_unicode<'a>(line: &'a str, out: &mut Vec<(usize, &'a str)>) -> &'a str {
    out.clear();
    let body = line.split('#').next().unwrap_or("");
    let mut rest = body;
    let mut off = 0usize;
    loop {
        let skip = rest.len() - rest.trim_start().len();
        rest = &rest[skip..];
        off += skip;
        if rest.is_empty() {
            return body;
        }
        let end = rest.find(char::is_whitespace).unwrap_or(rest.len());
        out.push((off, &rest[..end]));
        rest = &rest[end..];
        off += end;
    }
}

/// Writes the mesh as OBJ: `v` lines in Rust's shortest round-trip float form, then 1-based
/// triangular `f` lines in triangle order (the order is the prim id).
pub fn write_obj(m: &TriMesh) -> String {
    let mut s = String::with_capacity(m.positions.len() * 40 + m.tris.len() * 24);
    s.push_str("# packtrace export: prim id = 0-based order of the f lines\n");
    for p in &m.positions {
        let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
    }
    for t in &m.tris {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A reader that hands out a few bytes per call, so lines and characters straddle
    /// the calls.
    struct Trickle<'a>(&'a [u8], usize);
    impl std::io::Read for Trickle<'_> {
        fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
            let n = self.1.min(self.0.len()).min(out.len());
            out[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }

    #[test]
    fn the_streamed_reader_is_the_text_parser() {
        let good = "v 0 0 0\r\nv 1\u{a0}0 0\nv 0 1 0 # é\n\nf 1 2 3\nv 1 1 1\nf -1 1 2";
        for step in [1, 3, 7, 1 << 20] {
            let m = read_obj(Trickle(good.as_bytes(), step)).unwrap();
            let t = parse_obj(good).unwrap();
            assert_eq!(
                (m.positions, m.tris, m.normals),
                (t.positions, t.tris, t.normals)
            );
        }
        let bad = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 x\n";
        let e = parse_obj(bad).unwrap_err();
        for step in [2, 5] {
            match read_obj(Trickle(bad.as_bytes(), step)) {
                Err(ObjReadError::Parse(s)) => {
                    assert_eq!((s.line, s.col, &s.msg), (e.line, e.col, &e.msg))
                }
                other => panic!("{other:?}"),
            }
        }
        let mut bytes = b"v 0 0 0\nv 1 0 0\n".to_vec();
        bytes.extend([b'v', b' ', 0xff, b'\n']);
        match read_obj(Trickle(&bytes, 4)) {
            Err(ObjReadError::Parse(e)) => assert_eq!(e.line, 3, "{e:?}"),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn obj_round_trips_bit_exactly() {
        let m = TriMesh {
            positions: vec![
                Vec3::new(0.1, 1.0 / 3.0, -2e-9),
                Vec3::new(1e7, -0.0, 5.5),
                Vec3::new(f32::MIN_POSITIVE, 3.0, 4.0),
            ],
            normals: vec![Vec3::Z; 3],
            tris: vec![[0, 1, 2], [2, 1, 0]],
            uv: Vec::new(),
        };
        let back = parse_obj(&write_obj(&m)).unwrap();
        assert_eq!(back.tris, m.tris);
        for (a, b) in back.positions.iter().zip(&m.positions) {
            assert_eq!(
                a.to_array().map(f32::to_bits),
                b.to_array().map(f32::to_bits)
            );
        }
    }

    #[test]
    fn obj_faces_forms_and_fans() {
        let m =
            parse_obj("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1/1/1 2//1 -2 4\n").unwrap();
        assert_eq!(m.tris, vec![[0, 1, 2], [0, 2, 3]]);
        assert!((m.normals[0] - Vec3::Z).length() < 1e-6);
    }

    #[test]
    fn obj_errors_name_line_and_column() {
        let e = parse_obj("v 0 0 0\nv 1 x 0\n").unwrap_err();
        assert_eq!((e.line, e.col), (2, 5));
        let e = parse_obj("v 0 0 0\nf 1 2 3\n").unwrap_err();
        assert_eq!((e.line, e.col), (2, 5));
        assert!(e.msg.contains("out of range"));
        let e = parse_obj("v 0 0 nan\n").unwrap_err();
        assert_eq!(e.line, 1);
    }

    /// The byte-wise split of ASCII lines and the char-wise one of other lines agree:
    /// whitespace is `char::is_whitespace` (vertical tab and no-break space included), a
    /// `#` ends the statement, and columns count characters.
    #[test]
    fn obj_tokens_split_ascii_and_unicode_lines_alike() {
        let mut out = Vec::new();
        for (line, body, toks) in [
            ("f 1 2\t3 # c", "f 1 2\t3 ", vec!["f", "1", "2", "3"]),
            ("  v\x0b1 2 3\r", "  v\x0b1 2 3\r", vec!["v", "1", "2", "3"]),
            ("v 1\u{a0}2 3#x", "v 1\u{a0}2 3", vec!["v", "1", "2", "3"]),
            ("#v 1 2 3", "", vec![]),
            ("", "", vec![]),
        ] {
            assert_eq!(tokens(line, &mut out), body, "{line:?}");
            let got: Vec<&str> = out.iter().map(|t| t.1).collect();
            assert_eq!(got, toks, "{line:?}");
            for &(off, t) in &out {
                assert_eq!(&line[off..off + t.len()], t, "{line:?}");
            }
        }
        let m = parse_obj("v 0 0 0\nv 1\u{a0}0 0\nv 0\x0b1 0 # three\nf 1 2 3\n").unwrap();
        assert_eq!(m.positions[1], Vec3::X);
        assert_eq!(m.tris, vec![[0, 1, 2]]);
        // "é" is two bytes and one column.
        let e = parse_obj("v 0 0 0 # é\nv é 1 0\n").unwrap_err();
        assert_eq!(
            (e.line, e.col, e.msg.as_str()),
            (2, 3, "'é' is not a finite number")
        );
        let e = parse_obj("v 1 é 0\nf 1 1 x\n").unwrap_err();
        assert_eq!((e.line, e.col), (1, 5));
    }
}
