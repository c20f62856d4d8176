//! Tests of the `.npy` reader and writers (a sibling file: `npy.rs` holds the format).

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

/// Counts and offsets are 64-bit: a header of 2³² + 96 bytes of rows (2²⁷ + 3 rays) is
/// taken at its word, its length stated exactly, and a stream that ends early names
/// where its data ends against where it should, past 2³² bytes.
#[test]
fn counts_and_offsets_past_four_gigabytes_are_exact() {
    use std::io::Read;
    let n: u64 = (1 << 27) + 3;
    let head = header("'<f4'", &format!("({n}, 8)"));
    let at = head.len() as u64;
    let stream = std::io::Cursor::new(head).chain(std::io::repeat(0).take(64));
    let mut r = RayReader::new(stream).unwrap();
    assert_eq!((r.rows(), r.data_offset()), (n, at));
    assert_eq!(r.file_len(), at + (1u64 << 32) + 96);
    let e = r.read_into(1 << 10, &mut RayBatch::default()).unwrap_err();
    let want = format!(
        "64 data bytes for shape ({n}, 8), expected {} (the data ends at byte {}, not {})",
        (1u64 << 32) + 96,
        at + 64,
        at + (1u64 << 32) + 96
    );
    assert!(e.contains(&want), "{e}");
    assert!(r.length_error(at + 100).contains("100 data bytes"));
}

/// The whole of such a stream, read block by block into one reused batch: every row
/// counted, and the end checked (4 GiB through the reader: half a second).
#[test]
fn a_stream_past_four_gigabytes_is_read_to_its_end() {
    use std::io::Read;
    let n: u64 = (1 << 27) + 3;
    let head = header("'<f4'", &format!("({n}, 8)"));
    let stream = std::io::Cursor::new(head).chain(std::io::repeat(0).take(n * 32));
    let mut r = RayReader::new(stream).unwrap();
    let (mut b, mut rows) = (RayBatch::default(), 0u64);
    loop {
        b.clear();
        match r.read_into(1 << 18, &mut b).unwrap() {
            0 => break,
            k => rows += k as u64,
        }
    }
    assert_eq!(rows, n);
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
