//! Checking one backend against another: agreement statistics over the same rays
//! ([`agreement`]), as `packtrace check` and the agreement tests report them.

pub mod agreement;
