//! The filter against a truth it does not see: an arc propagated by `orbit` (RK4 at 10 s,
//! the filter steps at most 60 s), fixes with Gaussian errors of known sigma, wrong fixes
//! from another place on the body.

use super::*;
use crate::rng::SplitMix64;

const CADENCE_NS: u64 = 60_000_000_000;

fn truth(n: usize) -> Vec<State> {
    let d = Dynamics::new(4.892, 4.296);
    let mut s = State { r: Vector3::new(8000.0, 1000.0, 3000.0), v: Vector3::new(0.01, 0.02, 0.1) };
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        out.push(d.to_body(&s, k as f64 * 60.0));
        s = d.propagate(&s, 60.0, 10.0).0;
    }
    out
}

fn noisy(rng: &mut SplitMix64, r: &Vector3<f64>, frac: f64) -> Vector3<f64> {
    let s = frac * r.norm();
    r + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * s
}

/// White fixes: no bias state.
fn cfg() -> FilterConfig {
    FilterConfig { fix_sigma_fraction: 0.05, fix_bias_fraction: 0.0, ..FilterConfig::default() }
}

fn fix(p: Vector3<f64>) -> Fix {
    Fix { position_b: p, sector: 0, confidence: 1.0 }
}

/// Runs `n` frames; `wrong(k)` replaces frame k's fix with the one given. Returns per
/// frame (filtered error, raw error, position NEES, gate).
fn run(n: usize, seed: u64, wrong: impl Fn(usize, &Vector3<f64>) -> Option<Vector3<f64>>) -> Vec<(f64, f64, f64, Gate)> {
    let t = truth(n);
    let mut f = NavFilter::new(&cfg(), None).unwrap();
    let mut rng = SplitMix64::stream(seed, 0);
    let mut out = Vec::new();
    for (k, s) in t.iter().enumerate() {
        let tk = 1_000_000_000 + k as u64 * CADENCE_NS;
        f.time_update(tk);
        let z = wrong(k, &s.r).unwrap_or_else(|| noisy(&mut rng, &s.r, 0.05));
        let m = f.measurement_update(Some(&fix(z)));
        let e = f.estimate();
        let err = e.position_b - s.r;
        let nees = if e.status == FilterStatus::Tracking {
            let p = e.covariance_b.fixed_view::<3, 3>(0, 0).into_owned();
            (err.transpose() * p.try_inverse().unwrap() * err)[0]
        } else {
            f64::NAN
        };
        out.push((if e.status == FilterStatus::Tracking { err.norm() } else { f64::NAN }, (z - s.r).norm(), nees, m.gate));
    }
    out
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

#[test]
fn the_filter_averages_white_fixes_down_and_is_consistent() {
    let r = run(600, 7, |_, _| None);
    let filtered = median(r.iter().skip(50).map(|x| x.0).collect());
    let raw = median(r.iter().skip(50).map(|x| x.1).collect());
    assert!(filtered < raw / 5.0, "filtered median {filtered:.0} m, raw {raw:.0} m");
    // Position NEES of a consistent filter averages 3 (3 degrees of freedom).
    let nees: Vec<f64> = r.iter().skip(50).map(|x| x.2).collect();
    let mean = nees.iter().sum::<f64>() / nees.len() as f64;
    assert!((1.5..5.0).contains(&mean), "mean NEES {mean:.2}");
    // White Gaussian fixes at 5 sigma are rare: nearly every fix is accepted.
    let accepted = r.iter().filter(|x| x.3 == Gate::Accepted).count();
    assert!(accepted > 590, "{accepted} of 600 accepted");
}

#[test]
fn wrong_sector_fixes_are_gated_and_the_state_stays_within_its_bound() {
    // Ten fixes from the opposite side of the body (same range) from frame 300 on.
    let r = run(400, 8, |k, r| (300..310).contains(&k).then(|| -r));
    for (k, x) in r.iter().enumerate().skip(300).take(10) {
        assert_eq!(x.3, Gate::Rejected, "frame {k}");
        // NEES below the 3-sigma ellipsoid's chi-square (3 dof, 99.7 %: 14.2).
        assert!(x.2 < 14.2, "frame {k}: NEES {:.1}", x.2);
    }
    assert_eq!(r[310].3, Gate::Accepted);
}

#[test]
fn a_restart_reinitialises_from_the_next_fixes_and_reconverges() {
    let t = truth(200);
    let mut f = NavFilter::new(&cfg(), None).unwrap();
    let mut rng = SplitMix64::stream(9, 0);
    let mut first_track = None;
    for (k, s) in t.iter().enumerate() {
        let tk = k as u64 * CADENCE_NS;
        if k == 100 {
            f.restart();
            assert_eq!(f.status(), FilterStatus::Initialising);
        }
        f.time_update(tk);
        let m = f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
        if k >= 100 && m.gate == Gate::Initialised {
            first_track.get_or_insert(k);
        }
    }
    // init_fixes = 5 agreeing fixes: the fifth frame after the restart.
    assert_eq!(first_track, Some(104));
    assert_eq!(f.counts().initialisations, 2);
    let err = (f.estimate().position_b - t[199].r).norm();
    assert!(err < 0.02 * t[199].r.norm(), "error {err:.0} m after 95 frames");
}

#[test]
fn too_many_rejections_in_a_row_drop_the_state() {
    // From frame 200 the fixes jump to another place for good (a state gone wrong, seen
    // from the filter): after reinit_after_rejections it follows them.
    let r = run(300, 10, |k, r| (k >= 200).then(|| Vector3::new(r.y, -r.x, r.z)));
    let n = cfg().reinit_after_rejections as usize;
    assert!(r[200..200 + n].iter().all(|x| x.3 == Gate::Rejected));
    assert!(r[200 + n..].iter().any(|x| x.3 == Gate::Initialised));
}

#[test]
fn the_same_inputs_give_the_same_bits() {
    let a = run(150, 11, |k, r| (k == 70).then(|| -r));
    let b = run(150, 11, |k, r| (k == 70).then(|| -r));
    let bits = |v: &[(f64, f64, f64, Gate)]| v.iter().map(|x| (x.0.to_bits(), x.2.to_bits(), x.3 as u8)).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b));
}

#[test]
fn the_sector_prior_favours_the_true_sector_once_tracking() {
    let t = truth(100);
    let mut f = NavFilter::new(&cfg(), None).unwrap();
    let mut rng = SplitMix64::stream(12, 0);
    let mut w = [0.0f32; SECTOR_COUNT];
    for (k, s) in t.iter().enumerate() {
        let tk = k as u64 * CADENCE_NS;
        f.time_update(tk);
        if k == 0 {
            assert!(!f.sector_prior(&mut w), "no prior before the first state");
        }
        if k == 99 {
            assert!(f.sector_prior(&mut w));
            let truth_sector = crate::geometry::SectorId::of_position(&s.r).unwrap().index();
            assert_eq!(w[truth_sector], 1.0);
            assert!(w.iter().filter(|&&x| x == 1.0).count() <= 4, "{w:?}");
        }
        f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
    }
}

#[test]
fn bad_settings_name_their_key() {
    let e = NavFilter::new(&FilterConfig { gate_chi2: -1.0, ..FilterConfig::default() }, None).unwrap_err();
    assert!(e.to_string().contains("gate_chi2"), "{e}");
    let e = NavFilter::new(&FilterConfig { init_min_agree: 9, ..FilterConfig::default() }, None).unwrap_err();
    assert!(e.to_string().contains("init_min_agree"), "{e}");
    let e = NavFilter::new(&FilterConfig { refined_sigma_scale_initial: 0.1, ..FilterConfig::default() }, None).unwrap_err();
    assert!(e.to_string().contains("refined_sigma_scale_initial"), "{e}");
}

#[test]
fn a_bias_state_keeps_the_covariance_honest_under_biased_fixes() {
    // Fixes 8 % of range off along a fixed body direction, plus white noise: a white-fix
    // filter converges onto the bias with a shrinking covariance; with the bias state its
    // position sigma stays at the bias level and the truth stays inside 3 sigma.
    let t = truth(400);
    let run = |bias_fraction: f64| {
        let c = FilterConfig { fix_sigma_fraction: 0.05, fix_bias_fraction: bias_fraction, fix_bias_time_s: 1e6, ..FilterConfig::default() };
        let mut f = NavFilter::new(&c, None).unwrap();
        let mut rng = SplitMix64::stream(13, 0);
        let mut inside = 0;
        for (k, s) in t.iter().enumerate() {
            let tk = k as u64 * CADENCE_NS;
            f.time_update(tk);
            let z = noisy(&mut rng, &s.r, 0.05) + Vector3::new(0.0, 0.0, 0.08 * s.r.norm());
            f.measurement_update(Some(&fix(z)));
            let e = f.estimate();
            if k >= 100 {
                let bound = 3.0 * e.covariance_b.fixed_view::<3, 3>(0, 0).trace().sqrt();
                inside += ((e.position_b - s.r).norm() <= bound) as usize;
            }
        }
        inside
    };
    let (white, biased) = (run(0.0), run(0.08));
    assert!(white < 60, "white-fix filter: {white} of 300 frames inside 3 sigma");
    assert!(biased > 285, "bias-state filter: {biased} of 300 frames inside 3 sigma");
}

#[test]
fn refined_positions_remove_the_fixes_bias() {
    // Fixes 8 % of range off along a fixed body direction plus white noise, and every
    // tenth frame a refined position (0.5 % sigma, unbiased): the bias state learns the
    // fixes' offset from the refined ones and the filtered error falls to the refined
    // level, far below the bias that fixes alone leave.
    let t = truth(400);
    let c = FilterConfig { fix_sigma_fraction: 0.05, fix_bias_fraction: 0.08, fix_bias_time_s: 1e6, ..FilterConfig::default() };
    let run = |refined: bool| {
        let mut f = NavFilter::new(&c, None).unwrap();
        let mut rng = SplitMix64::stream(14, 0);
        let mut errs = Vec::new();
        for (k, s) in t.iter().enumerate() {
            f.time_update(k as u64 * CADENCE_NS);
            let z = noisy(&mut rng, &s.r, 0.05) + Vector3::new(0.0, 0.0, 0.08 * s.r.norm());
            f.measurement_update(Some(&fix(z)));
            if refined && k % 10 == 0 {
                let m = f.refined_update(&noisy(&mut rng, &s.r, 0.005), &(Matrix3::identity() * (0.005 * s.r.norm()).powi(2)));
                if f.status() == FilterStatus::Tracking {
                    assert_eq!(m.gate, Gate::Accepted, "frame {k}: NIS {:.1}", m.nis);
                } else {
                    assert_eq!(m.gate, Gate::NoFix, "frame {k}: no state to refine yet");
                }
            }
            if k >= 200 {
                errs.push((f.estimate().position_b - s.r).norm() / s.r.norm());
            }
        }
        median(errs)
    };
    let (fixes_only, with_refined) = (run(false), run(true));
    assert!(fixes_only > 0.04, "fixes alone: median {:.2} % of range", 100.0 * fixes_only);
    assert!(with_refined < 0.01, "with refined positions: median {:.2} % of range", 100.0 * with_refined);
}

#[test]
fn a_refined_position_beyond_the_gate_is_rejected_and_counted_and_changes_nothing() {
    let t = truth(60);
    let mut f = NavFilter::new(&cfg(), None).unwrap();
    let mut rng = SplitMix64::stream(15, 0);
    for (k, s) in t.iter().enumerate() {
        f.time_update(k as u64 * CADENCE_NS);
        f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
    }
    let before = f.estimate();
    // A refinement converged on the opposite side of the body.
    let m = f.refined_update(&-t[59].r, &(Matrix3::identity() * (0.005 * t[59].r.norm()).powi(2)));
    assert_eq!(m.gate, Gate::Rejected);
    assert!(m.nis > cfg().gate_chi2, "NIS {:.1}", m.nis);
    assert_eq!(f.counts().refined_rejected, 1);
    assert_eq!(f.rejected_run(), 0, "a refinement's rejection is no vote against the state");
    assert_eq!(f.estimate(), before);
    // Not finite or no sigma: ignored.
    assert_eq!(f.refined_update(&Vector3::new(f64::NAN, 0.0, 0.0), &(Matrix3::identity() * 100.0)).gate, Gate::NoFix);
    assert_eq!(f.refined_update(&t[59].r, &Matrix3::zeros()).gate, Gate::NoFix);
    assert_eq!(f.estimate(), before);
}

#[test]
fn a_refined_position_of_an_earlier_frame_is_a_measurement_of_the_state_then() {
    // The same refined position of frame 50, taken at frame 50 or two frames later (the
    // fixes of frames 51 and 52 in between): the states after frame 52 agree to well
    // under the refinement's sigma, and are within 3 sigma of the truth.
    let t = truth(53);
    let c = FilterConfig { fix_sigma_fraction: 0.05, fix_bias_fraction: 0.05, ..FilterConfig::default() };
    let sigma = 0.002 * t[50].r.norm();
    let r = Matrix3::identity() * sigma * sigma;
    let run = |lag: usize| {
        let mut f = NavFilter::new(&c, None).unwrap();
        let mut rng = SplitMix64::stream(16, 0);
        let mut start = None;
        for (k, s) in t.iter().enumerate() {
            f.time_update(k as u64 * CADENCE_NS);
            f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
            if k == 50 {
                start = Some(f.time_ns());
            }
            if k == 50 + lag {
                let at = start.unwrap();
                assert_eq!(f.refined_update_at(&t[50].r, &r, 0.0, at).gate, Gate::Accepted);
            }
        }
        (f.estimate().position_b, f)
    };
    let (at_once, _) = run(0);
    let (later, mut f) = run(2);
    let truth52 = t[52].r;
    assert!((at_once - later).norm() < 0.25 * sigma, "lag 0 vs 2: {:.1} m apart (sigma {sigma:.1} m)", (at_once - later).norm());
    assert!((later - truth52).norm() < 3.0 * sigma, "{:.1} m off (sigma {sigma:.1} m)", (later - truth52).norm());
    // a time beyond max_gap_s or in the future is no measurement
    let now = f.time_ns();
    assert_eq!(f.refined_update_at(&truth52, &r, 0.0, now + 1).gate, Gate::NoFix);
}

/// The median position NEES over the second half of 400 frames of `truth`, a white 5 %
/// fix every frame and, when `answer(k, truth, rng)` gives one, a refined position with
/// its per-axis sigma (m) and the model mismatch's part of that sigma (m).
fn median_nees_with_answers(
    c: &FilterConfig,
    seed: u64,
    answer: impl FnMut(usize, &Vector3<f64>, &mut SplitMix64) -> Option<(Vector3<f64>, f64, f64)>,
) -> f64 {
    nees_and_scale_with_answers(c, seed, answer).0
}

/// The same, with the mean scale on the answers' sigma over those frames (across the
/// line of sight and along it).
fn nees_and_scale_with_answers(
    c: &FilterConfig,
    seed: u64,
    mut answer: impl FnMut(usize, &Vector3<f64>, &mut SplitMix64) -> Option<(Vector3<f64>, f64, f64)>,
) -> (f64, f64, f64) {
    let t = truth(400);
    let mut f = NavFilter::new(c, None).unwrap();
    let mut rng = SplitMix64::stream(seed, 0);
    let (mut nees, mut scales, mut radial) = (Vec::new(), Vec::new(), Vec::new());
    for (k, s) in t.iter().enumerate() {
        f.time_update(k as u64 * CADENCE_NS);
        f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
        if f.status() == FilterStatus::Tracking
            && let Some((z, sigma, model)) = answer(k, &s.r, &mut rng)
        {
            f.refined_update_at(&z, &(Matrix3::identity() * sigma * sigma), model * model, k as u64 * CADENCE_NS);
        }
        if k >= 200 {
            scales.push(f.refined_sigma_scale());
            radial.push(f.refined_sigma_scale_radial());
            let e = f.estimate();
            let err = e.position_b - s.r;
            let p = e.covariance_b.fixed_view::<3, 3>(0, 0).into_owned();
            nees.push((err.transpose() * p.try_inverse().unwrap() * err)[0]);
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    (median(nees), mean(&scales), mean(&radial))
}

#[test]
fn refinements_that_share_an_error_are_not_averaged_into_false_confidence() {
    // Refined positions every tenth frame with a white 0.05 % sigma and a common offset
    // of 0.2 % of range along a fixed body direction (the same terrain leading every
    // refinement astray alike): treated as white, forty of them promise a position
    // sigma the offset exceeds many times (NEES far above its 95 % band); with the
    // refined-bias state the covariance keeps the offset inside it.
    let run = |refined_bias_fraction: f64| {
        let c = FilterConfig { refined_bias_fraction, refined_bias_share: 0.0, refined_bias_time_s: 1e6, ..cfg() };
        median_nees_with_answers(&c, 17, |k, r, rng| {
            (k % 10 == 0).then(|| (noisy(rng, r, 0.0005) + Vector3::new(0.0, 0.0, 0.002 * r.norm()), 0.0005 * r.norm(), 0.0))
        })
    };
    let (white, with_state) = (run(0.0), run(0.003));
    assert!(white > 9.35, "white refinements: median position NEES {white:.1}, expected far above the band");
    assert!((0.22..9.35).contains(&with_state), "with the refined-bias state: median position NEES {with_state:.2}, expected in [0.22, 9.35]");
}

#[test]
fn a_shared_error_that_grows_with_the_answers_is_carried_by_their_share() {
    // Refined answers every fifth frame whose sigma grows twentyfold along the run
    // (0.05 % to 1 % of range: the body shrinking in the frame) and whose error is
    // largely shared, a common offset of 0.6 sigma per axis along a fixed body direction, plus
    // white noise of the rest: a bias of a fixed fraction of the range (0.05 %) fits the
    // first answers and not the last (median NEES over the second half far above the
    // band); a share of each answer's own sigma (`refined_bias_share`) keeps it inside.
    let run = |refined_bias_fraction: f64, refined_bias_share: f64| {
        let c = FilterConfig { refined_bias_fraction, refined_bias_share, refined_bias_time_s: 1e6, ..cfg() };
        median_nees_with_answers(&c, 18, |k, r, rng| {
            let frac = 0.0005 * (1.0 + 19.0 * k as f64 / 399.0);
            let shared = Vector3::new(1.0, -1.0, 1.0) * (0.6 * frac * r.norm());
            (k % 5 == 0).then(|| (noisy(rng, r, frac * 0.8) + shared, frac * r.norm(), 0.0))
        })
    };
    let (fixed, shared) = (run(0.0005, 0.0), run(0.0, 0.6));
    assert!(fixed > 9.35, "bias a fixed fraction of range: median position NEES {fixed:.1}, expected above the band");
    assert!((0.22..9.35).contains(&shared), "bias a share of the answers' sigma: median position NEES {shared:.2}, expected in [0.22, 9.35]");
}

#[test]
fn the_error_a_model_unlike_the_frames_adds_is_carried_by_the_bias_whole() {
    // Refined answers every fifth frame against a shape model unlike the frames': a
    // white 0.05 % of range per axis of their own and an error of the view, 0.3 % per
    // axis, the same for every answer (the same terrain read the same wrong way); each
    // says so, its sigma the two together and the second its model's part. With the
    // model's part white like the rest (`refined_model_share` 0; the own share 0 here to
    // isolate it), the answers average the offset into false confidence (median position
    // NEES far above the band); with it in the bias whole (1) it stays inside, and with
    // no model part the key changes nothing, to the bit.
    let run = |refined_model_share: f64, model_frac: f64| {
        let c = FilterConfig { refined_model_share, refined_bias_share: 0.0, refined_bias_time_s: 1e6, ..cfg() };
        median_nees_with_answers(&c, 20, |k, r, rng| {
            let (own, model) = (0.0005 * r.norm(), model_frac * r.norm());
            let offset = Vector3::new(1.0, -1.0, 1.0) * model;
            (k % 5 == 0).then(|| (noisy(rng, r, 0.0005) + offset, own.hypot(model), model))
        })
    };
    let (split, whole) = (run(0.0, 0.003), run(1.0, 0.003));
    assert!(split > 9.35, "the model's part white: median position NEES {split:.1}, expected above the band");
    assert!((0.22..9.35).contains(&whole), "the model's part in the bias whole: median position NEES {whole:.2}, expected in [0.22, 9.35]");
    assert_eq!(run(0.0, 0.0).to_bits(), run(1.0, 0.0).to_bits(), "with no model part the share must change nothing");
}

#[test]
fn a_rejected_refinement_changes_nothing() {
    // A refined answer 30 % of range off with a 1 % sigma is gated out: the state, its
    // covariance (the refined bias's variance, raised for the gate, included) and the
    // scale the next answers' bias takes are as before it, so the next propagation and
    // the next answer give the same bits as in a filter that never saw it.
    let t = truth(60);
    let run = |bad: bool| {
        let mut f = NavFilter::new(&FilterConfig::default(), None).unwrap();
        let mut rng = SplitMix64::stream(19, 0);
        for (k, s) in t.iter().enumerate() {
            f.time_update(k as u64 * CADENCE_NS);
            f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
            if k == 40 && bad {
                let before = f.estimate();
                let z = s.r * 1.3;
                let m = f.refined_update(&z, &(Matrix3::identity() * (0.01 * s.r.norm()).powi(2)));
                assert_eq!(m.gate, Gate::Rejected);
                assert_eq!(f.estimate(), before, "a rejected answer moved the state or its covariance");
            }
            if k == 50 {
                let z = noisy(&mut rng, &s.r, 0.002);
                f.refined_update(&z, &(Matrix3::identity() * (0.002 * s.r.norm()).powi(2)));
            }
        }
        f.estimate()
    };
    assert_eq!(run(true), run(false));
}

#[test]
fn the_answers_sigma_is_scaled_to_what_their_innovations_show() {
    // Refined answers every fifth frame, white, whose true error per axis is `ratio` of
    // the sigma they declare (0.4 % of range): with `refined_sigma_adapt_gain` the scale
    // on their sigma settles near that ratio (the mean over the last 200 frames within
    // 30 % of it, with 0.5 and 1.5 alike), and the median position NEES of the second
    // half is then inside its band and at least halfway back to a consistent filter's,
    // where the unscaled one is below (0.5) or above (1.5); with the gain 0 the scale
    // stays 1.
    let run = |gain: f64, ratio: f64| {
        let c = FilterConfig { refined_sigma_adapt_gain: gain, refined_bias_share: 0.0, ..cfg() };
        nees_and_scale_with_answers(&c, 21, |k, r, rng| (k % 5 == 0).then(|| (noisy(rng, r, 0.004 * ratio), 0.004 * r.norm(), 0.0)))
    };
    for ratio in [0.5, 1.5] {
        let (nees, scale, _) = run(0.1, ratio);
        assert!((scale / ratio - 1.0).abs() < 0.3, "answers at {ratio} of their sigma: mean scale {scale:.3}");
        assert!((0.22..9.35).contains(&nees), "answers at {ratio} of their sigma, scaled: median position NEES {nees:.2}, expected in [0.22, 9.35]");
        let (nees0, scale0, _) = run(0.0, ratio);
        assert_eq!(scale0, 1.0, "with the gain 0 the scale must stay 1");
        // a consistent 3-dof NEES has the median 2.37; answers at r of their sigma move
        // it by about r^2 (0.25 and 2.25 here), the scale undoes most of that
        let off = |n: f64| (n / 2.37).ln().abs();
        assert!(
            off(nees0) > 1.6f64.ln(),
            "answers at {ratio} of their sigma, unscaled: median position NEES {nees0:.2}, expected off 2.37 by more than 1.6x"
        );
        assert!(off(nees) < 0.5 * off(nees0), "scaled median NEES {nees:.2} against unscaled {nees0:.2}: expected at least halfway (in log) to 2.37");
    }
}

#[test]
fn along_the_line_of_sight_and_across_it_each_answer_scale_is_learnt_apart() {
    // Answers every fifth frame declaring 0.4 % of range per axis, whose true error is
    // 0.25 of that along the line of sight (the range, from the apparent size) and 0.75
    // across it (the place on the body). One scale for the whole answer settles between
    // the two (near their rms, 0.63); with `refined_sigma_adapt_radial` each settles near
    // its own (within 30 %), and the filter's position NEES stays inside its band. Off,
    // the radial scale reads as the one scale.
    let run = |radial: bool| {
        let c = FilterConfig { refined_sigma_adapt_gain: 0.1, refined_sigma_adapt_radial: radial, refined_bias_share: 0.0, ..cfg() };
        nees_and_scale_with_answers(&c, 23, |k, r, rng| {
            (k % 5 == 0).then(|| {
                let sigma = 0.004 * r.norm();
                let u = r / r.norm();
                let n = Vector3::new(rng.normal(), rng.normal(), rng.normal());
                let along = u * u.dot(&n);
                (r + along * (0.25 * sigma) + (n - along) * (0.75 * sigma), sigma, 0.0)
            })
        })
    };
    let (_, one, one_radial) = run(false);
    assert_eq!(one, one_radial, "off, the radial scale must read as the one scale");
    assert!((0.35..0.75).contains(&one), "one scale {one:.3}: expected between the two ratios, near their rms 0.63");
    let (nees, across, along) = run(true);
    assert!((along / 0.25 - 1.0).abs() < 0.3, "along the line of sight: scale {along:.3}, expected within 30 % of 0.25");
    assert!((across / 0.75 - 1.0).abs() < 0.3, "across it: scale {across:.3}, expected within 30 % of 0.75");
    assert!((0.22..9.35).contains(&nees), "scaled apart: median position NEES {nees:.2}, expected in [0.22, 9.35]");
}

#[test]
fn with_the_law_counted_as_one_answer_the_scale_is_learnt_in_a_few() {
    // Answers every fifth frame at 0.5 of the 0.4 % sigma they declare. At the constant
    // gain 0.1 the scale is still above 0.7 after eight compared answers (each moves the
    // variance about a tenth of its way, (1 - 0.9^8) in all: a sigma scale near 0.75); with `refined_sigma_adapt_prior_answers` 1 (the running mean
    // of the answers' own estimates, the declared law one of them) it is within 30 % of
    // 0.5 by then, and after 60 answers both agree within 20 % (the schedule has handed
    // over to the constant gain).
    let run = |prior: u32, answers: u32| {
        let c = FilterConfig { refined_sigma_adapt_gain: 0.1, refined_sigma_adapt_prior_answers: prior, refined_bias_share: 0.0, ..cfg() };
        let t = truth(400);
        let mut f = NavFilter::new(&c, None).unwrap();
        let mut rng = SplitMix64::stream(25, 0);
        let mut compared = 0;
        for (k, s) in t.iter().enumerate() {
            f.time_update(k as u64 * CADENCE_NS);
            f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
            if f.status() == FilterStatus::Tracking && k % 5 == 0 && compared < answers {
                let sigma = 0.004 * s.r.norm();
                let m = f.refined_update(&noisy(&mut rng, &s.r, 0.002), &(Matrix3::identity() * sigma * sigma));
                compared += u32::from(m.gate != Gate::NoFix);
            }
        }
        assert_eq!(compared, answers, "the run must compare {answers} answers");
        f.refined_sigma_scale()
    };
    let (constant, scheduled) = (run(0, 8), run(1, 8));
    assert!(constant > 0.7, "constant gain, 8 answers: scale {constant:.3}, expected still above 0.7");
    assert!((scheduled / 0.5 - 1.0).abs() < 0.3, "the law as one answer, 8 answers: scale {scheduled:.3}, expected within 30 % of 0.5");
    let (constant, scheduled) = (run(0, 60), run(1, 60));
    assert!((scheduled / constant - 1.0).abs() < 0.2, "after 60 answers: scale {scheduled:.3} scheduled against {constant:.3} constant");
}

#[test]
fn the_scale_leaves_the_models_repeated_part_as_declared() {
    // Answers every fifth frame at 0.5 of the 0.4 % sigma they declare teach the filter
    // a scale near 0.5; then one answer declares a model part of 0.3 % per axis (a view
    // every answer would repeat). It must act as that answer with its own part scaled
    // and its model's part as declared, given to the same filter with the scale 1:
    // successive NIS cannot show a repeated error, so the scale is not the model's.
    let c = FilterConfig { refined_sigma_adapt_gain: 0.1, refined_model_share: 1.0, ..cfg() };
    let t = truth(200);
    let mut f = NavFilter::new(&c, None).unwrap();
    let mut rng = SplitMix64::stream(22, 0);
    for (k, s) in t.iter().enumerate() {
        f.time_update(k as u64 * CADENCE_NS);
        f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
        if f.status() == FilterStatus::Tracking && k % 5 == 0 {
            let sigma = 0.004 * s.r.norm();
            f.refined_update(&noisy(&mut rng, &s.r, 0.002), &(Matrix3::identity() * sigma * sigma));
        }
    }
    let scale = f.refined_sigma_scale();
    assert!(scale < 0.75, "answers at half their sigma: scale {scale:.3}, expected below 0.75");
    let r = t[t.len() - 1].r;
    let z = noisy(&mut rng, &r, 0.002);
    let (own2, model2) = ((0.004 * r.norm()).powi(2), (0.003 * r.norm()).powi(2));
    let mut unscaled = f.clone();
    unscaled.refined_scale2 = 1.0;
    unscaled.cfg.refined_sigma_adapt_gain = 0.0;
    let m = f.refined_update_at(&z, &(Matrix3::identity() * (own2 + model2)), model2, f.time_ns());
    let w = unscaled.refined_update_at(&z, &(Matrix3::identity() * (scale * scale * own2 + model2)), model2, f.time_ns());
    assert_eq!(m.gate, Gate::Accepted);
    assert!((m.nis / w.nis - 1.0).abs() < 1e-9, "NIS {} against {} with the scale applied by hand", m.nis, w.nis);
    let (a, b) = (f.estimate().covariance_b, unscaled.estimate().covariance_b);
    assert!((a - b).norm() < 1e-9 * b.norm(), "covariance differs from the hand-scaled answer's by {:.3e} of {:.3e}", (a - b).norm(), b.norm());
}

#[test]
fn raised_by_growth_the_refined_bias_takes_only_what_its_floor_grew() {
    // With `refined_bias_raise_on_growth` an answer raises the refined bias's variance by
    // its floor's growth since the last accepted answer, not back up to the floor. Against
    // a hand-made reference (a clone with no share, so no raise of its own, given the
    // same split of the answer, R = (1 - 0.2^2) of its covariance, and the raise added to
    // its variance by hand): an answer of the last one's sigma adds nothing, one of twice
    // it adds three floors (0.2^2 x 3 x its variance). Raised to the floor instead, the
    // first would move the variance back up to it, which the reference does not.
    let c = FilterConfig { refined_bias_raise_on_growth: true, refined_bias_share: 0.2, ..cfg() };
    let t = truth(200);
    let mut f = NavFilter::new(&c, None).unwrap();
    let mut rng = SplitMix64::stream(24, 0);
    let sigma2: f64 = 400.0;
    for (k, s) in t.iter().enumerate() {
        f.time_update(k as u64 * CADENCE_NS);
        f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
        if f.status() == FilterStatus::Tracking && k % 5 == 0 {
            let z = s.r + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sigma2.sqrt();
            f.refined_update(&z, &(Matrix3::identity() * sigma2));
        }
    }
    let k = Source::Refined.bias_at();
    let floor = 0.04 * sigma2;
    assert!(f.p[(k, k)] < floor, "the bias's variance {:.2} before the check must lie below its floor {floor} (else the rules agree)", f.p[(k, k)]);
    let r = t[t.len() - 1].r;
    for (factor2, raise) in [(1.0, 0.0), (4.0, 3.0 * floor)] {
        let z = r + Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 20.0;
        let cov = Matrix3::identity() * sigma2 * factor2;
        let mut reference = f.clone();
        reference.cfg.refined_bias_share = 0.0;
        for i in k..k + 3 {
            reference.p[(i, i)] += raise;
        }
        let m = f.refined_update(&z, &cov);
        let w = reference.refined_update(&z, &(cov * 0.96));
        assert_eq!(m.gate, Gate::Accepted);
        assert!((m.nis / w.nis - 1.0).abs() < 1e-9, "sigma^2 x {factor2}: NIS {} against the reference's {}", m.nis, w.nis);
        let (a, b) = (f.estimate().covariance_b, reference.estimate().covariance_b);
        assert!(
            (a - b).norm() < 1e-9 * b.norm(),
            "sigma^2 x {factor2}: covariance off the reference's by {:.3e} of {:.3e}",
            (a - b).norm(),
            b.norm()
        );
    }
}

#[test]
fn an_initial_scale_and_a_range_exponent_are_the_answers_covariance_scaled() {
    // With no adaptation, `refined_sigma_scale_initial` 0.5 must act as every answer
    // declaring a quarter of its covariance to a filter at the scale 1, and
    // `refined_sigma_range_exponent` 1.5 as every answer declaring (r / r0)^3 of it (the
    // share that goes to the refined bias scales with it): the same states to rounding,
    // answer by answer, and the same gates.
    let run = |c: FilterConfig, declared: &dyn Fn(f64) -> f64| {
        let t = truth(240);
        let mut f = NavFilter::new(&c, None).unwrap();
        let mut rng = SplitMix64::stream(31, 0);
        let mut out = Vec::new();
        for (k, s) in t.iter().enumerate() {
            f.time_update(k as u64 * CADENCE_NS);
            f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
            if f.status() == FilterStatus::Tracking && k % 5 == 0 {
                let sigma = 0.004 * s.r.norm();
                let z = noisy(&mut rng, &s.r, 0.002);
                let m = f.refined_update(&z, &(Matrix3::identity() * (declared(z.norm()) * sigma * sigma)));
                let e = f.estimate();
                out.push((m.gate, e.position_b, e.covariance_b));
            }
        }
        out
    };
    let agree = |a: &[(Gate, Vector3<f64>, Matrix6<f64>)], b: &[(Gate, Vector3<f64>, Matrix6<f64>)], what: &str| {
        assert_eq!(a.len(), b.len(), "{what}");
        assert!(a.len() > 40, "{what}: {} answers compared", a.len());
        for (k, ((g1, r1, p1), (g2, r2, p2))) in a.iter().zip(b).enumerate() {
            assert_eq!(g1, g2, "{what}, answer {k}: gate");
            assert!((r1 - r2).norm() < 1e-6, "{what}, answer {k}: position {:.3e} m apart", (r1 - r2).norm());
            assert!((p1 - p2).norm() < 1e-9 * p2.norm(), "{what}, answer {k}: covariance apart by {:.3e}", (p1 - p2).norm() / p2.norm());
        }
    };
    let scaled = run(FilterConfig { refined_sigma_scale_initial: 0.5, ..cfg() }, &|_| 1.0);
    agree(&scaled, &run(cfg(), &|_| 0.25), "initial scale 0.5");
    let r0 = 6000.0;
    let ranged = run(FilterConfig { refined_sigma_range_exponent: 1.5, refined_sigma_range_ref_m: r0, ..cfg() }, &|_| 1.0);
    agree(&ranged, &run(cfg(), &|r: f64| (r / r0).powi(3)), "range exponent 1.5");
    // and the scale 1 is a different filter: neither key is ignored
    let unscaled = run(cfg(), &|_| 1.0);
    let trace = |v: &[(Gate, Vector3<f64>, Matrix6<f64>)]| v[v.len() - 1].2.fixed_view::<3, 3>(0, 0).trace();
    let ratio = trace(&scaled) / trace(&unscaled);
    assert!(ratio < 0.5, "position variance with the scale 0.5 against 1: ratio {ratio:.3}, expected well below 1");
    let ratio = trace(&ranged) / trace(&unscaled);
    assert!(
        ratio > 1.5,
        "position variance with the exponent 1.5 at ~{:.0} m against {r0} m: ratio {ratio:.3}, expected above 1",
        unscaled[0].1.norm()
    );
}

#[test]
fn in_the_answer_s_shape_the_refined_bias_shares_only_what_the_answer_is_unsure_of() {
    // An answer sure across its line of sight (0.5 m) and not along it (20 m), as with
    // the camera attitude held, after fixes alone. With the bias's floor the answer's
    // mean variance on every axis (the default) the state across the line of sight keeps
    // a share of 20 m's class (0.2 of sqrt((400 + 0.5) / 3) = 2.3 m on the bias); in the
    // answer's shape the floor is 0.2^2 of its covariance, matrix for matrix, and the
    // state across is the answer's own. Along it both keep the same.
    let t = truth(40);
    let run = |shape: bool| {
        let c = FilterConfig { refined_bias_in_answer_shape: shape, ..cfg() };
        let mut f = NavFilter::new(&c, None).unwrap();
        let mut rng = SplitMix64::stream(23, 0);
        for (k, s) in t.iter().enumerate() {
            f.time_update(k as u64 * CADENCE_NS);
            f.measurement_update(Some(&fix(noisy(&mut rng, &s.r, 0.05))));
        }
        let r = t[t.len() - 1].r;
        let u = r / r.norm();
        let cov = along_across_matrix(&u, 0.25, 400.0);
        let m = f.refined_update(&r, &cov);
        assert_eq!(m.gate, Gate::Accepted);
        let p = f.estimate().covariance_b.fixed_view::<3, 3>(0, 0).into_owned();
        let (along2, across2) = (u.dot(&(p * u)), (p.trace() - u.dot(&(p * u))) / 2.0);
        (along2.sqrt(), across2.sqrt(), f.refined_bias_floor, cov)
    };
    let (along_iso, across_iso, _, _) = run(false);
    let (along_shape, across_shape, floor, cov) = run(true);
    assert!((floor - cov * 0.04).norm() < 1e-9, "the floor {floor} is not 0.2^2 of the answer's covariance");
    assert!(across_iso > 2.0, "isotropic floor: {across_iso} m across, expected the bias's 2.3 m class");
    assert!(across_shape < 0.6, "in the answer's shape: {across_shape} m across, expected the answer's 0.5 m");
    assert!((along_shape / along_iso - 1.0).abs() < 0.05, "along: {along_shape} against {along_iso} m");
}
