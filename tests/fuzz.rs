//! The parsers and the frame path under generated hostile input: arbitrary bytes and
//! mutations of valid files for the PLY, OBJ, SUMFILE, PNG, manifest and navd.toml
//! readers, arbitrary frames for the estimator. Each must answer with a value or an
//! error, never a panic or a hang. CI runs `FUZZ_CASES` cases a property (default 64);
//! the long run is `FUZZ_CASES=20000 cargo test --release --test fuzz` (docs/navd.md).

mod common;

use bennunet::bundle::Bundle;
use bennunet::estimator::frame::Frame;
use bennunet::estimator::{Estimator, EstimatorConfig, Status};
use bennunet::flight::navd::NavdConfig;
use bennunet::shape::{self, LengthUnit};
use bennunet::sumfile::SumFile;
use proptest::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

fn cases() -> u32 {
    std::env::var("FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(64)
}

fn dir() -> &'static PathBuf {
    static D: OnceLock<PathBuf> = OnceLock::new();
    D.get_or_init(|| common::temp_dir("fuzz"))
}

/// A fresh file name per case (the properties run on several threads).
fn file(ext: &str, bytes: &[u8]) -> PathBuf {
    static N: AtomicUsize = AtomicUsize::new(0);
    let p = dir().join(format!("case{}.{ext}", N.fetch_add(1, Ordering::Relaxed)));
    std::fs::write(&p, bytes).unwrap();
    p
}

const PLY: &str = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 4\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n";
const OBJ: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n";

/// A valid text with some bytes replaced, removed or repeated.
fn mutated(base: &'static str) -> impl Strategy<Value = Vec<u8>> {
    (prop::collection::vec((any::<prop::sample::Index>(), any::<u8>(), 0u8..3), 1..12)).prop_map(move |edits| {
        let mut b = base.as_bytes().to_vec();
        for (at, v, kind) in edits {
            if b.is_empty() {
                break;
            }
            let i = at.index(b.len());
            match kind {
                0 => b[i] = v,
                1 => {
                    b.remove(i);
                }
                _ => {
                    let tail: Vec<u8> = b[i..].iter().take(8).copied().collect();
                    b.splice(i..i, tail);
                }
            }
        }
        b
    })
}

/// The frame of `any_attitude_a_frame_carries_gives_a_finite_pose` gets a pose, so its
/// check of what is taken is not vacuous.
#[test]
fn the_lit_disc_is_posed_with_its_attitude_taken() {
    use bennunet::estimator::AttitudeUse;
    let px = common::lit_disc(0.0);
    for attitude_use in [AttitudeUse::Pole, AttitudeUse::Full] {
        let mut est = Estimator::load(models(), &EstimatorConfig { attitude_use, ..EstimatorConfig::default() }).unwrap();
        let e = est.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(10.0)).with_attitude(Some([0.5, 0.5, -0.5, 0.5])));
        assert!(e.status.has_pose() && e.attitude_used == attitude_use, "{e:?}");
    }
}

fn models() -> &'static Path {
    static M: OnceLock<PathBuf> = OnceLock::new();
    M.get_or_init(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), ..ProptestConfig::default() })]

    #[test]
    fn ply_never_panics(bytes in prop_oneof![prop::collection::vec(any::<u8>(), 0..400), mutated(PLY)]) {
        let _ = shape::load(&file("ply", &bytes), LengthUnit::M);
    }

    #[test]
    fn obj_never_panics(bytes in prop_oneof![prop::collection::vec(any::<u8>(), 0..400), mutated(OBJ)]) {
        let _ = shape::load(&file("obj", &bytes), LengthUnit::M);
    }

    #[test]
    fn sumfile_never_panics(text in prop_oneof![".{0,400}", "[A-Z0-9 .\\-+D\n]{0,600}"]) {
        let _ = SumFile::parse(&text, Path::new("fuzz.SUM"));
    }

    #[test]
    fn png_reader_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..300), keep in 0usize..80) {
        // arbitrary bytes, and a real PNG's first bytes followed by arbitrary ones
        let real = std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("cross/frames/images/test_000000.png")).unwrap();
        let mut b = real[..keep.min(real.len())].to_vec();
        b.extend_from_slice(&bytes);
        let _ = bennunet::imaging::load_words(&file("png", &b));
    }

    #[test]
    fn navd_config_never_panics(text in prop_oneof![".{0,300}", "(\\[services\\]\n|\\[estimator\\]\n|[a-z_]{1,20} = (-?[0-9]{1,12}(\\.[0-9]{0,3})?|\"[a-z/]{0,10}\"|nan|inf)\n){0,12}"]) {
        if let Ok(c) = NavdConfig::load(&file("toml", text.as_bytes())) {
            // what loads is within its stated bounds
            prop_assert!(c.services.max_subscribers <= 16 && c.services.pose_buffer <= 4096);
        }
    }

    #[test]
    fn manifest_never_panics(edit in mutated(include_str!("../models/manifest.toml"))) {
        // the committed manifest mutated, beside the committed files
        static K: AtomicUsize = AtomicUsize::new(0);
        let d = dir().join(format!("bundle{}", K.fetch_add(1, Ordering::Relaxed)));
        std::fs::create_dir_all(&d).unwrap();
        for f in std::fs::read_dir(models()).unwrap().flatten() {
            let _ = std::os::unix::fs::symlink(f.path(), d.join(f.file_name()));
        }
        let _ = std::fs::remove_file(d.join("manifest.toml"));
        std::fs::write(d.join("manifest.toml"), &edit).unwrap();
        if let Ok(b) = Bundle::load(&d) {
            prop_assert!(b.nets.iter().all(|n| n.output_scale.iter().all(|v| v.is_finite())));
        }
    }

    #[test]
    fn frames_of_any_shape_and_content_get_a_status(w in 0u32..300, h in 0u32..300, len_delta in -3i64..3, seed in any::<u64>(), kind in 0u8..4, prior in prop::option::of(-400.0f32..400.0)) {
        thread_local!(static EST: std::cell::RefCell<Estimator> = std::cell::RefCell::new(Estimator::load(models(), &EstimatorConfig::default()).unwrap()));
        let n = ((w as i64 * h as i64) + len_delta).max(0) as usize;
        let mut rng = bennunet::rng::SplitMix64::new(seed);
        let px: Vec<u16> = (0..n).map(|i| match kind {
            0 => rng.below(65536) as u16,
            1 => if (i / 7) % 2 == 0 { 65535 } else { 0 },
            2 => (rng.below(4096)) as u16,
            _ => 0,
        }).collect();
        let e = EST.with(|est| est.borrow_mut().estimate(&Frame::u16(w, h, &px).with_roll_prior(prior)));
        prop_assert!(e.position_m.iter().chain(&e.q_bc).all(|v| v.is_finite()), "{e:?}");
        prop_assert!((0.0..=1.0).contains(&e.confidence));
        if w != h || w == 0 || n != (w * h) as usize {
            prop_assert_eq!(e.status, Status::InvalidFrame);
        }
    }

    /// Whatever attitude a frame carries (not unit, zero, NaN, infinite, or any unit one)
    /// the estimator that takes it (`attitude_use` pole, full) answers a finite pose, and
    /// takes it only when it is a unit quaternion.
    #[test]
    fn any_attitude_a_frame_carries_gives_a_finite_pose(q in prop::array::uniform4(prop_oneof![-2.0f64..2.0, Just(f64::NAN), Just(f64::INFINITY), Just(0.0)]), pole in any::<bool>(), unit_scale in any::<bool>()) {
        use bennunet::estimator::AttitudeUse;
        thread_local!(static EST: std::cell::RefCell<[Estimator; 2]> = std::cell::RefCell::new([AttitudeUse::Pole, AttitudeUse::Full]
            .map(|attitude_use| Estimator::load(models(), &EstimatorConfig { attitude_use, ..EstimatorConfig::default() }).unwrap())));
        let px = common::lit_disc(0.0);
        // half the cases scaled to unit length where they can be (a true attitude)
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let q = if unit_scale && n.is_finite() && n > 1e-6 { q.map(|v| v / n) } else { q };
        let e = EST.with(|est| est.borrow_mut()[!pole as usize].estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(10.0)).with_attitude(Some(q))));
        prop_assert!(e.position_m.iter().chain(&e.q_bc).all(|v| v.is_finite()), "{e:?}");
        prop_assert!((0.0..=1.0).contains(&e.confidence));
        let unit = q.iter().all(|v| v.is_finite()) && (q.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() <= 1e-3;
        if e.status.has_pose() {
            prop_assert_eq!(e.attitude_used != AttitudeUse::None, unit, "{:?}", q);
        }
    }
}
