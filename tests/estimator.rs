//! The estimator with the committed bundle: statuses for bad frames, the pose composed by
//! the conventions, determinism, the preprocessing against independent references, the
//! time-distributed window against a manual GRU unroll, and start-up errors.

mod common;

use bennunet::attitude::{self, Pointing};
use bennunet::bundle::{Bundle, Normalisation, Role};
use bennunet::camera::Camera;
use bennunet::config::{PROCEDURAL, ProjectConfig};
use bennunet::estimator::frame::{Frame, FrameFault};
use bennunet::estimator::preprocess;
use bennunet::estimator::{Classifier, Estimator, EstimatorConfig, EstimatorError, RollSource, Status};
use bennunet::geometry::LatLon;
use bennunet::imaging::GrayImage;
use bennunet::nn::Net;
use bennunet::render::{RenderSettings, Renderer, View};
use bennunet::rng::SplitMix64;
use bennunet::scene::SceneAssets;
use bennunet::shape::LengthUnit;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models")
}

fn estimator(classifier: Classifier) -> Estimator {
    let cfg = EstimatorConfig { classifier, ..EstimatorConfig::default() };
    Estimator::load(&models(), &cfg).expect("the committed bundle builds")
}

fn assets() -> &'static SceneAssets {
    static A: OnceLock<SceneAssets> = OnceLock::new();
    A.get_or_init(|| SceneAssets::load(&ProjectConfig::default(), None, PROCEDURAL, LengthUnit::Auto, true).unwrap())
}

/// An 8-bit MapCam 224 px frame of the procedural asteroid.
fn render(lat: f64, lon: f64, range: f64, roll: f64, shift: [f64; 2]) -> GrayImage {
    let camera = Camera::new(3.97, 224, 224).unwrap();
    let r = LatLon { lat_deg: lat, lon_deg: lon }.at_range(range);
    let att = attitude::attitude(&r, &Pointing { roll_deg: roll, shift_px: shift }, &camera).unwrap();
    let view = View { camera, position_b: r, attitude_bc: att, sun_b: r + Vector3::new(0.0, 0.0, range * 0.3), brightness: 1.0 };
    Renderer::new().render(&assets().scene(), &view, &RenderSettings::default()).unwrap().image
}

fn finite(e: &bennunet::estimator::Estimate) -> bool {
    e.position_m.iter().chain(e.q_bc.iter()).all(|v| v.is_finite()) && e.confidence.is_finite() && e.roll_deg.is_finite()
}

#[test]
fn bad_frames_get_a_status_never_a_panic() {
    let mut est = estimator(Classifier::Single);
    let black = vec![0u8; 224 * 224];
    let e = est.estimate(&Frame::u8(224, 224, &black));
    assert_eq!(e.status, Status::TargetNotFound);
    let white = vec![255u8; 224 * 224];
    let e = est.estimate(&Frame::u8(224, 224, &white));
    assert_eq!((e.status, e.fault), (Status::InvalidFrame, Some(FrameFault::Saturated)));
    let e = est.estimate(&Frame::u8(224, 224, &black[..1000]));
    assert_eq!(e.fault, Some(FrameFault::PixelCount));
    let e = est.estimate(&Frame::u8(224, 100, &black[..22400]));
    assert_eq!(e.fault, Some(FrameFault::NotSquare));
    let e = est.estimate(&Frame::u8(0, 0, &[]));
    assert_eq!(e.fault, Some(FrameFault::Empty));
    let big = vec![0u16; 2048 * 2048];
    let e = est.estimate(&Frame::u16(2048, 2048, &big));
    assert_eq!(e.fault, Some(FrameFault::TooLarge));
    let mut rng = SplitMix64::new(9);
    let noise: Vec<u8> = (0..224 * 224).map(|_| (rng.next_u64() & 0xff) as u8).collect();
    let e = est.estimate(&Frame::u8(224, 224, &noise).with_roll_prior(Some(0.0)));
    assert!(finite(&e), "{e:?}");
    for e in [est.estimate(&Frame::u8(224, 224, &black)), est.estimate(&Frame::u8(224, 224, &white))] {
        assert!(!e.status.has_pose() && e.position_m == [0.0; 3] && e.q_bc == [1.0, 0.0, 0.0, 0.0]);
    }
}

#[test]
fn pose_is_composed_by_the_conventions() {
    let mut est = estimator(Classifier::Single);
    let camera = *est.camera();
    for (k, (lat, lon, roll, shift)) in
        [(10.0, 30.0, 40.0, [0.0, 0.0]), (-50.0, 200.0, 300.0, [25.0, -18.0]), (70.0, 95.0, 170.0, [-40.0, 12.0])].into_iter().enumerate()
    {
        let img = render(lat, lon, 9000.0, roll, shift);
        let px = img.to_u8();
        // The true roll as the prior (a north-up bundle needs one; a free-roll one ignores it).
        let e = est.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(roll as f32)));
        assert!(e.status.has_pose(), "frame {k}: {e:?}");
        let q = UnitQuaternion::from_quaternion(Quaternion::new(e.q_bc[0], e.q_bc[1], e.q_bc[2], e.q_bc[3]));
        assert!((Quaternion::new(e.q_bc[0], e.q_bc[1], e.q_bc[2], e.q_bc[3]).norm() - 1.0).abs() < 1e-9);
        // The same composition from the estimate's own numbers, independently.
        let r = Vector3::from(e.position_m);
        let want =
            attitude::attitude(&r, &Pointing { roll_deg: e.roll_deg, shift_px: [e.shift_px[0] as f64, e.shift_px[1] as f64] }, &camera).unwrap();
        let d = (q.to_rotation_matrix().matrix() - want.matrix()).norm();
        assert!(d < 1e-6, "frame {k}: |R - R'| = {d} between the pose and its recomposition");
        // The boresight points atan(|shift| / f) away from the body centre.
        let target_c = q.inverse() * (-r);
        let off = (target_c.z / target_c.norm()).acos();
        let want_off = ((e.shift_px[0] as f64).hypot(e.shift_px[1] as f64) / camera.f_px).atan();
        assert!((off - want_off).abs() < 1e-9, "frame {k}: {off} vs {want_off}");
        assert!((e.yaw_deg - (e.shift_px[0] as f64 / camera.f_px).atan().to_degrees()).abs() < 1e-4);
        let p = est.probabilities();
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        let p2 = e.second_sector.map_or(0.0, |s| p[s as usize]);
        assert!(e.confidence <= e.sector_probability + p2 + 1e-6);
    }
}

#[test]
fn same_frames_give_bit_identical_poses() {
    let frames: Vec<Vec<u8>> = (0..4)
        .map(|k| render(-20.0 + 15.0 * k as f64, 40.0 * k as f64, 8000.0 + 1500.0 * k as f64, 30.0 * k as f64, [6.0 * k as f64, -4.0]).to_u8())
        .collect();
    let frame = |k: usize| Frame::u8(224, 224, &frames[k]).with_roll_prior(Some(30.0 * k as f32));
    // The committed bundle is north-up: `auto` takes the roll from the prior (the lane runs
    // a border frame's second position net), `nets` runs the roll nets (on the lane).
    for (classifier, roll_source) in
        [(Classifier::Single, RollSource::Auto), (Classifier::Sequence, RollSource::Auto), (Classifier::Single, RollSource::Nets)]
    {
        let what = format!("{classifier:?}, roll {roll_source:?}");
        let run = |est: &mut Estimator| -> Vec<[u64; 11]> { (0..frames.len()).map(|k| est.estimate(&frame(k)).pose_bits()).collect() };
        // A wide border margin, so that some frames run two sectors whatever the bundle's
        // confidence.
        let cfg = |lanes: u8| EstimatorConfig { classifier, lanes, roll_source, border_margin: 0.6, ..EstimatorConfig::default() };
        let load = |lanes: u8| Estimator::load(&models(), &cfg(lanes)).unwrap();
        let (mut a, mut b) = (load(2), load(2));
        assert_eq!(a.roll_from_prior(), roll_source == RollSource::Auto, "{what}");
        let ra = run(&mut a);
        assert_eq!(ra, run(&mut b), "{what}");
        a.reset();
        assert_eq!(ra, run(&mut a), "{what} after reset");
        // The lane's nets on the helper thread (lanes = 2, the default) or on the caller's:
        // the same bits, border frames (two sectors in one job) included.
        let mut one = load(1);
        assert_eq!(ra, run(&mut one), "{what}: lanes 1 vs 2");
        // The start-up warm-up frame runs the regressors (both threads') and leaves no trace.
        let mut warm = load(2);
        let lat = warm.warm_up();
        assert!(lat.shift_us > 0 && lat.sector_us > 0 && lat.regress_us > 0, "{what}: the warm-up skipped a stage: {lat:?}");
        assert_eq!(ra, run(&mut warm), "{what}: after the warm-up");
        let borders = (0..frames.len()).filter(|&k| a.estimate(&frame(k)).second_sector.is_some()).count();
        assert!(borders > 0, "no border frame among the test frames: the two-sector job is not exercised");
    }
}

#[test]
fn preprocessing_matches_independent_references() {
    let mut rng = SplitMix64::new(5);
    // peak level: nearest rank ceil(0.999 n) of the sorted levels.
    for n in [1usize, 7, 1000, 50176] {
        let v: Vec<u8> = (0..n).map(|_| ((rng.next_u64() % 256) as f64 * if rng.next_u64() % 3 == 0 { 1.0 } else { 0.3 }) as u8).collect();
        let mut lv = v.clone();
        lv.sort();
        let want = lv[(999 * n).div_ceil(1000) - 1].max(1);
        assert_eq!(preprocess::stats(&v).peak_level, want, "n = {n}");
    }
    // The source image: 8-bit frames at the source size are copied; 12- and 16-bit
    // frames round to the nearest level; a frame of twice the side is the 2x2 area
    // average (f64 references, no tie can occur for odd full scales and odd k).
    let img = render(5.0, 10.0, 15000.0, 0.0, [0.0, 0.0]);
    let px = img.to_u8();
    let (mut scratch, mut src) = (vec![0.0f32; 224 * 224], vec![0u8; 224 * 224]);
    preprocess::source_into(&Frame::u8(224, 224, &px), 224, &mut scratch, &mut src);
    assert_eq!(src, px);
    for bits in [12u32, 16] {
        let max = ((1u32 << bits) - 1) as f64;
        let words: Vec<u16> = img.data.iter().map(|&v| (v as f64 * max).round() as u16).collect();
        preprocess::source_into(&Frame::u16_bits(224, 224, &words, bits), 224, &mut scratch, &mut src);
        let want: Vec<u8> = words.iter().map(|&w| (w as f64 * 255.0 / max + 0.5).floor() as u8).collect();
        assert_eq!(src, want, "{bits}-bit");
    }
    let big = render(5.0, 10.0, 15000.0, 0.0, [0.0, 0.0]).resize(672, 672).to_u8();
    preprocess::source_into(&Frame::u8(672, 672, &big), 224, &mut scratch, &mut src);
    for (i, &l) in src.iter().enumerate() {
        let (x, y) = (i % 224 * 3, i / 224 * 3);
        let sum: f64 = (0..9).map(|j| big[(y + j / 3) * 672 + x + j % 3] as f64).sum();
        assert_eq!(l, (sum / 9.0 + 0.5).floor() as u8, "pixel {i}");
    }
    // unit input = the box filter of GrayImage::resize on the 8-bit frame; peak = unit *
    // 255 / p, clamped.
    let st = preprocess::stats(&px);
    let mut unit = vec![0.0; 112 * 112];
    preprocess::net_input(&px, 224, 112, Normalisation::Unit, &st, &mut unit);
    let as_float = GrayImage::from_u8(224, 224, &px);
    let small = as_float.resize(112, 112);
    assert!(unit.iter().zip(&small.data).all(|(a, b)| (a - b).abs() < 1e-6));
    let mut peak = vec![0.0; 112 * 112];
    preprocess::net_input(&px, 224, 112, Normalisation::Peak, &st, &mut peak);
    let g = 255.0 / st.peak_level as f32;
    assert!(peak.iter().zip(&unit).all(|(p, u)| (p - (u * g).min(1.0)).abs() < 1e-6));
    // de-shift: a frame rendered with shift s, translated back by s, matches the centred
    // render (the sign convention of the shift label, checked by re-rendering) ...
    let shifted = render(5.0, 10.0, 15000.0, 0.0, [31.0, -17.0]).to_u8();
    let mut back = vec![0u8; 224 * 224];
    preprocess::deshift_into(&shifted, 224, [31.0, -17.0], &mut back);
    let mut wrong = vec![0u8; 224 * 224];
    preprocess::deshift_into(&shifted, 224, [-31.0, 17.0], &mut wrong);
    let err = |a: &[u8]| a.iter().zip(&px).map(|(&x, &y)| (x as f64 - y as f64).abs()).sum::<f64>() / a.len() as f64;
    assert!(err(&back) < 0.25 * err(&wrong), "de-shift error {} vs wrong sign {}", err(&back), err(&wrong));
    // ... and is exactly the whole-pixel translation of the rounded shift, black outside,
    // for shifts that leave the frame too.
    for shift in [[30.6f32, -16.5], [-0.4, 0.4], [250.0, 3.0], [-223.2, -100.7]] {
        preprocess::deshift_into(&shifted, 224, shift, &mut back);
        let (dx, dy) = (shift[0].round() as i64, shift[1].round() as i64);
        for (i, &v) in back.iter().enumerate() {
            let (xs, ys) = ((i % 224) as i64 + dx, (i / 224) as i64 + dy);
            let want = if (0..224).contains(&xs) && (0..224).contains(&ys) { shifted[(ys * 224 + xs) as usize] } else { 0 };
            assert_eq!(v, want, "shift {shift:?}, pixel {i}");
        }
    }
}

#[test]
fn sequence_classifier_runs_the_gru_over_the_window() {
    let b = Bundle::load(&models()).unwrap();
    // The committed bundle carries the time-distributed pair: its absence is a failure.
    let (Some(c), Some(g)) = (b.net(Role::SectorTdCnn, None), b.net(Role::SectorTdGru, None)) else {
        panic!("the committed bundle has no time-distributed classifier (sector_td_cnn + sector_td_gru)");
    };
    let s = c.input_size as usize;
    let cnn = Net::load(&b.dir.join(&c.file), &[vec![1, 1, s, s]]).unwrap();
    let gru = Net::load(&b.dir.join(&g.file), &[vec![1, 64], vec![1, 64]]).unwrap();
    let mut est = estimator(Classifier::Sequence);
    let mut feats = Vec::new();
    for k in 0..c.frames as usize + 1 {
        let roll = 45.0 + 2.0 * k as f64;
        let img = render(20.0, 100.0 + k as f64, 9000.0, roll, [0.0, 0.0]);
        let px = img.to_u8();
        let e = est.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(roll as f32)));
        assert!(e.status.has_pose());
        // The manual reference: the estimator's own de-shifted image through the CNN.
        let centred = est.centred_image().to_vec();
        let st = preprocess::stats(&centred);
        let mut x = vec![0.0; s * s];
        preprocess::net_input(&centred, 224, s, c.normalisation, &st, &mut x);
        feats.push(cnn.run(&[&x]).unwrap().remove(0));
        if feats.len() >= c.frames as usize {
            let window = &feats[feats.len() - c.frames as usize..];
            let mut h = vec![0.0f32; 64];
            let mut logits = Vec::new();
            for f in window {
                let out = gru.run(&[f, &h]).unwrap();
                logits = out[0].clone();
                h = out[1].clone();
            }
            let m = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
            let z: f32 = logits.iter().map(|l| (l - m).exp()).sum();
            for (p, l) in est.probabilities().iter().zip(&logits) {
                assert!((p - (l - m).exp() / z).abs() < 1e-5, "frame {k}");
            }
        }
    }
}

/// A copy of the committed bundle's files (not its float twins) in a fresh directory.
fn bundle_copy(tag: &str) -> PathBuf {
    common::bundle_copy(&models(), tag)
}

#[test]
fn startup_errors_name_the_file() {
    let d = bundle_copy("estimator-bundle");
    let manifest = std::fs::read_to_string(d.join("manifest.toml")).unwrap();
    // a wrong input size: tract cannot build the dense layer for it
    let bad = manifest.replacen("input_size = 112\nsource_size = 224", "input_size = 56\nsource_size = 224", 1);
    std::fs::write(d.join("manifest.toml"), &bad).unwrap();
    let e = Estimator::load(&d, &EstimatorConfig::default()).unwrap_err();
    assert!(e.to_string().contains(".onnx"), "{e}");
    // float twins absent: a clear error naming the net
    std::fs::write(d.join("manifest.toml"), &manifest).unwrap();
    let cfg = EstimatorConfig { precision: bennunet::estimator::Precision::Float, ..EstimatorConfig::default() };
    if !d.join("float").exists() {
        let e = Estimator::load(&d, &cfg).unwrap_err();
        assert!(matches!(e, EstimatorError::NoFloat { .. }) && e.to_string().contains("float"), "{e}");
    }
    // a bad config key value
    let cfg = EstimatorConfig { border_margin: 2.0, ..EstimatorConfig::default() };
    let e = Estimator::load(&d, &cfg).unwrap_err();
    assert!(e.to_string().contains("border_margin"), "{e}");
    let cfg = EstimatorConfig { lanes: 3, ..EstimatorConfig::default() };
    let e = Estimator::load(&d, &cfg).unwrap_err();
    assert!(e.to_string().contains("lanes"), "{e}");
    // a corrupted model
    let first = manifest.lines().find_map(|l| l.strip_prefix("file = \"")).unwrap().trim_end_matches('"').to_string();
    std::fs::write(d.join(&first), b"garbage").unwrap();
    let e = Estimator::load(&d, &EstimatorConfig::default()).unwrap_err();
    assert!(e.to_string().contains(&first), "{e}");
}

/// A copy of the committed bundle whose nets after the shift net that `pick` selects
/// claim the north-up roll window [-5, 5] and every other net a full turn.
fn north_up_bundle(tag: &str, pick: impl Fn(&str) -> bool) -> PathBuf {
    let d = bundle_copy(tag);
    let manifest = std::fs::read_to_string(models().join("manifest.toml")).unwrap();
    let mut out = String::new();
    for block in manifest.split("[[net]]\n") {
        let name = block.lines().find_map(|l| l.strip_prefix("name = \"")).map(|n| n.trim_end_matches('"').to_string());
        match name {
            Some(n) => {
                out.push_str("[[net]]\n");
                if n != "shift" && pick(&n) {
                    out.push_str("roll_deg = [-5.0, 5.0]\n");
                }
                for l in block.lines().filter(|l| !l.starts_with("roll_deg =")) {
                    out.push_str(l);
                    out.push('\n');
                }
            }
            None => out.push_str(block),
        }
    }
    std::fs::write(d.join("manifest.toml"), out).unwrap();
    d
}

#[test]
fn derotation_matches_a_re_render_and_exact_quarter_turns() {
    let mut rng = SplitMix64::new(11);
    let img: Vec<u8> = (0..224 * 224).map(|_| (rng.next_u64() & 0xff) as u8).collect();
    let mut out = vec![0u8; 224 * 224];
    preprocess::derotate_into(&img, 224, [0.0, 0.0], 0.0, &mut out);
    assert_eq!(out, img, "roll 0 is the identity");
    // A camera rolled by +90 deg: the north-up image is its content turned back, which on
    // an even grid is an exact index map: out(x, y) = in(y, s - 1 - x).
    preprocess::derotate_into(&img, 224, [0.0, 0.0], 90.0, &mut out);
    for (i, &v) in out.iter().enumerate() {
        let (x, y) = (i % 224, i / 224);
        assert_eq!(v, img[(223 - x) * 224 + y], "pixel ({x}, {y})");
    }
    // With a shift, one pass is the de-shift (at roll 0 exactly `deshift_into`) and then the
    // turn, sampling the frame itself: out(x, y) = in(y + dx, s - 1 - x + dy), black only
    // outside the frame.
    let mut shifted = vec![0u8; 224 * 224];
    preprocess::deshift_into(&img, 224, [30.6, -17.2], &mut shifted);
    preprocess::derotate_into(&img, 224, [30.6, -17.2], 0.0, &mut out);
    assert_eq!(out, shifted, "roll 0 is the de-shift");
    preprocess::derotate_into(&img, 224, [30.6, -17.2], 90.0, &mut out);
    for (i, &v) in out.iter().enumerate() {
        let (x, y) = ((i % 224) as i64, (i / 224) as i64);
        let (xs, ys) = (y + 31, 223 - x - 17);
        let want = if (0..224).contains(&xs) && (0..224).contains(&ys) { img[(ys * 224 + xs) as usize] } else { 0 };
        assert_eq!(v, want, "shifted, pixel ({x}, {y})");
    }
    // The re-render: a frame taken at roll 35 deg, de-rotated by 35, is the roll-0 frame
    // (up to nearest-pixel resampling), and far from it de-rotated the wrong way.
    let north = render(10.0, 60.0, 9000.0, 0.0, [0.0, 0.0]).to_u8();
    let rolled = render(10.0, 60.0, 9000.0, 35.0, [0.0, 0.0]).to_u8();
    let err = |a: &[u8]| a.iter().zip(&north).map(|(&x, &y)| (x as f64 - y as f64).abs()).sum::<f64>() / a.len() as f64;
    let mut back = vec![0u8; 224 * 224];
    preprocess::derotate_into(&rolled, 224, [0.0, 0.0], 35.0, &mut back);
    let mut wrong = vec![0u8; 224 * 224];
    preprocess::derotate_into(&rolled, 224, [0.0, 0.0], -35.0, &mut wrong);
    assert!(err(&back) < 0.3 * err(&wrong), "de-rotation error {} vs wrong sign {}", err(&back), err(&wrong));
    // Against the data sets' own (bilinear, float) rotation of the same frame.
    let mut label = bennunet::augment::AugmentLabel::new(35.0, [0.0, 0.0]);
    let as_float = GrayImage::from_u8(224, 224, &rolled);
    let bilinear = bennunet::augment::rotate(&as_float, -35.0, &mut label).to_u8();
    assert!(label.roll_deg.abs() < 1e-9, "the augment's convention: roll 35 - 35 = 0");
    let near = back.iter().zip(&bilinear).map(|(&x, &y)| (x as f64 - y as f64).abs()).sum::<f64>() / back.len() as f64;
    eprintln!("de-rotation vs re-render {:.2}, vs wrong sign {:.2}, vs bilinear rotation {near:.2} levels", err(&back), err(&wrong));
    assert!(near < 0.6 * err(&back), "nearest vs bilinear {near} vs the re-render error {}", err(&back));
}

#[test]
fn north_up_bundle_de_rotates_by_the_prior_and_adds_it_to_the_roll() {
    // Free-roll bundle: the prior changes nothing.
    let px = render(-15.0, 200.0, 11000.0, 70.0, [5.0, -3.0]).to_u8();
    let mut free = Estimator::load(&north_up_bundle("estimator-free-roll", |_| false), &EstimatorConfig::default()).unwrap();
    assert!(!free.needs_roll_prior());
    let a = free.estimate(&Frame::u8(224, 224, &px)).pose_bits();
    assert_eq!(a, free.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(70.0))).pose_bits());

    let e = Estimator::load(
        &north_up_bundle("estimator-free-roll-prior", |_| false),
        &EstimatorConfig { roll_source: RollSource::Prior, ..EstimatorConfig::default() },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("roll_source") && e.contains("north-up"), "{e}");

    let dir = north_up_bundle("estimator-north-up", |_| true);
    let cfg = EstimatorConfig { border_margin: 0.0, roll_source: RollSource::Nets, ..EstimatorConfig::default() };
    let mut est = Estimator::load(&dir, &cfg).unwrap();
    let mut prior_only = Estimator::load(&dir, &EstimatorConfig { roll_source: RollSource::Prior, ..cfg.clone() }).unwrap();
    assert!(est.needs_roll_prior());
    let e = est.estimate(&Frame::u8(224, 224, &px));
    assert_eq!((e.status, e.fault), (Status::InvalidFrame, Some(FrameFault::NoRollPrior)));
    let e = est.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(f32::NAN)));
    assert_eq!(e.fault, Some(FrameFault::NoRollPrior), "a non-finite prior is none");

    // The same frame with priors 0 and 90 deg: the nets see the de-shifted image as it is
    // and turned back by exactly a quarter (an index map), and the roll is the prior plus what the chosen
    // sector's roll net says about the image it saw (checked by running that net here).
    let b = Bundle::load(&dir).unwrap();
    let sector_net = b.net(Role::Sector, None).unwrap();
    let n = sector_net.input_size as usize;
    let load = |e: &bennunet::bundle::NetEntry| Net::load(&dir.join(&e.file), &[vec![1, 1, n, n]]).unwrap();
    let mut centred = Vec::new();
    for prior in [0.0f32, 90.0] {
        let e = est.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(prior)));
        assert!(e.status.has_pose(), "{e:?}");
        assert!(e.second_sector.is_none());
        let c = est.centred_image().to_vec();
        let st = preprocess::stats(&c);
        let roll_net = b.net(Role::Roll, Some(e.sector as u32)).unwrap();
        let mut x = vec![0.0; n * n];
        preprocess::net_input(&c, 224, n, roll_net.normalisation, &st, &mut x);
        let out = load(roll_net).run(&[&x]).unwrap().remove(0);
        let residual = (out[0] as f64).atan2(out[1] as f64).to_degrees();
        let want = bennunet::geometry::wrap_lon(prior as f64 + residual);
        let d = bennunet::geometry::wrap_lon(e.roll_deg - want);
        assert!(d.min(360.0 - d) < 1e-3, "prior {prior}: roll {} vs {want}", e.roll_deg);
        // The roll from the prior alone: the same position (the same nets on the same
        // image), the prior as the roll.
        let p = prior_only.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(prior)));
        assert_eq!((p.position_m, p.sector), (e.position_m, e.sector), "prior {prior}");
        let d = bennunet::geometry::wrap_lon(p.roll_deg - prior as f64);
        assert!(d.min(360.0 - d) < 1e-9, "prior {prior}: roll {} from the prior alone", p.roll_deg);
        centred.push(c);
    }
    for (i, &v) in centred[1].iter().enumerate() {
        let (x, y) = (i % 224, i / 224);
        assert_eq!(v, centred[0][(223 - x) * 224 + y], "pixel ({x}, {y})");
    }

    // A bundle that mixes north-up and free-roll nets is refused, naming a net.
    let mixed = north_up_bundle("estimator-mixed-roll", |n| n.starts_with("position"));
    let err = Estimator::load(&mixed, &EstimatorConfig::default()).unwrap_err().to_string();
    assert!(err.contains("north-up") && err.contains("(free roll)") && err.contains("retrain"), "{err}");
}

/// Frames that are not an illuminated small body: uniform and Gaussian noise, flat grey,
/// stripes across either axis, half-saturated frames split by a straight edge. Once 79 of
/// 82 of them came back `ok`; now none may, while rendered bodies still are.
#[test]
fn noise_flat_stripes_and_half_saturated_frames_are_not_answered_ok() {
    let mut est = estimator(Classifier::Single);
    let mut rng = bennunet::rng::SplitMix64::new(82);
    let mut u = || rng.uniform();
    let s = 224usize;
    let mut cases: Vec<(String, Vec<u8>)> = Vec::new();
    for k in 0..20 {
        let (lo, hi) = (u() * 100.0, 100.0 + u() * 155.0);
        cases.push((format!("uniform {k}"), (0..s * s).map(|_| (lo + (hi - lo) * u()) as u8).collect()));
        let (m, sd) = (20.0 + 180.0 * u(), 5.0 + 55.0 * u());
        // Box-Muller normal deviates.
        cases.push((
            format!("gaussian {k}"),
            (0..s * s)
                .map(|_| (m + sd * (-2.0 * u().max(1e-12).ln()).sqrt() * (std::f64::consts::TAU * u()).cos()).clamp(0.0, 255.0) as u8)
                .collect(),
        ));
        let w = 1 + (u() * 40.0) as usize;
        let level = 50 + (u() * 205.0) as u8;
        cases.push((
            format!("stripes {k}, {w} px"),
            (0..s * s).map(|i| if ((if k % 2 == 0 { i % s } else { i / s }) / w) % 2 == 1 { level } else { 0 }).collect(),
        ));
        let edge = 20 + (u() * 180.0) as usize;
        cases.push((
            format!("half saturated {k}"),
            (0..s * s).map(|i| if (if k % 2 == 0 { i % s } else { i / s }) < edge { 255 } else { 0 }).collect(),
        ));
    }
    for level in [20u8, 80, 128, 200] {
        cases.push((format!("flat {level}"), vec![level; s * s]));
    }
    let n = cases.len();
    assert!(n >= 82);
    for (name, px) in &cases {
        let e = est.estimate(&Frame::u8(s as u32, s as u32, px).with_roll_prior(Some(0.0)));
        assert_ne!(e.status, Status::Ok, "{name}: {e:?}");
    }
    // The check does not lose lit bodies: rendered frames of the procedural asteroid at
    // the band's ends and in between are answered.
    for (k, range) in [6_000.0, 9_000.0, 14_000.0, 20_000.0].into_iter().enumerate() {
        let img = render(-30.0 + 20.0 * k as f64, 40.0 + 70.0 * k as f64, range, 0.0, [0.0, 0.0]);
        let x = preprocess::structure(&img.to_u8(), 224);
        assert!(x.correlation > 0.4 && x.two_axis > 0.2, "range {range}: {x:?}");
        let e = est.estimate(&Frame::u8(224, 224, &img.to_u8()).with_roll_prior(Some(0.0)));
        assert!(e.status.has_pose(), "range {range}: {:?}", e.status);
    }
}

/// `preprocess::structure` against a direct floating-point evaluation of its definition.
#[test]
fn block_correlation_and_two_axis_variance_match_their_definitions() {
    let s = 64usize;
    let mut rng = bennunet::rng::SplitMix64::new(5);
    let px: Vec<u8> = (0..s * s).map(|i| ((i % s) as f64 * 1.5 + (i / s) as f64 + 40.0 * rng.uniform()) as u8).collect();
    let got = preprocess::structure(&px, s);
    let at = |x: usize, y: usize| px[y * s + x] as f64;
    let n = (s * s) as f64;
    let mean = px.iter().map(|&v| v as f64).sum::<f64>() / n;
    let total = px.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    let within = |row: bool| {
        (0..s)
            .map(|a| {
                let line: Vec<f64> = (0..s).map(|b| if row { at(b, a) } else { at(a, b) }).collect();
                let m = line.iter().sum::<f64>() / s as f64;
                line.iter().map(|v| (v - m).powi(2)).sum::<f64>() / s as f64
            })
            .sum::<f64>()
            / s as f64
    };
    let want_two_axis = within(true).min(within(false)) / total;
    let b = s / 4;
    let block = |bx: usize, by: usize| (0..16).map(|k| at(bx * 4 + k % 4, by * 4 + k / 4)).sum::<f64>();
    let pearson = |pairs: &[(f64, f64)]| {
        let k = pairs.len() as f64;
        let (mx, my) = (pairs.iter().map(|p| p.0).sum::<f64>() / k, pairs.iter().map(|p| p.1).sum::<f64>() / k);
        let c = pairs.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>();
        c / (pairs.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>() * pairs.iter().map(|p| (p.1 - my).powi(2)).sum::<f64>()).sqrt()
    };
    let h: Vec<(f64, f64)> = (0..b).flat_map(|y| (0..b - 1).map(move |x| (x, y))).map(|(x, y)| (block(x, y), block(x + 1, y))).collect();
    let v: Vec<(f64, f64)> = (0..b - 1).flat_map(|y| (0..b).map(move |x| (x, y))).map(|(x, y)| (block(x, y), block(x, y + 1))).collect();
    let want_corr = pearson(&h).min(pearson(&v));
    assert!((got.two_axis as f64 - want_two_axis).abs() < 1e-5, "{} vs {want_two_axis}", got.two_axis);
    assert!((got.correlation as f64 - want_corr).abs() < 1e-5, "{} vs {want_corr}", got.correlation);
}
