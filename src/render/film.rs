//! The framebuffer (linear f32 RGB) and its output as sRGB PNG or linear OpenEXR, written
//! whole through [`crate::io::output`] (never a partial image at the target).

use glam::Vec3;
use std::path::Path;

/// Linear RGB pixels, row-major, top row first.
#[derive(Clone, Debug, PartialEq)]
pub struct Film {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Vec3>,
}

/// Output encodings, from the file name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Png,
    Exr,
}

impl Format {
    pub fn from_path(p: &Path) -> Option<Format> {
        match p.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "png" => Some(Format::Png),
            "exr" => Some(Format::Exr),
            _ => None,
        }
    }
}

/// Linear → sRGB transfer, then 8-bit quantisation.
pub fn srgb8(x: f32) -> u8 {
    let x = if x.is_finite() {
        x.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// The linear values at which [`srgb8`] steps up: entry `k` is the least `x` in `[0, 1]`
/// with `srgb8(x) > k`, found by bisecting the bit patterns (those of non-negative floats
/// are in the order of their values).
fn srgb8_steps() -> &'static [f32; 255] {
    static STEPS: std::sync::OnceLock<[f32; 255]> = std::sync::OnceLock::new();
    STEPS.get_or_init(|| {
        std::array::from_fn(|k| {
            let (mut lo, mut hi) = (0u32, 1.0f32.to_bits());
            // srgb8(lo) ≤ k < srgb8(hi) throughout.
            while hi - lo > 1 {
                let mid = lo + (hi - lo) / 2;
                if srgb8(f32::from_bits(mid)) as usize > k {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            f32::from_bits(hi)
        })
    })
}

/// Buckets of [`srgb8_fast`]'s table: `[0, 1]` in 4096 equal parts.
const BUCKETS: usize = 4096;

/// [`srgb8`] at the start of each bucket.
fn srgb8_bases() -> &'static [u8; BUCKETS] {
    static BASES: std::sync::OnceLock<[u8; BUCKETS]> = std::sync::OnceLock::new();
    BASES.get_or_init(|| std::array::from_fn(|i| srgb8(i as f32 / BUCKETS as f32)))
}

/// [`srgb8`] from a table, for whole images: the curve rises by at most 0.8 of a code
/// across a bucket (its steepest slope, 12.92 · 255 at zero, over 1/4096), so a bucket
/// holds at most one of its steps, and the value is the bucket's start plus one past that
/// step. `srgb8` is monotone, which makes the two agree everywhere (test). A 1920×1080 PNG
/// took 6.2 M `powf` calls here (about 5-8 ns each; the table, 2 ns).
pub fn srgb8_fast(x: f32) -> u8 {
    srgb8_table(x, srgb8_bases(), srgb8_steps())
}

/// [`srgb8_fast`] with its two tables in hand.
#[inline(always)]
fn srgb8_table(x: f32, bases: &[u8; BUCKETS], steps: &[f32; 255]) -> u8 {
    let x = if x.is_finite() {
        x.clamp(0.0, 1.0)
    } else {
        0.0
    };
    // x · 4096 is exact; 1.0 falls in the last bucket.
    let i = ((x * BUCKETS as f32) as usize).min(BUCKETS - 1);
    let base = bases[i];
    match steps.get(base as usize) {
        Some(&step) => base + (x >= step) as u8,
        None => base,
    }
}

impl Film {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![Vec3::ZERO; width as usize * height as usize],
        }
    }

    /// 8-bit sRGB bytes, RGB interleaved.
    pub fn to_srgb8(&self) -> Vec<u8> {
        let (bases, steps) = (srgb8_bases(), srgb8_steps());
        self.pixels
            .iter()
            .flat_map(|p| {
                let s = |x| srgb8_table(x, bases, steps);
                [s(p.x), s(p.y), s(p.z)]
            })
            .collect()
    }

    /// The image encoded as `fmt` (PNG: 8-bit sRGB; EXR: linear f32).
    pub fn encode(&self, fmt: Format) -> Result<Vec<u8>, String> {
        let mut out = std::io::Cursor::new(Vec::new());
        let res = match fmt {
            Format::Png => image::RgbImage::from_raw(self.width, self.height, self.to_srgb8())
                .expect("buffer size matches")
                .write_to(&mut out, image::ImageFormat::Png),
            Format::Exr => {
                let data: Vec<f32> = self.pixels.iter().flat_map(|p| p.to_array()).collect();
                image::Rgb32FImage::from_raw(self.width, self.height, data)
                    .expect("buffer size matches")
                    .write_to(&mut out, image::ImageFormat::OpenExr)
            }
        };
        res.map_err(|e| format!("cannot encode the image: {e}"))?;
        Ok(out.into_inner())
    }

    /// Writes the image whole (see [`crate::io::output`]: a temporary beside a regular file,
    /// renamed into place; straight to a device, a FIFO or standard output).
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let fmt = Format::from_path(path)
            .ok_or_else(|| format!("{}: unknown image type (use .png or .exr)", path.display()))?;
        let bytes = self
            .encode(fmt)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        crate::io::output::write_with(path, |w| w.write_all(&bytes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_curve_endpoints_and_midtone() {
        assert_eq!(srgb8(0.0), 0);
        assert_eq!(srgb8(1.0), 255);
        assert_eq!(srgb8(2.0), 255);
        assert_eq!(srgb8(f32::NAN), 0);
        assert_eq!(srgb8(0.2159), 128); // 0.2159 linear ≈ 50 % sRGB
    }

    /// The step search gives `srgb8` on every 64th float of [0, 1], within 64 ulps of every
    /// step, and on the values outside [0, 1].
    #[test]
    fn srgb8_fast_is_srgb8() {
        let one = 1.0f32.to_bits();
        let check = |b: u32| {
            let x = f32::from_bits(b);
            assert_eq!(srgb8_fast(x), srgb8(x), "{x:e}");
        };
        (0..=one).step_by(64).for_each(check);
        for &t in srgb8_steps() {
            let b = t.to_bits();
            (b.saturating_sub(64)..=(b + 64).min(one)).for_each(check);
        }
        for x in [
            -0.0,
            -1.0,
            1.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MAX,
        ] {
            assert_eq!(srgb8_fast(x), srgb8(x), "{x}");
        }
        assert!(srgb8_steps().windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn png_and_exr_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut f = Film::new(3, 2);
        f.pixels[1] = Vec3::new(1.0, 0.5, 0.25);
        let png = dir.path().join("a.png");
        f.save(&png).unwrap();
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.get_pixel(1, 0).0, [255, srgb8(0.5), srgb8(0.25)]);
        let exr = dir.path().join("a.exr");
        f.save(&exr).unwrap();
        let img = image::open(&exr).unwrap().to_rgb32f();
        assert_eq!(img.get_pixel(1, 0).0, [1.0, 0.5, 0.25]);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            2,
            "no temporary file left"
        );
        assert!(f.save(&dir.path().join("a.jpg")).is_err());
    }
}
