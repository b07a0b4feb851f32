//! Data sets: reproducible bytes, resume after interruption, verification, labels that
//! agree with the geometry, and specs that fail before rendering.

mod common;

use bennunet::attitude::{self, Pointing};
use bennunet::config::ProjectConfig;
use bennunet::dataset::labels::{self, LabelRow, Split};
use bennunet::dataset::spec::DatasetSpec;
use bennunet::dataset::{self, DatasetError, GenerateOptions};
use bennunet::geometry::{LatLon, SectorId};
use bennunet::scene::SceneAssets;
use nalgebra::{UnitQuaternion, Vector3};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

fn spec_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config/datasets").join(name)
}

/// A committed spec made small and procedural.
fn small(name: &str, count: usize, test: usize) -> DatasetSpec {
    let mut s = DatasetSpec::load(&spec_file(name)).unwrap();
    s.count = count;
    s.test_count = test;
    s.scene.shape = "procedural".into();
    s.camera.size = 64;
    s
}

fn assets() -> SceneAssets {
    let cfg = ProjectConfig::default();
    let mut spec = cfg.procedural.clone();
    spec.subdivisions = 4;
    let mesh = bennunet::shape::procedural::generate(&spec).unwrap();
    let alb = bennunet::albedo::Albedo::Map(bennunet::albedo::AlbedoMap::procedural(1, 256, cfg.body.mean_radius_m));
    SceneAssets::from_mesh(mesh, alb, cfg.photometry.clone())
}

fn run(
    spec: &DatasetSpec,
    a: &SceneAssets,
    out: &Path,
    resume: bool,
    stop_after: Option<usize>,
    threads: usize,
) -> Result<dataset::GenerateReport, DatasetError> {
    let cfg = ProjectConfig::default();
    let stop = AtomicBool::new(false);
    let seen = AtomicUsize::new(0);
    let progress = |n: u64| {
        if let Some(k) = stop_after
            && seen.fetch_add(n as usize, Ordering::SeqCst) + n as usize >= k
        {
            stop.store(true, Ordering::SeqCst);
        }
    };
    let opts = GenerateOptions { resume, stop: &stop, progress: &progress, chunk_items: 8 };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| dataset::generate(spec, a, &cfg.render, &cfg.photometry, out, &opts))
}

fn read(dir: &Path) -> (Vec<LabelRow>, String) {
    let m = dataset::verify(dir).unwrap();
    (labels::read(&dir.join("labels.csv")).unwrap(), m.images_sha256)
}

#[test]
fn same_spec_same_bytes_whatever_threads_or_interruptions() {
    let a = assets();
    let spec = small("sr_rr_br_o10_se_ng.toml", 40, 6);
    let (d1, d2) = (common::temp_dir("ds-a"), common::temp_dir("ds-b"));
    let r1 = run(&spec, &a, &d1, false, None, 2).unwrap();
    assert_eq!((r1.counts.train, r1.counts.val, r1.counts.test, r1.counts.images), (32, 8, 6, 46));
    // Interrupt after ~20 images, refuse to continue without --resume, then resume, on 1 thread.
    match run(&spec, &a, &d2, false, Some(20), 1) {
        Err(DatasetError::Interrupted { done, total, .. }) => assert!(done < total && done >= 16, "{done}/{total}"),
        other => panic!("expected an interruption, got {other:?}"),
    }
    assert!(matches!(dataset::verify(&d2.join(&spec.name)), Err(DatasetError::Incomplete { .. })));
    assert!(matches!(run(&spec, &a, &d2, false, None, 1), Err(DatasetError::Unfinished { .. })));
    let r2 = run(&spec, &a, &d2, true, None, 1).unwrap();
    assert!(r2.rendered < 46, "resume re-rendered everything ({})", r2.rendered);
    let (l1, i1) = (std::fs::read(d1.join(&spec.name).join("labels.csv")).unwrap(), read(&d1.join(&spec.name)).1);
    let (l2, i2) = (std::fs::read(d2.join(&spec.name).join("labels.csv")).unwrap(), read(&d2.join(&spec.name)).1);
    assert_eq!(l1, l2, "labels differ");
    assert_eq!(i1, i2, "images differ");
    assert_eq!(std::fs::read(d1.join(&spec.name).join("manifest.json")).unwrap(), std::fs::read(d2.join(&spec.name).join("manifest.json")).unwrap());
    // A finished set is left alone; a different spec in the same place is refused.
    assert!(run(&spec, &a, &d1, false, None, 2).unwrap().already_complete);
    let other = DatasetSpec { seed: 99, ..spec.clone() };
    assert!(matches!(run(&other, &a, &d1, false, None, 2), Err(DatasetError::SpecMismatch { .. })));
}

#[test]
fn verify_catches_changed_and_missing_files() {
    let a = assets();
    let spec = small("sr_rr.toml", 12, 2);
    let d = common::temp_dir("ds-verify");
    run(&spec, &a, &d, false, None, 2).unwrap();
    let dir = d.join(&spec.name);
    dataset::verify(&dir).unwrap();
    let img = dir.join("images/000003.png");
    let orig = std::fs::read(&img).unwrap();
    let mut bad = image::open(&img).unwrap().to_luma8();
    bad.put_pixel(1, 1, image::Luma([bad.get_pixel(1, 1)[0].wrapping_add(1)]));
    bad.save(&img).unwrap();
    let e = dataset::verify(&dir).unwrap_err().to_string();
    assert!(e.contains("an image was changed"), "{e}");
    std::fs::remove_file(&img).unwrap();
    assert!(dataset::verify(&dir).unwrap_err().to_string().contains("000003.png"));
    std::fs::write(&img, orig).unwrap();
    dataset::verify(&dir).unwrap();
    let labels_path = dir.join("labels.csv");
    let text = std::fs::read_to_string(&labels_path).unwrap();
    std::fs::write(&labels_path, text.replacen(",train,", ",val,", 1)).unwrap();
    assert!(dataset::verify(&dir).unwrap_err().to_string().contains("sha256"));
}

fn check_rows(spec: &DatasetSpec, rows: &[LabelRow]) {
    let cam = spec.camera().unwrap();
    for r in rows {
        let p = Vector3::from(r.position_m);
        let ll = LatLon::of(&p).unwrap();
        assert!((ll.lat_deg - r.lat_deg).abs() < 1e-5 && (ll.lon_deg - r.lon_deg).abs() < 1e-5, "{}", r.file);
        assert_eq!(r.sector, u32::from(SectorId::from_lat_lon(ll)), "{}", r.file);
        assert!(r.ext_sector_mask & (1 << r.sector) != 0);
        let band = spec.altitude_band();
        assert!(r.altitude_m >= band[0] - 1e-3 && r.altitude_m <= band[1] + 1e-3);
        // The attitude label is the composition of nadir, roll and shift.
        let att = attitude::attitude(&p, &Pointing { roll_deg: r.roll_deg, shift_px: r.shift_px }, &cam).unwrap();
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(r.q_bc[0], r.q_bc[1], r.q_bc[2], r.q_bc[3]));
        assert!(q.angle_to(&UnitQuaternion::from_rotation_matrix(&att)) < 1e-6, "{}: q_BC disagrees with roll/shift", r.file);
        let smax = dataset::max_shift_px(spec);
        assert!(r.shift_px[0].abs() <= smax + 1e-9 && r.shift_px[1].abs() <= smax + 1e-9);
        if let Some([lo, hi]) = spec.augment.brightness {
            assert!(r.brightness >= 1.0 + lo - 1e-9 && r.brightness <= 1.0 + hi + 1e-9);
        } else {
            assert_eq!(r.brightness, 1.0);
        }
        if spec.augment.roll_deg.is_none() {
            assert_eq!(r.roll_deg, 0.0);
        }
        assert!(r.phase_deg <= spec.sun.max_phase_deg + 1e-6);
    }
}

#[test]
fn global_regional_and_sequence_labels_agree_with_geometry() {
    let a = assets();
    let d = common::temp_dir("ds-kinds");
    for name in ["sr.toml", "sr_rr_br_o10_ng.toml"] {
        let spec = small(name, 30, 5);
        run(&spec, &a, &d, false, None, 2).unwrap();
        let (rows, _) = read(&d.join(&spec.name));
        check_rows(&spec, &rows);
        assert_eq!(rows.iter().filter(|r| r.split == Split::Val).count(), 6);
        // Test rows come from their own seed: no position repeats a training one.
        let train: Vec<[f64; 3]> = rows.iter().filter(|r| r.split != Split::Test).map(|r| r.position_m).collect();
        assert!(rows.iter().filter(|r| r.split == Split::Test).all(|r| !train.contains(&r.position_m)));
        if name == "sr.toml" {
            assert!(rows.iter().all(|r| r.shift_px == [0.0, 0.0] && r.roll_deg == 0.0 && r.eraser_sides.is_empty() && r.noise_sigma == 0.0));
        } else {
            assert!(rows.iter().any(|r| r.shift_px[0].abs() > 20.0) && rows.iter().any(|r| r.noise_sigma > 0.0));
        }
    }
    // Regional: positions inside the extended sector, both sides of its borders.
    let mut spec = small("regional.toml", 40, 4);
    spec.regional.as_mut().unwrap().sectors = vec![8, 31];
    for s in spec.expand() {
        run(&s, &a, &d, false, None, 2).unwrap();
        let (rows, _) = read(&d.join(&s.name));
        check_rows(&s, &rows);
        let id = s.sector_id().unwrap();
        let b = id.extended_bounds();
        assert!(rows.iter().all(|r| b.contains(LatLon { lat_deg: r.lat_deg, lon_deg: r.lon_deg })));
        assert!(rows.iter().any(|r| r.sector != u32::from(id)), "extension never used in {}", s.name);
        assert!(rows.iter().filter(|r| r.sector == u32::from(id)).count() > rows.len() / 3);
    }
    // Sequence: 4 frames per sequence, small steps, one Sun.
    let spec = small("sequence.toml", 10, 2);
    run(&spec, &a, &d, false, None, 2).unwrap();
    let (rows, _) = read(&d.join(&spec.name));
    check_rows(&spec, &rows);
    assert_eq!(rows.len(), 48);
    for seq in rows.chunks(4) {
        assert!(seq.iter().enumerate().all(|(k, r)| r.frame_index == k as u32 && r.sequence_id == seq[0].sequence_id));
        for w in seq.windows(2) {
            let (p, q) = (Vector3::from(w[0].position_m).normalize(), Vector3::from(w[1].position_m).normalize());
            assert!(p.dot(&q).acos().to_degrees() < 8.0, "sequence step too large");
            assert_eq!(w[0].sun_dir, w[1].sun_dir);
        }
    }
}

#[test]
fn bad_specs_fail_before_rendering_and_name_the_key() {
    let d = common::temp_dir("ds-bad");
    let base = std::fs::read_to_string(spec_file("sr_rr_br_o10_se_ng.toml")).unwrap();
    let cases = [
        (base.replace("preset = \"mapcam\"", "preset = \"polycam\""), "polycam"),
        (base.replace("roll_deg = [0.0, 360.0]", "roll_deg = [300.0, 10.0]"), "augment.roll_deg"),
        (base.replace("roll_deg = [0.0, 360.0]", "roll_deg = [-200.0, 200.0]"), "more than one turn"),
        (base.replace("count = 40000", "count = 0"), "count"),
        (base.replace("max_fraction = 0.5", "max_fraction = 0.9"), "augment.eraser.max_fraction"),
        (base.replace("size = 224 ", "size = 2 "), "camera"),
        (base.replace("[sun]", "[sun]\nmax_phase = 3"), "max_phase"),
        (base.replace("kind = \"global\"", "kind = \"regional\"\nsector = 40"), "regional.sectors"),
    ];
    for (k, (text, key)) in cases.iter().enumerate() {
        let p = d.join(format!("bad{k}.toml"));
        std::fs::write(&p, text).unwrap();
        let e = DatasetSpec::load(&p).unwrap_err().to_string();
        assert!(e.contains(&format!("bad{k}.toml")) && e.contains(key), "case {k}: {e}");
    }
    // A missing shape model stops the CLI before any directory is created.
    let out = d.join("out");
    let st = std::process::Command::new(env!("CARGO_BIN_EXE_bennunet"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["dataset", spec_file("sr.toml").to_str().unwrap(), "--shape", "no-such-model.obj", "--count", "4", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && err.contains("no-such-model.obj"), "{err}");
    assert!(!out.exists());
}

#[test]
fn set_overrides_reach_nested_keys_and_are_validated() {
    let p = spec_file("sr_rr_br_o10_se_ng.toml");
    let sets = ["augment.roll_deg=[0, 100]", "name=effects_rr100", "count=12", "augment.eraser.probability=0.0"].map(String::from);
    let s = DatasetSpec::load_with(&p, &sets).unwrap();
    assert_eq!(s.augment.roll_deg, Some([0.0, 100.0]));
    assert_eq!((s.name.as_str(), s.count), ("effects_rr100", 12));
    // The same spec unchanged otherwise: only the overridden keys differ.
    let base = DatasetSpec::load(&p).unwrap();
    assert_eq!((base.camera.size, base.seed, base.augment.roll_deg), (s.camera.size, s.seed, Some([0.0, 360.0])));
    // A bad value still fails validation, naming the file and the key; a malformed
    // override names itself.
    let e = DatasetSpec::load_with(&p, &["augment.roll_deg=[300, 10]".to_string()]).unwrap_err().to_string();
    assert!(e.contains("sr_rr_br_o10_se_ng.toml") && e.contains("augment.roll_deg"), "{e}");
    let e = DatasetSpec::load_with(&p, &["count".to_string()]).unwrap_err().to_string();
    assert!(e.contains("--set 'count'"), "{e}");
    let e = DatasetSpec::load_with(&p, &["count.x=1".to_string()]).unwrap_err().to_string();
    assert!(e.contains("'count' is not a table"), "{e}");
}

#[test]
fn labels_csv_round_trips() {
    let a = assets();
    let spec = small("sr_rr_br_o10_se_ng.toml", 10, 0);
    let d = common::temp_dir("ds-csv");
    run(&spec, &a, &d, false, None, 2).unwrap();
    let (rows, _) = read(&d.join(&spec.name));
    assert_eq!(labels::HEADER.split(',').count(), 42);
    for r in &rows {
        let again = LabelRow::from_csv(&r.to_csv()).unwrap();
        assert_eq!(again.to_csv(), r.to_csv());
    }
    assert!(LabelRow::from_csv("a,b").is_err());
}

#[test]
fn trajectory_labels_follow_two_body_motion_about_the_rotating_body() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/trajectories/mapcam_arc_24h.toml");
    let mut spec = DatasetSpec::load(&path).unwrap();
    spec.count = 30;
    spec.test_count = 0;
    spec.scene.shape = "procedural".into();
    spec.camera.size = 64;
    let (gm, period_h) = (4.892, 4.296);
    spec.trajectory = Some(spec.trajectory.take().unwrap().with_body(gm, period_h));
    let d = common::temp_dir("ds-traj");
    run(&spec, &assets(), &d, false, None, 2).unwrap();
    let (rows, _) = read(&d.join(&spec.name));
    assert_eq!(rows.len(), 30);
    let w = std::f64::consts::TAU / (period_h * 3600.0);
    // Body-frame label -> inertial (the body frame at t = 0), by hand: r_I = Rz(w t) r_B,
    // v_I = Rz(w t) v_B + w z x r_I.
    let inertial = |r: &LabelRow| {
        let (c, s) = ((w * r.time_s).cos(), (w * r.time_s).sin());
        let rot = |v: [f64; 3]| nalgebra::Vector3::new(c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]);
        let ri = rot(r.position_m);
        let vi = rot(r.velocity_mps) + nalgebra::Vector3::new(-w * ri.y, w * ri.x, 0.0);
        (ri, vi, rot(r.sun_dir))
    };
    let (r0, v0, sun0) = inertial(&rows[0]);
    let energy = |r: &nalgebra::Vector3<f64>, v: &nalgebra::Vector3<f64>| v.norm_squared() / 2.0 - gm / r.norm();
    for (k, row) in rows.iter().enumerate() {
        assert_eq!((row.sequence_id, row.frame_index), (0, k as u32));
        assert!((row.time_s - 60.0 * k as f64).abs() < 1e-3, "{}", row.time_s);
        let (ri, vi, sun) = inertial(row);
        // Two-body motion keeps its energy; the Sun is fixed inertially.
        assert!((energy(&ri, &vi) - energy(&r0, &v0)).abs() < 1e-4 * energy(&r0, &v0).abs(), "frame {k}");
        assert!((sun - sun0).norm() < 1e-6, "frame {k}: the Sun moved inertially");
        assert!((row.range_m - nalgebra::Vector3::from(row.position_m).norm()).abs() < 0.01);
        // The labelled body-frame velocity is the time derivative of the body-frame
        // positions (central difference; the rotation makes it metres per second).
        if k > 0 && k + 1 < rows.len() {
            let (a, b) = (nalgebra::Vector3::from(rows[k - 1].position_m), nalgebra::Vector3::from(rows[k + 1].position_m));
            let fd = (b - a) / 120.0;
            let v = nalgebra::Vector3::from(row.velocity_mps);
            assert!((fd - v).norm() < 0.01 * v.norm(), "frame {k}: finite difference {fd:?}, label {v:?}");
        }
    }
    // It moves: a slow flyby outward at 0.10-0.14 m/s plus the body's rotation beneath.
    assert!(rows[29].range_m > rows[0].range_m + 29.0 * 60.0 * 0.05);
    // A trajectory set has no validation split.
    let mut bad = spec.clone();
    bad.val_fraction = 0.2;
    assert!(bad.validate(&path).unwrap_err().to_string().contains("val_fraction"));
}

/// Altitudes are above the project's body: the same spec at another `[body]` radius draws
/// the same directions, Sun, roll and altitudes, and every range is the altitude plus that
/// body's radius (Ryugu's 448 m against Bennu's 245 m), in the labels as in the geometry.
#[test]
fn altitudes_are_above_the_bodys_own_radius() {
    let a = assets();
    let base = std::env::temp_dir().join(format!("bennunet-radius-{}", std::process::id()));
    let mut rows = Vec::new();
    for radius in [245.0, 448.0] {
        let mut s = small("sr.toml", 6, 2);
        s.body_radius_m = radius;
        let out = base.join(format!("r{radius}"));
        run(&s, &a, &out, false, None, 1).unwrap();
        let (r, _) = read(&out.join(&s.name));
        let band = s.altitude_band();
        for row in &r {
            let range = Vector3::from(row.position_m).norm();
            assert!((row.range_m - range).abs() < 1e-3, "{}", row.file);
            assert!(
                (row.range_m - row.altitude_m - radius).abs() < 1e-3,
                "{}: range {} altitude {} at radius {radius}",
                row.file,
                row.range_m,
                row.altitude_m
            );
            assert!(row.altitude_m >= band[0] - 1e-3 && row.altitude_m <= band[1] + 1e-3, "{}", row.file);
        }
        if radius == 245.0 {
            // a manifest written before the key existed reads Bennu's radius: the set is
            // still the spec's (complete, verified), not a mismatch
            let m = out.join(&s.name).join("manifest.json");
            let mut j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&m).unwrap()).unwrap();
            assert_eq!(j["spec"].as_object_mut().unwrap().remove("body_radius_m").and_then(|v| v.as_f64()), Some(245.0));
            std::fs::write(&m, serde_json::to_string_pretty(&j).unwrap()).unwrap();
            assert!(run(&s, &a, &out, false, None, 1).unwrap().already_complete);
            dataset::verify(&out.join(&s.name)).unwrap();
        }
        rows.push(r);
    }
    assert_eq!(rows[0].len(), rows[1].len());
    for (b, r) in rows[0].iter().zip(&rows[1]) {
        assert!(
            (b.altitude_m - r.altitude_m).abs() < 1e-3 && (b.lat_deg - r.lat_deg).abs() < 1e-9 && (b.lon_deg - r.lon_deg).abs() < 1e-9,
            "{}",
            b.file
        );
        assert!((r.range_m - b.range_m - 203.0).abs() < 1e-3, "{}", b.file);
        assert_eq!((b.roll_deg, b.sun_dir), (r.roll_deg, r.sun_dir), "{}", b.file);
    }
    std::fs::remove_dir_all(&base).ok();
}

/// `bennunet dataset` takes the radius from the project config it runs with: Ryugu's config
/// makes a set whose manifest records 448 m and whose every range is its altitude plus
/// 448 m; a spec may not set the radius itself, and a spec without its own band is refused
/// for a body that is not Bennu (the presets' bands are the paper's at Bennu).
#[test]
fn the_project_configs_body_sets_the_radius_of_its_sets() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let d = common::temp_dir("ds-body");
    let ryugu = root.join("config/bodies/ryugu/bennunet.toml");
    let run = |config: &Path, spec: &Path, extra: &[&str]| {
        let mut args = vec!["--config", config.to_str().unwrap(), "dataset", spec.to_str().unwrap()];
        args.extend(["--shape", "procedural", "--size", "32", "--count", "4", "--test-count", "1", "--out", d.to_str().unwrap()]);
        args.extend(extra);
        std::process::Command::new(env!("CARGO_BIN_EXE_bennunet")).current_dir(root).args(&args).output().unwrap()
    };
    let st = run(&ryugu, &root.join("config/bodies/ryugu/datasets/centred.toml"), &["--set", "name=ryugu_radius"]);
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("ryugu_radius/manifest.json")).unwrap()).unwrap();
    assert_eq!(m["spec"]["body_radius_m"].as_f64(), Some(448.0));
    let rows = labels::read(&d.join("ryugu_radius/labels.csv")).unwrap();
    assert_eq!(rows.len(), 5);
    for r in &rows {
        assert!((r.range_m - r.altitude_m - 448.0).abs() < 1e-3 && r.range_m > 11_000.0, "{}: range {} altitude {}", r.file, r.range_m, r.altitude_m);
    }
    let st = run(&ryugu, &spec_file("sr.toml"), &["--set", "name=bennu_band"]);
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && err.contains("camera.altitude_m") && err.contains("448"), "{err}");
    let st = run(&root.join("config/bennunet.toml"), &spec_file("sr.toml"), &["--set", "body_radius_m=448"]);
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(!st.status.success() && err.contains("body_radius_m") && err.contains("[body]"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}
