//! Same seed → same bytes, for worlds, layouts and episode splits.

use aeronav_world::episode::{generate_split, Split, SplitOptions};
use aeronav_world::{World, WorldConfig};
use sha2::{Digest, Sha256};

fn sha(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn heights(w: &World) -> Vec<u8> {
    w.height.data.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[test]
fn a_world_is_a_function_of_its_seed() {
    let cfg = WorldConfig::default();
    let a = World::generate(11, &cfg).unwrap();
    let b = World::generate(11, &cfg).unwrap();
    assert_eq!(sha(&a.ortho.data), sha(&b.ortho.data));
    assert_eq!(sha(&heights(&a)), sha(&heights(&b)));
    assert_eq!(a.layout.landmarks, b.layout.landmarks);
    assert_eq!(a.layout.objects, b.layout.objects);
    let c = World::generate(12, &cfg).unwrap();
    assert_ne!(
        sha(&a.ortho.data),
        sha(&c.ortho.data),
        "different seeds give different worlds"
    );
    // ≥ 1 km at ≤ 0.5 m/px.
    assert!(a.ortho.width >= 2000 && a.ortho.height >= 2000);
    assert_eq!(
        a.ortho.data.len(),
        3 * a.ortho.width as usize * a.ortho.height as usize
    );
}

#[test]
fn a_split_is_a_function_of_its_name_and_options() {
    let opts = SplitOptions::default();
    let a = generate_split(Split::ValUnseen, 12, &opts).unwrap();
    let b = generate_split(Split::ValUnseen, 12, &opts).unwrap();
    let ja = serde_json::to_string(&a).unwrap();
    assert_eq!(
        sha(ja.as_bytes()),
        sha(serde_json::to_string(&b).unwrap().as_bytes())
    );
    let other = generate_split(
        Split::ValUnseen,
        12,
        &SplitOptions {
            seed: 1,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_ne!(ja, serde_json::to_string(&other).unwrap());
    // A prefix of a longer run is the shorter run (episodes do not depend on n
    // beyond the per-world budget).
    let longer = generate_split(Split::ValUnseen, 20, &opts).unwrap();
    assert_eq!(&longer[..12], &a[..]);
}
