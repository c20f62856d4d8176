//! Tests of `bench/mod.rs`.
use super::*;

#[test]
fn spread_is_the_median_and_the_extremes() {
    let s = Spread::of(&[3.0, 1.0, 2.0]);
    assert_eq!((s.median, s.min, s.max), (2.0, 1.0, 3.0));
    let s = Spread::of(&[4.0, 1.0, 2.0, 10.0]);
    assert_eq!((s.median, s.min, s.max), (3.0, 1.0, 10.0));
    assert_eq!(Spread::of(&[]).median, 0.0);
}

#[test]
fn targets_take_the_fastest_of_each_side() {
    let row = |backend, path, query, rate| Row {
        backend,
        path,
        order: "given",
        flags: if backend == "native" { "-" } else { "robust" },
        query,
        threads: 1,
        mrays_per_s: rate,
        spread: Spread::default(),
        samples: vec![rate],
        seconds: 1.0,
        sort_seconds: 0.0,
    };
    let rows = vec![
        row("native", "single", "auto", 5.0),
        row("native", "packets", "auto", 8.0),
        row("embree", "packets", "coherent", 20.0),
        row("embree", "packets", "incoherent", 10.0),
        row("embree", "single", "incoherent", 12.0),
    ];
    let t = target_for(&rows).unwrap();
    assert_eq!(t.ratio, 0.4);
    assert_eq!(t.native, "native packets given");
    assert!(t.embree.contains("coherent") && !t.embree.contains("incoherent"));
    assert_eq!(t.required, None);
    assert_eq!(coherent_speedup(&rows), Some(2.0));
}
