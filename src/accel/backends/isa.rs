//! Which instruction set each backend runs: the one this build of the native kernels was
//! compiled for, and the highest one an Embree device is allowed (its config's `max_isa`),
//! so that one AVX-512 machine can measure both ISAs side by side (`bench --embree-isa`).

use crate::math::lanes::LANES;

/// The highest ISA an Embree device may use, by the names Embree's config parser takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum EmbreeIsa {
    Sse2,
    Sse42,
    Avx,
    Avx2,
    Avx512,
}

impl EmbreeIsa {
    /// Every ISA, lowest first.
    pub const ALL: [EmbreeIsa; 5] = [
        EmbreeIsa::Sse2,
        EmbreeIsa::Sse42,
        EmbreeIsa::Avx,
        EmbreeIsa::Avx2,
        EmbreeIsa::Avx512,
    ];

    /// The name Embree's config string takes (`max_isa=avx2`).
    pub fn name(self) -> &'static str {
        match self {
            EmbreeIsa::Sse2 => "sse2",
            EmbreeIsa::Sse42 => "sse4.2",
            EmbreeIsa::Avx => "avx",
            EmbreeIsa::Avx2 => "avx2",
            EmbreeIsa::Avx512 => "avx512",
        }
    }
}

impl std::str::FromStr for EmbreeIsa {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|i| i.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|i| i.name()).collect();
                format!("{s:?} is not an Embree ISA (one of {})", names.join(", "))
            })
    }
}

/// What `rtcNewDevice` is told: build threads (None: all cores) and the highest ISA (None:
/// the best this CPU has).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DeviceConfig {
    pub threads: Option<usize>,
    pub max_isa: Option<EmbreeIsa>,
}

impl std::fmt::Display for DeviceConfig {
    /// Embree's config string: `threads=N,max_isa=ISA`, each part left out when unset.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = Vec::new();
        if let Some(t) = self.threads {
            parts.push(format!("threads={t}"));
        }
        if let Some(i) = self.max_isa {
            parts.push(format!("max_isa={}", i.name()));
        }
        f.write_str(&parts.join(","))
    }
}

/// The ISA the native kernels were compiled for (`-C target-cpu`), by the same names, and
/// their lane width: AVX-512 gives 16-lane packets, AVX2 and below 8.
pub fn native_isa() -> (&'static str, usize) {
    let isa = if cfg!(target_feature = "avx512f") {
        "avx512"
    } else if cfg!(target_feature = "avx2") {
        "avx2"
    } else if cfg!(target_feature = "avx") {
        "avx"
    } else if cfg!(target_feature = "sse4.2") {
        "sse4.2"
    } else {
        "sse2"
    };
    (isa, LANES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_strings_are_embrees() {
        let c = DeviceConfig {
            threads: Some(1),
            max_isa: Some(EmbreeIsa::Avx2),
        };
        assert_eq!(c.to_string(), "threads=1,max_isa=avx2");
        assert_eq!(DeviceConfig::default().to_string(), "");
        assert_eq!("SSE4.2".parse::<EmbreeIsa>(), Ok(EmbreeIsa::Sse42));
        let e = "avx10".parse::<EmbreeIsa>().unwrap_err();
        assert!(e.contains("avx2, avx512"), "{e}");
    }

    #[test]
    fn native_isa_matches_the_lane_width() {
        let (isa, lanes) = native_isa();
        assert_eq!(lanes, if isa == "avx512" { 16 } else { 8 });
    }
}
