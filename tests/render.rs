//! The renderer against an independent analytic ray tracer (spheres), its own
//! determinism and watertightness, and a real MapCam frame.

mod common;

use bennunet::albedo::Albedo;
use bennunet::attitude::{self, Pointing};
use bennunet::camera::{Camera, CameraPreset};
use bennunet::geometry::LatLon;
use bennunet::imaging::{GrayImage, metrics};
use bennunet::photometry::{PhotometricModel, Photometry};
use bennunet::render::{Antialias, RenderError, RenderSettings, Renderer, View};
use bennunet::scene::SceneAssets;
use nalgebra::Vector3;

/// Lambert surface, no phase darkening: value = reference_level * cos(incidence).
fn lambert() -> Photometry {
    Photometry { model: PhotometricModel::Lambert, phase_slope_mag_per_deg: 0.0, ..Photometry::default() }
}

fn settings(ss: u32, aa: Antialias, shadows: bool) -> RenderSettings {
    RenderSettings { supersample: ss, antialias: aa, shadows, ..RenderSettings::default() }
}

fn view(camera: Camera, lat: f64, lon: f64, range: f64, pointing: Pointing, sun: Vector3<f64>) -> View {
    let r = LatLon { lat_deg: lat, lon_deg: lon }.at_range(range);
    let att = attitude::attitude(&r, &pointing, &camera).unwrap();
    View { camera, position_b: r, attitude_bc: att, sun_b: sun, brightness: 1.0 }
}

/// Spheres (centre, radius) ray traced analytically: Lambert value at each pixel centre,
/// and whether the ray hit anything, with shadow rays towards the Sun.
fn ray_trace(v: &View, spheres: &[(Vector3<f64>, f64)], level: f64) -> (GrayImage, Vec<bool>) {
    let cam = v.camera;
    let s = v.sun_b.normalize();
    let mut img = GrayImage::new(cam.width, cam.height);
    let mut hit = vec![false; (cam.width * cam.height) as usize];
    let first_hit = |o: &Vector3<f64>, d: &Vector3<f64>| -> Option<(f64, usize)> {
        let mut best: Option<(f64, usize)> = None;
        for (k, (c, rad)) in spheres.iter().enumerate() {
            let oc = o - c;
            let b = oc.dot(d);
            let disc = b * b - (oc.norm_squared() - rad * rad);
            if disc < 0.0 {
                continue;
            }
            let t = -b - disc.sqrt();
            if t > 1e-6 && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, k));
            }
        }
        best
    };
    for j in 0..cam.height {
        for i in 0..cam.width {
            let d = (v.attitude_bc * cam.ray(i as f64 + 0.5, j as f64 + 0.5)).normalize();
            let Some((t, k)) = first_hit(&v.position_b, &d) else { continue };
            let idx = (j * cam.width + i) as usize;
            hit[idx] = true;
            let p = v.position_b + d * t;
            let n = (p - spheres[k].0).normalize();
            let mu0 = n.dot(&s);
            if mu0 <= 0.0 || first_hit(&(p + n * 1e-3), &s).is_some() {
                continue;
            }
            img.data[idx] = (level * mu0) as f32;
        }
    }
    (img, hit)
}

/// Pixels whose 3x3 neighbourhood is all hit or all missed (away from any silhouette).
fn interior(hit: &[bool], w: usize, h: usize) -> Vec<bool> {
    let mut m = vec![false; w * h];
    for j in 1..h - 1 {
        for i in 1..w - 1 {
            let c = hit[j * w + i];
            m[j * w + i] = (0..9).all(|k| hit[(j + k / 3 - 1) * w + i + k % 3 - 1] == c);
        }
    }
    m
}

#[test]
fn sphere_matches_the_analytic_ray_tracer() {
    let assets = SceneAssets::from_mesh(common::sphere(250.0, 6), Albedo::Uniform, lambert());
    let cam = Camera::from_preset(CameraPreset::SamCam, 224).unwrap();
    let sun = LatLon { lat_deg: 10.0, lon_deg: 70.0 }.unit_vector();
    let v = view(cam, 5.0, 20.0, 2000.0, Pointing { roll_deg: 33.0, shift_px: [17.0, -9.0] }, sun);
    let (want, hit) = ray_trace(&v, &[(Vector3::zeros(), 250.0)], 0.8);
    let inner = interior(&hit, 224, 224);
    for (ss, aa) in [(1, Antialias::Full), (2, Antialias::Full), (2, Antialias::Limb)] {
        let got = Renderer::new().render(&assets.scene(), &v, &settings(ss, aa, true)).unwrap();
        let (mut max_err, mut sum, mut n) = (0.0f32, 0.0f64, 0usize);
        for i in 0..want.data.len() {
            if inner[i] && hit[i] {
                let e = (got.image.data[i] - want.data[i]).abs();
                max_err = max_err.max(e);
                sum += e as f64;
                n += 1;
            }
        }
        let mean = sum / n as f64;
        eprintln!("ss {ss} {aa:?}: interior error max {max_err:.4} mean {mean:.5}");
        // The mesh is a faceted sphere (81,920 faces): its normals and silhouette differ
        // from the analytic sphere's by a fraction of a degree.
        assert!(max_err < 0.02 && mean < 0.002, "ss {ss} {aa:?}: interior error max {max_err} mean {mean}");
        // Coverage: the lit-or-dark disc has the analytic area (with AA, summed coverage).
        let area_px = got.meta.body_fraction * 224.0 * 224.0;
        let want_px = hit.iter().filter(|&&h| h).count() as f64;
        assert!((area_px / want_px - 1.0).abs() < 0.02, "ss {ss}: body {area_px} px vs {want_px}");
        // The body origin projects where the attitude says.
        let o = got.meta.origin_px.unwrap();
        assert!((o[0] - 112.0 - 17.0).abs() < 1e-6 && (o[1] - 112.0 + 9.0).abs() < 1e-6);
    }
}

#[test]
fn zero_phase_disc_centroid_is_the_projected_origin() {
    // Lommel-Seeliger at zero phase is a uniformly bright disc: its centroid is the
    // projection of the sphere centre, for any shift and roll.
    let ls = Photometry { model: PhotometricModel::LommelSeeliger, phase_slope_mag_per_deg: 0.0, ..Photometry::default() };
    let assets = SceneAssets::from_mesh(common::sphere(250.0, 6), Albedo::Uniform, ls);
    // A narrow field (MapCam): the perspective offset of a sphere's outline centre from
    // its projected centre, f tan(t) sin^2(rho) / (cos^2 t - sin^2 rho), stays under 0.05 px.
    let cam = Camera::from_preset(CameraPreset::MapCam, 224).unwrap();
    for (shift, roll) in [([0.0, 0.0], 0.0), ([40.5, -20.25], 77.0), ([-60.0, 30.0], 200.0)] {
        // At 20 km the disc is 80 px across and stays inside the frame for these shifts.
        let r = LatLon { lat_deg: -30.0, lon_deg: 300.0 }.at_range(20000.0);
        let v = view(cam, -30.0, 300.0, 20000.0, Pointing { roll_deg: roll, shift_px: shift }, r);
        let out = Renderer::new().render(&assets.scene(), &v, &settings(2, Antialias::Limb, true)).unwrap();
        let (mut m, mut mx, mut my) = (0.0, 0.0, 0.0);
        for j in 0..224 {
            for i in 0..224 {
                let w = out.image.get(i, j) as f64;
                m += w;
                mx += w * (i as f64 + 0.5);
                my += w * (j as f64 + 0.5);
            }
        }
        let (cx, cy) = (mx / m, my / m);
        let o = out.meta.origin_px.unwrap();
        assert!((cx - o[0]).abs() < 0.1 && (cy - o[1]).abs() < 0.1, "centroid ({cx}, {cy}) vs origin {o:?}");
        assert!((o[0] - 112.0 - shift[0]).abs() < 1e-6);
    }
}

#[test]
fn cast_shadow_matches_the_ray_tracer() {
    let big = common::sphere(250.0, 6);
    let small = common::sphere(45.0, 4);
    let sun = LatLon { lat_deg: 0.0, lon_deg: 0.0 }.unit_vector();
    let moon = sun * 420.0;
    let assets = SceneAssets::from_mesh(common::merge(&big, &small, moon), Albedo::Uniform, lambert());
    let cam = Camera::from_preset(CameraPreset::SamCam, 224).unwrap();
    let v = view(cam, 20.0, 50.0, 1800.0, Pointing::default(), sun);
    let (want, hit) = ray_trace(&v, &[(Vector3::zeros(), 250.0), (moon, 45.0)], 0.8);
    let got = Renderer::new().render(&assets.scene(), &v, &settings(2, Antialias::Limb, true)).unwrap();
    let no_shadow = Renderer::new().render(&assets.scene(), &v, &settings(2, Antialias::Limb, false)).unwrap();
    // Shadowed pixels: on the body, facing the Sun, but dark.
    let inner = interior(&hit, 224, 224);
    let (mut inter, mut union, mut n_want) = (0, 0, 0);
    for i in 0..want.data.len() {
        if !inner[i] || !hit[i] || no_shadow.image.data[i] < 0.05 {
            continue;
        }
        // Shadowed: under half the unshadowed value (the shadow map's PCF blurs edges).
        let w = want.data[i] < 0.5 * no_shadow.image.data[i];
        let g = got.image.data[i] < 0.5 * no_shadow.image.data[i];
        n_want += w as usize;
        inter += (w && g) as usize;
        union += (w || g) as usize;
    }
    assert!(n_want > 300, "the test scene should cast a visible shadow ({n_want} px)");
    let iou = inter as f64 / union as f64;
    assert!(iou > 0.85, "shadow IoU {iou} ({inter}/{union})");
}

#[test]
fn rendering_is_deterministic_and_buffers_do_not_leak_between_images() {
    let assets = SceneAssets::load(&Default::default(), None, "procedural", Default::default(), true).unwrap();
    let cam = Camera::from_preset(CameraPreset::MapCam, 224).unwrap();
    let sun = LatLon { lat_deg: 30.0, lon_deg: 80.0 }.unit_vector();
    let a = view(cam, 10.0, 40.0, 8000.0, Pointing { roll_deg: 10.0, shift_px: [5.0, 3.0] }, sun);
    let b = view(Camera::from_preset(CameraPreset::SamCam, 480).unwrap(), -50.0, 200.0, 1500.0, Pointing::default(), -sun);
    let st = RenderSettings::default();
    let mut r = Renderer::new();
    let a1 = r.render(&assets.scene(), &a, &st).unwrap();
    let _b = r.render(&assets.scene(), &b, &st).unwrap();
    let a2 = r.render(&assets.scene(), &a, &st).unwrap();
    let a3 = Renderer::new().render(&assets.scene(), &a, &st).unwrap();
    assert_eq!(a1.image.to_u16(), a2.image.to_u16());
    assert_eq!(a1.image.data, a3.image.data);
    assert_eq!(a1.meta, a3.meta);
    assert!(a1.meta.lit_fraction > 0.05);
}

#[test]
fn no_cracks_between_triangles() {
    // Shadows off, Sun behind the camera: every pixel inside the silhouette is lit. A
    // crack in the rasterizer would leave a black pixel inside the disc.
    let assets = SceneAssets::from_mesh(common::sphere(250.0, 7), Albedo::Uniform, lambert());
    let cam = Camera::from_preset(CameraPreset::SamCam, 480).unwrap();
    for (lat, lon) in [(0.0, 0.0), (33.0, 71.0), (-80.0, 190.0)] {
        let r = LatLon { lat_deg: lat, lon_deg: lon }.at_range(3000.0);
        let v = view(cam, lat, lon, 3000.0, Pointing::default(), r);
        let out = Renderer::new().render(&assets.scene(), &v, &settings(1, Antialias::Full, false)).unwrap();
        let (_, hit) = ray_trace(&v, &[(Vector3::zeros(), 250.0)], 0.8);
        let inner = interior(&hit, 480, 480);
        let holes = (0..hit.len()).filter(|&i| inner[i] && hit[i] && out.image.data[i] <= 0.0).count();
        assert_eq!(holes, 0, "{holes} unlit pixels inside the disc at lat {lat} lon {lon}");
    }
}

#[test]
fn bad_views_are_errors_not_panics() {
    let assets = SceneAssets::from_mesh(common::sphere(250.0, 3), Albedo::Uniform, lambert());
    let cam = Camera::from_preset(CameraPreset::MapCam, 64).unwrap();
    let good = view(cam, 0.0, 0.0, 5000.0, Pointing::default(), Vector3::x());
    let mut r = Renderer::new();
    let bad_sun = View { sun_b: Vector3::zeros(), ..good.clone() };
    assert!(matches!(r.render(&assets.scene(), &bad_sun, &RenderSettings::default()), Err(RenderError::BadSun(_))));
    let nan = View { position_b: Vector3::new(f64::NAN, 0.0, 0.0), ..good.clone() };
    assert!(matches!(r.render(&assets.scene(), &nan, &RenderSettings::default()), Err(RenderError::BadPosition(_))));
    assert!(matches!(r.render(&assets.scene(), &good, &settings(9, Antialias::Limb, true)), Err(RenderError::BadSupersample(9))));
    // A camera inside the body or looking away renders black, without error.
    let away =
        View { attitude_bc: good.attitude_bc * nalgebra::Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI), ..good.clone() };
    let out = r.render(&assets.scene(), &away, &RenderSettings::default()).unwrap();
    assert_eq!(out.meta.body_fraction, 0.0);
    assert!(out.meta.origin_px.is_none());
    let inside = View { position_b: Vector3::new(10.0, 0.0, 0.0), ..good };
    assert!(r.render(&assets.scene(), &inside, &RenderSettings::default()).is_ok());
}

#[test]
fn real_mapcam_frame_matches_our_render() {
    let Some(dd) = common::data_dir() else { return };
    use bennunet::config::ProjectConfig;
    use bennunet::validate::RealFrame;
    let cfg = ProjectConfig::default();
    let real = RealFrame::load_mapcam(&dd).unwrap();
    assert!((real.view.camera.fov_deg() - 3.98).abs() < 0.01);
    let mut assets = SceneAssets::load(&cfg, Some(&dd), "spo-v054-49k", Default::default(), true).unwrap();
    let st = RenderSettings { antialias: Antialias::Full, ..RenderSettings::default() };
    let ours = real.render(&assets, &st).unwrap().image;
    let ncc = metrics::ncc(&ours, &real.frame, Some(&real.mask)).unwrap();
    // Measured 0.351 (docs/renderer.md); the reference renders of another tool reach 0.315-0.349.
    assert!(ncc > 0.30, "NCC against the real frame {ncc}");
    // The image orientation convention: mirrored renders do not match.
    let flipped = metrics::ncc(&ours.flip_vertical(), &real.frame, Some(&real.mask)).unwrap();
    assert!(flipped < 0.1 && ncc > 3.0 * flipped, "flipped {flipped} vs {ncc}");
    // Silhouettes agree: the lit area of our render covers the real one (IoU).
    let ours_mask = bennunet::validate::lit_mask(&ours, bennunet::validate::LIT_THRESHOLD);
    let inter = ours_mask.iter().zip(&real.mask).filter(|(a, b)| **a && **b).count() as f64;
    let union = ours_mask.iter().zip(&real.mask).filter(|(a, b)| **a || **b).count() as f64;
    assert!(inter / union > 0.9, "lit-area IoU {}", inter / union);
    // The albedo map's longitude origin: the documented one beats a half-turn error.
    if let Albedo::Map(m) = assets.albedo.clone() {
        let mut turned = m.clone();
        turned.lon_offset_deg += 180.0;
        assets.albedo = Albedo::Map(turned);
        let wrong = metrics::ncc(&real.render(&assets, &st).unwrap().image, &real.frame, Some(&real.mask)).unwrap();
        assert!(ncc > wrong + 0.01, "albedo at offset 0: {ncc}, at 180: {wrong}");
    } else {
        panic!("the default config should load the albedo map");
    }
}
