//! The classic `.bpt` Bézier patch text format: the number of patches, then per patch a line
//! `3 3` (the degrees in u and v; only bicubic is accepted) and 16 control points `x y z`,
//! row by row (`P_00 P_01 … P_33`).

use crate::geometry::Patch;
use glam::Vec3;

/// Most patches a file may declare.
pub const MAX_PATCHES: usize = 1_000_000;

/// An error at a 1-based line and column.
#[derive(Debug, Clone, PartialEq)]
pub struct BptError {
    pub line: usize,
    pub col: usize,
    pub msg: String,
}

pub fn parse_bpt(text: &str) -> Result<Vec<Patch>, BptError> {
    let mut toks = Tokens::new(text);
    let (n, pos) = toks.int("the number of patches")?;
    if n < 1 || n as usize > MAX_PATCHES {
        return Err(pos.err(format!(
            "the patch count must be between 1 and {MAX_PATCHES}, found {n}"
        )));
    }
    let mut out = Vec::with_capacity(n as usize);
    for k in 0..n as usize {
        for what in ["u", "v"] {
            let (d, pos) = toks.int(&format!("the {what} degree of patch {}", k + 1))?;
            if d != 3 {
                return Err(pos.err(format!("patch {}: only bicubic patches (degree 3 3) are supported, found {what} degree {d}", k + 1)));
            }
        }
        let mut p = [Vec3::ZERO; 16];
        for (c, cp) in p.iter_mut().enumerate() {
            for a in 0..3 {
                cp[a] = toks.float(&format!("control point {} of patch {}", c + 1, k + 1))?;
            }
        }
        out.push(Patch { p });
    }
    if let Some((tok, pos)) = toks.next() {
        return Err(pos.err(format!(
            "unexpected '{tok}' after the {n} declared patches (is the count wrong?)"
        )));
    }
    Ok(out)
}

#[derive(Clone, Copy)]
struct Pos {
    line: usize,
    col: usize,
}

impl Pos {
    fn err(self, msg: String) -> BptError {
        BptError {
            line: self.line,
            col: self.col,
            msg,
        }
    }
}

struct Tokens<'a> {
    lines: std::iter::Enumerate<std::str::Lines<'a>>,
    cur: Vec<(usize, &'a str)>,
    line: usize,
    last: Pos,
}

impl<'a> Tokens<'a> {
    fn new(text: &'a str) -> Self {
        Self {
            lines: text.lines().enumerate(),
            cur: Vec::new(),
            line: 0,
            last: Pos { line: 1, col: 1 },
        }
    }

    fn next(&mut self) -> Option<(&'a str, Pos)> {
        while self.cur.is_empty() {
            let (i, l) = self.lines.next()?;
            self.line = i + 1;
            let l = l.split('#').next().unwrap_or("");
            let mut v: Vec<(usize, &str)> = Vec::new();
            let mut start = None;
            for (b, ch) in l.char_indices().chain(std::iter::once((l.len(), ' '))) {
                match (ch.is_whitespace(), start) {
                    (false, None) => start = Some(b),
                    (true, Some(s)) => {
                        v.push((l[..s].chars().count() + 1, &l[s..b]));
                        start = None;
                    }
                    _ => {}
                }
            }
            v.reverse();
            self.cur = v;
            self.last = Pos {
                line: self.line,
                col: l.chars().count() + 1,
            };
        }
        let (col, t) = self.cur.pop()?;
        Some((
            t,
            Pos {
                line: self.line,
                col,
            },
        ))
    }

    fn need(&mut self, what: &str) -> Result<(&'a str, Pos), BptError> {
        let last = self.last;
        self.next()
            .ok_or_else(|| last.err(format!("the file ends before {what}")))
    }

    fn int(&mut self, what: &str) -> Result<(i64, Pos), BptError> {
        let (t, pos) = self.need(what)?;
        t.parse::<i64>()
            .map(|v| (v, pos))
            .map_err(|_| pos.err(format!("expected an integer for {what}, found '{t}'")))
    }

    fn float(&mut self, what: &str) -> Result<f32, BptError> {
        let (t, pos) = self.need(what)?;
        match t.parse::<f32>() {
            Ok(v) if v.is_finite() => Ok(v),
            Ok(_) => Err(pos.err(format!("{what}: '{t}' is not a finite number"))),
            Err(_) => Err(pos.err(format!("expected a number for {what}, found '{t}'"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_patch() -> String {
        let mut s = String::from("1\n3 3\n");
        for i in 0..16 {
            s += &format!("{} {} 0\n", i % 4, i / 4);
        }
        s
    }

    #[test]
    fn parses_the_shipped_teapot() {
        let t = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/scenes/teapot.bpt"))
            .unwrap();
        let p = parse_bpt(&t).unwrap();
        assert_eq!(p.len(), 32);
        assert_eq!(p[0].cp(0, 0), Vec3::new(1.4, 0.0, 2.4));
    }

    #[test]
    fn errors_have_positions() {
        assert!(parse_bpt(&one_patch()).is_ok());
        let e = parse_bpt(&one_patch().replacen("1\n", "2\n", 1)).unwrap_err();
        assert!(e.msg.contains("ends before"), "{e:?}");
        let e = parse_bpt(&one_patch().replacen("3 0 0", "3 zz 0", 1)).unwrap_err();
        assert_eq!((e.line, e.col), (6, 3));
        let e = parse_bpt(&one_patch().replacen("3 3", "3 2", 1)).unwrap_err();
        assert_eq!((e.line, e.col), (2, 3));
        let e = parse_bpt(&(one_patch() + "7\n")).unwrap_err();
        assert!(e.msg.contains("count"), "{e:?}");
        let e = parse_bpt("x").unwrap_err();
        assert_eq!((e.line, e.col), (1, 1));
        let e = parse_bpt(&one_patch().replacen("3 0 0", "3 inf 0", 1)).unwrap_err();
        assert!(e.msg.contains("finite"));
    }
}
