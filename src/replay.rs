//! Hardware-in-the-loop replay: image files published as camera frames over iceoryx2
//! to a running navd, its pose messages collected and compared with the labels when
//! the directory is a labelled data set. `bennunet replay` is the command.

use crate::attitude::{AttitudeSim, RollPriorSim};
use crate::dataset::DatasetError;
use crate::dataset::labels::{self, Split};
use crate::estimator::Status;
use crate::eval::{Errors, Truth, median_p95, percentile};
use crate::flight::messages::{FrameHeader, MESSAGE_FORMAT, PoseMessage, flags};
use crate::flight::services::{self, CameraPort, PoseSink, ServiceConfig, ServiceError};
use crate::flight::telemetry::{self, Record, TelemetryError};
use crate::imaging;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ReplayError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("cannot read frame {path}: {message}")]
    Image { path: PathBuf, message: String },
    #[error("{path}: no PNG frames (and no labels.csv)")]
    NoFrames { path: PathBuf },
    #[error("{path}: frame is {width}x{height}; frames must be square and at most 1024 x 1024")]
    FrameShape { path: PathBuf, width: u32, height: u32 },
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    #[error("no heartbeat from navd on '{service}' within {seconds} s: start navd with the same [services] config")]
    NoNavd { service: String, seconds: f64 },
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("{path}: line {line}: {message}")]
    Priors { path: PathBuf, line: usize, message: String },
    #[error("{path}: no roll prior for frame {frame}; add a line '{frame},<deg>'")]
    NoPrior { path: PathBuf, frame: String },
    #[error("{path}: the frames have labels, whose roll gives each frame's prior (--roll-prior-sigma-deg); a priors file is for unlabelled frames")]
    PriorsForLabelled { path: PathBuf },
    #[error("navd answered frame {sequence} in message format {got}; this replay reads format {want}: run the bennunet build that matches navd")]
    Format { sequence: u64, got: u32, want: u32 },
}

/// The frames of a replay: a sample sent `times` over, read in place (a long soak holds
/// the sample once, not every repeat).
#[derive(Debug, Clone, Copy)]
pub struct Repeated<'a> {
    pub frames: &'a [ReplayFrame],
    pub times: usize,
}

impl<'a> Repeated<'a> {
    pub fn len(&self) -> usize {
        self.frames.len() * self.times
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn iter(&self) -> impl Iterator<Item = &'a ReplayFrame> + use<'a> {
        let n = self.len();
        self.frames.iter().cycle().take(n)
    }

    /// Frames of one repeat.
    pub fn sample_len(&self) -> usize {
        self.frames.len().max(1)
    }

    /// A trajectory sample's length in time: its last frame's time plus one mean cadence
    /// (0 for untimed frames).
    pub fn arc_s(&self) -> f64 {
        let last = self.frames.last().and_then(|f| f.time_s).unwrap_or(0.0);
        let n = self.frames.len();
        if n > 1 { last * n as f64 / (n - 1) as f64 } else { last }
    }
}

/// One frame to replay.
#[derive(Debug, Clone)]
pub struct ReplayFrame {
    pub file: String,
    pub width: u32,
    pub bit_depth: u32,
    pub pixels: Vec<u16>,
    /// From the labels; its shift is at this frame's pixel scale (`width`).
    pub truth: Option<Truth>,
    /// The Sun direction in the camera frame sent with a labelled frame (its label's).
    pub sun_cam: Option<[f64; 3]>,
    /// The roll prior (deg) sent with an unlabelled frame (`attach_roll_priors`, or one
    /// value for all); a labelled frame's comes from its label and the simulated error.
    pub roll_prior_deg: Option<f64>,
    /// The camera id sent with a labelled frame (its label's camera, `CameraPreset::id`);
    /// `None`: `ReplayOptions::camera_id`.
    pub camera_id: Option<u32>,
    /// The labels' time (s since the arc's start) of a trajectory set's frame, sent as
    /// the frame's mission time; `None`: the mission time is the capture time.
    pub time_s: Option<f64>,
}

/// Gives each unlabelled frame its roll prior from a CSV file of `file,roll_prior_deg`
/// lines (a header line is allowed; `file` is the PNG's name in the frame directory), as
/// the attitude system logged it beside the images. Every frame must have one.
pub fn attach_roll_priors(frames: &mut [ReplayFrame], path: &Path) -> Result<(), ReplayError> {
    let text = std::fs::read_to_string(path).map_err(|e| ReplayError::Priors { path: path.to_path_buf(), line: 0, message: e.to_string() })?;
    let mut priors = std::collections::HashMap::new();
    for (i, l) in text.lines().enumerate() {
        let bad = |message: String| ReplayError::Priors { path: path.to_path_buf(), line: i + 1, message };
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') || (i == 0 && l.starts_with("file,")) {
            continue;
        }
        let (file, deg) = l.split_once(',').ok_or_else(|| bad(format!("'{l}' is not 'file,roll_prior_deg'")))?;
        let deg: f64 = deg.trim().parse().map_err(|_| bad(format!("roll prior '{}' is not a number of degrees", deg.trim())))?;
        if !deg.is_finite() {
            return Err(bad(format!("roll prior {deg} is not finite")));
        }
        if priors.insert(file.trim().to_string(), deg).is_some() {
            return Err(bad(format!("frame {} listed twice", file.trim())));
        }
    }
    for f in frames.iter_mut() {
        if f.truth.is_some() {
            return Err(ReplayError::PriorsForLabelled { path: path.to_path_buf() });
        }
        let deg = priors.get(&f.file).ok_or_else(|| ReplayError::NoPrior { path: path.to_path_buf(), frame: f.file.clone() })?;
        f.roll_prior_deg = Some(*deg);
    }
    Ok(())
}

fn load(path: &Path) -> Result<imaging::Words, ReplayError> {
    let w = imaging::load_words(path).map_err(|e| ReplayError::Image { path: path.to_path_buf(), message: e.to_string() })?;
    if w.width != w.height || w.width == 0 || w.width > 1024 {
        return Err(ReplayError::FrameShape { path: path.to_path_buf(), width: w.width, height: w.height });
    }
    Ok(w)
}

/// Frames of a labelled data set (its split, in sequence order) or of a directory of PNGs
/// (name order).
pub fn load_frames(dir: &Path, split: Split, limit: Option<usize>) -> Result<Vec<ReplayFrame>, ReplayError> {
    let mut out = Vec::new();
    if dir.join("labels.csv").exists() {
        let rows = labels::read_split(dir, split, limit)?;
        let timed = labels::timed(&rows);
        for r in rows {
            let path = dir.join(&r.file);
            let w = load(&path)?;
            if w.width != r.size {
                return Err(ReplayError::FrameShape { path, width: w.width, height: w.height });
            }
            out.push(ReplayFrame {
                file: r.file.clone(),
                width: w.width,
                bit_depth: w.bits,
                pixels: w.pixels,
                truth: Some(Truth::of_label(&r)),
                sun_cam: Some(crate::eval::label_sun_cam(&r).into()),
                roll_prior_deg: None,
                camera_id: r.camera_id(),
                time_s: timed.then_some(r.time_s),
            });
        }
    } else {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| ReplayError::Image { path: dir.to_path_buf(), message: e.to_string() })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
            .collect();
        files.sort();
        files.truncate(limit.unwrap_or(usize::MAX));
        for p in files {
            let w = load(&p)?;
            let file = p.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
            out.push(ReplayFrame {
                file,
                width: w.width,
                bit_depth: w.bits,
                pixels: w.pixels,
                truth: None,
                sun_cam: None,
                roll_prior_deg: None,
                camera_id: None,
                time_s: None,
            });
        }
    }
    if out.is_empty() {
        return Err(ReplayError::NoFrames { path: dir.to_path_buf() });
    }
    Ok(out)
}

/// How frames are sent.
#[derive(Debug, Clone, Copy)]
pub struct ReplayOptions {
    /// Frames per second; None = lockstep (each frame waits for its pose).
    pub rate_hz: Option<f64>,
    /// Longest wait for a pose (lockstep) or for the last poses (rate mode).
    pub timeout: Duration,
    pub start_sequence: u64,
    /// The camera id of frames whose labels name no camera (unlabelled frames).
    pub camera_id: u32,
    pub exposure_us: u32,
    /// The attitude system's roll sent with each labelled frame (its true roll plus the
    /// simulated error); None: headers carry no roll prior. Unlabelled frames carry their
    /// own (`ReplayFrame::roll_prior_deg`).
    pub roll_prior: Option<RollPriorSim>,
    /// Send each labelled frame's Sun direction (the attitude system's, from its label);
    /// unlabelled frames carry none.
    pub sun: bool,
    /// The attitude system's camera attitude sent with each labelled frame (its true one
    /// turned by the simulated error); None: headers carry none.
    pub attitude: Option<AttitudeSim>,
}

/// What came back.
#[derive(Debug, Clone)]
pub struct ReplayRun {
    /// Per frame, its pose (None: unanswered, e.g. dropped by navd).
    pub poses: Vec<Option<PoseMessage>>,
    pub wall_s: f64,
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// Waits for navd's heartbeat.
pub fn wait_for_navd(sink: &PoseSink, cfg: &ServiceConfig, timeout: Duration) -> Result<(), ReplayError> {
    let t = Instant::now();
    while t.elapsed() < timeout {
        if sink.latest_health().is_some() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Err(ReplayError::NoNavd { service: cfg.health.clone(), seconds: timeout.as_secs_f64() })
}

/// Publishes the frames and collects the poses.
pub fn run(
    camera: &CameraPort,
    sink: &PoseSink,
    frames: Repeated<'_>,
    opt: &ReplayOptions,
    mut progress: impl FnMut(usize),
) -> Result<ReplayRun, ReplayError> {
    let n = frames.len();
    let mut poses: Vec<Option<PoseMessage>> = vec![None; n];
    let seq0 = opt.start_sequence;
    let take = |p: PoseMessage, poses: &mut Vec<Option<PoseMessage>>| -> Result<(), ReplayError> {
        if p.format != MESSAGE_FORMAT {
            return Err(ReplayError::Format { sequence: p.frame_sequence, got: p.format, want: MESSAGE_FORMAT });
        }
        if p.frame_sequence >= seq0 && ((p.frame_sequence - seq0) as usize) < n {
            poses[(p.frame_sequence - seq0) as usize] = Some(p);
        }
        Ok(())
    };
    // poses of an earlier run still queued
    sink.drain();
    let t0 = Instant::now();
    for (k, f) in frames.iter().enumerate() {
        if let Some(rate) = opt.rate_hz {
            // A rate the caller did not bound would overflow the due time: then no waiting.
            let due = Duration::try_from_secs_f64(k as f64 / rate).ok().and_then(|d| t0.checked_add(d)).unwrap_or_else(Instant::now);
            while Instant::now() < due {
                let left = due.saturating_duration_since(Instant::now());
                if let Some(p) = sink.next(left.min(Duration::from_millis(5)))? {
                    take(p, &mut poses)?;
                }
            }
        }
        let seq = seq0 + k as u64;
        let capture = now_ns();
        let h = FrameHeader {
            sequence: seq,
            capture_time_ns: capture,
            mission_time_ns: match f.time_s {
                // Each repeat of an arc continues the clock by the arc's length.
                Some(t) => ((t + (k / frames.sample_len()) as f64 * frames.arc_s()) * 1e9).round() as u64,
                None => capture,
            },
            camera_id: f.camera_id.unwrap_or(opt.camera_id),
            width: f.width,
            height: f.width,
            bit_depth: f.bit_depth,
            exposure_us: opt.exposure_us,
            crc32: 0,
            ..FrameHeader::default()
        }
        .with_roll_prior(match &f.truth {
            Some(t) => opt.roll_prior.map(|p| p.prior_deg(t.roll_deg, k as u64)),
            None => f.roll_prior_deg,
        })
        .with_sun(f.sun_cam.filter(|_| opt.sun))
        .with_attitude(f.truth.as_ref().and_then(|t| opt.attitude.map(|a| a.known_q_bc(t.q_bc, k as u64))));
        camera.send(h, &f.pixels)?;
        if opt.rate_hz.is_none() {
            let t = Instant::now();
            while poses[k].is_none() && t.elapsed() < opt.timeout {
                if let Some(p) = sink.next(opt.timeout.saturating_sub(t.elapsed()))? {
                    take(p, &mut poses)?;
                }
            }
        }
        progress(k + 1);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    if opt.rate_hz.is_some() {
        let t = Instant::now();
        // navd always takes the newest frame, so the last one sent is answered; the ones
        // before it may have been dropped (and are counted in the poses' `dropped`).
        while poses.last().is_some_and(|p| p.is_none()) && t.elapsed() < opt.timeout {
            if let Some(p) = sink.next(Duration::from_millis(20))? {
                take(p, &mut poses)?;
            }
        }
    }
    Ok(ReplayRun { poses, wall_s })
}

/// The replay report.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub frames: usize,
    pub answered: usize,
    pub unanswered: usize,
    pub frames_per_s: f64,
    pub latency_us_p50: f64,
    pub latency_us_p99: f64,
    pub latency_us_max: f64,
    pub deadline_misses: usize,
    /// Frames navd took and released unprocessed (a newer one was waiting).
    pub dropped: u64,
    /// Frames sent that navd never received (overwritten in its frame buffer).
    pub missed: u64,
    pub status: [(String, usize); 4],
    pub position_err_m: Option<(f64, f64)>,
    pub position_err_pct: Option<(f64, f64)>,
    pub roll_err_deg: Option<(f64, f64)>,
    pub attitude_err_deg: Option<(f64, f64)>,
    pub sector_top1: Option<f64>,
    /// Poses whose navigation filter was tracking, and fixes it rejected.
    pub filter_tracking: usize,
    pub filter_rejected: usize,
    /// The filtered state's position error (% of range; tracking poses of labelled frames).
    pub filtered_err_pct: Option<(f64, f64)>,
}

/// The filtered position's error (m) of a tracking pose of a labelled frame.
fn filtered_err_m(f: &ReplayFrame, p: &PoseMessage) -> Option<f64> {
    let t = f.truth.as_ref()?;
    (p.filter_status == crate::filter::FilterStatus::Tracking as u8)
        .then(|| (nalgebra::Vector3::from(p.filter_position_m) - nalgebra::Vector3::from(t.position_m)).norm())
}

/// Errors against the labels of a frame with a pose (None without labels or a pose).
fn errors(f: &ReplayFrame, p: &PoseMessage, source_size: u32) -> Option<Errors> {
    let t = f.truth.as_ref()?;
    let posed = Status::ALL.get(p.status as usize).is_some_and(|s| s.has_pose());
    if !posed {
        return None;
    }
    let k = f.width as f64 / source_size.max(1) as f64;
    let shift = [p.shift_px[0] as f64 * k, p.shift_px[1] as f64 * k];
    Some(Errors::of(t, p.position_m, p.q_bc, p.roll_deg, shift, p.sector, posed))
}

pub fn summarise(frames: Repeated<'_>, run: &ReplayRun, source_size: u32) -> Summary {
    let answered: Vec<&PoseMessage> = run.poses.iter().flatten().collect();
    let lat: Vec<f64> = answered.iter().map(|p| p.total_us as f64).collect();
    let errs: Vec<_> = frames.iter().zip(&run.poses).filter_map(|(f, p)| p.as_ref().and_then(|p| errors(f, p, source_size))).collect();
    let labelled = frames.iter().any(|f| f.truth.is_some());
    let mp = |f: fn(&Errors) -> f64| -> Option<(f64, f64)> { labelled.then(|| median_p95(errs.iter().map(f))) };
    Summary {
        frames: frames.len(),
        answered: answered.len(),
        unanswered: frames.len() - answered.len(),
        frames_per_s: answered.len() as f64 / run.wall_s.max(1e-9),
        latency_us_p50: percentile(lat.iter().copied(), 0.5),
        latency_us_p99: percentile(lat.iter().copied(), 0.99),
        latency_us_max: lat.iter().cloned().fold(f64::NAN, f64::max),
        deadline_misses: answered.iter().filter(|p| p.flags & flags::DEADLINE_MISS != 0).count(),
        dropped: answered.iter().map(|p| p.dropped as u64).sum(),
        missed: answered.iter().map(|p| p.missed as u64).sum(),
        status: Status::ALL.map(|s| (s.name().to_string(), answered.iter().filter(|p| p.status == s as u8).count())),
        position_err_m: mp(|e| e.position_m),
        position_err_pct: mp(|e| e.position_pct),
        roll_err_deg: mp(|e| e.roll_deg),
        attitude_err_deg: mp(|e| e.attitude_deg),
        sector_top1: labelled.then(|| errs.iter().filter(|e| e.sector_ok).count() as f64 / frames.len().max(1) as f64),
        filter_tracking: answered.iter().filter(|p| p.filter_status == crate::filter::FilterStatus::Tracking as u8).count(),
        filter_rejected: answered.iter().filter(|p| p.filter_gate == crate::filter::Gate::Rejected as u8).count(),
        filtered_err_pct: {
            let v: Vec<f64> = frames
                .iter()
                .zip(&run.poses)
                .filter_map(|(f, p)| {
                    let (p, t) = (p.as_ref()?, f.truth.as_ref()?);
                    filtered_err_m(f, p).map(|e| 100.0 * e / t.range_m)
                })
                .collect();
            (!v.is_empty()).then(|| median_p95(v.into_iter()))
        },
    }
}

pub const CSV_HEADER: &str = "index,frame_sequence,file,answered,status,fault,flags,dropped,sector,true_sector,confidence,\
x_m,y_m,z_m,true_x_m,true_y_m,true_z_m,position_err_m,roll_deg,true_roll_deg,roll_err_deg,shift_err_px,total_us,\
filter_status,filter_gate,filtered_err_m,filter_sigma_m";

/// Writes replay.csv, summary.json and poses.bin (the pose messages, telemetry framing).
pub fn write_report(out: &Path, frames: Repeated<'_>, run: &ReplayRun, summary: &Summary, source_size: u32) -> Result<(), ReplayError> {
    let werr = |path: PathBuf| move |source| ReplayError::Write { path: path.clone(), source };
    std::fs::create_dir_all(out).map_err(werr(out.to_path_buf()))?;
    let mut csv = String::from(CSV_HEADER);
    csv.push('\n');
    for (k, (f, p)) in frames.iter().zip(&run.poses).enumerate() {
        let t = f.truth.as_ref();
        let tp = t.map(|t| t.position_m).unwrap_or([f64::NAN; 3]);
        match p {
            Some(p) => {
                let e = errors(f, p, source_size);
                let _ = writeln!(
                    csv,
                    "{k},{},{},1,{},{},{},{},{},{},{:.4},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.2},{:.2},{:.2},{:.2},{},{},{},{:.1},{:.1}",
                    p.frame_sequence,
                    f.file,
                    p.status,
                    p.fault,
                    p.flags,
                    p.dropped,
                    p.sector,
                    t.map_or(-1, |t| t.sector as i64),
                    p.confidence,
                    p.position_m[0],
                    p.position_m[1],
                    p.position_m[2],
                    tp[0],
                    tp[1],
                    tp[2],
                    e.map_or(f64::NAN, |e| e.position_m),
                    p.roll_deg,
                    t.map_or(f64::NAN, |t| t.roll_deg),
                    e.map_or(f64::NAN, |e| e.roll_deg),
                    e.map_or(f64::NAN, |e| e.shift_px),
                    p.total_us,
                    p.filter_status,
                    p.filter_gate,
                    filtered_err_m(f, p).unwrap_or(f64::NAN),
                    p.filter_sigma_m()
                );
            }
            None => {
                let _ = writeln!(
                    csv,
                    "{k},,{},0,,,,,,{},,,,,{:.1},{:.1},{:.1},,,,,,,,,,",
                    f.file,
                    t.map_or(-1, |t| t.sector as i64),
                    tp[0],
                    tp[1],
                    tp[2]
                );
            }
        }
    }
    std::fs::write(out.join("replay.csv"), csv).map_err(werr(out.join("replay.csv")))?;
    let json = serde_json::to_string_pretty(summary).unwrap_or_default();
    std::fs::write(out.join("summary.json"), json).map_err(werr(out.join("summary.json")))?;
    let mut w = telemetry::Writer::create(&out.join("poses.bin"))?;
    for p in run.poses.iter().flatten() {
        w.append_record(&Record::Pose(*p))?;
    }
    w.flush()?;
    Ok(())
}

/// The summary as a table.
pub fn table(s: &Summary) -> String {
    let mut t = String::new();
    let pair = |p: Option<(f64, f64)>, d: usize| p.map_or("-".to_string(), |p| format!("{:.d$} / {:.d$}", p.0, p.1));
    let _ = writeln!(t, "frames sent / answered / unanswered   {} / {} / {}", s.frames, s.answered, s.unanswered);
    let _ = writeln!(t, "frames/s (answered / wall time)       {:.2}", s.frames_per_s);
    let _ = writeln!(
        t,
        "latency capture->pose ms p50/p99/max  {:.1} / {:.1} / {:.1}",
        s.latency_us_p50 / 1e3,
        s.latency_us_p99 / 1e3,
        s.latency_us_max / 1e3
    );
    let _ = writeln!(t, "deadline misses                       {}", s.deadline_misses);
    let _ = writeln!(t, "frames dropped by navd                {}", s.dropped);
    let _ = writeln!(t, "frames navd never received            {}", s.missed);
    for (k, v) in &s.status {
        let _ = writeln!(t, "status {k:<31}{v}");
    }
    let _ = writeln!(t, "position error m (median / p95)       {}", pair(s.position_err_m, 0));
    let _ = writeln!(t, "position error % range (median / p95) {}", pair(s.position_err_pct, 2));
    let _ = writeln!(t, "roll error deg (median / p95)         {}", pair(s.roll_err_deg, 1));
    let _ = writeln!(t, "attitude error deg (median / p95)     {}", pair(s.attitude_err_deg, 3));
    let _ = writeln!(t, "sector top-1                          {}", s.sector_top1.map_or("-".into(), |v| format!("{v:.3}")));
    let _ = writeln!(t, "filter tracking / fixes rejected      {} / {}", s.filter_tracking, s.filter_rejected);
    let _ = writeln!(t, "filtered error % range (median / p95) {}", pair(s.filtered_err_pct, 2));
    t
}

/// Opens the camera and pose ports of a replay.
pub fn ports(
    node_name: &str,
    cfg: &ServiceConfig,
) -> Result<(iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>, CameraPort, PoseSink), ReplayError> {
    let node = services::node(node_name)?;
    let cam = CameraPort::open(&node, cfg)?;
    let sink = PoseSink::open(&node, cfg)?;
    Ok((node, cam, sink))
}
