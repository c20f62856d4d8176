//! The scene file's schema as serde reads it: every table and key of the TOML format,
//! each number range-checked as it is read (a finite f32, a value in a range, a count).
//! Unknown keys are refused here for the fixed tables and in [`super::keys`] per object
//! type.

use super::TextureKind;
use crate::geometry::mesh::NormalMode;
use glam::Vec3;
use serde::de::{Deserializer, Error as _};
use serde::Deserialize;
use std::collections::BTreeMap;
use toml::Spanned;

/// Largest image side.
pub const MAX_SIDE: u32 = 16384;
pub const MAX_SPP: u32 = 4096;
pub const MAX_DEPTH: u32 = 64;
pub const MAX_STEPS: u32 = 1024;

/// A finite `f32`.
#[derive(Clone, Copy, Debug)]
pub(super) struct F(pub(super) f32);
impl<'de> Deserialize<'de> for F {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = f64::deserialize(d)?;
        if !v.is_finite() || v.abs() > f32::MAX as f64 {
            return Err(D::Error::custom(format!("{v} is not a finite number")));
        }
        Ok(F(v as f32))
    }
}

/// A finite `f32` in `[LO, HI]` (bounds given as thousandths so they can be const generics).
#[derive(Clone, Copy, Debug)]
pub(super) struct R<const LO: i64, const HI: i64>(pub(super) f32);
impl<'de, const LO: i64, const HI: i64> Deserialize<'de> for R<LO, HI> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let F(v) = F::deserialize(d)?;
        let (lo, hi) = (LO as f32 / 1000.0, HI as f32 / 1000.0);
        if v < lo || v > hi {
            return Err(D::Error::custom(format!(
                "{v} is out of range: expected {lo} to {hi}"
            )));
        }
        Ok(R(v))
    }
}

/// An integer in `[LO, HI]`.
#[derive(Clone, Copy, Debug)]
pub(super) struct N<const LO: u32, const HI: u32>(pub(super) u32);
impl<'de, const LO: u32, const HI: u32> Deserialize<'de> for N<LO, HI> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = i64::deserialize(d)?;
        if v < LO as i64 || v > HI as i64 {
            return Err(D::Error::custom(format!(
                "{v} is out of range: expected {LO} to {HI}"
            )));
        }
        Ok(N(v as u32))
    }
}

/// A finite `f32` greater than zero.
#[derive(Clone, Copy, Debug)]
pub(super) struct Pos(pub(super) f32);
impl<'de> Deserialize<'de> for Pos {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let F(v) = F::deserialize(d)?;
        if v <= 0.0 {
            return Err(D::Error::custom(format!(
                "{v} is out of range: expected a number greater than 0"
            )));
        }
        Ok(Pos(v))
    }
}

pub(super) type V3 = [F; 3];
pub(super) fn v3(a: V3) -> Vec3 {
    Vec3::new(a[0].0, a[1].0, a[2].0)
}
pub(super) type Unit = R<0, 1000>;
pub(super) type NonNeg = R<0, 1_000_000_000>;
pub(super) type Color = [NonNeg; 3];
pub(super) fn col(a: Color) -> Vec3 {
    Vec3::new(a[0].0, a[1].0, a[2].0)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawScene {
    pub(super) camera: RawCamera,
    #[serde(default)]
    pub(super) image: RawImage,
    #[serde(default)]
    pub(super) world: RawWorld,
    #[serde(default)]
    pub(super) lights: Vec<RawLight>,
    #[serde(default)]
    pub(super) materials: BTreeMap<String, RawMaterial>,
    #[serde(default)]
    pub(super) objects: Vec<Spanned<RawObject>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCamera {
    pub(super) position: V3,
    pub(super) look_at: V3,
    #[serde(default = "up")]
    pub(super) up: V3,
    #[serde(default = "fov")]
    pub(super) fov: R<1000, 179_000>,
}
pub(super) fn up() -> V3 {
    [F(0.0), F(1.0), F(0.0)]
}
pub(super) fn fov() -> R<1000, 179_000> {
    R(40.0)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawImage {
    pub(super) width: N<1, MAX_SIDE>,
    pub(super) height: N<1, MAX_SIDE>,
    pub(super) spp: N<1, MAX_SPP>,
    pub(super) max_depth: N<0, MAX_DEPTH>,
    pub(super) min_weight: Unit,
}
impl Default for RawImage {
    fn default() -> Self {
        Self {
            width: N(640),
            height: N(480),
            spp: N(1),
            max_depth: N(5),
            min_weight: R(0.01),
        }
    }
}
#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawWorld {
    pub(super) background: Color,
    pub(super) ambient: Color,
}
pub(super) fn bg() -> Color {
    [R(0.05), R(0.05), R(0.08)]
}
pub(super) fn amb() -> Color {
    [R(0.1), R(0.1), R(0.1)]
}
impl Default for RawWorld {
    fn default() -> Self {
        Self {
            background: bg(),
            ambient: amb(),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLight {
    pub(super) position: V3,
    #[serde(default = "white")]
    pub(super) color: Color,
    #[serde(default = "one")]
    pub(super) intensity: NonNeg,
}
pub(super) fn white() -> Color {
    [R(1.0), R(1.0), R(1.0)]
}
pub(super) fn one() -> NonNeg {
    R(1.0)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawMaterial {
    pub(super) color: Option<Color>,
    pub(super) ambient: Option<NonNeg>,
    pub(super) diffuse: Option<NonNeg>,
    pub(super) specular: Option<NonNeg>,
    pub(super) shininess: Option<R<0, 100_000_000>>,
    pub(super) reflection: Option<Unit>,
    pub(super) transmission: Option<Unit>,
    pub(super) ior: Option<R<1, 10_000>>,
    #[serde(default)]
    pub(super) fresnel: bool,
    pub(super) texture: Option<RawTexture>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTexture {
    pub(super) kind: TextureKind,
    #[serde(default = "one")]
    pub(super) scale: NonNeg,
    pub(super) colors: [Color; 2],
    #[serde(default = "turb")]
    pub(super) turbulence: NonNeg,
    #[serde(default = "oct")]
    pub(super) octaves: N<1, 12>,
}
pub(super) fn turb() -> NonNeg {
    R(1.0)
}
pub(super) fn oct() -> N<1, 12> {
    N(5)
}

#[derive(Deserialize)]
#[serde(untagged)]
pub(super) enum Scale {
    Uniform(F),
    Axes(V3),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum Kind {
    Bezier,
    Mesh,
    Sphere,
    Plane,
    Quad,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawObject {
    #[serde(rename = "type")]
    pub(super) kind: Kind,
    pub(super) name: Option<String>,
    pub(super) material: Option<Spanned<String>>,
    pub(super) translate: Option<V3>,
    /// Degrees about x, then y, then z.
    pub(super) rotate: Option<V3>,
    pub(super) scale: Option<Spanned<Scale>>,
    pub(super) normals: Option<NormalMode>,
    // bezier / mesh
    pub(super) file: Option<Spanned<String>>,
    pub(super) patches: Option<Vec<Spanned<Vec<V3>>>>,
    pub(super) steps: Option<N<1, MAX_STEPS>>,
    pub(super) flatness: Option<Pos>,
    pub(super) max_steps: Option<N<1, MAX_STEPS>>,
    /// Move hits onto the bicubic surface by Newton steps (bezier only).
    pub(super) refine: Option<bool>,
    /// Trace the patches themselves, not a tessellation (bezier only).
    pub(super) direct: Option<bool>,
    // sphere
    pub(super) center: Option<V3>,
    pub(super) radius: Option<Pos>,
    pub(super) rings: Option<N<2, 4096>>,
    pub(super) segments: Option<N<3, 8192>>,
    // plane / quad
    pub(super) size: Option<Pos>,
    pub(super) points: Option<[V3; 4]>,
}

impl RawObject {
    /// The type-specific keys this object sets, by name.
    pub(super) fn type_keys(&self) -> Vec<&'static str> {
        let set = [
            ("file", self.file.is_some()),
            ("patches", self.patches.is_some()),
            ("steps", self.steps.is_some()),
            ("flatness", self.flatness.is_some()),
            ("max_steps", self.max_steps.is_some()),
            ("refine", self.refine.is_some()),
            ("direct", self.direct.is_some()),
            ("center", self.center.is_some()),
            ("radius", self.radius.is_some()),
            ("rings", self.rings.is_some()),
            ("segments", self.segments.is_some()),
            ("size", self.size.is_some()),
            ("points", self.points.is_some()),
        ];
        set.iter().filter(|(_, s)| *s).map(|(k, _)| *k).collect()
    }
    pub(super) fn kind(&self) -> Kind {
        self.kind
    }
}
