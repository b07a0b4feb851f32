//! The committed trunk bundle (`models/trunk`, docs/models.md "Trunk bundles") through
//! the estimator: its onboard assumptions (roll prior, Sun direction) refused when
//! missing, bit-identical poses for the same frames, the range from the de-scale on
//! re-renders of known range, and the manifest checks of the trunk roles.

mod common;

use bennunet::attitude::{self, Pointing};
use bennunet::bundle::Bundle;
use bennunet::camera::Camera;
use bennunet::config::{PROCEDURAL, ProjectConfig};
use bennunet::dataset::labels;
use bennunet::estimator::frame::{Frame, FrameFault};
use bennunet::estimator::{Classifier, Estimator, EstimatorConfig, EstimatorError, Status};
use bennunet::eval::label_sun_cam;
use bennunet::geometry::LatLon;
use bennunet::imaging::GrayImage;
use bennunet::render::{RenderSettings, Renderer, View};
use bennunet::scene::SceneAssets;
use bennunet::shape::LengthUnit;
use nalgebra::Vector3;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn trunk() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/trunk")
}

/// The labelled sample frames (Bennu renders, cross/frames) as (label, 8-bit pixels).
fn frames() -> Vec<(labels::LabelRow, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("cross/frames");
    labels::read(&dir.join("labels.csv"))
        .unwrap()
        .into_iter()
        .map(|r| {
            let img = GrayImage::load(&dir.join(&r.file)).unwrap();
            (r, img.to_u8())
        })
        .collect()
}

fn sun(r: &labels::LabelRow) -> Option<[f32; 3]> {
    let s = label_sun_cam(r);
    Some([s.x as f32, s.y as f32, s.z as f32])
}

#[test]
fn the_trunk_bundle_needs_its_assumptions_and_says_which() {
    let b = Bundle::load(&trunk()).unwrap();
    assert!(b.is_trunk() && b.north_up() && b.needs_sun());
    let mut est = Estimator::load(&trunk(), &EstimatorConfig::default()).unwrap();
    assert!(est.needs_roll_prior() && est.needs_sun() && est.roll_from_prior());
    let fs = frames();
    let (r, px) = fs.iter().find(|(r, _)| r.body_fraction > 0.05 && r.eraser_sides.is_empty()).unwrap();
    let frame = Frame::u8(r.size, r.size, px);
    let e = est.estimate(&frame.with_sun(sun(r)));
    assert_eq!((e.status, e.fault), (Status::InvalidFrame, Some(FrameFault::NoRollPrior)));
    let roll = Some(r.roll_deg as f32);
    for bad in [None, Some([0.0; 3]), Some([f32::NAN, 0.0, 1.0])] {
        let e = est.estimate(&frame.with_roll_prior(roll).with_sun(bad));
        assert_eq!((e.status, e.fault), (Status::InvalidFrame, Some(FrameFault::NoSunDirection)), "sun {bad:?}");
    }
    let e = est.estimate(&frame.with_roll_prior(roll).with_sun(sun(r)));
    assert!(e.status.has_pose(), "{e:?}");
    // the crop the trunk saw and the apparent radius it measured
    let (crop, radius) = est.descaled().unwrap();
    assert_eq!(crop.len(), 112 * 112);
    assert!(radius > 4.0 && crop.iter().all(|v| (0.0..=1.0).contains(v)));
    // the sequence classifier and the roll nets are not a trunk bundle's
    let e = Estimator::load(&trunk(), &EstimatorConfig { classifier: Classifier::Sequence, ..EstimatorConfig::default() }).unwrap_err();
    assert!(matches!(e, EstimatorError::NoClassifier(_)), "{e}");
}

fn assets() -> &'static SceneAssets {
    static A: OnceLock<SceneAssets> = OnceLock::new();
    A.get_or_init(|| SceneAssets::load(&ProjectConfig::default(), None, PROCEDURAL, LengthUnit::Auto, true).unwrap())
}

/// Range errors (% of range) of the trunk bundle on centred north-up re-renders of the
/// procedural asteroid at low phase through a camera of `fov_deg`, the estimator told
/// that camera.
/// A 224 px frame of the procedural asteroid from `at`, centred and north-up through a
/// camera of `fov_deg`, the Sun at a low phase: its 8-bit pixels and the Sun in the
/// camera frame.
fn centred_frame(fov_deg: f64, at: LatLon, range: f64) -> (Vec<u8>, [f32; 3]) {
    let camera = Camera::new(fov_deg, 224, 224).unwrap();
    let r = at.at_range(range);
    let att = attitude::attitude(&r, &Pointing { roll_deg: 0.0, shift_px: [0.0, 0.0] }, &camera).unwrap();
    let sun_b = r + Vector3::new(0.0, 0.0, range * 0.3);
    let view = View { camera, position_b: r, attitude_bc: att, sun_b, brightness: 1.0 };
    let px = Renderer::new().render(&assets().scene(), &view, &RenderSettings::default()).unwrap().image.to_u8();
    let s = att.inverse() * sun_b.normalize();
    (px, [s.x as f32, s.y as f32, s.z as f32])
}

fn range_errors_pct(fov_deg: f64, ranges: &[f64]) -> Vec<f64> {
    let mut est = Estimator::load(&trunk(), &EstimatorConfig { fov_deg, ..EstimatorConfig::default() }).unwrap();
    let mut errs: Vec<f64> = Vec::new();
    for (k, &range) in ranges.iter().enumerate() {
        let (px, sun) = centred_frame(fov_deg, LatLon { lat_deg: -30.0 + 12.0 * k as f64, lon_deg: 50.0 * k as f64 }, range);
        let e = est.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(0.0)).with_sun(Some(sun)));
        assert!(e.status.has_pose(), "fov {fov_deg} range {range}: {e:?}");
        let got = e.position_m.iter().map(|v| v * v).sum::<f64>().sqrt();
        errs.push((got / range - 1.0).abs() * 100.0);
    }
    errs.sort_by(f64::total_cmp);
    errs
}

/// The range follows from the apparent radius (plus the heads' residual): on re-renders
/// of the procedural asteroid (Bennu's size, 262 m equatorial radius; not a shape the
/// nets were trained on), centred, north-up, at a low phase, from 7 to 19 km.
#[test]
fn the_range_follows_the_apparent_size() {
    let errs = range_errors_pct(3.97, &[7000.0, 9000.0, 11000.0, 13000.0, 15000.0, 17000.0, 19000.0]);
    assert!(errs[errs.len() / 2] < 8.0 && errs[errs.len() - 1] < 20.0, "range errors % {errs:?}");
}

/// The MapCam-trained bundle through SamCam (5.2x the field of view) at 1.3-3.2 km, where
/// the body is as large in the frame as MapCam's at 6.5-17 km: the range base K scales
/// with the focal length (`Descale::range_k_for`); without it every range would be 5.2x
/// too long.
#[test]
fn the_range_base_follows_the_camera() {
    let errs = range_errors_pct(20.44, &[1300.0, 1600.0, 1900.0, 2200.0, 2500.0, 2800.0, 3200.0]);
    assert!(errs[errs.len() / 2] < 8.0 && errs[errs.len() - 1] < 20.0, "range errors % {errs:?}");
}

/// A body closer than the band (3.5 km: the procedural asteroid's disc 2.2 times the
/// frame, the frame lit to its border) is answered `low_confidence` with the fault
/// `silhouette_cut`, its pose kept; the same body in the band (12 km, whole in the frame)
/// carries no fault; `max_cut_border_fraction = 1` turns the check off.
#[test]
fn a_body_closer_than_the_band_is_declared_cut_not_read() {
    let mut est = Estimator::load(&trunk(), &EstimatorConfig::default()).unwrap();
    let mut off = Estimator::load(&trunk(), &EstimatorConfig { max_cut_border_fraction: 1.0, ..EstimatorConfig::default() }).unwrap();
    let at = LatLon { lat_deg: 20.0, lon_deg: 75.0 };
    let answer = |est: &mut Estimator, range: f64| {
        let (px, sun) = centred_frame(3.97, at, range);
        est.estimate(&Frame::u8(224, 224, &px).with_roll_prior(Some(0.0)).with_sun(Some(sun)))
    };
    let close = answer(&mut est, 3500.0);
    assert_eq!((close.status, close.fault), (Status::LowConfidence, Some(FrameFault::SilhouetteCut)), "{close:?}");
    assert!(close.position_m.iter().all(|v| v.is_finite() && *v != 0.0), "the pose is kept: {close:?}");
    let far = answer(&mut est, 12000.0);
    assert!(far.status.has_pose() && far.fault.is_none(), "{far:?}");
    let unchecked = answer(&mut off, 3500.0);
    assert!(unchecked.fault.is_none(), "{unchecked:?}");
    assert_eq!(unchecked.position_m, close.position_m, "the check changes the status, not the pose");
}

#[test]
fn same_frames_give_bit_identical_trunk_poses() {
    let fs = frames();
    let run = |est: &mut Estimator| -> Vec<[u64; 11]> {
        fs.iter()
            .take(12)
            .map(|(r, px)| est.estimate(&Frame::u8(r.size, r.size, px).with_roll_prior(Some(r.roll_deg as f32)).with_sun(sun(r))).pose_bits())
            .collect()
    };
    let cfg = EstimatorConfig { border_margin: 0.6, ..EstimatorConfig::default() };
    let mut a = Estimator::load(&trunk(), &cfg).unwrap();
    let mut b = Estimator::load(&trunk(), &cfg).unwrap();
    let ra = run(&mut a);
    assert_eq!(ra, run(&mut b));
    let lat = b.warm_up();
    assert!(lat.shift_us > 0 && lat.sector_us > 0 && lat.regress_us > 0, "the warm-up skipped a stage: {lat:?}");
    assert_eq!(ra, run(&mut b), "after the warm-up");
}

#[test]
fn trunk_manifest_errors_name_the_net() {
    let d = common::bundle_copy(&trunk(), "trunk-manifest");
    let manifest = std::fs::read_to_string(d.join("manifest.toml")).unwrap();
    let no_descale: String = manifest.lines().filter(|l| !l.starts_with("descale =")).map(|l| format!("{l}\n")).collect();
    std::fs::write(d.join("manifest.toml"), &no_descale).unwrap();
    let e = Bundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("'trunk'") && e.contains("descale"), "{e}");
    let bad_aux = manifest.replacen("\"sun_cam\"]", "\"moon_cam\"]", 1);
    std::fs::write(d.join("manifest.toml"), &bad_aux).unwrap();
    let e = Bundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("moon_cam"), "{e}");
    for bad in ["-0.5", "9.0", "nan"] {
        let blurred = with_blur(&manifest, bad);
        std::fs::write(d.join("manifest.toml"), &blurred).unwrap();
        let e = Bundle::load(&d).unwrap_err().to_string();
        // the refusal shows the value at fault (the rest of the table is the committed one)
        let shown = if bad == "nan" { "NaN" } else { bad };
        assert!(e.contains(&format!("blur_sigma_px: {shown}")) && e.contains("blur_sigma_px in [0, 4]"), "blur {bad}: {e}");
    }
    let no_head = manifest.replacen("role = \"position_head\"\nfile = \"position_head_s07", "role = \"roll\"\nfile = \"position_head_s07", 1);
    assert_ne!(no_head, manifest);
    std::fs::write(d.join("manifest.toml"), &no_head).unwrap();
    let e = Bundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("position_head_s07") && e.contains("mixes"), "{e}");
}

/// The trunk bundle's manifest with `descale.blur_sigma_px = sigma` (TOML text), in
/// place of the committed value.
fn with_blur(manifest: &str, sigma: &str) -> String {
    let out: String = manifest
        .lines()
        .map(|l| {
            if l.starts_with("descale = {") {
                let keep = l.trim_end().trim_end_matches('}').trim_end();
                let keep = keep.split(", blur_sigma_px").next().unwrap_or(keep);
                format!("{keep}, blur_sigma_px = {sigma} }}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    assert!(out.lines().filter(|l| l.contains("blur_sigma_px")).count() == 1, "one descale table");
    out
}

/// A bundle whose manifest asks for a crop blur hands its trunk the crop of a bundle
/// without one, convolved with that Gaussian (written here as a plain 2-D sum with zeros
/// beyond the crop's edges); the apparent radius is the same.
#[test]
fn the_trunk_sees_the_crop_blurred_as_its_manifest_says() {
    let (plain_dir, d) = (common::bundle_copy(&trunk(), "trunk-no-blur"), common::bundle_copy(&trunk(), "trunk-blur"));
    let manifest = std::fs::read_to_string(d.join("manifest.toml")).unwrap();
    let sigma = 0.8f64;
    std::fs::write(plain_dir.join("manifest.toml"), with_blur(&manifest, "0")).unwrap();
    std::fs::write(d.join("manifest.toml"), with_blur(&manifest, "0.8")).unwrap();
    let fs = frames();
    let (r, px) = fs.iter().find(|(r, _)| r.body_fraction > 0.05 && r.eraser_sides.is_empty()).unwrap();
    let frame = Frame::u8(r.size, r.size, px).with_roll_prior(Some(r.roll_deg as f32)).with_sun(sun(r));
    let mut plain = Estimator::load(&plain_dir, &EstimatorConfig::default()).unwrap();
    let mut blurred = Estimator::load(&d, &EstimatorConfig::default()).unwrap();
    assert!(plain.estimate(&frame).status.has_pose() && blurred.estimate(&frame).status.has_pose());
    let ((a, ra), (b, rb)) = (plain.descaled().unwrap(), blurred.descaled().unwrap());
    assert_eq!(ra, rb);
    let n = 112i64;
    let k = (3.0 * sigma).ceil() as i64;
    let g = |t: i64| (-(t * t) as f64 / (2.0 * sigma * sigma)).exp();
    let z: f64 = (-k..=k).map(g).sum();
    let mut worst = 0f64;
    for j in 0..n {
        for i in 0..n {
            let mut want = 0.0;
            for dy in -k..=k {
                for dx in -k..=k {
                    let (x, y) = (i + dx, j + dy);
                    if (0..n).contains(&x) && (0..n).contains(&y) {
                        want += g(dx) * g(dy) / (z * z) * a[(y * n + x) as usize] as f64;
                    }
                }
            }
            worst = worst.max((b[(j * n + i) as usize] as f64 - want).abs());
        }
    }
    assert!(worst < 1e-5, "the blurred crop is off the Gaussian of the plain one by {worst}");
    assert!(a.iter().zip(b).any(|(x, y)| (x - y).abs() > 0.01), "the blur changed nothing");
}

/// A set whose frames come from another camera than the estimator's is refused, naming
/// the frame and both fields of view, not evaluated with a range off by their ratio.
#[test]
fn a_set_of_another_camera_is_refused_by_name() {
    let mut est = Estimator::load(&trunk(), &EstimatorConfig { fov_deg: 20.44, ..EstimatorConfig::default() }).unwrap();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("cross/frames");
    let onboard = bennunet::eval::Onboard { roll: Some(bennunet::attitude::RollPriorSim::default()), sun: true, attitude: None };
    let e = bennunet::eval::evaluate_set(&mut est, &dir, labels::Split::Test, Some(2), onboard, None, None, |_, _| {}).unwrap_err();
    let m = e.to_string();
    assert!(matches!(e, bennunet::eval::EvalError::Camera { .. }) && m.contains("images/") && m.contains("3.97") && m.contains("20.44"), "{m}");
    // the same set through its own camera runs
    let mut est = Estimator::load(&trunk(), &EstimatorConfig::default()).unwrap();
    let (rows, _) = bennunet::eval::evaluate_set(&mut est, &dir, labels::Split::Test, Some(2), onboard, None, None, |_, _| {}).unwrap();
    assert_eq!(rows.len(), 2);
}

/// navd's `[[cameras]]`: each frame through the estimator of its header's camera id, one
/// trunk bundle for MapCam and SamCam; an id navd does not serve is refused by name.
#[test]
fn navd_serves_each_camera_through_its_own_field_of_view() {
    use bennunet::flight::messages::{FrameHeader, scan_pixels};
    use bennunet::flight::navd::{CameraEntry, NavdConfig, Processor};
    let cfg = NavdConfig {
        cameras: vec![
            CameraEntry { id: 1, name: "mapcam".into(), fov_deg: 3.97, models: None },
            CameraEntry { id: 2, name: "samcam".into(), fov_deg: 20.44, models: None },
        ],
        filter: bennunet::filter::FilterConfig { enabled: false, ..Default::default() },
        ..NavdConfig::default()
    };
    cfg.validate(Path::new("navd.toml")).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut p = Processor::of_config(&cfg, &trunk(), root).unwrap();
    // a SamCam frame at 2.2 km, centred, north-up
    let range = 2200.0;
    let (px8, sun) = centred_frame(20.44, LatLon { lat_deg: 20.0, lon_deg: 100.0 }, range);
    let px: Vec<u16> = px8.into_iter().map(u16::from).collect();
    let header = |id: u32| {
        FrameHeader { camera_id: id, width: 224, height: 224, bit_depth: 8, exposure_us: 500, crc32: scan_pixels(&px).0, ..FrameHeader::default() }
            .with_roll_prior(Some(0.0))
            .with_sun(Some(sun.map(f64::from)))
    };
    let range_of = |m: &bennunet::flight::messages::PoseMessage| m.position_m.iter().map(|v| v * v).sum::<f64>().sqrt();
    let now = std::time::Instant::now();
    let as_samcam = p.process(&header(2), &px, 0, now);
    assert_eq!(as_samcam.status, Status::Ok as u8, "{as_samcam:?}");
    assert!((range_of(&as_samcam) / range - 1.0).abs() < 0.2, "SamCam frame as SamCam: range {:.0} m, true {range}", range_of(&as_samcam));
    // the same pixels said to be MapCam's: the MapCam range base, 5.2x farther
    let as_mapcam = p.process(&header(1), &px, 0, now);
    assert!(range_of(&as_mapcam) / range > 3.0, "SamCam frame as MapCam: range {:.0} m", range_of(&as_mapcam));
    let unknown = p.process(&header(9), &px, 0, now);
    assert_eq!((unknown.status, unknown.fault), (Status::InvalidFrame as u8, FrameFault::code(Some(FrameFault::UnknownCamera))));
}

/// A camera may fly its own bundle (`[[cameras]] models`): navd's pose for a SamCam frame
/// of camera 2 is, bit for bit, what an estimator of that bundle at SamCam's field of view
/// gives, and not what the top-level bundle gives for the same pixels as camera 3.
#[test]
fn a_camera_flies_its_own_bundle_when_it_names_one() {
    use bennunet::flight::messages::{FrameHeader, scan_pixels};
    use bennunet::flight::navd::{CameraEntry, NavdConfig, Processor};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cameras = root.join("models/cameras");
    let cfg = NavdConfig {
        cameras: vec![
            CameraEntry { id: 2, name: "samcam".into(), fov_deg: 20.44, models: Some(cameras.to_string_lossy().into_owned()) },
            CameraEntry { id: 3, name: "samcam-top-level".into(), fov_deg: 20.44, models: None },
        ],
        filter: bennunet::filter::FilterConfig { enabled: false, ..Default::default() },
        ..NavdConfig::default()
    };
    cfg.validate(Path::new("navd.toml")).unwrap();
    let mut p = Processor::of_config(&cfg, &trunk(), root).unwrap();
    let (px8, sun) = centred_frame(20.44, LatLon { lat_deg: -35.0, lon_deg: 200.0 }, 1800.0);
    let px: Vec<u16> = px8.iter().map(|&v| u16::from(v)).collect();
    let header = |id: u32| {
        FrameHeader { camera_id: id, width: 224, height: 224, bit_depth: 8, exposure_us: 500, crc32: scan_pixels(&px).0, ..FrameHeader::default() }
            .with_roll_prior(Some(0.0))
            .with_sun(Some(sun.map(f64::from)))
    };
    let now = std::time::Instant::now();
    let own = p.process(&header(2), &px, 0, now);
    let top = p.process(&header(3), &px, 0, now);
    let direct = |bundle: &Path| {
        let mut est = Estimator::load(bundle, &EstimatorConfig { fov_deg: 20.44, ..EstimatorConfig::default() }).unwrap();
        est.estimate(&Frame::u8(224, 224, &px8).with_roll_prior(Some(0.0)).with_sun(Some(sun))).position_m
    };
    assert_eq!(own.position_m, direct(&cameras), "camera 2 through its own bundle");
    assert_eq!(top.position_m, direct(&trunk()), "camera 3 through the top-level bundle");
    assert_ne!(own.position_m, top.position_m, "the two bundles agree to the bit: the test cannot tell them apart");
    let mut bad = cfg.clone();
    bad.cameras[0].models = Some(" ".into());
    assert!(bad.validate(Path::new("navd.toml")).unwrap_err().to_string().contains("cameras.models"));
}

/// The flown config (config/navd.toml) serves each camera through its bundle: a centred
/// re-render of the procedural asteroid (not a trained shape) in the middle of each
/// camera's band (MapCam 12 km, SamCam 2.2 km, 2xSamCam 0.85 km) comes back within 20 % of
/// its range under that camera's id, and bit for bit as an estimator of the bundle that
/// camera's entry names (2xSamCam: models/2xsamcam, bundle 15) would give it.
#[test]
fn the_flown_config_serves_each_camera_through_its_bundle() {
    use bennunet::flight::messages::{FrameHeader, scan_pixels};
    use bennunet::flight::navd::{NavdConfig, Processor};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut cfg = NavdConfig::load(&root.join("config/navd.toml")).unwrap();
    cfg.filter.enabled = false;
    let mut p = Processor::of_config(&cfg, &root.join(&cfg.models), root).unwrap();
    let band_middle = [(1, 12000.0), (2, 2200.0), (3, 850.0)];
    assert_eq!(cfg.cameras.iter().map(|c| c.id).collect::<Vec<_>>(), band_middle.map(|(id, _)| id), "config/navd.toml's cameras");
    for (c, (_, range)) in cfg.cameras.iter().zip(band_middle) {
        let (px8, sun) = centred_frame(c.fov_deg, LatLon { lat_deg: 25.0, lon_deg: 140.0 }, range);
        let px: Vec<u16> = px8.iter().map(|&v| u16::from(v)).collect();
        let header = FrameHeader {
            camera_id: c.id,
            width: 224,
            height: 224,
            bit_depth: 8,
            exposure_us: 500,
            crc32: scan_pixels(&px).0,
            ..FrameHeader::default()
        }
        .with_roll_prior(Some(0.0))
        .with_sun(Some(sun.map(f64::from)));
        let m = p.process(&header, &px, 0, std::time::Instant::now());
        assert_eq!(m.status, Status::Ok as u8, "{}: {m:?}", c.name);
        let got = m.position_m.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((got / range - 1.0).abs() < 0.2, "{} at {range} m: range {got:.0} m", c.name);
        let bundle = root.join(cfg.bundle_of(c));
        let mut est = Estimator::load(&bundle, &EstimatorConfig { fov_deg: c.fov_deg, ..cfg.estimator.clone() }).unwrap();
        let direct = est.estimate(&Frame::u8(224, 224, &px8).with_roll_prior(Some(0.0)).with_sun(Some(sun)));
        assert_eq!(m.position_m, direct.position_m, "{} through {}", c.name, bundle.display());
    }
}

/// The camera attitude known (issue "Accuracy" lever 4, `[estimator] attitude_use`): on
/// the Bennu sample frames with their true attitude, the whole attitude puts the camera
/// on the line of sight of the shift net's centre, so its direction is off the truth by
/// exactly the angle between that centre's ray and the true one (a rotation keeps
/// angles), the sector is the one it lies in and the pose's attitude is the known one;
/// the pole gives that line of sight's latitude (and its latitude band's sectors) and
/// leaves the longitude to the nets. `none` does not read the attitude, and a non-unit
/// quaternion counts as none in every mode (same bits).
#[test]
fn a_known_attitude_fixes_the_line_of_sight_and_the_nets_the_range() {
    use bennunet::estimator::AttitudeUse;
    let load = |u| Estimator::load(&trunk(), &EstimatorConfig { attitude_use: u, ..EstimatorConfig::default() }).unwrap();
    let (mut none, mut pole, mut full) = (load(AttitudeUse::None), load(AttitudeUse::Pole), load(AttitudeUse::Full));
    let camera = *full.camera();
    let angle = |a: &Vector3<f64>, b: &Vector3<f64>| a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos();
    let lat = |v: &Vector3<f64>| (v.z / v.norm()).asin().to_degrees();
    let fs = frames();
    let mut checked = 0;
    for (r, px) in fs.iter().filter(|(r, _)| r.body_fraction > 0.05 && r.eraser_sides.is_empty()).take(10) {
        assert_eq!(r.size as usize, full.source_size(), "the sample frames are at the bundle's source size");
        let frame = Frame::u8(r.size, r.size, px).with_roll_prior(Some(r.roll_deg as f32)).with_sun(sun(r));
        let base = none.estimate(&frame);
        if !base.status.has_pose() {
            continue;
        }
        checked += 1;
        assert_eq!(none.estimate(&frame.with_attitude(Some(r.q_bc))).pose_bits(), base.pose_bits(), "{}: none read it", r.file);
        for est in [&mut pole, &mut full] {
            let e = est.estimate(&frame.with_attitude(Some([2.0, 0.0, 0.0, 0.0])));
            assert_eq!(e.pose_bits(), base.pose_bits(), "{}: a non-unit attitude was read", r.file);
        }
        let truth = Vector3::from(r.position_m);
        let f = full.estimate(&frame.with_attitude(Some(r.q_bc)));
        assert!(f.status.has_pose(), "{}: {f:?}", r.file);
        let fp = Vector3::from(f.position_m);
        let centre_err = angle(
            &attitude::target_direction_c(&camera, [f.shift_px[0] as f64, f.shift_px[1] as f64]),
            &attitude::target_direction_c(&camera, r.shift_px),
        );
        let dir_err = angle(&fp, &truth);
        assert!((dir_err - centre_err).abs() < 1e-6 * (1.0 + centre_err), "{}: direction {dir_err} rad, the centre's ray {centre_err} rad", r.file);
        let q = attitude::quaternion_wxyz(r.q_bc);
        let got = attitude::quaternion_wxyz(f.q_bc);
        assert!(q.angle_to(&got) < 1e-9, "{}: the pose's attitude is not the known one", r.file);
        // ... and its roll the true one (the label's, from north-up at the true position),
        // not the prior's: only the line of sight's small error moves it
        let d = (f.roll_deg - r.roll_deg).rem_euclid(360.0);
        assert!(d.min(360.0 - d) < 0.5, "{}: roll {} against the true {}", r.file, f.roll_deg, r.roll_deg);
        let own = LatLon::of(&fp).unwrap().sector();
        assert_eq!(f.sector as usize, own.index(), "{}: not the line of sight's sector", r.file);
        let p = pole.estimate(&frame.with_attitude(Some(r.q_bc)));
        let pp = Vector3::from(p.position_m);
        assert!((lat(&pp) - lat(&fp)).abs() < 1e-9, "{}: the pole's latitude {} against the line of sight's {}", r.file, lat(&pp), lat(&fp));
        assert_eq!(p.sector / 8, own.lat_bin(), "{}: sector {} outside the line of sight's latitude band", r.file, p.sector);
    }
    assert!(checked >= 5, "only {checked} sample frames had a pose");
}
