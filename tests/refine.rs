//! Render-and-compare refinement against frames rendered at a known pose (the embedded
//! procedural asteroid with its albedo map): the frame is rendered at 224 px with the
//! data sets' settings, the refiner compares at 112 px with its own, so the match is
//! never exact.

use bennunet::albedo::{Albedo, AlbedoMap};
use bennunet::attitude::{self, Pointing};
use bennunet::camera::{Camera, CameraPreset};
use bennunet::geometry::LatLon;
use bennunet::imaging::GrayImage;
use bennunet::refine::{RefineConfig, Refiner, Start};
use bennunet::render::{RenderSettings, Renderer, View};
use bennunet::scene::SceneAssets;
use nalgebra::Vector3;

fn assets() -> SceneAssets {
    let cfg = bennunet::config::ProjectConfig::default();
    let spec = bennunet::shape::procedural::ProceduralSpec { subdivisions: 5, ..cfg.procedural.clone() };
    let mesh = bennunet::shape::procedural::generate(&spec).unwrap();
    let albedo = Albedo::Map(AlbedoMap::procedural(spec.seed, 512, cfg.body.mean_radius_m));
    SceneAssets::from_mesh(mesh, albedo, cfg.photometry.clone())
}

struct Truth {
    r: Vector3<f64>,
    roll_deg: f64,
    shift_px: [f64; 2],
    sun_c: Vector3<f64>,
    /// The camera attitude R_BC the frame was rendered with.
    attitude_bc: nalgebra::Rotation3<f64>,
    /// The phase at the body's centre (deg), from the line of sight and the Sun in B.
    phase_deg: f64,
}

/// The frame (224 px, MapCam, brightness 1.3 so that some pixels clip) at a pose, and
/// that pose.
fn frame(a: &SceneAssets) -> (GrayImage, Truth) {
    let cam = Camera::from_preset(CameraPreset::MapCam, 224).unwrap();
    let r = LatLon { lat_deg: 25.0, lon_deg: 130.0 }.at_range(9000.0);
    let p = Pointing { roll_deg: 10.0, shift_px: [6.0, -4.0] };
    let att = attitude::attitude(&r, &p, &cam).unwrap();
    let sun_b = LatLon { lat_deg: 5.0, lon_deg: 165.0 }.unit_vector();
    let v = View { camera: cam, position_b: r, attitude_bc: att, sun_b, brightness: 1.3 };
    let img = Renderer::new().render(&a.scene(), &v, &RenderSettings::default()).unwrap().image;
    let phase_deg = r.normalize().dot(&sun_b).acos().to_degrees();
    (img, Truth { r, roll_deg: p.roll_deg, shift_px: p.shift_px, sun_c: att.inverse() * sun_b, attitude_bc: att, phase_deg })
}

fn pct(a: &[f64; 3], b: &Vector3<f64>) -> f64 {
    100.0 * (Vector3::from(*a) - b).norm() / b.norm()
}

#[test]
fn a_start_a_few_percent_off_converges_to_the_rendered_pose() {
    let a = assets();
    let (img, t) = frame(&a);
    let cfg = RefineConfig::default();
    let mut refiner = Refiner::new(&cfg, a.scene(), &RenderSettings::default(), CameraPreset::MapCam.fov_deg()).unwrap();
    // 3 % of range off: 1.5 deg in direction (north-east) and 1 % in range, shift 3 px off
    let u = t.r.normalize();
    let east = Vector3::z().cross(&u).normalize();
    let off = (u + (east + u.cross(&east)) * (1.5f64.to_radians() / 2f64.sqrt())).normalize() * t.r.norm() * 1.01;
    let start =
        Start { position_m: off, roll_deg: t.roll_deg, shift_px: [t.shift_px[0] + 3.0, t.shift_px[1] - 2.0], sun_c: t.sun_c, attitude_bc: None };
    let before = pct(&[off.x, off.y, off.z], &t.r);
    let out = refiner.refine(&img, &start).unwrap();
    let after = pct(&out.position_m, &t.r);
    assert!(before > 2.0, "start {before} %");
    assert!(out.converged, "{out:?}");
    // a third of the start's error at most (the search's resolution at 9 km and 112 then
    // 224 px is a few tenths of a per cent of range, docs/refine.md)
    assert!(after < 1.0 && after < before / 3.0, "refined to {after} % of range from {before} %: {out:?}");
    assert!(out.ncc >= cfg.min_ncc && out.detail_ncc >= cfg.min_detail_ncc, "{out:?}");
    let shift_err = (out.shift_px[0] - t.shift_px[0]).hypot(out.shift_px[1] - t.shift_px[1]);
    assert!(shift_err < 1.0, "shift off by {shift_err} px: {out:?}");
    // two searches (the second from the answer moved by verify_offset_pct), each within its budget
    assert!(out.renders <= 2 * cfg.max_renders);
    assert!(out.verify_pct.is_some_and(|d| d <= cfg.verify_agree_pct), "the second search came back elsewhere: {out:?}");
    assert!(out.detail_peak >= cfg.min_detail_peak, "the right place is a peak of the detail match: {out:?}");
    // the detail-peak threshold decides the verdict only: the same search, the same answer
    // (one search each: the second search's agreement would converge it anyway)
    let fov = CameraPreset::MapCam.fov_deg();
    let single = RefineConfig { verify_offset_pct: 0.0, ..cfg.clone() };
    let once = Refiner::new(&single, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap();
    let strict = RefineConfig { min_detail_peak: 2.0, ..single };
    let again = Refiner::new(&strict, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap();
    assert!(once.converged, "{once:?}");
    assert_eq!((again.position_m, again.detail_peak, again.renders), (once.position_m, once.detail_peak, once.renders));
    assert!(!again.converged, "a detail peak above 2 cannot be reached: {again:?}");
}

/// With the camera attitude known, the pointing is a measurement: the body's place in the
/// frame fixes the direction, so a start 1.5 % off across the line of sight (and 0.5 %
/// long) comes back to the rendered pose, and the answer's shift is the frame's. A known
/// attitude turned by 0.1 deg about the camera's X axis moves the answer by the range times
/// 0.1 deg across the line of sight (the body stays where the frame shows it), not along it.
#[test]
fn with_the_attitude_known_the_answer_follows_it_across_the_line_of_sight() {
    let a = assets();
    let (img, t) = frame(&a);
    let cfg = RefineConfig::default();
    let fov = CameraPreset::MapCam.fov_deg();
    let u = t.r.normalize();
    let east = Vector3::z().cross(&u).normalize();
    let off = (u + east * 0.015).normalize() * t.r.norm() * 1.005;
    // the shift and roll given are wrong on purpose: with an attitude they are unused
    let start = Start { position_m: off, roll_deg: t.roll_deg + 5.0, shift_px: [0.0, 0.0], sun_c: t.sun_c, attitude_bc: Some(t.attitude_bc) };
    let mut refiner = Refiner::new(&cfg, a.scene(), &RenderSettings::default(), fov).unwrap();
    let exact = refiner.refine(&img, &start).unwrap();
    let err = pct(&exact.position_m, &t.r);
    assert!(exact.converged && err < 0.2, "refined to {err} % of range: {exact:?}");
    let shift_err = (exact.shift_px[0] - t.shift_px[0]).hypot(exact.shift_px[1] - t.shift_px[1]);
    assert!(shift_err < 0.5, "the answer's shift is {shift_err} px off the frame's: {exact:?}");
    assert!((exact.roll_deg - t.roll_deg).abs() < 0.05, "the answer's roll {} against {}", exact.roll_deg, t.roll_deg);
    let turn = 0.1f64.to_radians();
    let turned = Start { attitude_bc: Some(t.attitude_bc * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), turn)), ..start };
    let moved = refiner.refine(&img, &turned).unwrap();
    let d = Vector3::from(moved.position_m) - Vector3::from(exact.position_m);
    let (along, across) = (d.dot(&u), (d - u * d.dot(&u)).norm());
    let want = t.r.norm() * turn;
    assert!(moved.converged, "{moved:?}");
    assert!((across / want - 1.0).abs() < 0.25, "moved {across} m across the line of sight, want {want} m");
    assert!(along.abs() < 0.25 * want, "moved {along} m along the line of sight");
}

/// A start `deg` degrees of direction off the truth (north-east), 1 % long in range, the
/// shift (3, -2) px off.
fn off_by(t: &Truth, deg: f64) -> Start {
    let u = t.r.normalize();
    let east = Vector3::z().cross(&u).normalize();
    let off = (u + (east + u.cross(&east)) * (deg.to_radians().tan() / 2f64.sqrt())).normalize() * t.r.norm() * 1.01;
    Start { position_m: off, roll_deg: t.roll_deg, shift_px: [t.shift_px[0] + 3.0, t.shift_px[1] - 2.0], sun_c: t.sun_c, attitude_bc: None }
}

#[test]
fn a_start_12_percent_off_comes_back_through_the_grid_within_its_budget() {
    let a = assets();
    let (img, t) = frame(&a);
    // 7 deg off (12 % of range): the grid (10 deg, 2.5 deg apart) has a direction within
    // 1.5 deg of the truth, and the search goes on from the best of its 61
    let start = off_by(&t, 7.0);
    let before = pct(&[start.position_m.x, start.position_m.y, start.position_m.z], &t.r);
    assert!(before > 10.0, "start {before} %");
    let cfg = RefineConfig { grid_radius_deg: 10.0, grid_rings: 4, ..RefineConfig::default() };
    let mut refiner = Refiner::new(&cfg, a.scene(), &RenderSettings::default(), CameraPreset::MapCam.fov_deg()).unwrap();
    let out = refiner.refine(&img, &start).unwrap();
    let after = pct(&out.position_m, &t.r);
    assert!(out.converged && after < 1.0, "refined to {after} % of range from {before} %: {out:?}");
    // the grid's renders are within the budget: 1 + 61 of them, then the search
    assert!(out.renders > cfg.grid_renders() && out.renders <= 2 * cfg.max_renders, "{out:?}");
    // a budget that cannot hold the grid and one round of the search is refused by key
    let small = RefineConfig { max_renders: 60, ..cfg };
    let e = Refiner::new(&small, a.scene(), &RenderSettings::default(), 4.0).err().unwrap().to_string();
    assert!(e.contains("max_renders") && e.contains("grid"), "{e}");
}

/// The second search decides where the matches cannot: with thresholds no answer can
/// reach (as against a shape model unlike the frame's, whose good answers match poorly),
/// the answer both searches come back to is still converged, and without the second
/// search it is not.
#[test]
fn an_answer_both_searches_come_back_to_is_converged_whatever_the_thresholds() {
    let a = assets();
    let (img, t) = frame(&a);
    let strict = RefineConfig { min_ncc: 1.0, ..RefineConfig::default() };
    let start = off_by(&t, 1.5);
    let fov = CameraPreset::MapCam.fov_deg();
    let out = Refiner::new(&strict, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap();
    let err = pct(&out.position_m, &t.r);
    assert!(out.ncc < strict.min_ncc && out.converged, "{out:?}");
    assert!(out.verify_pct.is_some_and(|d| d <= strict.verify_agree_pct) && err < 1.0, "{err} % of range: {out:?}");
    let single = RefineConfig { verify_offset_pct: 0.0, ..strict };
    let one = Refiner::new(&single, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap();
    assert!(!one.converged && one.verify_pct.is_none() && one.renders <= single.max_renders, "{one:?}");
}

/// More second searches keep the best match of a superset of the searches one second
/// search makes (the first of their directions is its): the answer matches at least as
/// well, from more renders; and their count is refused outside 1-4, by name.
#[test]
fn more_second_searches_never_match_worse() {
    let a = assets();
    let (img, t) = frame(&a);
    let start = off_by(&t, 2.0);
    let fov = CameraPreset::MapCam.fov_deg();
    let run = |n: u32| {
        let cfg = RefineConfig { verify_searches: n, ..RefineConfig::default() };
        Refiner::new(&cfg, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap()
    };
    let (one, three) = (run(1), run(3));
    assert!(three.ncc >= one.ncc && three.renders > one.renders, "one {one:?}\nthree {three:?}");
    assert!(three.verify_pct.is_some_and(|d| d.is_finite()), "{three:?}");
    for n in [0, 5] {
        let bad = RefineConfig { verify_searches: n, ..RefineConfig::default() };
        let e = Refiner::new(&bad, a.scene(), &RenderSettings::default(), fov).err().unwrap().to_string();
        assert!(e.contains("verify_searches"), "{e}");
    }
}

/// A limit on how far apart the searches may end changes what is declared, never the
/// answer: the same position, match and renders, converged only where the limit-free one
/// is and the nearest other search ended within the limit; below the agreement it is
/// refused by name.
#[test]
fn the_limit_on_where_the_searches_end_only_withdraws_the_declaration() {
    let a = assets();
    let (img, t) = frame(&a);
    let fov = CameraPreset::MapCam.fov_deg();
    let free = RefineConfig { verify_max_apart_pct: 0.0, verify_agree_above_phase_deg: 180.0, ..RefineConfig::default() };
    let limit = free.verify_agree_pct;
    let limited = RefineConfig { verify_max_apart_pct: limit, ..free.clone() };
    let mut seen = Vec::new();
    for deg in [2.0, 6.0] {
        let start = off_by(&t, deg);
        let one = Refiner::new(&free, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap();
        let two = Refiner::new(&limited, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap();
        assert_eq!((one.position_m, one.ncc.to_bits(), one.renders), (two.position_m, two.ncc.to_bits(), two.renders), "the answer moved");
        let apart = one.verify_pct.expect("a second search ran");
        assert_eq!(two.converged, one.converged && apart <= limit, "{deg} deg off: apart {apart} %, free {one:?}\nlimited {two:?}");
        seen.push((one.converged, apart));
    }
    // the fixture has both: one answer the thresholds pass with its searches 0.69 % apart
    // (withdrawn), one they came back to (kept)
    assert!(
        seen.iter().any(|&(c, d)| c && d > limit) && seen.iter().any(|&(c, d)| c && d <= limit),
        "the starts no longer exercise both cases: {seen:?}"
    );
    let bad = RefineConfig { verify_max_apart_pct: 0.5 * free.verify_agree_pct, ..free };
    let e = Refiner::new(&bad, a.scene(), &RenderSettings::default(), fov).err().unwrap().to_string();
    assert!(e.contains("verify_max_apart_pct"), "{e}");
}

/// Above the phase limit only an answer the searches came back to is declared, below it
/// the limit changes nothing; the answer never moves. The frame's phase (the truth's line
/// of sight against its Sun, 36 deg) is set 10 deg inside and outside the limit, so the
/// refiner's own phase of its answer must be within 10 deg of it.
#[test]
fn above_the_phase_limit_only_an_answer_the_searches_came_back_to_is_declared() {
    let a = assets();
    let (img, t) = frame(&a);
    let fov = CameraPreset::MapCam.fov_deg();
    let phase = t.phase_deg;
    let free = RefineConfig { verify_max_apart_pct: 0.0, verify_agree_above_phase_deg: 180.0, ..RefineConfig::default() };
    let agree = free.verify_agree_pct;
    let above = RefineConfig { verify_agree_above_phase_deg: phase - 10.0, ..free.clone() };
    let below = RefineConfig { verify_agree_above_phase_deg: phase + 10.0, ..free.clone() };
    let mut seen = Vec::new();
    for deg in [2.0, 6.0] {
        let start = off_by(&t, deg);
        let run = |cfg: &RefineConfig| Refiner::new(cfg, a.scene(), &RenderSettings::default(), fov).unwrap().refine(&img, &start).unwrap();
        let (one, crescent, lit) = (run(&free), run(&above), run(&below));
        for other in [&crescent, &lit] {
            assert_eq!((one.position_m, one.ncc.to_bits(), one.renders), (other.position_m, other.ncc.to_bits(), other.renders), "the answer moved");
        }
        let apart = one.verify_pct.expect("a second search ran");
        assert_eq!(lit.converged, one.converged, "{deg} deg off, below the limit: {one:?}\n{lit:?}");
        assert_eq!(crescent.converged, one.converged && apart <= agree, "{deg} deg off, above the limit: apart {apart} %\n{one:?}\n{crescent:?}");
        seen.push((one.converged, apart));
    }
    assert!(
        seen.iter().any(|&(c, d)| c && d > agree) && seen.iter().any(|&(c, d)| c && d <= agree),
        "the starts no longer exercise both cases: {seen:?}"
    );
    let bad = RefineConfig { verify_agree_above_phase_deg: 190.0, ..free };
    let e = Refiner::new(&bad, a.scene(), &RenderSettings::default(), fov).err().unwrap().to_string();
    assert!(e.contains("verify_agree_above_phase_deg"), "{e}");
}

#[test]
fn a_start_on_the_wrong_side_is_never_a_converged_bad_answer() {
    let a = assets();
    let (img, t) = frame(&a);
    let cfg = RefineConfig { max_renders: 200, ..RefineConfig::default() };
    let mut refiner = Refiner::new(&cfg, a.scene(), &RenderSettings::default(), CameraPreset::MapCam.fov_deg()).unwrap();
    let wrong = LatLon { lat_deg: -30.0, lon_deg: 300.0 }.at_range(9000.0);
    let start = Start { position_m: wrong, roll_deg: t.roll_deg, shift_px: t.shift_px, sun_c: t.sun_c, attitude_bc: None };
    let out = refiner.refine(&img, &start).unwrap();
    let err = pct(&out.position_m, &t.r);
    assert!(err <= 5.0 || !out.converged, "a {err} % answer declared converged: {out:?}");
    // the budget holds
    assert!(out.renders <= 2 * 200, "{out:?}");
}

#[test]
fn bad_settings_and_frames_are_refused_with_the_key() {
    let a = assets();
    let bad = RefineConfig { min_step_deg: 5.0, step_deg: 2.0, ..RefineConfig::default() };
    let e = Refiner::new(&bad, a.scene(), &RenderSettings::default(), 4.0).err().unwrap().to_string();
    assert!(e.contains("min_step_deg"), "{e}");
    let bad = RefineConfig { min_detail_peak: 2.5, ..RefineConfig::default() };
    let e = Refiner::new(&bad, a.scene(), &RenderSettings::default(), 4.0).err().unwrap().to_string();
    assert!(e.contains("min_detail_peak") && e.contains("-2: off"), "{e}");
    let loose = RefineConfig { verify_offset_pct: 2.0, verify_agree_pct: 1.5, ..RefineConfig::default() };
    let e = Refiner::new(&loose, a.scene(), &RenderSettings::default(), 4.0).err().unwrap().to_string();
    assert!(e.contains("verify_agree_pct") && e.contains("half of verify_offset_pct"), "{e}");
    let mut r = Refiner::new(&RefineConfig::default(), a.scene(), &RenderSettings::default(), 4.0).unwrap();
    let start = Start { position_m: Vector3::new(9000.0, 0.0, 0.0), roll_deg: 0.0, shift_px: [0.0; 2], sun_c: Vector3::z(), attitude_bc: None };
    let e = r.refine(&GrayImage::new(64, 48), &start).err().unwrap().to_string();
    assert!(e.contains("64 x 48"), "{e}");
    let zero = Start { position_m: Vector3::zeros(), ..start };
    assert!(r.refine(&GrayImage::new(112, 112), &zero).is_err());
}
