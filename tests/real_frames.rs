//! The real MapCam frames `bennunet eval --real` scores: the 2019-05-09 whole frame read
//! from its ISIS3 cube (flipped to a physical view) with its SPICE pose, against the
//! derived pose's own prediction of the body centre and against the frame's silhouette.

mod common;

use bennunet::eval::{MAPCAM_20190509_DIR, mapcam_20190509};

#[test]
fn the_2019_05_09_frame_has_its_body_where_its_pose_puts_it() {
    let Some(dd) = common::data_dir() else { return };
    let c = mapcam_20190509(&dd).unwrap();
    assert_eq!((c.image.width, c.image.height), (512, 512));
    // derived_pose.json's predicted centre (ISIS full-frame 1-based sample, line, as
    // stored): pixel edges at x - 0.5, lines flipped (1024 - y), halved to 512 px.
    let text = std::fs::read_to_string(dd.join(MAPCAM_20190509_DIR).join("derived_pose.json")).unwrap();
    let j: serde_json::Value = serde_json::from_str(&text).unwrap();
    let pred = &j["20190509T180552S020_DSK_reduced.cub"]["bennu_centre_fullframe_sample_line_predicted"];
    let (s, l) = (pred[0].as_f64().unwrap(), pred[1].as_f64().unwrap());
    let want = [(s - 0.5) / 2.0 - 256.0, (1024.0 - (l - 0.5)) / 2.0 - 256.0];
    for k in 0..2 {
        assert!((c.truth.shift_px[k] - want[k]).abs() < 0.5, "centre offset {:?} vs the derived pose's {want:?}", c.truth.shift_px);
    }
    assert!((c.truth.range_m - 5021.3).abs() < 1.0, "range {}", c.truth.range_m);
    // The body (about 380 px in radius around that centre, right of the frame centre) fills
    // the frame but for its left edge, where the limb is: the columns there are dark.
    let col_lit = |x0: usize, x1: usize| -> f64 {
        let mut lit = 0usize;
        for y in 0..512 {
            for x in x0..x1 {
                lit += (c.image.data[y * 512 + x] > 0.1) as usize;
            }
        }
        lit as f64 / (512 * (x1 - x0)) as f64
    };
    let (left, right) = (col_lit(0, 16), col_lit(300, 512));
    assert!(left < 0.3 && right > 0.9, "lit fraction: left edge {left:.2}, right part {right:.2}");
}

/// The close-range TAGCAMS cubes are not evaluated, and the eval says why from their own
/// labels: the camera model of the reduced NavCam cube is the full frame's (2592 px, the
/// OpenCV focal length 3473.26 px of its kernel) scaled to its 259 px, a 40.9 deg field;
/// at the SPICE range 0.471 km Bennu overfills it; NFTCam (41.0 deg) at 0.261 km the more.
#[test]
fn the_close_range_cubes_are_excused_from_their_own_camera_models() {
    use bennunet::eval::{CLOSE_RANGE_CUBES, close_range_case};
    use bennunet::imaging::isis::load_camera;
    let Some(dd) = common::data_dir() else { return };
    let dir = dd.join("bennu/real_images/isis3_testdata");
    let nav = load_camera(&dir.join(CLOSE_RANGE_CUBES[0])).unwrap();
    assert_eq!((nav.instrument.as_str(), nav.samples, nav.lines), ("NAVCam", 259, 194));
    let want_fov = 2.0 * (1296.0f64 / 3473.26).atan().to_degrees();
    assert!((nav.fov_deg - want_fov).abs() < 0.05, "fov {} against {want_fov}", nav.fov_deg);
    assert!((nav.radial_k[0] + 0.53766).abs() < 1e-9, "{:?}", nav.radial_k);
    let nft = load_camera(&dir.join(CLOSE_RANGE_CUBES[1])).unwrap();
    assert_eq!(nft.instrument, "NFTCam");
    assert!((nft.fov_deg - 2.0 * (1296.0f64 / 3462.53).atan().to_degrees()).abs() < 0.05);
    for (name, fov, range) in [(CLOSE_RANGE_CUBES[0], "40.9", "0.471"), (CLOSE_RANGE_CUBES[1], "41.0", "0.261")] {
        let why = close_range_case(&dd, name, 3.97, 245.0).unwrap();
        for part in [&format!("field of view is {fov}"), "2xsamcam", range, "overfills", "k1 = -0.53"] {
            assert!(why.contains(part), "{name}: '{part}' not in: {why}");
        }
    }
    // Each reason stands alone: served at its own field of view NavCam still overfills at
    // 0.471 km, and a pinhole of that field 2 km out has nothing against it.
    let served = close_range_case(&dd, CLOSE_RANGE_CUBES[0], nav.fov_deg, 245.0).unwrap();
    assert!(served.contains("overfills") && !served.contains("field of view is"), "{served}");
    let pinhole = bennunet::imaging::isis::CubeCamera { radial_k: [0.0; 3], ..nav };
    let why = bennunet::eval::close_range_excuse(&pinhole, 2000.0, pinhole.fov_deg, 245.0);
    assert!(why.contains("within the estimator's camera and range"), "{why}");
}

/// Render-and-compare on a real frame (`bennunet refine --real`): the 2019-03-14 MapCam
/// frame at 3.9 km, refined against the 49k SPO model and the albedo map from its SPC
/// SUMFILE pose moved 2 % of range in four random directions, comes back toward that pose
/// (an independent solution: SPC's, from many frames and landmarks), and the best match of
/// the four (by the search's own score, blind to the pose) lies within 1 % of range of it:
/// the real frame, the model and the pose agree to that (docs/refine.md "Real frames").
#[test]
fn the_real_mapcam_frame_refines_back_toward_its_sumfile_pose() {
    use bennunet::refine::Refiner;
    use bennunet::refine::tool::{Case, StartFrom, refine_case};
    use bennunet::scene::SceneAssets;
    let Some(dd) = common::data_dir() else { return };
    let cfg = bennunet::config::ProjectConfig::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bennunet.toml")).unwrap();
    let (real, _) = bennunet::eval::real_cases(&dd, 3.97, cfg.body.mean_radius_m);
    let c = real.iter().find(|c| c.name == bennunet::validate::MAPCAM_FRAME).expect("the SUMFILE frame among the real cases");
    let assets = SceneAssets::load(&cfg, Some(&dd), &cfg.refine.shape, Default::default(), true).unwrap();
    let case = Case::of_real(0, c, cfg.refine.fine_size).unwrap();
    let fov = c.camera.fov_deg();
    let mut refiner = Refiner::new(&cfg.refine, assets.scene(), &cfg.render, fov).unwrap();
    let from = StartFrom::Perturbed { fraction: 0.02, shift_px: 0.0 };
    let outcomes: Vec<_> =
        (0..4).map(|d| refine_case(&mut refiner, &case, from, &case.perturbed(0.02, 0.0, case.truth.roll_deg, d)).unwrap()).collect();
    for o in &outcomes {
        assert!((o.start_err_pct - 2.0).abs() < 1e-6);
        assert!(o.refined.renders <= 2 * cfg.refine.max_renders);
    }
    // the body overfills this frame (no whole limb to fix the range), and the model is not
    // the body: answers land 0.3-2.5 % off (docs/refine.md), most of them nearer than the start
    let errs: Vec<f64> = outcomes.iter().map(|o| o.err_pct).collect();
    assert!(errs.iter().filter(|&&e| e < 1.5).count() >= 3, "from 2 % of range off the SUMFILE pose the answers are {errs:.2?} % off");
    let best = outcomes.iter().max_by(|a, b| a.refined.ncc.total_cmp(&b.refined.ncc)).unwrap();
    assert!(best.err_pct < 1.0, "the best match is {:.2} % of range from the SUMFILE pose: {:?}", best.err_pct, best.refined);
}
