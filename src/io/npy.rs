//! NumPy `.npy` v1.0 files of the ray-file contract (docs/DESIGN.md): rays as `<f4` (N, 8) C-order
//! arrays, hits as the structured dtype `[('t','<f4'),('u','<f4'),('v','<f4'),('prim','<i4')]`.

use crate::accel::{HitBatch, RayBatch};

const MAGIC: &[u8] = b"\x93NUMPY";
/// Most rays a file may hold (32 bytes each, so 8 GiB).
pub const MAX_RAYS: usize = 1 << 28;

/// The hits dtype, as written in the header.
pub const HIT_DESCR: &str = "[('t', '<f4'), ('u', '<f4'), ('v', '<f4'), ('prim', '<i4')]";

/// Header of an array: its dtype text, Fortran flag and shape, and where data starts.
#[derive(Debug, PartialEq)]
pub struct Header {
    pub descr: String,
    pub fortran: bool,
    pub shape: Vec<usize>,
    pub data_offset: usize,
}

/// The fixed prefix of a header (magic, version, header length; 10 bytes, 12 from version
/// 2): where the header text starts and how long it is.
fn prefix(b: &[u8]) -> Result<(usize, usize), String> {
    if b.len() < 10 || &b[..6] != MAGIC {
        return Err("byte 0: not a NumPy .npy file (bad magic)".into());
    }
    match b[6] {
        1 => Ok((10, u16::from_le_bytes([b[8], b[9]]) as usize)),
        2 | 3 if b.len() >= 12 => Ok((12, u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize)),
        v => Err(format!("byte 6: unsupported .npy version {v}")),
    }
}

/// Parses a v1/v2/v3 header; errors name the byte offset.
pub fn parse_header(b: &[u8]) -> Result<Header, String> {
    let (start, hlen) = prefix(b)?;
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= b.len())
        .ok_or("byte 8: header length runs past the end of the file")?;
    let h = std::str::from_utf8(&b[start..end])
        .map_err(|_| format!("byte {start}: header is not text"))?;
    let field = |k: &str| -> Result<&str, String> {
        let key = format!("'{k}':");
        let i = h
            .find(&key)
            .ok_or_else(|| format!("byte {start}: header has no '{k}'"))?;
        Ok(h[i + key.len()..].trim_start())
    };
    let d = field("descr")?;
    let descr = if let Some(rest) = d.strip_prefix('\'') {
        rest.split('\'').next().unwrap_or("").to_string()
    } else {
        let close = d
            .find(']')
            .ok_or_else(|| format!("byte {start}: unterminated descr"))?;
        d[..=close].to_string()
    };
    let fortran = field("fortran_order")?.starts_with("True");
    let s = field("shape")?
        .strip_prefix('(')
        .ok_or_else(|| format!("byte {start}: shape is not a tuple"))?;
    let close = s
        .find(')')
        .ok_or_else(|| format!("byte {start}: unterminated shape"))?;
    let shape = s[..close]
        .split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(|x| {
            x.parse::<usize>()
                .map_err(|_| format!("byte {start}: bad shape entry '{x}'"))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Header {
        descr,
        fortran,
        shape,
        data_offset: end,
    })
}

/// Reads a rays file held in memory.
pub fn read_rays(bytes: &[u8]) -> Result<RayBatch, String> {
    let h = parse_header(bytes)?;
    let n = ray_count(&h, bytes.len() as u64)?;
    let mut b = RayBatch::with_capacity(n);
    push_rows(&mut b, &bytes[h.data_offset..]);
    Ok(b)
}

/// Rows converted per block by [`read_rays_from`]: 1 MiB of the file.
const BLOCK_ROWS: usize = 1 << 15;

/// Reads a rays file from a stream (a file or standard input) whose length is not known
/// up front, block by block into the columns, with exactly the checks and messages of
/// [`read_rays`] on the same bytes. The header gives the ray count, so the data is read in
/// 1 MiB blocks and nothing is held twice; a short stream, or bytes after the last row,
/// give [`read_rays`]'s "data bytes" error with the same count. Reading a whole file first
/// held it twice (its bytes and the columns), and the kernel zeroed the byte buffer's
/// fresh pages before they were filled: `trace --threads 1` on 10 M camera rays (a 320 MB
/// file), peak resident 747-759 → 610-612 MB, wall time 0.87-2.28 → 0.69-0.95 s.
///
/// Bytes after the data are counted, not kept, up to [`MAX_RAYS`] rows' worth; a stream
/// that goes on past that is refused as too long.
pub fn read_rays_from(mut r: impl std::io::Read) -> Result<RayBatch, String> {
    // The fixed prefix, then the rest of the header as far as the stream goes. A stream
    // that ends inside the header is the whole file: the in-memory reader says why.
    let mut head = vec![0u8; 12];
    let got = fill(&mut r, &mut head)?;
    if got < head.len() {
        return read_rays(&head[..got]);
    }
    let (start, hlen) = prefix(&head)?;
    let end = start + hlen;
    if end > head.len() {
        head.resize(end, 0);
        let got = 12 + fill(&mut r, &mut head[12..])?;
        if got < end {
            return read_rays(&head[..got]);
        }
    }
    let h = parse_header(&head)?;
    // A header that parses is longer than the prefix (its text holds 'descr'), so no data
    // byte was read with it.
    debug_assert_eq!(head.len(), h.data_offset);
    let n = row_count(&h)?;
    let mut b = RayBatch::with_capacity(n);
    let mut buf = vec![0u8; BLOCK_ROWS.min(n.max(1)) * 32];
    let (need, mut data) = (n * 32, 0);
    while data < need {
        let block = &mut buf[..(need - data).min(BLOCK_ROWS * 32)];
        let got = fill(&mut r, block)?;
        if got < block.len() {
            return Err(data_length_error(&h, (data + got) as u64, n));
        }
        push_rows(&mut b, block);
        data += got;
    }
    let extra = trailing(&mut r)?;
    if extra > 0 {
        return Err(data_length_error(&h, need as u64 + extra, n));
    }
    Ok(b)
}

/// Reads into `buf` until it is full or the stream ends; returns the bytes read.
fn fill(r: &mut impl std::io::Read, buf: &mut [u8]) -> Result<usize, String> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(format!("cannot read: {e}")),
        }
    }
    Ok(n)
}

/// Counts the bytes left in the stream, refusing a stream longer than any rays file.
fn trailing(r: &mut impl std::io::Read) -> Result<u64, String> {
    let limit = MAX_RAYS as u64 * 32 + 1;
    let k = std::io::copy(&mut std::io::Read::take(r, limit), &mut std::io::sink())
        .map_err(|e| format!("cannot read: {e}"))?;
    if k == limit {
        return Err(format!(
            "the stream goes on past the data, beyond what {MAX_RAYS} rays can take"
        ));
    }
    Ok(k)
}

/// The ray count of a rays file of `len` bytes with header `h`, after every check of
/// [`read_rays`] (dtype, order, shape, limit, data length).
fn ray_count(h: &Header, len: u64) -> Result<usize, String> {
    let n = row_count(h)?;
    let data = len - h.data_offset as u64;
    if data != n as u64 * 32 {
        return Err(data_length_error(h, data, n));
    }
    Ok(n)
}

/// The ray count a header declares, after the checks that need no data: dtype, order,
/// shape and limit.
fn row_count(h: &Header) -> Result<usize, String> {
    if h.descr != "<f4" {
        return Err(format!(
            "dtype is '{}', expected '<f4' (float32, little-endian)",
            h.descr
        ));
    }
    if h.fortran {
        return Err(
            "the array is in Fortran order; save it C-contiguous (np.ascontiguousarray)".into(),
        );
    }
    if h.shape.len() != 2 || h.shape[1] != 8 {
        return Err(format!(
            "shape is {:?}, expected (N, 8): ox oy oz dx dy dz tnear tfar",
            h.shape
        ));
    }
    let n = h.shape[0];
    if n > MAX_RAYS {
        return Err(format!("{n} rays exceed the limit of {MAX_RAYS}"));
    }
    Ok(n)
}

/// The error of a file whose data is `data` bytes where shape (n, 8) needs `32 n`.
fn data_length_error(h: &Header, data: u64, n: usize) -> String {
    format!(
        "byte {}: {data} data bytes for shape ({n}, 8), expected {}",
        h.data_offset,
        n * 32
    )
}

/// Appends the rows of `data` (whole 32-byte rows of eight `<f4`) to the columns, one
/// column at a time over the block.
fn push_rows(b: &mut RayBatch, data: &[u8]) {
    for (k, col) in b.columns_mut().into_iter().enumerate() {
        col.extend(
            data.chunks_exact(32)
                .map(|row| f32::from_le_bytes(row[4 * k..4 * k + 4].try_into().expect("4 bytes"))),
        );
    }
}

/// A v1.0 header for `descr` (a NumPy dtype literal) and `shape` (a tuple literal),
/// padded so that the data starts on a 64-byte boundary.
pub fn header(descr: &str, shape: &str) -> Vec<u8> {
    let mut dict = format!("{{'descr': {descr}, 'fortran_order': False, 'shape': {shape}, }}");
    // Pad so that magic + 4 + header is a multiple of 64, ending in '\n'.
    while !(MAGIC.len() + 4 + dict.len() + 1).is_multiple_of(64) {
        dict.push(' ');
    }
    dict.push('\n');
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Rows encoded per write call of the streaming writers: the output is never built whole.
const ROWS_PER_WRITE: usize = 4096;

/// Streams rays as a `<f4` (N, 8) array into `w`.
pub fn write_rays_to(w: &mut dyn std::io::Write, r: &RayBatch) -> std::io::Result<()> {
    w.write_all(&header("'<f4'", &format!("({}, 8)", r.len())))?;
    let mut buf = Vec::with_capacity(ROWS_PER_WRITE * 32);
    for start in (0..r.len()).step_by(ROWS_PER_WRITE) {
        buf.clear();
        for i in start..(start + ROWS_PER_WRITE).min(r.len()) {
            for v in [
                r.ox[i], r.oy[i], r.oz[i], r.dx[i], r.dy[i], r.dz[i], r.tnear[i], r.tfar[i],
            ] {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Rays as a `<f4` (N, 8) array, in memory.
pub fn write_rays(r: &RayBatch) -> Vec<u8> {
    let mut out = Vec::with_capacity(128 + r.len() * 32);
    write_rays_to(&mut out, r).expect("writing to memory");
    out
}

/// Streams hits in the structured dtype into `w`.
pub fn write_hits_to(w: &mut dyn std::io::Write, h: &HitBatch) -> std::io::Result<()> {
    w.write_all(&header(HIT_DESCR, &format!("({},)", h.len())))?;
    let mut buf = Vec::with_capacity(ROWS_PER_WRITE * 16);
    for start in (0..h.len()).step_by(ROWS_PER_WRITE) {
        buf.clear();
        for i in start..(start + ROWS_PER_WRITE).min(h.len()) {
            buf.extend_from_slice(&h.t[i].to_le_bytes());
            buf.extend_from_slice(&h.u[i].to_le_bytes());
            buf.extend_from_slice(&h.v[i].to_le_bytes());
            buf.extend_from_slice(&h.prim[i].to_le_bytes());
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Hits in the structured dtype, in memory.
pub fn write_hits(h: &HitBatch) -> Vec<u8> {
    let mut out = Vec::with_capacity(128 + h.len() * 16);
    write_hits_to(&mut out, h).expect("writing to memory");
    out
}

/// Reads a hits file written by [`write_hits`].
pub fn read_hits(bytes: &[u8]) -> Result<HitBatch, String> {
    let h = parse_header(bytes)?;
    if h.descr.replace(' ', "") != HIT_DESCR.replace(' ', "") || h.shape.len() != 1 {
        return Err(format!(
            "not a hits file: dtype {} shape {:?}",
            h.descr, h.shape
        ));
    }
    let n = h.shape[0];
    let data = &bytes[h.data_offset..];
    if data.len() != n * 16 {
        return Err(format!(
            "byte {}: {} data bytes, expected {}",
            h.data_offset,
            data.len(),
            n * 16
        ));
    }
    let mut out = HitBatch::misses(n);
    for (i, row) in data.chunks_exact(16).enumerate() {
        let w = |k: usize| <[u8; 4]>::try_from(&row[4 * k..4 * k + 4]).unwrap();
        out.t[i] = f32::from_le_bytes(w(0));
        out.u[i] = f32::from_le_bytes(w(1));
        out.v[i] = f32::from_le_bytes(w(2));
        out.prim[i] = i32::from_le_bytes(w(3));
    }
    Ok(out)
}

/// Streams occlusion answers as a `|u1` (N,) array into `w`: 1 where something lies in
/// `[tnear, tfar]`, 0 otherwise (the `OCC.npy` of `trace --occluded`).
pub fn write_occ_to(w: &mut dyn std::io::Write, occ: &[bool]) -> std::io::Result<()> {
    w.write_all(&header("'|u1'", &format!("({},)", occ.len())))?;
    for chunk in occ.chunks(ROWS_PER_WRITE * 16) {
        let bytes: Vec<u8> = chunk.iter().map(|&b| b as u8).collect();
        w.write_all(&bytes)?;
    }
    Ok(())
}

/// Reads an occlusion file written by [`write_occ_to`].
pub fn read_occ(bytes: &[u8]) -> Result<Vec<bool>, String> {
    let h = parse_header(bytes)?;
    if !matches!(h.descr.as_str(), "|u1" | "<u1" | "u1") || h.shape.len() != 1 {
        return Err(format!(
            "not an occlusion file: dtype {} shape {:?}",
            h.descr, h.shape
        ));
    }
    let data = &bytes[h.data_offset..];
    if data.len() != h.shape[0] {
        return Err(format!(
            "byte {}: {} data bytes, expected {}",
            h.data_offset,
            data.len(),
            h.shape[0]
        ));
    }
    data.iter()
        .enumerate()
        .map(|(i, &b)| match b {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(format!("byte {}: {b} is not 0 or 1", h.data_offset + i)),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::accel::Ray;
    use glam::Vec3;

    #[test]
    fn occlusion_files_round_trip_and_are_numpy_u1() {
        let occ = vec![true, false, false, true, true];
        let mut b = Vec::new();
        write_occ_to(&mut b, &occ).unwrap();
        let h = parse_header(&b).unwrap();
        assert_eq!(
            (h.descr.as_str(), h.shape.as_slice()),
            ("|u1", &[5usize][..])
        );
        assert_eq!(h.data_offset % 64, 0);
        assert_eq!(&b[h.data_offset..], &[1, 0, 0, 1, 1]);
        assert_eq!(read_occ(&b).unwrap(), occ);
        let mut bad = b.clone();
        *bad.last_mut().unwrap() = 7;
        assert!(read_occ(&bad).unwrap_err().contains("not 0 or 1"));
    }

    #[test]
    fn rays_round_trip_and_header_is_aligned() {
        let r = RayBatch::from_rays(
            &[Ray::new(
                Vec3::new(1.0, 2.0, 3.0),
                Vec3::new(-1.0, 0.5, 0.25),
                0.0,
                f32::INFINITY,
            ); 3],
        );
        let b = write_rays(&r);
        let h = parse_header(&b).unwrap();
        assert_eq!(h.data_offset % 64, 0);
        assert_eq!(h.shape, vec![3, 8]);
        let back = read_rays(&b).unwrap();
        assert_eq!(back.get(2), r.get(2));
    }

    #[test]
    fn hits_round_trip() {
        let mut h = HitBatch::misses(2);
        h.t[1] = 2.5;
        h.prim[1] = 7;
        assert_eq!(read_hits(&write_hits(&h)).unwrap(), h);
    }

    #[test]
    fn bad_files_are_errors_not_panics() {
        assert!(read_rays(b"").is_err());
        assert!(read_rays(b"\x93NUMPY\x01\x00\xff\xff").is_err());
        let mut b = write_rays(&RayBatch::from_rays(&[Ray::new(
            Vec3::ZERO,
            Vec3::X,
            0.0,
            1.0,
        )]));
        b.pop();
        assert!(read_rays(&b).unwrap_err().contains("data bytes"));
        let h = header("'<f8'", "(1, 8)");
        assert!(read_rays(&h).unwrap_err().contains("dtype"));
        let h = header("'<f4'", "(1, 7)");
        assert!(read_rays(&h).unwrap_err().contains("shape"));
        // Found by the long fuzz run: a shape with ')' first used to panic on slicing.
        let h = header("'<f4'", ")(4, 8");
        assert!(read_rays(&h).unwrap_err().contains("shape is not a tuple"));
    }

    /// The streaming reader on a stream of these bytes that hands them out in pieces of
    /// 1 to 7 bytes, as a pipe may.
    fn streamed(b: &[u8]) -> Result<RayBatch, String> {
        struct Pieces<'a>(&'a [u8], usize);
        impl std::io::Read for Pieces<'_> {
            fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
                self.1 = self.1 % 7 + 1;
                let k = self.1.min(buf.len()).min(self.0.len());
                buf[..k].copy_from_slice(&self.0[..k]);
                self.0 = &self.0[k..];
                Ok(k)
            }
        }
        let pieces = read_rays_from(Pieces(b, 0));
        let whole = read_rays_from(b);
        assert_eq!(pieces.as_ref().err(), whole.as_ref().err());
        if let (Ok(p), Ok(w)) = (&pieces, &whole) {
            assert!(batch_eq(p, w));
        }
        pieces
    }

    /// Bit for bit, column by column.
    fn batch_eq(a: &RayBatch, b: &RayBatch) -> bool {
        let bits = |c: &Vec<f32>| c.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        a.columns()
            .iter()
            .zip(b.columns())
            .all(|(x, y)| bits(x) == bits(y))
    }

    #[test]
    fn streamed_rays_equal_the_in_memory_read_across_blocks() {
        let mut r = crate::math::rng::SplitMix(9);
        for n in [0, 1, BLOCK_ROWS - 1, BLOCK_ROWS, 2 * BLOCK_ROWS + 7] {
            let rays: Vec<Ray> = (0..n)
                .map(|_| {
                    let mut v = || Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - 0.5;
                    Ray::new(v(), v(), r.next_f32(), f32::INFINITY)
                })
                .collect();
            let b = write_rays(&RayBatch::from_rays(&rays));
            let (whole, stream) = (read_rays(&b).unwrap(), streamed(&b).unwrap());
            assert!(batch_eq(&whole, &stream), "{n} rays");
            assert_eq!(stream.len(), n);
        }
        // A version 2 header (4-byte length) reads the same.
        let mut b = write_rays(&RayBatch::from_rays(&[Ray::new(
            Vec3::ONE,
            Vec3::X,
            0.0,
            2.0,
        )]));
        let (hlen, offset) = (
            u16::from_le_bytes([b[8], b[9]]),
            parse_header(&b).unwrap().data_offset,
        );
        b[6] = 2;
        b.splice(8..10, (hlen as u32 - 2).to_le_bytes());
        // Two of the header's padding spaces go, so the data still starts at `offset`.
        assert_eq!(&b[offset - 1..offset + 2], b"  \n");
        b.drain(offset - 1..offset + 1);
        assert_eq!(parse_header(&b).unwrap().data_offset, offset);
        assert!(batch_eq(&read_rays(&b).unwrap(), &streamed(&b).unwrap()));
    }

    /// Every prefix of a valid file and every malformed header: the streaming reader gives
    /// exactly the in-memory reader's error.
    #[test]
    fn streamed_errors_are_the_in_memory_errors() {
        let b = write_rays(&RayBatch::from_rays(
            &[Ray::new(Vec3::ZERO, Vec3::X, 0.0, 1.0); 2],
        ));
        for cut in 0..b.len() {
            assert_eq!(
                read_rays(&b[..cut]).unwrap_err(),
                streamed(&b[..cut]).unwrap_err(),
                "file cut at byte {cut}"
            );
        }
        // Bytes after the last row: counted, and the same error.
        for extra in [1, 31, 32, 5000] {
            let mut long = b.clone();
            long.resize(b.len() + extra, 7);
            let e = streamed(&long).unwrap_err();
            assert_eq!(read_rays(&long).unwrap_err(), e);
            assert!(e.contains(&format!("{} data bytes", 64 + extra)), "{e}");
        }
        for h in [
            header("'<f8'", "(1, 8)"),
            header("'<f4'", "(1, 7)"),
            header("'<f4'", ")(4, 8"),
            b"\x93NUMPY\x01\x00\xff\xff".to_vec(),
            b"\x93NUMPY\x04\x00\x10\x00".to_vec(),
            b"NUMPY".to_vec(),
        ] {
            assert_eq!(read_rays(&h).unwrap_err(), streamed(&h).unwrap_err());
        }
    }
}
