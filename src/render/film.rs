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
        self.pixels
            .iter()
            .flat_map(|p| [srgb8(p.x), srgb8(p.y), srgb8(p.z)])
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
