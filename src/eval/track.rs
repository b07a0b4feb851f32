//! Trajectory evaluation: the estimator and the navigation filter over a trajectory set's
//! arc in time order (the filter's prediction as the classifier's prior, as in navd), with
//! injected faults, against the labels' truth: raw fix and filtered errors, the filter's
//! 3-sigma bound, NEES and NIS consistency, gated fixes, convergence and recovery.

use super::{Columns, Row, median_p95};
use crate::dataset::labels::LabelRow;
use crate::estimator::Estimate;
use crate::estimator::frame::Frame;
use crate::filter::{FilterConfig, FilterError, FilterOutput, FilterStatus, Fix, Gate, NavFilter, Navigation, RefinedInput};
use crate::geometry::SECTOR_COUNT;
use crate::geometry::{LatLon, SectorId};
use crate::refine::lane::{AnswerFit, Known, LaneAssets, LaneConfig, LaneError, LaneOutcome, RefineLane};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::Serialize;
use std::fmt::Write as _;

/// Two-sided 95 % bands of chi-square with 3 and 6 degrees of freedom (the NEES of a
/// consistent filter, position alone and the full state).
pub const NEES3_BAND: (f64, f64) = (0.2158, 9.348);
pub const NEES6_BAND: (f64, f64) = (1.237, 14.449);

/// Faults injected into a run (frame indices along the arc).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Faults {
    /// From frame `.0`, `.1` fixes replaced by a wrong-sector one (the fix turned 180
    /// deg about the body's spin axis: same range, the opposite side).
    pub wrong: Option<(usize, usize)>,
    /// From frame `.0`, `.1` frames dropped (never reach the estimator or the filter).
    pub drop: Option<(usize, usize)>,
    /// A camera restart before this frame (the filter and the window start again).
    pub restart: Option<usize>,
}

impl Faults {
    pub(super) fn wrong_at(&self, k: usize) -> bool {
        self.wrong.is_some_and(|(s, n)| (s..s + n).contains(&k))
    }
    pub(super) fn dropped_at(&self, k: usize) -> bool {
        self.drop.is_some_and(|(s, n)| (s..s + n).contains(&k))
    }
}

/// Render-and-compare refinements along a tracked arc (issue "Refine"): navd's
/// refinement lane (`refine::lane`), its answer taken at its own frame (`lag_frames` 0,
/// `wait`): every `period_s` (of `[refine]`), while the state is precise enough to start
/// within the basin, the filter's position seeds a refinement of the frame, and a
/// converged answer goes back to the filter as a position without the fixes' bias.
pub struct InLoopRefine {
    lane: RefineLane,
}

/// A frame's refinement: its outcome, the answer's position and the time it took.
#[derive(Debug, Clone, Copy)]
pub(super) struct RefineStep {
    outcome: LaneOutcome,
    position_m: Vector3<f64>,
    /// The answer's whole-image and detail match, and the detail's peak (NaN: none).
    matches: [f64; 3],
    /// What the filter made of it (None: not compared).
    fit: Option<AnswerFit>,
    ms: f64,
    /// The measurement it gave the filter (a converged answer's).
    input: Option<RefinedInput>,
}

impl InLoopRefine {
    /// The lane of `cfg` (`wait` set here: every refinement counts; `lag_frames` 0 takes
    /// the answer at its own frame, as navd cannot) over `assets`, for frames of at most
    /// `max_side` px.
    pub fn new(cfg: &LaneConfig, assets: LaneAssets, max_side: u32) -> Result<InLoopRefine, LaneError> {
        // no loop to give way to on the ground: an idle-class or pausing worker would only
        // wait behind whatever else the machine runs
        let cfg = LaneConfig { wait: true, idle_priority: false, max_duty: 1.0, ..cfg.clone() };
        Ok(InLoopRefine { lane: RefineLane::spawn(&cfg, assets, max_side)? })
    }

    /// The candidates' field of view, deg.
    pub fn fov_deg(&self) -> f64 {
        self.lane.fov_deg()
    }

    /// A new arc (each variant's run): no refinement yet.
    pub(super) fn reset(&mut self) {
        self.lane.restart();
    }

    /// One frame of the lane (`known`: what is known onboard of the frame; None where it
    /// cannot be refined; `frame`: the estimator's): the answer due at this frame goes to
    /// the filter, and the frame is refined from the filter's state after its fix when
    /// due; `f` becomes the state after it. The step is the answer's (at its own frame
    /// with `lag_frames` 0).
    pub(super) fn step(&mut self, filter: &mut NavFilter, f: &mut FilterOutput, known: Option<&Known>, frame: &Frame) -> Option<RefineStep> {
        let step = self.lane.step(filter, known, frame);
        // only an answer moves the filter (starting a refinement does not)
        let outcome = step.outcome?;
        f.estimate = filter.estimate();
        let position_m = step.refined.map_or(Vector3::repeat(f64::NAN), |a| Vector3::from(a.position_m));
        let matches = step.refined.map_or([f64::NAN; 3], |a| [a.ncc, a.detail_ncc, a.detail_peak]);
        Some(RefineStep { outcome, position_m, matches, fit: step.fit, ms: step.worker_us as f64 / 1e3, input: step.input })
    }
}

/// What the filter took at one frame of an arc, and the truth it is judged against:
/// enough to run the filter alone again under another `[filter]` ([`replay`], `bennunet
/// refilter`; a line of filter_inputs.csv, [`inputs_csv_lines`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameInput {
    pub t_ns: u64,
    /// A camera restart before this frame.
    pub restart: bool,
    /// The frame's fix (an estimate with status ok, as injected).
    pub fix: Option<Fix>,
    /// A converged refinement answer due at this frame.
    pub answer: Option<RefinedInput>,
    /// The true position (B, m) and velocity (B, relative to the rotating body, m/s).
    pub truth_r: Vector3<f64>,
    pub truth_v: Vector3<f64>,
}

/// One frame of a tracked arc (a line of filter.csv, `csv_lines`).
#[derive(Debug, Clone)]
pub struct TrackRow {
    pub index: usize,
    pub time_s: f64,
    pub range_m: f64,
    /// The fix's error (m) where the frame was posed, else NaN.
    pub raw_m: f64,
    pub injected: bool,
    pub status: u8,
    pub gate: u8,
    pub nis: f64,
    /// Filtered position error (m), its 3-sigma bound (3 sqrt(trace P_rr)), velocity
    /// error (m/s) and its per-axis sigma (sqrt(trace P_vv / 3)), position, velocity
    /// (its marginal) and full-state NEES; NaN while not tracking.
    pub filtered_m: f64,
    pub bound_m: f64,
    pub velocity_mps: f64,
    pub velocity_sigma_mps: f64,
    pub nees_pos: f64,
    pub nees_vel: f64,
    pub nees: f64,
    /// The frame's refinement: what became of it, its answer's error (m; NaN where none
    /// ran) and its time (ms).
    /// (`refine` column of filter.csv: its `LaneOutcome` code, 0 where none was due.)
    pub refine: Option<LaneOutcome>,
    /// ... its error vector (B, m: refined minus true; `refined_m` its length),
    pub refined_err_b: [f64; 3],
    /// ... and its range error (m, signed: refined range minus true).
    pub refined_range_m: f64,
    /// ... what the filter made of it (None: not compared).
    pub refine_fit: Option<AnswerFit>,
    /// ... its whole-image and surface-detail match and the detail's peak (`Refined`).
    pub refine_matches: [f64; 3],
    pub refine_ms: f64,
    /// What the filter took.
    pub input: FrameInput,
}

/// The (position, velocity, state) NEES of the estimate against the truth: the position's
/// and the velocity's each against its own marginal covariance.
fn nees_of(e: &FilterOutput, truth_r: &Vector3<f64>, truth_v: &Vector3<f64>) -> (f64, f64, f64) {
    let s = &e.estimate;
    let d = Vector6::new(
        s.position_b.x - truth_r.x,
        s.position_b.y - truth_r.y,
        s.position_b.z - truth_r.z,
        s.velocity_b.x - truth_v.x,
        s.velocity_b.y - truth_v.y,
        s.velocity_b.z - truth_v.z,
    );
    let pp: Matrix3<f64> = s.covariance_b.fixed_view::<3, 3>(0, 0).into_owned();
    let dp = Vector3::new(d[0], d[1], d[2]);
    let pv: Matrix3<f64> = s.covariance_b.fixed_view::<3, 3>(3, 3).into_owned();
    let dv = Vector3::new(d[3], d[4], d[5]);
    let n3 = pp.try_inverse().map_or(f64::NAN, |i| (dp.transpose() * i * dp)[0]);
    let n3v = pv.try_inverse().map_or(f64::NAN, |i| (dv.transpose() * i * dv)[0]);
    let n6 = Matrix6::try_inverse(s.covariance_b).map_or(f64::NAN, |i| (d.transpose() * i * d)[0]);
    (n3, n3v, n6)
}

/// The wrong-sector fix of a fault: the estimate turned 180 deg about body +Z.
pub(super) fn wrong_fix(mut e: Estimate) -> Estimate {
    e.position_m = [-e.position_m[0], -e.position_m[1], e.position_m[2]];
    if let Ok(ll) = LatLon::of(&Vector3::from(e.position_m)) {
        e.sector = SectorId::from_lat_lon(ll).index() as u8;
    }
    e
}

impl TrackRow {
    /// The refinement's position error, m (NaN where none answered).
    pub fn refined_m(&self) -> f64 {
        Vector3::from(self.refined_err_b).norm()
    }

    /// Frame `index` of the arc (of time `t_ns`, after a camera restart or not): its
    /// label, the estimator's row and the filter's output.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn of(
        index: usize,
        r: &LabelRow,
        row: &Row,
        f: &FilterOutput,
        injected: bool,
        refined: Option<RefineStep>,
        t_ns: u64,
        restart: bool,
    ) -> TrackRow {
        let truth_r = Vector3::from(r.position_m);
        let input = FrameInput {
            t_ns,
            restart,
            fix: Navigation::fix_of(&row.estimate),
            answer: refined.and_then(|s| s.input),
            truth_r,
            truth_v: Vector3::from(r.velocity_mps),
        };
        let mut t = TrackRow {
            index,
            time_s: r.time_s,
            range_m: r.range_m,
            raw_m: if row.estimate.status.has_pose() { row.err.position_m } else { f64::NAN },
            injected,
            refine: refined.map(|s| s.outcome),
            refined_err_b: refined.map_or([f64::NAN; 3], |s| (s.position_m - truth_r).into()),
            refined_range_m: refined.map_or(f64::NAN, |s| s.position_m.norm() - truth_r.norm()),
            refine_matches: refined.map_or([f64::NAN; 3], |s| s.matches),
            refine_ms: refined.map_or(f64::NAN, |s| s.ms),
            ..TrackRow::unjudged(input)
        };
        t.judge(f, refined.and_then(|s| s.fit));
        t
    }

    /// A frame of `input` with nothing recorded and no filter column judged yet (NaN,
    /// status and gate 0): what [`TrackRow::of`] and [`read_inputs`] fill in.
    fn unjudged(input: FrameInput) -> TrackRow {
        TrackRow {
            index: 0,
            time_s: f64::NAN,
            range_m: f64::NAN,
            raw_m: f64::NAN,
            injected: false,
            status: 0,
            gate: 0,
            nis: f64::NAN,
            filtered_m: f64::NAN,
            bound_m: f64::NAN,
            velocity_mps: f64::NAN,
            velocity_sigma_mps: f64::NAN,
            nees_pos: f64::NAN,
            nees_vel: f64::NAN,
            nees: f64::NAN,
            refine: None,
            refined_err_b: [f64::NAN; 3],
            refined_range_m: f64::NAN,
            refine_fit: None,
            refine_matches: [f64::NAN; 3],
            refine_ms: f64::NAN,
            input,
        }
    }

    /// The filter's columns from its output after this frame (and what it made of the
    /// frame's answer), against the truth.
    fn judge(&mut self, f: &FilterOutput, fit: Option<AnswerFit>) {
        let (truth_r, truth_v) = (self.input.truth_r, self.input.truth_v);
        let tracking = f.estimate.status == FilterStatus::Tracking;
        let (nees_pos, nees_vel, nees) = if tracking { nees_of(f, &truth_r, &truth_v) } else { (f64::NAN, f64::NAN, f64::NAN) };
        let nan_unless = |v: f64| if tracking { v } else { f64::NAN };
        self.status = f.estimate.status as u8;
        self.gate = f.measurement.gate as u8;
        self.nis = f.measurement.nis;
        self.filtered_m = nan_unless((f.estimate.position_b - truth_r).norm());
        self.bound_m = nan_unless(3.0 * f.estimate.covariance_b.fixed_view::<3, 3>(0, 0).trace().max(0.0).sqrt());
        self.velocity_mps = nan_unless((f.estimate.velocity_b - truth_v).norm());
        self.velocity_sigma_mps = nan_unless((f.estimate.covariance_b.fixed_view::<3, 3>(3, 3).trace().max(0.0) / 3.0).sqrt());
        (self.nees_pos, self.nees_vel, self.nees) = (nees_pos, nees_vel, nees);
        self.refine_fit = fit;
    }
}

/// The filter alone over a recorded arc (`arc`: a run's frames, [`read_inputs`]) under
/// `cfg`: each frame's fix and refined answer as the run gave them, every filter column
/// judged again. With the run's own `[filter]` it is the run to the bit (test
/// `a_replayed_arc_is_its_run_to_the_bit`). Under another it is only a guide: the fixes
/// and answers stay the run's, while in flight the filter's state is the classifier's
/// prior and each refinement's start, and an answer depends on its start (two runs'
/// answers at the same frame differ by more than either is off: docs/navd.md "The filter
/// alone again over a recorded arc"); an answer the filter, re-initialised at other
/// frames, meets while not tracking is counted stale.
pub fn replay(cfg: &FilterConfig, residuals: Option<&[f64; SECTOR_COUNT]>, arc: &[TrackRow]) -> Result<Vec<TrackRow>, FilterError> {
    let mut filter = NavFilter::new(cfg, residuals)?;
    let mut out = Vec::with_capacity(arc.len());
    for r in arc {
        let i = &r.input;
        if i.restart {
            filter.restart();
        }
        filter.time_update(i.t_ns);
        let measurement = filter.measurement_update(i.fix.as_ref());
        let rejected_run = filter.rejected_run();
        let mut t = r.clone();
        let mut fit = None;
        if let Some(a) = &i.answer {
            let tracking = filter.status() == FilterStatus::Tracking;
            let m;
            (m, fit) = AnswerFit::apply(&mut filter, a);
            t.refine = Some(match m.gate {
                Gate::Accepted => LaneOutcome::Accepted,
                _ if !tracking => LaneOutcome::Stale,
                _ => LaneOutcome::Rejected,
            });
        }
        t.judge(&FilterOutput { measurement, estimate: filter.estimate(), rejected_run }, fit);
        out.push(t);
    }
    Ok(out)
}

/// What a tracked arc shows.
#[derive(Debug, Clone, Serialize)]
pub struct TrackSummary {
    pub frames: usize,
    pub tracking_frames: usize,
    /// Median and p95 (% of range) of the fixes (posed frames) and of the filtered state
    /// (tracking frames).
    pub raw_pct: (f64, f64),
    pub filtered_pct: (f64, f64),
    pub velocity_mps: (f64, f64),
    /// Filtered error within the 3-sigma bound (fraction of tracking frames).
    pub within_bound: f64,
    pub nees_pos_in_band: f64,
    pub nees_vel_in_band: f64,
    pub nees_in_band: f64,
    /// Median NEES of the position and of the velocity given the position (the state's
    /// less the position's: the part the position's error does not explain, chi-square
    /// with 3 dof, median 2.37, where the filter is consistent).
    pub nees_median_pos_vel_given_pos: (f64, f64),
    pub nis_mean_accepted: f64,
    pub accepted: usize,
    pub rejected: usize,
    pub initialisations: usize,
    /// Frames from the first frame (and from an injected restart) until the filter first
    /// tracks with its error inside its 3-sigma bound and below the raw fixes' median (%
    /// of range): consistent and better than one fix.
    pub converge_frames: Option<usize>,
    pub reconverge_frames: Option<usize>,
    /// ... and until the filtered error first falls below a third of that median.
    pub converge_third_frames: Option<usize>,
    pub reconverge_third_frames: Option<usize>,
    /// Over the injected wrong fixes and the 20 frames after: those rejected, and the
    /// frames whose filtered error left the 3-sigma bound.
    pub injected: usize,
    pub injected_rejected: usize,
    pub injected_out_of_bound: usize,
    /// Refinements run, converged and accepted by the filter's gate; the converged
    /// answers' error (median / p95, % of range) and the mean time per refinement (ms).
    pub refinements: usize,
    pub refined_converged: usize,
    pub refined_accepted: usize,
    pub refined_pct: (f64, f64),
    pub refine_ms_mean: f64,
}

fn pct(v: f64, range: f64) -> f64 {
    100.0 * v / range
}

pub fn summarise(track: &[TrackRow], faults: &Faults) -> TrackSummary {
    let tr: Vec<&TrackRow> = track.iter().filter(|r| r.filtered_m.is_finite()).collect();
    let raw_pct = median_p95(track.iter().filter(|r| r.raw_m.is_finite()).map(|r| pct(r.raw_m, r.range_m)));
    let converged_from = |start: usize, goal: f64| {
        track
            .iter()
            .filter(|r| r.index >= start)
            .find(|r| r.filtered_m.is_finite() && r.filtered_m <= r.bound_m && pct(r.filtered_m, r.range_m) <= goal)
            .map(|r| r.index - start)
    };
    let frac = |f: &dyn Fn(&TrackRow) -> bool| if tr.is_empty() { 0.0 } else { tr.iter().filter(|r| f(r)).count() as f64 / tr.len() as f64 };
    let accepted: Vec<&TrackRow> = track.iter().filter(|r| r.gate == Gate::Accepted as u8).collect();
    let window_end = faults.wrong.map_or(0, |(s, n)| s + n + 20);
    let in_window = |r: &&TrackRow| faults.wrong.is_some_and(|(s, _)| (s..window_end).contains(&r.index));
    let refined: Vec<&TrackRow> = track.iter().filter(|r| r.refine.is_some()).collect();
    let converged: Vec<&&TrackRow> = refined.iter().filter(|r| matches!(r.refine, Some(LaneOutcome::Accepted | LaneOutcome::Rejected))).collect();
    TrackSummary {
        frames: track.len(),
        tracking_frames: tr.len(),
        raw_pct,
        filtered_pct: median_p95(tr.iter().map(|r| pct(r.filtered_m, r.range_m))),
        velocity_mps: median_p95(tr.iter().map(|r| r.velocity_mps)),
        within_bound: frac(&|r| r.filtered_m <= r.bound_m),
        nees_pos_in_band: frac(&|r| (NEES3_BAND.0..=NEES3_BAND.1).contains(&r.nees_pos)),
        nees_vel_in_band: frac(&|r| (NEES3_BAND.0..=NEES3_BAND.1).contains(&r.nees_vel)),
        nees_in_band: frac(&|r| (NEES6_BAND.0..=NEES6_BAND.1).contains(&r.nees)),
        nees_median_pos_vel_given_pos: {
            let both = || tr.iter().filter(|r| r.nees.is_finite() && r.nees_pos.is_finite());
            (median_p95(both().map(|r| r.nees_pos)).0, median_p95(both().map(|r| r.nees - r.nees_pos)).0)
        },
        nis_mean_accepted: accepted.iter().map(|r| r.nis).sum::<f64>() / accepted.len().max(1) as f64,
        accepted: accepted.len(),
        rejected: track.iter().filter(|r| r.gate == Gate::Rejected as u8).count(),
        initialisations: track.iter().filter(|r| r.gate == Gate::Initialised as u8).count(),
        converge_frames: converged_from(0, raw_pct.0),
        reconverge_frames: faults.restart.and_then(|s| converged_from(s, raw_pct.0)),
        converge_third_frames: converged_from(0, raw_pct.0 / 3.0),
        reconverge_third_frames: faults.restart.and_then(|s| converged_from(s, raw_pct.0 / 3.0)),
        injected: track.iter().filter(|r| r.injected).count(),
        injected_rejected: track.iter().filter(|r| r.injected && r.gate == Gate::Rejected as u8).count(),
        injected_out_of_bound: track.iter().filter(in_window).filter(|r| !(r.filtered_m <= r.bound_m)).count(),
        refinements: refined.len(),
        refined_converged: converged.len(),
        refined_accepted: refined.iter().filter(|r| r.refine == Some(LaneOutcome::Accepted)).count(),
        refined_pct: median_p95(converged.iter().map(|r| pct(r.refined_m(), r.range_m))),
        refine_ms_mean: refined.iter().map(|r| r.refine_ms).sum::<f64>() / refined.len().max(1) as f64,
    }
}

/// The blocks of equal time breakdown.txt shows a tracked arc in (4 h each on the 24 h arcs).
pub const BLOCKS: usize = 6;

/// One stretch of a tracked arc (`blocks`): where in time the filter is consistent, and
/// what the refined answers it took there were worth against their declared sigma.
#[derive(Debug, Clone, Serialize)]
pub struct TrackBlock {
    /// The block's time span, s (from the arc's first frame's time).
    pub from_s: f64,
    pub to_s: f64,
    pub tracking_frames: usize,
    /// Median NEES, position / velocity alone / state (NaN with no tracking frame).
    pub nees_median: (f64, f64, f64),
    /// Tracking frames with each NEES in its 95 % band (position / velocity / state).
    pub in_band: (f64, f64, f64),
    /// ... with the state's NEES below its band (conservative) and above it (over-confident),
    /// and with the position's above its own.
    pub state_below: f64,
    pub state_above: f64,
    pub position_above: f64,
    /// Answers the filter compared here, their mean scale across and along the line of
    /// sight, and their error against their declared sigma (rms per axis: all three
    /// axes, along the line of sight, across it).
    pub answers: usize,
    pub scale: (f64, f64),
    pub error_per_sigma: (f64, f64, f64),
}

/// The arc in `n` blocks of equal time (the last one closed).
pub fn blocks(track: &[TrackRow], n: usize) -> Vec<TrackBlock> {
    let (Some(first), Some(last)) = (track.first(), track.last()) else { return Vec::new() };
    let (t0, span) = (first.time_s, last.time_s - first.time_s);
    let n = n.max(1);
    (0..n)
        .map(|b| {
            let (from, to) = (t0 + span * b as f64 / n as f64, t0 + span * (b + 1) as f64 / n as f64);
            let rows: Vec<&TrackRow> = track.iter().filter(|r| r.time_s >= from && (r.time_s < to || (b == n - 1 && r.time_s <= to))).collect();
            let tr: Vec<&&TrackRow> = rows.iter().filter(|r| r.nees.is_finite() && r.nees_pos.is_finite()).collect();
            let frac =
                |f: &dyn Fn(&TrackRow) -> bool| if tr.is_empty() { f64::NAN } else { tr.iter().filter(|r| f(r)).count() as f64 / tr.len() as f64 };
            let median = |f: &dyn Fn(&TrackRow) -> f64| median_p95(tr.iter().map(|r| f(r))).0;
            let fits: Vec<(&&TrackRow, AnswerFit)> =
                rows.iter().filter_map(|r| r.refine_fit.map(|f| (r, f))).filter(|(_, f)| f.sigma_m > 0.0).collect();
            let mean = |v: &mut dyn Iterator<Item = f64>| {
                let (sum, k) = v.fold((0.0, 0usize), |(s, k), x| (s + x, k + 1));
                if k == 0 { f64::NAN } else { sum / k as f64 }
            };
            // per answer: its squared error over its variance, whole, along and across
            // (each part against its own part of the declared covariance)
            let parts = |r: &TrackRow, f: &AnswerFit| {
                let e2 = Vector3::from(r.refined_err_b).norm_squared();
                let along2 = r.refined_range_m * r.refined_range_m;
                let (s2, a2, c2) = (f.sigma_m * f.sigma_m, f.sigma_along_m * f.sigma_along_m, f.sigma_across_m * f.sigma_across_m);
                (e2 / (3.0 * s2), along2 / a2, (e2 - along2).max(0.0) / (2.0 * c2))
            };
            TrackBlock {
                from_s: from - t0,
                to_s: to - t0,
                tracking_frames: tr.len(),
                nees_median: (median(&|r| r.nees_pos), median(&|r| r.nees_vel), median(&|r| r.nees)),
                in_band: (
                    frac(&|r| (NEES3_BAND.0..=NEES3_BAND.1).contains(&r.nees_pos)),
                    frac(&|r| (NEES3_BAND.0..=NEES3_BAND.1).contains(&r.nees_vel)),
                    frac(&|r| (NEES6_BAND.0..=NEES6_BAND.1).contains(&r.nees)),
                ),
                state_below: frac(&|r| r.nees < NEES6_BAND.0),
                state_above: frac(&|r| r.nees > NEES6_BAND.1),
                position_above: frac(&|r| r.nees_pos > NEES3_BAND.1),
                answers: fits.len(),
                scale: (mean(&mut fits.iter().map(|(_, f)| f.sigma_scale)), mean(&mut fits.iter().map(|(_, f)| f.sigma_scale_radial))),
                error_per_sigma: (
                    mean(&mut fits.iter().map(|(r, f)| parts(r, f).0)).sqrt(),
                    mean(&mut fits.iter().map(|(r, f)| parts(r, f).1)).sqrt(),
                    mean(&mut fits.iter().map(|(r, f)| parts(r, f).2)).sqrt(),
                ),
            }
        })
        .collect()
}

/// The blocks of one variant as text (breakdown.txt).
pub fn blocks_table(variant: &str, blocks: &[TrackBlock]) -> String {
    let mut out = format!(
        "{variant}: the filter by time (NEES median pos / vel / state; in band pos / vel / state; state below / above its band; answers: count, scale across / along, error / declared sigma rms per axis: all / along / across, each against its own part)\n"
    );
    for b in blocks {
        let _ = writeln!(
            out,
            "  {:6.2}-{:6.2} h {:5} frames  {:6.2} {:6.2} {:6.2}  {:.3} {:.3} {:.3}  {:.3} / {:.3}  {:4}  {:.3} / {:.3}  {:.2} / {:.2} / {:.2}",
            b.from_s / 3600.0,
            b.to_s / 3600.0,
            b.tracking_frames,
            b.nees_median.0,
            b.nees_median.1,
            b.nees_median.2,
            b.in_band.0,
            b.in_band.1,
            b.in_band.2,
            b.state_below,
            b.state_above,
            b.answers,
            b.scale.0,
            b.scale.1,
            b.error_per_sigma.0,
            b.error_per_sigma.1,
            b.error_per_sigma.2
        );
    }
    out
}

/// The filter table, one column per variant.
pub fn table(columns: &[(&str, &TrackSummary)]) -> String {
    let mut t = Columns::new("filter", columns, 50, 18);
    let opt = |v: Option<usize>| v.map_or("never".to_string(), |v| v.to_string());
    let pair = |p: (f64, f64), d: usize| format!("{:.d$} / {:.d$}", p.0, p.1);
    t.line("frames (tracking)", |t| format!("{} ({})", t.frames, t.tracking_frames));
    t.line("raw fixes % range (median / p95)", |t| pair(t.raw_pct, 2));
    t.line("filtered % range (median / p95)", |t| pair(t.filtered_pct, 2));
    t.line("filtered / raw (median, p95)", |t| format!("{:.3}, {:.3}", t.filtered_pct.0 / t.raw_pct.0, t.filtered_pct.1 / t.raw_pct.1));
    t.line("velocity error m/s (median / p95)", |t| pair(t.velocity_mps, 3));
    t.line("within 3-sigma bound", |t| format!("{:.3}", t.within_bound));
    t.line("NEES in 95 % band: position (3) / state (6)", |t| format!("{:.3} / {:.3}", t.nees_pos_in_band, t.nees_in_band));
    t.line("NEES in 95 % band: velocity alone (3)", |t| format!("{:.3}", t.nees_vel_in_band));
    t.line("NEES median: position / velocity given it (2.37)", |t| pair(t.nees_median_pos_vel_given_pos, 2));
    t.line("NIS mean of accepted fixes (3 if consistent)", |t| format!("{:.2}", t.nis_mean_accepted));
    t.line("fixes accepted / rejected", |t| format!("{} / {}", t.accepted, t.rejected));
    t.line("(re)initialisations", |t| t.initialisations.to_string());
    t.line("frames to converge: in bound, below raw median", |t| opt(t.converge_frames));
    t.line("  ... after the restart", |t| opt(t.reconverge_frames));
    t.line("frames to converge: in bound, below median / 3", |t| opt(t.converge_third_frames));
    t.line("  ... after the restart", |t| opt(t.reconverge_third_frames));
    t.line("injected wrong fixes: rejected / out of bound", |t| format!("{} of {} / {}", t.injected_rejected, t.injected, t.injected_out_of_bound));
    if columns.iter().any(|(_, t)| t.refinements > 0) {
        t.line("refinements: run / converged / accepted", |t| format!("{} / {} / {}", t.refinements, t.refined_converged, t.refined_accepted));
        t.line("converged refinements % range (median / p95)", |t| pair(t.refined_pct, 2));
        t.line("ms per refinement (mean)", |t| format!("{:.0}", t.refine_ms_mean));
    }
    t.finish()
}

pub const CSV_HEADER: &str = "variant,index,time_s,range_m,raw_err_m,injected,filter_status,gate,nis,filtered_err_m,bound_3sigma_m,velocity_err_mps,nees_pos,nees,refine,refined_err_m,refined_range_err_m,refine_ncc,refine_detail_ncc,refine_detail_peak,refine_ms,refined_dx_m,refined_dy_m,refined_dz_m,refine_nis,refine_nu_x_m,refine_nu_y_m,refine_nu_z_m,refine_sigma_m,velocity_sigma_mps,nees_vel,refine_sigma_scale,refine_sigma_scale_radial";

pub fn csv_lines(variant: &str, track: &[TrackRow], out: &mut String) {
    for r in track {
        let (nis, nu, sigma, scale, radial) = r.refine_fit.map_or((f64::NAN, [f64::NAN; 3], f64::NAN, f64::NAN, f64::NAN), |f| {
            (f.measurement.nis, f.measurement.innovation_b.into(), f.sigma_m, f.sigma_scale, f.sigma_scale_radial)
        });
        let _ = writeln!(
            out,
            "{variant},{},{:.3},{:.2},{:.2},{},{},{},{:.4},{:.2},{:.2},{:.5},{:.4},{:.4},{},{:.2},{:.2},{:.4},{:.4},{:.4},{:.0},{:.2},{:.2},{:.2},{:.4},{:.2},{:.2},{:.2},{:.2},{:.6},{:.4},{:.4},{:.4}",
            r.index,
            r.time_s,
            r.range_m,
            r.raw_m,
            r.injected as u8,
            r.status,
            r.gate,
            r.nis,
            r.filtered_m,
            r.bound_m,
            r.velocity_mps,
            r.nees_pos,
            r.nees,
            r.refine.map_or(0, |o| o as u8),
            r.refined_m(),
            r.refined_range_m,
            r.refine_matches[0],
            r.refine_matches[1],
            r.refine_matches[2],
            r.refine_ms,
            r.refined_err_b[0],
            r.refined_err_b[1],
            r.refined_err_b[2],
            nis,
            nu[0],
            nu[1],
            nu[2],
            sigma,
            r.velocity_sigma_mps,
            r.nees_vel,
            scale,
            radial
        );
    }
}

/// The faults a recorded arc ran with, from its frames: the injected wrong fixes (first
/// and count), the restart, the dropped frames (the first gap in its indices).
pub fn faults_of(arc: &[TrackRow]) -> Faults {
    let injected: Vec<usize> = arc.iter().filter(|r| r.injected).map(|r| r.index).collect();
    Faults {
        wrong: injected.first().map(|&s| (s, injected.len())),
        drop: arc.windows(2).find(|w| w[1].index > w[0].index + 1).map(|w| (w[0].index + 1, w[1].index - w[0].index - 1)),
        restart: arc.iter().find(|r| r.input.restart).map(|r| r.index),
    }
}

/// Columns of filter_inputs.csv ([`inputs_csv_lines`], [`read_inputs`]): what the filter
/// took at each frame, and the truth. Numbers are written in full (Rust's shortest
/// round-trip form), so a replay reads the run's inputs to the bit.
pub const INPUTS_HEADER: &str = "variant,index,time_s,range_m,raw_err_m,injected,t_ns,restart,true_x_m,true_y_m,true_z_m,true_vx_mps,true_vy_mps,true_vz_mps,fix,fix_x_m,fix_y_m,fix_z_m,fix_sector,fix_confidence,refine,refined_dx_m,refined_dy_m,refined_dz_m,refined_range_err_m,refine_ncc,refine_detail_ncc,refine_detail_peak,refine_ms,answer,answer_x_m,answer_y_m,answer_z_m,answer_cxx_m2,answer_cxy_m2,answer_cxz_m2,answer_cyy_m2,answer_cyz_m2,answer_czz_m2,answer_model_m2,answer_at_ns";

/// `track`'s lines of filter_inputs.csv (with [`INPUTS_HEADER`]).
pub fn inputs_csv_lines(variant: &str, track: &[TrackRow], out: &mut String) {
    for r in track {
        let i = &r.input;
        let (tr, tv) = (i.truth_r, i.truth_v);
        let _ = write!(
            out,
            "{variant},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.index, r.time_s, r.range_m, r.raw_m, r.injected as u8, i.t_ns, i.restart as u8, tr.x, tr.y, tr.z, tv.x, tv.y, tv.z
        );
        match &i.fix {
            Some(f) => {
                let _ = write!(out, ",1,{},{},{},{},{}", f.position_b.x, f.position_b.y, f.position_b.z, f.sector, f.confidence);
            }
            None => out.push_str(",0,,,,,"),
        }
        let [dx, dy, dz] = r.refined_err_b;
        let [ncc, dncc, peak] = r.refine_matches;
        let _ = write!(out, ",{},{dx},{dy},{dz},{},{ncc},{dncc},{peak},{}", r.refine.map_or(0, |o| o as u8), r.refined_range_m, r.refine_ms);
        match &i.answer {
            Some(a) => {
                let (z, c) = (a.position_b, a.covariance_b);
                let _ = writeln!(
                    out,
                    ",1,{},{},{},{},{},{},{},{},{},{},{}",
                    z.x,
                    z.y,
                    z.z,
                    c[(0, 0)],
                    c[(0, 1)],
                    c[(0, 2)],
                    c[(1, 1)],
                    c[(1, 2)],
                    c[(2, 2)],
                    a.model_m2,
                    a.at_ns
                );
            }
            None => out.push_str(",0,,,,,,,,,,,\n"),
        }
    }
}

/// A line of filter_inputs.csv that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum InputsError {
    #[error("{path}: {source}")]
    Read { path: std::path::PathBuf, source: std::io::Error },
    #[error("{path}: the first line is not filter_inputs.csv's header (write it with `bennunet eval` on a trajectory set)")]
    Header { path: std::path::PathBuf },
    #[error("{path}:{line}: column {column}: {value:?} is not a number")]
    Value { path: std::path::PathBuf, line: usize, column: &'static str, value: String },
    #[error("{path}:{line}: {got} fields, the header has {want}")]
    Fields { path: std::path::PathBuf, line: usize, got: usize, want: usize },
    #[error("{path}: no frame")]
    Empty { path: std::path::PathBuf },
}

/// The arcs of a filter_inputs.csv in the file's order (variant, frames): each frame's
/// filter-independent columns and [`FrameInput`], the filter's columns NaN until
/// [`replay`] judges them.
pub fn read_inputs(path: &std::path::Path) -> Result<Vec<(String, Vec<TrackRow>)>, InputsError> {
    let text = std::fs::read_to_string(path).map_err(|source| InputsError::Read { path: path.to_path_buf(), source })?;
    let mut lines = text.lines();
    if lines.next() != Some(INPUTS_HEADER) {
        return Err(InputsError::Header { path: path.to_path_buf() });
    }
    let names: Vec<&'static str> = INPUTS_HEADER.split(',').collect();
    let mut arcs: Vec<(String, Vec<TrackRow>)> = Vec::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.is_empty()) {
        let line_no = n + 2;
        let v: Vec<&str> = line.split(',').collect();
        if v.len() != names.len() {
            return Err(InputsError::Fields { path: path.to_path_buf(), line: line_no, got: v.len(), want: names.len() });
        }
        let bad = |k: usize| InputsError::Value { path: path.to_path_buf(), line: line_no, column: names[k], value: v[k].to_string() };
        let num = |k: usize| v[k].parse::<f64>().map_err(|_| bad(k));
        let int = |k: usize| v[k].parse::<u64>().map_err(|_| bad(k));
        let flag = |k: usize| match v[k] {
            "0" => Ok(false),
            "1" => Ok(true),
            _ => Err(bad(k)),
        };
        let vec3 = |k: usize| -> Result<Vector3<f64>, InputsError> { Ok(Vector3::new(num(k)?, num(k + 1)?, num(k + 2)?)) };
        let fix = match flag(14)? {
            true => Some(Fix {
                position_b: vec3(15)?,
                sector: v[18].parse::<u8>().map_err(|_| bad(18))?,
                confidence: v[19].parse::<f32>().map_err(|_| bad(19))?,
            }),
            false => None,
        };
        let refine = match int(20)? {
            0 => None,
            c => Some(u8::try_from(c).ok().and_then(LaneOutcome::from_code).ok_or_else(|| bad(20))?),
        };
        let answer = match flag(29)? {
            true => {
                let c = [num(33)?, num(34)?, num(35)?, num(36)?, num(37)?, num(38)?];
                Some(RefinedInput {
                    position_b: vec3(30)?,
                    covariance_b: Matrix3::new(c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5]),
                    model_m2: num(39)?,
                    at_ns: int(40)?,
                })
            }
            false => None,
        };
        let input = FrameInput { t_ns: int(6)?, restart: flag(7)?, fix, answer, truth_r: vec3(8)?, truth_v: vec3(11)? };
        let row = TrackRow {
            index: int(1)? as usize,
            time_s: num(2)?,
            range_m: num(3)?,
            raw_m: num(4)?,
            injected: flag(5)?,
            refine,
            refined_err_b: [num(21)?, num(22)?, num(23)?],
            refined_range_m: num(24)?,
            refine_matches: [num(25)?, num(26)?, num(27)?],
            refine_ms: num(28)?,
            ..TrackRow::unjudged(input)
        };
        // an arc runs on while its variant stays and its frames go forward (an eval of
        // several sets writes one arc after the other)
        match arcs.last_mut() {
            Some((name, arc)) if name == v[0] && arc.last().is_some_and(|l| l.index < row.index) => arc.push(row),
            _ => arcs.push((v[0].to_string(), vec![row])),
        }
    }
    if arcs.is_empty() {
        return Err(InputsError::Empty { path: path.to_path_buf() });
    }
    Ok(arcs)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::CameraPreset;
    use crate::refine::lane::fixtures::{filter_off, scene_and_frame};

    /// Each NEES against its own marginal: with a diagonal covariance every one is the sum
    /// of its squared errors over their variances, and the state's is the two parts' sum;
    /// a position-velocity correlation moves the state's only.
    #[test]
    fn the_velocity_s_nees_is_its_error_against_its_own_covariance() {
        let mut cov = Matrix6::<f64>::zeros();
        for (i, v) in [4.0, 9.0, 16.0, 0.01, 0.04, 0.09].into_iter().enumerate() {
            cov[(i, i)] = v;
        }
        let estimate = crate::filter::FilterEstimate {
            status: FilterStatus::Tracking,
            position_b: Vector3::new(1002.0, 3.0, -4.0),
            velocity_b: Vector3::new(0.1, 0.2, 0.3),
            covariance_b: cov,
        };
        let measurement = crate::filter::Measurement { gate: Gate::Accepted, nis: 0.0, innovation_b: Vector3::zeros() };
        let mut f = FilterOutput { measurement, estimate, rejected_run: 0 };
        let (truth_r, truth_v) = (Vector3::new(1000.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0));
        let (p, v, state) = nees_of(&f, &truth_r, &truth_v);
        let (p_want, v_want) = (4.0 / 4.0 + 9.0 / 9.0 + 16.0 / 16.0, 0.01 / 0.01 + 0.04 / 0.04 + 0.09 / 0.09);
        assert!((p - p_want).abs() < 1e-9 && (v - v_want).abs() < 1e-9 && (state - (p_want + v_want)).abs() < 1e-9, "{p} {v} {state}");
        // an error the correlation explains: the marginals stay, the state's falls
        f.estimate.covariance_b[(0, 3)] = 0.19;
        f.estimate.covariance_b[(3, 0)] = 0.19;
        let (p2, v2, state2) = nees_of(&f, &truth_r, &truth_v);
        assert!((p2 - p).abs() < 1e-9 && (v2 - v).abs() < 1e-9 && state2 < state, "{p2} {v2} {state2}");
        // the state's less the position's is the velocity's given the position, by hand: vx
        // given px = 2 m is expected at 0.19 / 4 x 2 = 0.095 m/s with variance 0.01 - 0.19^2
        // / 4, vy and vz as they were (1 each)
        let given = 2.0 + (0.1f64 - 0.095).powi(2) / (0.01 - 0.19f64.powi(2) / 4.0);
        assert!((state2 - p2 - given).abs() < 1e-6, "{} against {given}", state2 - p2);
    }

    /// A frame of a made-up arc: its time, NEES (position, velocity, state) and maybe an
    /// answer (error vector, range error, declared sigma, scales).
    fn row(time_s: f64, nees: (f64, f64, f64), answer: Option<([f64; 3], f64, f64, f64, f64)>) -> TrackRow {
        let fit = answer.map(|(_, _, sigma_m, sigma_scale, sigma_scale_radial)| AnswerFit {
            measurement: crate::filter::Measurement { gate: Gate::Accepted, nis: 1.0, innovation_b: Vector3::zeros() },
            sigma_m,
            // half the rms along the line of sight, the rest across it
            sigma_along_m: 0.5 * sigma_m,
            sigma_across_m: sigma_m * ((3.0 - 0.25) / 2.0f64).sqrt(),
            sigma_scale,
            sigma_scale_radial,
        });
        TrackRow {
            index: 0,
            time_s,
            range_m: 1e4,
            raw_m: f64::NAN,
            injected: false,
            status: FilterStatus::Tracking as u8,
            gate: Gate::Accepted as u8,
            nis: 1.0,
            filtered_m: 1.0,
            bound_m: 3.0,
            velocity_mps: 0.0,
            velocity_sigma_mps: 1.0,
            nees_pos: nees.0,
            nees_vel: nees.1,
            nees: nees.2,
            refine: answer.map(|_| LaneOutcome::Accepted),
            refined_err_b: answer.map_or([f64::NAN; 3], |a| a.0),
            refined_range_m: answer.map_or(f64::NAN, |a| a.1),
            refine_fit: fit,
            refine_matches: [f64::NAN; 3],
            refine_ms: f64::NAN,
            input: FrameInput {
                t_ns: (time_s * 1e9) as u64,
                restart: false,
                fix: None,
                answer: None,
                truth_r: Vector3::zeros(),
                truth_v: Vector3::zeros(),
            },
        }
    }

    /// A made-up recorded run, the way `evaluate_set` and the lane drive the filter (a
    /// restart, time update, the frame's fix, a due answer), each frame kept as its row:
    /// fixes at 5 % of range (none on every seventh frame, ten wrong ones), answers every
    /// tenth frame at 20 m with a correlated covariance, a camera restart at frame 150.
    fn recorded_run(cfg: &FilterConfig) -> Vec<TrackRow> {
        use crate::orbit::{Dynamics, State};
        use crate::rng::SplitMix64;
        let d = Dynamics::new(cfg.gm_m3_s2, cfg.rotation_period_h);
        let mut s = State { r: Vector3::new(8000.0, 1000.0, 3000.0), v: Vector3::new(0.01, 0.02, 0.1) };
        let mut filter = NavFilter::new(cfg, None).unwrap();
        let mut rng = SplitMix64::stream(23, 0);
        let mut noise = |sigma: f64| Vector3::new(rng.normal(), rng.normal(), rng.normal()) * sigma;
        let mut out = Vec::new();
        for k in 0..240usize {
            let t_ns = 1_000_000_000 + k as u64 * 60_000_000_000;
            let b = d.to_body(&s, k as f64 * 60.0);
            s = d.propagate(&s, 60.0, 10.0).0;
            let restart = k == 150;
            if restart {
                filter.restart();
            }
            filter.time_update(t_ns);
            let injected = (60..70).contains(&k);
            let fix = (k % 7 != 3).then(|| Fix {
                position_b: if injected { Vector3::new(-b.r.x, -b.r.y, b.r.z) } else { b.r + noise(0.05 * b.r.norm()) },
                sector: 4,
                confidence: 0.3 + (k % 5) as f32 * 0.1,
            });
            let measurement = filter.measurement_update(fix.as_ref());
            let rejected_run = filter.rejected_run();
            let answer = (k % 10 == 5).then(|| RefinedInput {
                position_b: b.r + noise(20.0),
                covariance_b: Matrix3::new(400.0, 50.0, 0.0, 50.0, 500.0, -30.0, 0.0, -30.0, 300.0),
                model_m2: if k > 200 { 100.0 } else { 0.0 },
                at_ns: t_ns,
            });
            let fit = answer.and_then(|a| AnswerFit::apply(&mut filter, &a).1);
            let mut r = row(k as f64 * 60.0, (f64::NAN, f64::NAN, f64::NAN), None);
            (r.index, r.injected, r.range_m) = (k, injected, b.r.norm());
            r.input = FrameInput { t_ns, restart, fix, answer, truth_r: b.r, truth_v: b.v };
            r.refine = fit.map(|f| if f.measurement.gate == Gate::Accepted { LaneOutcome::Accepted } else { LaneOutcome::Rejected });
            r.judge(&FilterOutput { measurement, estimate: filter.estimate(), rejected_run }, fit);
            out.push(r);
        }
        out
    }

    /// Every column a replay judges, as bits (NaN included).
    fn judged_bits(t: &[TrackRow]) -> Vec<[u64; 11]> {
        t.iter()
            .map(|r| {
                let fit = r.refine_fit.map_or([f64::NAN; 2], |f| [f.measurement.nis, f.sigma_scale]);
                [r.status as f64, r.gate as f64, r.nis, r.filtered_m, r.bound_m, r.velocity_mps, r.nees_pos, r.nees_vel, r.nees, fit[0], fit[1]]
                    .map(f64::to_bits)
            })
            .collect()
    }

    /// The filter alone over a run's inputs is that run to the bit, read back from
    /// filter_inputs.csv as well as in memory; under another [filter] it is another run
    /// (the same inputs, other NEES), and a run's faults come back from its frames.
    #[test]
    fn a_replayed_arc_is_its_run_to_the_bit() {
        let cfg = FilterConfig { refined_sigma_adapt_gain: 0.1, ..FilterConfig::default() };
        let run = recorded_run(&cfg);
        let accepted = run.iter().filter(|r| r.refine == Some(LaneOutcome::Accepted)).count();
        assert!(accepted >= 15 && run.iter().filter(|r| r.gate == Gate::Rejected as u8).count() >= 8, "{accepted} answers accepted");
        let again = replay(&cfg, None, &run).unwrap();
        assert_eq!(judged_bits(&again), judged_bits(&run));

        let mut text = String::from(INPUTS_HEADER);
        text.push('\n');
        inputs_csv_lines("int8", &run, &mut text);
        let dir = std::env::temp_dir().join(format!("bennunet_replay_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("filter_inputs.csv");
        std::fs::write(&path, &text).unwrap();
        let arcs = read_inputs(&path).unwrap();
        assert_eq!(arcs.len(), 1);
        assert_eq!(arcs[0].0, "int8");
        let read: Vec<FrameInput> = arcs[0].1.iter().map(|r| r.input).collect();
        assert_eq!(read, run.iter().map(|r| r.input).collect::<Vec<_>>());
        assert_eq!(judged_bits(&replay(&cfg, None, &arcs[0].1).unwrap()), judged_bits(&run));
        assert_eq!(faults_of(&arcs[0].1), Faults { wrong: Some((60, 10)), drop: None, restart: Some(150) });

        let other = replay(&FilterConfig { refined_bias_share: 0.05, ..cfg.clone() }, None, &run).unwrap();
        let moved = other.iter().zip(&run).filter(|(a, b)| a.nees.to_bits() != b.nees.to_bits()).count();
        assert!(moved > 100, "{moved} frames' NEES moved");

        // a damaged file names its line and column
        std::fs::write(&path, text.replacen("\nint8,0,", "\nint8,x,", 1)).unwrap();
        let e = read_inputs(&path).unwrap_err().to_string();
        assert!(e.contains(":2: column index"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Two blocks of a made-up arc: each frame falls in one (a frame at a block's start in
    /// that block, the last frame in the last),
    /// the state's NEES below, inside and above its band count a third each, medians and
    /// answers' error per sigma are the hand-computed ones (error (3, 4, 0) m, 3 m of it
    /// along the line of sight, sigma 5 m rms per axis, 2.5 m of it along: all sqrt(25 /
    /// 75), along 3 / 2.5, across sqrt(16 / (2 x 34.375))), and a block with no answer
    /// says NaN, not 0.
    #[test]
    fn the_filter_by_time_counts_each_frame_once_against_its_own_band() {
        let answer = Some(([3.0, 4.0, 0.0], 3.0, 5.0, 0.5, 0.25));
        let track = [
            row(0.0, (0.1, 0.3, 0.5), None),
            row(60.0, (1.0, 2.0, 5.0), answer),
            row(119.0, (20.0, 3.0, 20.0), None),
            row(120.0, (1.0, 1.0, 3.0), None),
            row(240.0, (2.0, 2.0, 4.0), None),
        ];
        let b = blocks(&track, 2);
        assert_eq!(b.len(), 2);
        assert_eq!((b[0].tracking_frames, b[1].tracking_frames), (3, 2), "{b:?}");
        assert_eq!((b[0].from_s, b[0].to_s, b[1].to_s), (0.0, 120.0, 240.0));
        let third = 1.0 / 3.0;
        assert_eq!(b[0].in_band, (third, 1.0, third));
        assert_eq!((b[0].state_below, b[0].state_above), (third, third));
        assert_eq!(b[0].position_above, third);
        assert_eq!(b[0].nees_median, (1.0, 2.0, 5.0));
        assert_eq!((b[0].answers, b[0].scale), (1, (0.5, 0.25)));
        let (all, along, across) = b[0].error_per_sigma;
        assert!(
            (all - (25.0f64 / 75.0).sqrt()).abs() < 1e-12 && (along - 1.2).abs() < 1e-12 && (across - (16.0f64 / 68.75).sqrt()).abs() < 1e-12,
            "{:?}",
            b[0].error_per_sigma
        );
        assert_eq!((b[1].in_band, b[1].state_below, b[1].state_above), ((1.0, 1.0, 1.0), 0.0, 0.0));
        assert_eq!(b[1].answers, 0);
        assert!(b[1].scale.0.is_nan() && b[1].error_per_sigma.0.is_nan(), "no answer: {:?}", b[1]);
    }

    #[test]
    fn a_refinement_seeded_by_the_state_is_accepted_and_pulls_the_state_to_the_frame() {
        let (assets, img, truth, known) = scene_and_frame();
        // A state 3 % of range off (five fixes that share that error), per-axis sigma 4 %.
        let mut filter = filter_off(&truth);
        let measurement = crate::filter::Measurement { gate: Gate::Accepted, nis: 0.0, innovation_b: Vector3::zeros() };
        let mut f = FilterOutput { measurement, estimate: filter.estimate(), rejected_run: 0 };
        let before = (f.estimate.position_b - truth).norm() / truth.norm();
        let lane = LaneConfig { fov_deg: CameraPreset::MapCam.fov_deg(), lag_frames: 0, ..LaneConfig::default() };
        let rcfg = lane.search.clone();
        let mut rf = InLoopRefine::new(&lane, assets, 224).unwrap();
        let frame = Frame::u16(224, 224, &img);
        let step = rf.step(&mut filter, &mut f, Some(&known), &frame).expect("due: the state is within the basin");
        assert_eq!(step.outcome, LaneOutcome::Accepted, "{step:?}");
        let after = (f.estimate.position_b - truth).norm() / truth.norm();
        assert!(
            before > 0.025 && after < 0.01 && after < before / 3.0,
            "state {:.2} % of range off before, {:.2} % after",
            100.0 * before,
            100.0 * after
        );
        // The next frame within period_s is not refined.
        let next = Known { time_s: rcfg.period_s / 2.0, ..known };
        assert!(rf.step(&mut filter, &mut f, Some(&next), &frame).is_none());
    }
}
