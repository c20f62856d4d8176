//! Embree 4 backend (feature "embree").
