//! Checking the backends against the exact answer: exact ray–triangle arithmetic
//! ([`exact`]), the exact referee and its verdicts ([`referee`]) over a tree of its own
//! ([`boxes`]), and the agreement figures over whole ray sets that `packtrace check`
//! prints and the agreement tests assert ([`agreement`]).

pub mod agreement;
pub mod boxes;
pub mod direct;
pub mod exact;
pub mod referee;
