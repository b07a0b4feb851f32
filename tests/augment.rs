//! Augmentations against re-rendering the same geometry.

mod common;

use bennunet::albedo::Albedo;
use bennunet::attitude::{self, Pointing};
use bennunet::augment::{self, AugmentLabel, Eraser};
use bennunet::camera::{Camera, CameraPreset};
use bennunet::geometry::LatLon;
use bennunet::imaging::GrayImage;
use bennunet::render::{Antialias, RenderSettings, Renderer, View};
use bennunet::rng::SplitMix64;
use bennunet::scene::SceneAssets;

fn assets() -> SceneAssets {
    let cfg = bennunet::config::ProjectConfig::default();
    let mut spec = cfg.procedural.clone();
    spec.subdivisions = 5;
    let mesh = bennunet::shape::procedural::generate(&spec).unwrap();
    SceneAssets::from_mesh(mesh, Albedo::Uniform, cfg.photometry.clone())
}

fn render(a: &SceneAssets, cam: Camera, p: Pointing) -> GrayImage {
    let r = LatLon { lat_deg: 25.0, lon_deg: 130.0 }.at_range(match cam.fov_deg() < 5.0 {
        true => 9000.0,
        false => 1800.0,
    });
    let sun = LatLon { lat_deg: 10.0, lon_deg: 170.0 }.unit_vector();
    let att = attitude::attitude(&r, &p, &cam).unwrap();
    let v = View { camera: cam, position_b: r, attitude_bc: att, sun_b: sun, brightness: 1.0 };
    let st = RenderSettings { antialias: Antialias::Full, ..RenderSettings::default() };
    Renderer::new().render(&a.scene(), &v, &st).unwrap().image
}

/// Mean absolute difference over pixels at least `margin` px inside the frame.
fn mae(a: &GrayImage, b: &GrayImage, margin: u32) -> f64 {
    let (mut s, mut n) = (0.0, 0.0);
    for j in margin..a.height - margin {
        for i in margin..a.width - margin {
            s += (a.get(i, j) - b.get(i, j)).abs() as f64;
            n += 1.0;
        }
    }
    s / n
}

fn mean(a: &GrayImage) -> f64 {
    a.data.iter().map(|&v| v as f64).sum::<f64>() / a.data.len() as f64
}

#[test]
fn rotation_matches_a_rerendered_roll() {
    let a = assets();
    let cam = Camera::from_preset(CameraPreset::SamCam, 160).unwrap();
    let base = Pointing { roll_deg: 10.0, shift_px: [12.0, -7.0] };
    let img = render(&a, cam, base);
    for angle in [30.0, 137.0, 270.0] {
        let mut label = AugmentLabel::new(base.roll_deg, base.shift_px);
        let rotated = augment::rotate(&img, angle, &mut label);
        let truth = render(&a, cam, Pointing { roll_deg: label.roll_deg, shift_px: label.shift_px });
        let e = mae(&rotated, &truth, 2);
        eprintln!(
            "rotation {angle}: MAE {e:.5}, mean {:.5}, MAE without the label update {:.5}",
            mean(&truth),
            mae(&rotated, &render(&a, cam, base), 2)
        );
        // Interpolation of a rendered image against a fresh render: a few % of the mean level.
        // Measured 0.003 (bilinear resampling); without the label update 0.09-0.28.
        assert!(e < 0.02, "angle {angle}: MAE {e}");
        // The label update is the exact geometry: the rolled attitude puts the origin at the new shift.
        let r = LatLon { lat_deg: 25.0, lon_deg: 130.0 }.at_range(1800.0);
        let att = attitude::attitude(&r, &Pointing { roll_deg: label.roll_deg, shift_px: label.shift_px }, &cam).unwrap();
        let want =
            attitude::attitude(&r, &base, &cam).unwrap() * nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), f64::to_radians(angle));
        assert!((att.matrix() - want.matrix()).norm() < 1e-9, "label update is not a roll about the boresight");
    }
}

#[test]
fn translation_matches_a_rerendered_shift_in_a_narrow_field() {
    let a = assets();
    let cam = Camera::from_preset(CameraPreset::MapCam, 160).unwrap();
    let img = render(&a, cam, Pointing::default());
    for t in [[20.0, 0.0], [-35.5, 22.25]] {
        let mut label = AugmentLabel::new(0.0, [0.0, 0.0]);
        let moved = augment::translate(&img, t, &mut label);
        assert_eq!(label.shift_px, t);
        let truth = render(&a, cam, Pointing { roll_deg: 0.0, shift_px: label.shift_px });
        let e = mae(&moved, &truth, 40);
        eprintln!("shift {t:?}: MAE {e:.5}, mean {:.5}, MAE without the label update {:.5}", mean(&truth), mae(&moved, &img, 40));
        // Measured 0.0001-0.007; without the label update 0.17-0.27.
        assert!(e < 0.02, "shift {t:?}: MAE {e}");
    }
}

#[test]
fn photometric_effects_and_eraser_update_labels() {
    let mut img = GrayImage { width: 8, height: 6, data: (0..48).map(|k| k as f32 / 100.0).collect() };
    let mut label = AugmentLabel::new(0.0, [0.0, 0.0]);
    augment::brightness(&mut img, 3.0, &mut label);
    assert_eq!(label.brightness, 3.0);
    assert_eq!(img.get(7, 5), 1.0, "saturates at full scale");
    assert!((img.get(1, 0) - 0.03).abs() < 1e-6);
    augment::erase(&mut img, Eraser { left: 2, top: 1, right: 0, bottom: 0 }, &mut label);
    assert_eq!(label.eraser.sides(), "LT");
    assert!((0..6).all(|j| img.get(0, j) == 0.0 && img.get(1, j) == 0.0));
    assert!((0..8).all(|i| img.get(i, 0) == 0.0));
    assert!(img.get(2, 1) > 0.0);
    let before = img.clone();
    augment::noise(&mut img, 0.05, 7, &mut label);
    assert_eq!(label.noise_sigma, 0.05);
    assert_ne!(img, before);
    let mut again = before.clone();
    augment::noise(&mut again, 0.05, 7, &mut AugmentLabel::default());
    assert_eq!(img, again, "noise is deterministic for a seed");
    // Random erasers: one side or two contiguous sides, each at most half the image.
    let mut rng = SplitMix64::new(3);
    for _ in 0..500 {
        let e = Eraser::random(&mut rng, 224, 160, 0.5);
        let s = e.sides();
        assert!(["L", "T", "R", "B", "LT", "TR", "RB", "LB"].contains(&s.as_str()), "{s}");
        assert!(e.left <= 112 && e.right <= 112 && e.top <= 80 && e.bottom <= 80);
    }
}
