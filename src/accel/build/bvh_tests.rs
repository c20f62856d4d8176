//! Tests of `accel/build/bvh.rs`.
use super::*;
use crate::accel::build::blocks::BLOCK;
use crate::accel::build::collapse::*;
use crate::accel::build::nodes::*;
use glam::Vec3A;
use obvhs::bvh2::builder::build_bvh2_from_tris;
use obvhs::triangle::Triangle;

#[test]
fn zero_area_triangles_are_told_exactly_and_left_out() {
    let v = Vec3::new;
    // Collinear (exactly: dyadic steps), a repeated vertex, a point: zero area. A sliver
    // one ulp off its line: area.
    let a = v(3.0, -1.0, 7.0);
    let d = v(0.375, 1.25, -2.5);
    let zero = [[a, a + d, a + d * 4.0], [a, a, v(1.0, 2.0, 3.0)], [a, a, a]];
    for t in &zero {
        assert!(!has_area(t), "{t:?}");
    }
    let off = v(
        f32::from_bits((a.x + d.x * 4.0).to_bits() + 1),
        (a + d * 4.0).y,
        (a + d * 4.0).z,
    );
    assert!(has_area(&[a, a + d, off]));
    assert!(has_area(&[
        v(0.0, 0.0, 0.0),
        v(1.0, 0.0, 0.0),
        v(0.0, 1.0, 0.0)
    ]));
    let mut tris = zero.to_vec();
    tris.push([v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 1.0, 0.0)]);
    let b = Bvh::build(&tris, BuildQuality::default()).unwrap();
    assert_eq!(
        b.tris.len(),
        1,
        "only the triangle with area is in the tree"
    );
    assert_eq!(b.tris.prim[0], 3, "and it keeps its input index");
}

fn soup(n: usize) -> Vec<[Vec3; 3]> {
    let mut r = crate::math::rng::SplitMix(3);
    (0..n)
        .map(|_| {
            let c = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 10.0;
            let mut p = || c + Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 0.3;
            [p(), p(), p()]
        })
        .collect()
}

#[test]
fn nodes_and_blocks_lie_in_depth_first_order() {
    let tris = soup(3000);
    let bvh = Bvh::build(&tris, BuildQuality::default()).unwrap();
    // Left-first preorder: each sibling pair sits right after the previous one, and the
    // leaves take blocks 0, 1, 2, ... in the same order.
    let (mut pairs, mut leaves) = (Vec::new(), Vec::new());
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let n = bvh.nodes[i];
        if n.is_leaf() {
            leaves.push(n.first as usize);
        } else {
            pairs.push(n.first as usize);
            stack.push(n.first as usize + 1);
            stack.push(n.first as usize);
        }
    }
    assert!(pairs.len() > 100);
    assert!(pairs.iter().enumerate().all(|(k, &f)| f == 2 + 2 * k));
    assert!(leaves.iter().enumerate().all(|(k, &f)| f == k * BLOCK));
}

/// The phases are disjoint stretches of the build, so they sum to at most its wall
/// time; each preset's pipeline fills the phases it runs and leaves the others zero.
#[test]
fn build_phases_partition_the_build_time() {
    let tris = soup(20_000);
    for quality in [BuildQuality::Fast, BuildQuality::Medium, BuildQuality::High] {
        let b = Bvh::build(&tris, quality).unwrap();
        let p = b.phases;
        assert!(
            p.total() <= b.build_time,
            "{quality:?}: {p:?} > {:?}",
            b.build_time
        );
        assert!(
            p.ploc > Duration::ZERO && p.blocks > Duration::ZERO,
            "{p:?}"
        );
        assert_eq!(p.wide, Duration::ZERO, "a bare Bvh has no wide tree");
        let ours = quality.collapse_cost().is_some();
        assert_eq!(p.leaf_collapse > Duration::ZERO, ours, "{quality:?}: {p:?}");
        assert_eq!(p.reinsertion > Duration::ZERO, ours, "{quality:?}: {p:?}");
    }
    // A build cut into parts sums its parts' phases.
    let cut = Bvh::build_in_parts(&tris, BuildQuality::Fast, 4096).unwrap();
    assert!(cut.phases.total() <= cut.build_time, "{:?}", cut.phases);
    let names: Vec<&str> = cut.phases.seconds().iter().map(|(k, _)| *k).collect();
    assert_eq!(
        names,
        [
            "filter",
            "ploc",
            "reinsertion",
            "leaf_collapse",
            "layout",
            "blocks",
            "wide"
        ]
    );
    assert!(cut.phases.line().starts_with("build phases: filter "));
    // The memory record: every phase that ran saw the peak, which never falls, and the
    // phases' rises add up to the build's whole rise of it.
    let m = &cut.phases;
    assert!(m.peak_start > 0, "/proc gives the peak on Linux");
    for (k, &(name, _)) in m.seconds().iter().enumerate().take(6) {
        assert!(m.peak_after[k] >= m.peak_start, "{name}: {m:?}");
    }
    assert_eq!(m.peak_after[6], 0, "a bare Bvh has no wide phase");
    let rise: u64 = m.peak_growth().iter().map(|&(_, b)| b).sum();
    assert_eq!(rise, m.peak() - m.peak_start);
    assert!(m
        .memory_line()
        .starts_with("build memory (peak resident, MB): "));
    assert_eq!(m.memory_json()["growth_mb"].as_object().unwrap().len(), 7);
}

/// PLOC from leaves written straight from the triangles ([`ploc`]) builds obvhs' own tree
/// from a slice of boxes (`build_with_bvh`), node for node, at every search distance.
#[test]
fn direct_leaves_give_obvhs_ploc_tree() {
    use crate::accel::build::obvhs_tree::{ploc, PartBuffers};
    use obvhs::{aabb::Aabb, bvh2::Bvh2, ploc::PlocBuilder, ploc::PlocSearchDistance};
    let tris = soup(5_000);
    // A part's triangles: a subset, out of order.
    let keep: Vec<u32> = (0..tris.len() as u32).rev().step_by(2).collect();
    let boxes: Vec<Aabb> = keep
        .iter()
        .map(|&i| Aabb::from_points(&tris[i as usize].map(Vec3A::from)))
        .collect();
    let mut buf = PartBuffers::for_parts(keep.len());
    for d in [1, 2, 6, 14, 24, 32] {
        let p = obvhs::BvhBuildParams {
            ploc_search_distance: PlocSearchDistance::from(d),
            ..BuildQuality::Fast.params()
        };
        ploc(&tris, &keep, &p, &mut buf);
        let mut theirs = Bvh2::default();
        PlocBuilder::new().build_with_bvh(
            &mut theirs,
            p.ploc_search_distance,
            &boxes,
            (0..keep.len() as u32).collect(),
            p.sort_precision,
            p.search_depth_threshold,
        );
        assert!(theirs.nodes.len() == 2 * keep.len() - 1, "distance {d}");
        let fields = |b: &Bvh2| -> Vec<(Aabb, u32, u32)> {
            b.nodes
                .iter()
                .map(|n| (*n.aabb(), n.prim_count, n.first_index))
                .collect()
        };
        assert_eq!(fields(&buf.tree), fields(&theirs), "distance {d}");
        assert_eq!(
            buf.tree.primitive_indices, theirs.primitive_indices,
            "distance {d}"
        );
    }
}

/// Our one-pass leaf collapse gives the tree obvhs' own collapser gives: the same
/// leaves (as sets of triangles) and the same number of inner nodes.
#[test]
fn leaf_collapse_matches_obvhs() {
    let tris = soup(20_000);
    let keep: Vec<u32> = (0..tris.len() as u32).collect();
    for quality in [BuildQuality::Fast, BuildQuality::Medium] {
        let cost = quality.collapse_cost().unwrap();
        let (ours, order) = collapse_leaves(
            &obvhs_tree(&tris, &keep, quality, &mut BuildPhases::default()),
            &keep,
            cost,
        );
        let input: Vec<Triangle> = tris
            .iter()
            .map(|t| {
                let [v0, v1, v2] = t.map(Vec3A::from);
                Triangle { v0, v1, v2 }
            })
            .collect();
        let mut core = Duration::ZERO;
        let theirs = build_bvh2_from_tris(&input, quality.params(), &mut core);
        let leaves = |nodes: Vec<(u32, u32)>, idx: &dyn Fn(u32) -> u32| {
            let mut l: Vec<Vec<u32>> = nodes
                .iter()
                .map(|&(f, c)| {
                    let mut v: Vec<u32> = (f..f + c).map(idx).collect();
                    v.sort_unstable();
                    v
                })
                .collect();
            l.sort_unstable();
            l
        };
        let ours_l: Vec<(u32, u32)> = ours
            .iter()
            .filter(|n| n.is_leaf())
            .map(|n| (n.first, n.count))
            .collect();
        let theirs_l: Vec<(u32, u32)> = theirs
            .nodes
            .iter()
            .filter(|n| n.is_leaf())
            .map(|n| (n.first_index, n.prim_count))
            .collect();
        assert!(ours_l.len() > 2000, "{} leaves", ours_l.len());
        assert_eq!(ours.len(), theirs.nodes.len(), "{quality:?}");
        assert_eq!(
            leaves(ours_l, &|r| order[r as usize]),
            leaves(theirs_l, &|r| theirs.primitive_indices[r as usize]),
            "{quality:?}"
        );
    }
}

/// The cut collapse gives the tree of one walk over the whole tree, node for node and
/// row for row, wherever the cut lies (at the root, through leaves, below the tree).
#[test]
fn collapse_cut_gives_the_one_walk_tree() {
    let tris = soup(20_000);
    let keep: Vec<u32> = (0..tris.len() as u32).rev().collect();
    let cost = BuildQuality::Fast.collapse_cost().unwrap();
    let tree = obvhs_tree(
        &tris,
        &keep,
        BuildQuality::Fast,
        &mut BuildPhases::default(),
    );
    let flat = |(nodes, order): (Vec<Node>, Vec<u32>)| {
        let n: Vec<_> = nodes
            .iter()
            .map(|n| (n.min, n.max, n.first, n.count))
            .collect();
        (n, order)
    };
    let one = flat(collapse_cut(&tree, &keep, cost, 0));
    assert!(one.0.len() > 2000 && one.1.len() == keep.len());
    for depth in [1, 3, CUT_DEPTH, 12, 64] {
        assert!(cut_roots(&tree, depth).len() > 1);
        assert!(
            one == flat(collapse_cut(&tree, &keep, cost, depth)),
            "cut at {depth}"
        );
    }
}

#[test]
fn every_triangle_is_in_exactly_one_leaf_inside_its_box() {
    let tris = soup(3000);
    let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
    let mut seen = vec![0u32; tris.len()];
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let n = bvh.nodes[i];
        if n.is_leaf() {
            for r in n.first..n.first + n.count {
                let id = bvh.tris.prim[r as usize] as usize;
                seen[id] += 1;
                for p in tris[id] {
                    for a in 0..3 {
                        assert!(n.min[a] <= p[a] && p[a] <= n.max[a]);
                    }
                }
            }
        } else {
            stack.push(n.first as usize);
            stack.push(n.first as usize + 1);
        }
    }
    assert!(seen.iter().all(|&c| c == 1));
    let sah = bvh.sah_cost();
    assert!(sah.is_finite() && sah >= 1.0, "SAH cost {sah}");
    assert!(bvh.depth < 64, "depth {}", bvh.depth);
}

/// A build cut into parts is a valid tree over every triangle, and finds exactly the
/// nearest t of the one-part build on every ray (the nearest t of a ray over a set of
/// triangles does not depend on the tree), with a floor-sized triangle among them.
#[test]
fn a_build_in_parts_finds_the_hits_of_one_part() {
    let mut tris = soup(6000);
    tris.push([
        Vec3::new(-50.0, -1.0, -50.0),
        Vec3::new(60.0, -1.0, -50.0),
        Vec3::new(0.0, -1.0, 60.0),
    ]);
    let whole = Bvh::build_in_parts(&tris, BuildQuality::Fast, usize::MAX).unwrap();
    let parts = Bvh::build_in_parts(&tris, BuildQuality::Fast, 700).unwrap();
    let mut seen = vec![0u32; tris.len()];
    let mut stack = vec![0usize];
    while let Some(i) = stack.pop() {
        let n = parts.nodes[i];
        let inside = |c: &Node| (0..3).all(|a| n.min[a] <= c.min[a] && c.max[a] <= n.max[a]);
        if n.is_leaf() {
            for r in n.first..n.first + n.count {
                let id = parts.tris.prim[r as usize] as usize;
                seen[id] += 1;
            }
        } else {
            for c in [n.first as usize, n.first as usize + 1] {
                assert!(inside(&parts.nodes[c]), "node {c} outside its parent {i}");
                stack.push(c);
            }
        }
    }
    assert!(seen.iter().all(|&c| c == 1));
    assert!(
        parts.depth > whole.depth.min(4),
        "depths {} {}",
        parts.depth,
        whole.depth
    );
    let (a, b) = (
        crate::accel::NativeIntersector::from_bvh(whole, tris.len()),
        crate::accel::NativeIntersector::from_bvh(parts, tris.len()),
    );
    let mut r = crate::math::rng::SplitMix(9);
    let mut hits = 0;
    for _ in 0..4000 {
        let o = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * 30.0 - Vec3::splat(10.0);
        let d = Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) - Vec3::splat(0.5);
        let ray = crate::accel::Ray::new(o, d, 0.0, f32::INFINITY);
        use crate::accel::Intersector;
        let (x, y) = (a.intersect1(&ray), b.intersect1(&ray));
        assert_eq!(x.t.to_bits(), y.t.to_bits(), "{ray:?}");
        hits += (x.prim >= 0) as usize;
    }
    assert!(hits > 1000, "{hits} hits");
}

#[test]
fn sibling_pairs_share_a_cache_line() {
    for tris in [soup(3000), soup(1)] {
        let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
        assert_eq!(bvh.nodes.as_ptr() as usize % 64, 0);
        assert!(!bvh.nodes[0].is_leaf() || bvh.nodes.len() <= 2);
        for n in bvh.nodes.iter().filter(|n| !n.is_leaf() && n.first != 0) {
            assert_eq!(n.first % 2, 0, "pair at an odd index");
        }
    }
}

/// The parallel PLOC build gives the same tree whatever the thread count, so renders
/// are bit-identical on any machine.
#[test]
fn build_is_deterministic_across_thread_counts() {
    let tris = soup(20_000);
    // Whole, and cut into parts of at most 3000 (8 parts, built side by side on 2 and 3
    // threads, one after another on 1).
    for part in [MAX_PART, 3000] {
        let build = |t: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| Bvh::build_in_parts(&tris, BuildQuality::Medium, part).unwrap())
        };
        let (a, b, c) = (build(1), build(2), build(3));
        same_tree(&a, &[&b, &c]);
    }
}

/// Asserts the trees `others` are `a`, node for node and row for row.
fn same_tree(a: &Bvh, others: &[&Bvh]) {
    for o in others {
        assert_eq!(a.tris.prim, o.tris.prim);
        assert_eq!(a.nodes.len(), o.nodes.len());
        assert!(a
            .nodes
            .iter()
            .zip(o.nodes.iter())
            .all(|(x, y)| x.min == y.min
                && x.max == y.max
                && x.first == y.first
                && x.count == y.count));
    }
}

/// `laid_out` of a tree whose sibling pairs are shuffled in memory gives back the
/// build's own layout node for node, its leaves numbered as the build numbered them;
/// past `MAX_DEPTH` levels it stops with the depth.
#[test]
fn laid_out_restores_the_depth_first_layout_of_any_pair_order() {
    let bvh = Bvh::build(&soup(3000), BuildQuality::Fast).unwrap();
    let flat: Vec<Node> = bvh.nodes.to_vec();
    // Pairs from index 2 on, moved to a pseudo-random order (the pad stays at 1).
    let pairs = (flat.len() - 2) / 2;
    let mut perm: Vec<usize> = (0..pairs).collect();
    let mut r = crate::math::rng::SplitMix(77);
    for i in (1..pairs).rev() {
        perm.swap(i, (r.next_f32() * (i + 1) as f32) as usize % (i + 1));
    }
    let at = |old: u32| (2 + 2 * perm[(old as usize - 2) / 2]) as u32 + (old % 2);
    let mut shuffled = flat.clone();
    for (old, n) in flat.iter().enumerate().skip(2) {
        shuffled[at(old as u32) as usize] = *n;
    }
    for n in shuffled.iter_mut().filter(|n| !n.is_leaf()) {
        if n.first >= 2 {
            n.first = at(n.first);
        }
    }
    assert_ne!(
        shuffled.iter().map(|n| n.first).collect::<Vec<_>>(),
        flat.iter().map(|n| n.first).collect::<Vec<_>>()
    );
    let (nodes, leaves, depth) = laid_out(&shuffled).unwrap();
    assert_eq!(depth, bvh.depth);
    assert_eq!(nodes.len(), flat.len());
    let key = |n: &Node| {
        (
            n.min.map(f32::to_bits),
            n.max.map(f32::to_bits),
            n.first,
            n.count,
        )
    };
    for (i, (a, b)) in nodes.iter().zip(&flat).enumerate().filter(|&(i, _)| i != 1) {
        assert_eq!(key(a), key(b), "node {i}");
    }
    for (k, &(first, count)) in leaves.iter().enumerate() {
        assert_eq!(first as usize, k * BLOCK, "leaf {k}");
        assert!((1..=BLOCK as u32).contains(&count));
    }
    // A chain one level deeper than the walks allow.
    let chain: Vec<Node> = (0..2 * MAX_DEPTH + 1)
        .map(|i| Node {
            min: [0.0; 3],
            max: [1.0; 3],
            first: if i % 2 == 0 && i + 2 < 2 * MAX_DEPTH + 1 {
                i as u32 + 1
            } else {
                0
            },
            count: if i % 2 == 0 && i + 2 < 2 * MAX_DEPTH + 1 {
                0
            } else {
                1
            },
        })
        .collect();
    assert_eq!(laid_out(&chain).err(), Some(MAX_DEPTH + 1));
}

#[test]
fn non_finite_and_degenerate_triangles_do_not_break_the_build() {
    let mut tris = soup(100);
    tris.push([Vec3::splat(f32::NAN), Vec3::ZERO, Vec3::ONE]);
    tris.push([Vec3::ONE; 3]);
    tris.extend(std::iter::repeat_n([Vec3::ZERO, Vec3::X, Vec3::Y], 500));
    let bvh = Bvh::build(&tris, BuildQuality::Medium).unwrap();
    // The NaN triangle and the point are left out; the 500 coincident copies stay.
    assert_eq!(bvh.tris.len(), tris.len() - 2);
    assert!(!bvh.tris.prim.contains(&100) && !bvh.tris.prim.contains(&101));
}
