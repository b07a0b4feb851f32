//! The conventions of docs/conventions.md, checked against independent geometry.

use bennunet::attitude::{self, Pointing};
use bennunet::camera::{Camera, CameraPreset};
use bennunet::geometry::{LatLon, SectorId, extended_sector_mask, wrap_lon};
use bennunet::rng::SplitMix64;
use nalgebra::Vector3;

fn ll(lat: f64, lon: f64) -> LatLon {
    LatLon { lat_deg: lat, lon_deg: lon }
}

fn sector(lat: f64, lon: f64) -> u32 {
    ll(lat, lon).sector().into()
}

#[test]
fn sector_ids_at_boundaries() {
    assert_eq!(sector(-90.0, 0.0), 0);
    assert_eq!(sector(-45.0001, 0.0), 0);
    assert_eq!(sector(-45.0, 0.0), 8);
    assert_eq!(sector(-0.0001, 44.9999), 8);
    assert_eq!(sector(0.0, 45.0), 17);
    assert_eq!(sector(44.9999, 359.9999), 23);
    assert_eq!(sector(45.0, 0.0), 24);
    assert_eq!(sector(90.0, 359.9999), 31);
    assert_eq!(sector(90.0, 0.0), 24);
    // Longitude wraps: 360 is 0, a hair below 0 is bin 7.
    assert_eq!(sector(10.0, 360.0), 16);
    assert_eq!(sector(10.0, -0.0001), 23);
    assert_eq!(sector(10.0, 720.0 + 100.0), 18);
    assert!(SectorId::new(32).is_err());
    assert_eq!(SectorId::all().count(), 32);
}

/// The border distance against brute force: the smallest angle to points sampled along
/// the three border parallels and the eight border meridians.
#[test]
fn border_distance_is_the_angle_to_the_nearest_border_point() {
    let mut border = Vec::new();
    for k in 0..=7200 {
        let t = k as f64 * 0.05;
        for lat in [-45.0, 0.0, 45.0] {
            border.push(ll(lat, t).unit_vector());
        }
        if t <= 180.0 {
            for m in 0..8 {
                border.push(ll(t - 90.0, 45.0 * m as f64).unit_vector());
            }
        }
    }
    let mut rng = SplitMix64::new(22);
    for _ in 0..300 {
        let p = ll((2.0 * rng.uniform() - 1.0).asin().to_degrees(), 360.0 * rng.uniform());
        let u = p.unit_vector();
        let brute = border.iter().map(|b| u.dot(b).clamp(-1.0, 1.0).acos().to_degrees()).fold(f64::INFINITY, f64::min);
        let d = p.border_distance_deg();
        assert!((d - brute).abs() < 0.05, "{p:?}: {d} vs brute force {brute}");
    }
    // a sector's centre: 22.5 deg to the parallels, asin(cos 22.5 sin 22.5) to the meridians
    let c = ll(22.5, 22.5).border_distance_deg();
    assert!((c - (22.5f64.to_radians().cos() * 22.5f64.to_radians().sin()).asin().to_degrees()).abs() < 1e-9);
    assert!(ll(10.0, 90.0).border_distance_deg() < 1e-9);
    // near the pole every meridian is close
    let near_pole = (89.0f64.to_radians().cos() * 10.0f64.to_radians().sin()).asin().to_degrees();
    assert!((ll(89.0, 10.0).border_distance_deg() - near_pole).abs() < 1e-9);
}

#[test]
fn sector_bounds_and_ids_agree() {
    for s in SectorId::all() {
        let b = s.bounds();
        assert_eq!(u32::from(s), 8 * s.lat_bin() as u32 + s.lon_bin() as u32);
        assert_eq!(s.centre().sector(), s);
        // The lower corner belongs to the sector, the upper corner to the next ones.
        assert_eq!(ll(b.lat_lo_deg, b.lon_lo_deg).sector(), s);
        assert!(b.contains(ll(b.lat_lo_deg, b.lon_lo_deg)));
        assert!(!b.contains(ll(b.lat_lo_deg, b.lon_hi_deg)));
        assert_eq!(b.contains(ll(b.lat_hi_deg, b.lon_lo_deg)), b.lat_hi_deg == 90.0);
    }
}

#[test]
fn extended_sectors_widen_by_nine_degrees() {
    let s0 = SectorId::new(0).unwrap();
    let e = s0.extended_bounds();
    assert_eq!((e.lat_lo_deg, e.lat_hi_deg, e.lon_lo_deg, e.lon_hi_deg), (-90.0, -36.0, -9.0, 54.0));
    assert!(e.contains(ll(-36.0001, 351.1)));
    assert!(!e.contains(ll(-35.9, 10.0)));
    assert!(e.contains(ll(-60.0, 53.9)));
    assert!(!e.contains(ll(-60.0, 54.1)));
    assert!(!e.contains(ll(-60.0, 350.9)));
    // The top row clamps at +90 and includes the pole.
    let top = SectorId::new(31).unwrap().extended_bounds();
    assert_eq!((top.lat_lo_deg, top.lat_hi_deg), (36.0, 90.0));
    assert!(top.contains(ll(90.0, 0.0)));
    // lat 0, lon 0 sits on four sector corners: it is in the extended sectors 8, 15, 16, 23.
    assert_eq!(extended_sector_mask(ll(0.0, 0.0)), (1 << 8) | (1 << 15) | (1 << 16) | (1 << 23));
    // Every direction is inside its own extended sector.
    let mut rng = SplitMix64::new(5);
    for _ in 0..2000 {
        let d = rng.unit_vector();
        let l = LatLon::of(&Vector3::new(d[0], d[1], d[2])).unwrap();
        let own = u32::from(l.sector());
        assert!(extended_sector_mask(l) & (1 << own) != 0, "{l:?} not in its extended sector {own}");
    }
}

#[test]
fn lat_lon_round_trip_and_wrap() {
    let mut rng = SplitMix64::new(1);
    for _ in 0..1000 {
        let l = ll(rng.range(-89.9, 89.9), rng.range(0.0, 360.0));
        let back = LatLon::of(&l.at_range(1234.0)).unwrap();
        assert!((back.lat_deg - l.lat_deg).abs() < 1e-9 && (back.lon_deg - l.lon_deg).abs() < 1e-9);
    }
    assert_eq!(LatLon::of(&Vector3::new(0.0, -1.0, 0.0)).unwrap().lon_deg, 270.0);
    assert_eq!(wrap_lon(-1e-18), 0.0);
    assert!(LatLon::of(&Vector3::zeros()).is_err());
}

#[test]
fn camera_presets_and_pixel_angle_round_trip() {
    for p in CameraPreset::ALL {
        for size in [224, 480, 1024] {
            let c = Camera::from_preset(p, size).unwrap();
            assert!((c.fov_deg() - p.fov_deg()).abs() < 1e-12);
            // The image edge is half the field of view off the boresight.
            assert!((c.pixels_to_angle(size as f64 / 2.0).to_degrees() - p.fov_deg() / 2.0).abs() < 1e-12);
            for x in [-100.0, -1.5, 0.0, 0.25, 37.0] {
                assert!((c.angle_to_pixels(c.pixels_to_angle(x)) - x).abs() < 1e-9);
            }
            // project(ray(u, v)) = (u, v)
            let (u, v) = c.project(&c.ray(17.25, 200.5)).unwrap();
            assert!((u - 17.25).abs() < 1e-9 && (v - 200.5).abs() < 1e-9);
        }
    }
    assert!(Camera::new(0.0, 224, 224).is_err());
    assert!(Camera::new(3.97, 2, 224).is_err());
    assert!("nope".parse::<CameraPreset>().is_err());
}

#[test]
fn nadir_attitude_points_at_the_origin_with_north_up() {
    let mut rng = SplitMix64::new(2);
    for _ in 0..500 {
        let l = ll(rng.range(-89.0, 89.0), rng.range(0.0, 360.0));
        let r = l.at_range(rng.range(500.0, 20000.0));
        let a = attitude::nadir(&r).unwrap();
        let m = a.matrix();
        assert!((m.determinant() - 1.0).abs() < 1e-12);
        assert!((m.transpose() * m - nalgebra::Matrix3::identity()).norm() < 1e-12);
        let z = m.column(2).into_owned();
        assert!((z + r.normalize()).norm() < 1e-12, "boresight not towards the origin");
        // Image up (-Y_C) has a positive component along body +Z, and X_C is horizontal.
        let up = -m.column(1).into_owned();
        assert!(up.z > 0.0);
        assert!(m.column(0).z.abs() < 1e-12);
    }
    // Over a pole the reference switches to +X_B: up along the projection of +X_B.
    let a = attitude::nadir(&Vector3::new(0.0, 0.0, 1000.0)).unwrap();
    let up = -a.matrix().column(1).into_owned();
    assert!((up - Vector3::x()).norm() < 1e-12);
}

#[test]
fn roll_rotates_the_image_by_minus_roll() {
    let cam = Camera::from_preset(CameraPreset::SamCam, 224).unwrap();
    let r = ll(20.0, 40.0).at_range(2000.0);
    let nad = attitude::attitude(&r, &Pointing::default(), &cam).unwrap();
    let roll = 30.0;
    let rolled = attitude::attitude(&r, &Pointing { roll_deg: roll, shift_px: [0.0, 0.0] }, &cam).unwrap();
    // A body point near the sub-camera point.
    let p = ll(21.0, 41.5).at_range(250.0);
    let angle = |att: &nalgebra::Rotation3<f64>| {
        let (u, v) = cam.project(&(att.inverse() * (p - r))).unwrap();
        (v - cam.cy).atan2(u - cam.cx).to_degrees()
    };
    let d = wrap_lon(angle(&rolled) - angle(&nad));
    assert!((d - (360.0 - roll)).abs() < 1e-9, "image angle changed by {d}");
}

#[test]
fn shift_moves_the_projected_origin_and_round_trips() {
    let mut rng = SplitMix64::new(3);
    for p in CameraPreset::ALL {
        let cam = Camera::from_preset(p, 224).unwrap();
        for _ in 0..200 {
            let r = ll(rng.range(-80.0, 80.0), rng.range(0.0, 360.0)).at_range(rng.range(700.0, 20000.0));
            let pointing = Pointing { roll_deg: rng.range(0.0, 360.0), shift_px: [rng.range(-120.0, 120.0), rng.range(-120.0, 120.0)] };
            let att = attitude::attitude(&r, &pointing, &cam).unwrap();
            let (u, v) = cam.project(&(att.inverse() * (-r))).unwrap();
            assert!((u - cam.cx - pointing.shift_px[0]).abs() < 1e-7 && (v - cam.cy - pointing.shift_px[1]).abs() < 1e-7);
            // Off-nadir angle: the boresight is atan(|shift| / f) from the target.
            let off = att.matrix().column(2).dot(&(-r.normalize())).clamp(-1.0, 1.0).acos();
            let want = (pointing.shift_px[0].hypot(pointing.shift_px[1]) / cam.f_px).atan();
            assert!((off - want).abs() < 1e-9);
            let back = attitude::pointing_of(&r, &att, &cam).unwrap().unwrap();
            let droll = wrap_lon(back.roll_deg - pointing.roll_deg + 180.0) - 180.0;
            assert!(droll.abs() < 1e-7, "roll {} vs {}", back.roll_deg, pointing.roll_deg);
            assert!((back.shift_px[0] - pointing.shift_px[0]).abs() < 1e-7 && (back.shift_px[1] - pointing.shift_px[1]).abs() < 1e-7);
        }
    }
    let cam = Camera::from_preset(CameraPreset::MapCam, 224).unwrap();
    let (pitch, yaw) = attitude::pitch_yaw_deg(&cam, [12.0, 0.0]);
    // The paper: 12 px at 224 with MapCam is about 0.21 deg.
    assert!(pitch == 0.0 && (yaw - 0.2127).abs() < 1e-3, "yaw {yaw}");
}
