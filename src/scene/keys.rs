//! "Unknown keys are errors", per object type: which type-specific keys each object type
//! takes, which keys exclude each other, and where in the text a key stands.

use super::raw::{Kind, RawObject};

/// The type-specific keys each object type takes (every type also takes `name`,
/// `material`, `translate`, `rotate`, `scale` and `normals`).
fn keys_of(kind: Kind) -> &'static [&'static str] {
    match kind {
        Kind::Bezier => &[
            "file",
            "patches",
            "steps",
            "flatness",
            "max_steps",
            "refine",
            "direct",
        ],
        Kind::Mesh => &["file"],
        Kind::Sphere => &["center", "radius", "rings", "segments"],
        Kind::Plane => &["size", "steps"],
        Kind::Quad => &["points", "steps"],
    }
}

/// "Unknown keys are errors" per object type, and keys that would be silently ignored
/// together: `steps` with `flatness` (one tessellation or the other), `max_steps` without
/// `flatness` (it caps adaptive grids only).
pub(super) fn check_keys(o: &RawObject) -> Result<(), String> {
    let allowed = keys_of(o.kind());
    let kind = format!("{:?}", o.kind()).to_lowercase();
    let keys = o.type_keys();
    for &k in &keys {
        if !allowed.contains(&k) {
            return Err(format!(
                "a {kind} object has no key `{k}` (its own keys: {}; and name, material, translate, rotate, scale, normals)",
                allowed.join(", ")
            ));
        }
    }
    let has = |k: &str| keys.contains(&k);
    if o.kind() == Kind::Bezier {
        if has("steps") && has("flatness") {
            return Err("`steps` (a uniform grid) and `flatness` (an adaptive one) exclude each other: give one".into());
        }
        if has("max_steps") && !has("flatness") {
            return Err(
                "`max_steps` caps adaptive grids only: give `flatness` too, or drop it".into(),
            );
        }
    }
    Ok(())
}

/// The position of `key = ` in the object's text from `at`, for error messages; `at` when
/// it cannot be found.
pub(super) fn key_position(text: &str, at: usize, key: &str) -> usize {
    let rest = &text[at.min(text.len())..];
    let end = rest.find("[[").filter(|&e| e > 0).unwrap_or(rest.len());
    rest[..end]
        .match_indices(key)
        .find(|(i, _)| {
            let before = rest[..*i].chars().next_back();
            let after = rest[i + key.len()..].trim_start().starts_with('=');
            matches!(
                before,
                None | Some('\n') | Some(' ') | Some('\t') | Some('{') | Some(',')
            ) && after
        })
        .map_or(at, |(i, _)| at + i)
}
