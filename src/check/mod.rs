//! Checking one backend against another: agreement statistics over the same rays
//! ([`agreement`]), as `packtrace check` and the agreement tests report them, and an
//! independent f64 referee that says which side is right where they disagree ([`arbiter`]).

pub mod agreement;
pub mod arbiter;
