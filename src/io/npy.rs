//! NumPy `.npy` v1.0 files of the ray-file contract (docs/DESIGN.md): rays as `<f4` (N, 8) C-order
//! arrays, hits as the structured dtype `[('t','<f4'),('u','<f4'),('v','<f4'),('prim','<i4')]`.

use crate::accel::{HitBatch, RayBatch};

const MAGIC: &[u8] = b"\x93NUMPY";
/// Most rays the commands that make rays in memory (`rays`, camera sets) put in one file
/// (32 bytes each, so 8 GiB). Reading has no limit: `trace` streams any count the header
/// states.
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

/// Rows converted per read of [`RayReader`]: 1 MiB of the file.
const BLOCK_ROWS: usize = 1 << 15;

/// Reads a rays file from a stream (a file or standard input) whose length is not known
/// up front, block by block into the columns, with exactly the checks and messages of
/// [`read_rays`] on the same bytes ([`RayReader`] read to the end). Reading a whole file
/// first held it twice (its bytes and the columns), and the kernel zeroed the byte
/// buffer's fresh pages before they were filled: `trace --threads 1` on 10 M camera rays
/// (a 320 MB file), peak resident 747-759 → 610-612 MB, wall time 0.87-2.28 → 0.69-0.95 s.
pub fn read_rays_from(r: impl std::io::Read) -> Result<RayBatch, String> {
    RayReader::new(r)?.read_all()
}

/// A rays stream read in blocks: the header first ([`RayReader::new`]), then up to any
/// number of rows at a time into the caller's columns ([`RayReader::read_into`]), so that
/// a stream of any length is read in the memory of one block. Counts and offsets are
/// `u64`: a file may hold any number of rows its header can state.
pub struct RayReader<R> {
    r: R,
    header: Header,
    rows: u64,
    /// Rows read so far.
    done: u64,
    buf: Vec<u8>,
    /// Whether the bytes after the last row have been checked.
    ended: bool,
}

impl<R: std::io::Read> RayReader<R> {
    /// Reads and checks the header (magic, version, dtype, order, shape); a stream that
    /// ends inside it gets [`read_rays`]'s error for those bytes.
    pub fn new(mut r: R) -> Result<Self, String> {
        // The fixed prefix, then the rest of the header as far as the stream goes. A
        // stream that ends inside the header is the whole file: the in-memory reader says
        // why.
        let mut head = vec![0u8; 12];
        let got = fill(&mut r, &mut head)?;
        if got < head.len() {
            return Err(short_header(&head[..got]));
        }
        let (start, hlen) = prefix(&head)?;
        let end = start + hlen;
        if end > head.len() {
            head.resize(end, 0);
            let got = 12 + fill(&mut r, &mut head[12..])?;
            if got < end {
                return Err(short_header(&head[..got]));
            }
        }
        let header = parse_header(&head)?;
        // A header that parses is longer than the prefix (its text holds 'descr'), so no
        // data byte was read with it.
        debug_assert_eq!(head.len(), header.data_offset);
        let rows = row_count(&header)?;
        Ok(RayReader {
            r,
            header,
            rows,
            done: 0,
            buf: Vec::new(),
            ended: false,
        })
    }

    /// The rows the header states.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// The header's length: where the data starts.
    pub fn data_offset(&self) -> u64 {
        self.header.data_offset as u64
    }

    /// The file's whole length in bytes as the header states it: header and rows.
    pub fn file_len(&self) -> u64 {
        self.data_offset() + self.rows * 32
    }

    /// The error of a file of `len` bytes where the header states [`RayReader::file_len`].
    pub fn length_error(&self, len: u64) -> String {
        let data = len.saturating_sub(self.data_offset());
        data_length_error(&self.header, data, self.rows)
    }

    /// The rows `start .. start + count` only, for a seekable input (a task's share of a
    /// file): the input moves to the first of them, and reading ends after the last
    /// without looking at what follows. Errors if the header has fewer rows.
    pub fn rows_only(mut self, start: u64, count: u64) -> Result<Self, String>
    where
        R: std::io::Seek,
    {
        let end = start.checked_add(count).filter(|&e| e <= self.rows);
        if end.is_none() {
            return Err(format!(
                "rows {start}..{} are past the {} rows of the file",
                start.saturating_add(count),
                self.rows
            ));
        }
        let at = self.data_offset() + start * 32;
        self.r
            .seek(std::io::SeekFrom::Start(at))
            .map_err(|e| format!("cannot seek to byte {at}: {e}"))?;
        (self.rows, self.done, self.ended) = (count, 0, true);
        Ok(self)
    }

    /// The same reader over its input boxed (one type for files and standard input).
    pub fn boxed(self) -> RayReader<Box<dyn std::io::Read + Send>>
    where
        R: Send + 'static,
    {
        RayReader {
            r: Box::new(self.r),
            header: self.header,
            rows: self.rows,
            done: self.done,
            buf: self.buf,
            ended: self.ended,
        }
    }

    /// Every row left, in one batch, with [`RayReader::read_into`]'s checks.
    pub fn read_all(mut self) -> Result<RayBatch, String> {
        // The header's count is only a claim until the data is there: grow as it comes.
        let mut b = RayBatch::with_capacity((self.rows - self.done).min(1 << 20) as usize);
        while self.read_into(usize::MAX, &mut b)? > 0 {}
        Ok(b)
    }

    /// Appends up to `max` more rows to `into` and returns how many; 0 once every row is
    /// read, after checking that the stream ends there. A stream that ends early, or goes
    /// on past the last row, is [`read_rays`]'s "data bytes" error.
    pub fn read_into(&mut self, max: usize, into: &mut RayBatch) -> Result<usize, String> {
        let left = self.rows - self.done;
        if left == 0 {
            if !self.ended {
                self.ended = true;
                let extra = trailing(&mut self.r)?;
                if extra > 0 {
                    let data = self.rows * 32 + extra;
                    return Err(data_length_error(&self.header, data, self.rows));
                }
            }
            return Ok(0);
        }
        let want = left.min(max as u64) as usize;
        let mut got_rows = 0;
        while got_rows < want {
            let n = (want - got_rows).min(BLOCK_ROWS);
            self.buf.resize(n * 32, 0);
            let got = fill(&mut self.r, &mut self.buf)?;
            if got < self.buf.len() {
                let data = (self.done + got_rows as u64) * 32 + got as u64;
                return Err(data_length_error(&self.header, data, self.rows));
            }
            push_rows(into, &self.buf);
            got_rows += n;
        }
        self.done += got_rows as u64;
        Ok(got_rows)
    }
}

/// The error of a stream that ends inside its header: [`read_rays`]'s for those bytes.
fn short_header(b: &[u8]) -> String {
    match read_rays(b) {
        Err(e) => e,
        Ok(_) => "the stream ends inside the header".into(),
    }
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

/// Counts the bytes left in the stream (up to 1 GiB: a longer tail is refused as such).
fn trailing(r: &mut impl std::io::Read) -> Result<u64, String> {
    let limit = (1u64 << 30) + 1;
    let k = std::io::copy(&mut std::io::Read::take(r, limit), &mut std::io::sink())
        .map_err(|e| format!("cannot read: {e}"))?;
    if k == limit {
        return Err("the stream goes on more than 1 GiB past the data its header states".into());
    }
    Ok(k)
}

/// The ray count of a rays file of `len` bytes with header `h`, after every check of
/// [`read_rays`] (dtype, order, shape, data length).
fn ray_count(h: &Header, len: u64) -> Result<usize, String> {
    let n = row_count(h)?;
    let data = len - h.data_offset as u64;
    if data != n * 32 {
        return Err(data_length_error(h, data, n));
    }
    usize::try_from(n).map_err(|_| format!("{n} rays do not fit in this machine's memory"))
}

/// The ray count a header declares, after the checks that need no data: dtype, order and
/// shape (a count whose bytes overflow 64 bits is refused).
fn row_count(h: &Header) -> Result<u64, String> {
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
    let n = h.shape[0] as u64;
    if n.checked_mul(32).is_none() {
        return Err(format!("{n} rays are more bytes than a file can hold"));
    }
    Ok(n)
}

/// The error of a file whose data is `data` bytes where shape (n, 8) needs `32 n`: it
/// names the byte where the data starts, and where it ends against where it should.
fn data_length_error(h: &Header, data: u64, n: u64) -> String {
    let start = h.data_offset as u64;
    format!(
        "byte {start}: {data} data bytes for shape ({n}, 8), expected {} (the data ends at byte {}, not {})",
        n * 32,
        start + data,
        start + n * 32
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
    w.write_all(&hits_header(h.len() as u64))?;
    write_hit_rows(w, h, &mut Vec::new())
}

/// The header of a hits file of `n` rows.
pub fn hits_header(n: u64) -> Vec<u8> {
    header(HIT_DESCR, &format!("({n},)"))
}

/// The rows of `h` in the hits dtype (no header), encoded 4096 at a time
/// into `buf` (reused by the caller from block to block).
pub fn write_hit_rows(
    w: &mut dyn std::io::Write,
    h: &HitBatch,
    buf: &mut Vec<u8>,
) -> std::io::Result<()> {
    for start in (0..h.len()).step_by(ROWS_PER_WRITE) {
        encode_hit_rows(h, start..(start + ROWS_PER_WRITE).min(h.len()), buf);
        w.write_all(buf)?;
    }
    Ok(())
}

/// The rows `rows` of `h` in the hits dtype, into `buf` (resized to hold them).
pub fn encode_hit_rows(h: &HitBatch, rows: std::ops::Range<usize>, buf: &mut Vec<u8>) {
    buf.resize(rows.len() * 16, 0);
    for (out, i) in buf.chunks_exact_mut(16).zip(rows) {
        out[0..4].copy_from_slice(&h.t[i].to_le_bytes());
        out[4..8].copy_from_slice(&h.u[i].to_le_bytes());
        out[8..12].copy_from_slice(&h.v[i].to_le_bytes());
        out[12..16].copy_from_slice(&h.prim[i].to_le_bytes());
    }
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
    w.write_all(&occ_header(occ.len() as u64))?;
    write_occ_rows(w, occ, &mut Vec::new())
}

/// The header of an occlusion file of `n` rows.
pub fn occ_header(n: u64) -> Vec<u8> {
    header("'|u1'", &format!("({n},)"))
}

/// The rows of `occ` as `|u1` bytes (no header), through `buf`.
pub fn write_occ_rows(
    w: &mut dyn std::io::Write,
    occ: &[bool],
    buf: &mut Vec<u8>,
) -> std::io::Result<()> {
    for chunk in occ.chunks(ROWS_PER_WRITE * 16) {
        encode_occ_rows(chunk, buf);
        w.write_all(buf)?;
    }
    Ok(())
}

/// `occ` as `|u1` bytes, into `buf` (cleared first).
pub fn encode_occ_rows(occ: &[bool], buf: &mut Vec<u8>) {
    buf.clear();
    buf.extend(occ.iter().map(|&b| b as u8));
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
#[path = "npy_tests.rs"]
mod tests;
