//! Hardware-in-the-loop replay: image files published as camera frames over iceoryx2
//! to a running navd, its pose messages collected and compared with the labels when
//! the directory is a labelled data set. `bennunet replay` is the command.

use crate::dataset::DatasetError;
use crate::dataset::labels::{self, Split};
use crate::eval::{Truth, angle_diff_deg, attitude_err_deg, median_p95};
use crate::flight::messages::{FrameHeader, PoseMessage, flags};
use crate::flight::services::{self, CameraPort, PoseSink, ServiceConfig, ServiceError};
use crate::flight::telemetry::{self, Record, TelemetryError};
use nalgebra::Vector3;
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
}

/// One frame to replay.
#[derive(Debug, Clone)]
pub struct ReplayFrame {
    pub file: String,
    pub width: u32,
    pub bit_depth: u32,
    pub pixels: Vec<u16>,
    pub truth: Option<Truth>,
    /// Label px per source px and the label camera's focal length (for shift errors).
    pub label_size: u32,
    pub fov_deg: f64,
}

fn load_png(path: &Path) -> Result<(u32, u32, u32, Vec<u16>), ReplayError> {
    let img = image::open(path).map_err(|e| ReplayError::Image { path: path.to_path_buf(), message: e.to_string() })?;
    let (w, h) = (img.width(), img.height());
    if w != h || w == 0 || w > 1024 {
        return Err(ReplayError::FrameShape { path: path.to_path_buf(), width: w, height: h });
    }
    let sixteen = matches!(img.color(), image::ColorType::L16 | image::ColorType::La16 | image::ColorType::Rgb16 | image::ColorType::Rgba16);
    if sixteen { Ok((w, h, 16, img.to_luma16().into_raw())) } else { Ok((w, h, 8, img.to_luma8().into_raw().into_iter().map(u16::from).collect())) }
}

/// Frames of a labelled data set (its split, in sequence order) or of a directory of PNGs
/// (name order).
pub fn load_frames(dir: &Path, split: Split, limit: Option<usize>) -> Result<Vec<ReplayFrame>, ReplayError> {
    let mut out = Vec::new();
    let labels_path = dir.join("labels.csv");
    if labels_path.exists() {
        let mut rows: Vec<_> = labels::read(&labels_path)?.into_iter().filter(|r| r.split == split).collect();
        rows.sort_by_key(|r| (r.sequence_id, r.frame_index));
        rows.truncate(limit.unwrap_or(usize::MAX));
        for r in rows {
            let (w, _, bits, px) = load_png(&dir.join(&r.file))?;
            out.push(ReplayFrame {
                file: r.file.clone(),
                width: w,
                bit_depth: bits,
                pixels: px,
                truth: Some(Truth::of_label(&r)),
                label_size: r.size,
                fov_deg: r.fov_deg,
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
            let (w, _, bits, px) = load_png(&p)?;
            let file = p.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
            out.push(ReplayFrame { file, width: w, bit_depth: bits, pixels: px, truth: None, label_size: w, fov_deg: 3.97 });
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
    pub camera_id: u32,
    pub exposure_us: u32,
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
    frames: &[ReplayFrame],
    opt: &ReplayOptions,
    mut progress: impl FnMut(usize),
) -> Result<ReplayRun, ReplayError> {
    let n = frames.len();
    let mut poses: Vec<Option<PoseMessage>> = vec![None; n];
    let seq0 = opt.start_sequence;
    let take = |p: PoseMessage, poses: &mut Vec<Option<PoseMessage>>| {
        if p.frame_sequence >= seq0 && ((p.frame_sequence - seq0) as usize) < n {
            poses[(p.frame_sequence - seq0) as usize] = Some(p);
        }
    };
    // poses of an earlier run still queued
    while let Ok(Some(_)) = sink.subscriber.receive() {}
    let t0 = Instant::now();
    for (k, f) in frames.iter().enumerate() {
        if let Some(rate) = opt.rate_hz {
            let due = t0 + Duration::from_secs_f64(k as f64 / rate);
            while Instant::now() < due {
                let left = due.saturating_duration_since(Instant::now());
                if let Some(p) = sink.next(left.min(Duration::from_millis(5)))? {
                    take(p, &mut poses);
                }
            }
        }
        let seq = seq0 + k as u64;
        let h = FrameHeader {
            sequence: seq,
            capture_time_ns: now_ns(),
            camera_id: opt.camera_id,
            width: f.width,
            height: f.width,
            bit_depth: f.bit_depth,
            exposure_us: opt.exposure_us,
            crc32: 0,
        };
        camera.send(h, &f.pixels)?;
        if opt.rate_hz.is_none() {
            let t = Instant::now();
            while poses[k].is_none() && t.elapsed() < opt.timeout {
                if let Some(p) = sink.next(opt.timeout.saturating_sub(t.elapsed()))? {
                    take(p, &mut poses);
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
                take(p, &mut poses);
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
    pub dropped: u64,
    pub status: [(String, usize); 4],
    pub position_err_m: Option<(f64, f64)>,
    pub position_err_pct: Option<(f64, f64)>,
    pub roll_err_deg: Option<(f64, f64)>,
    pub attitude_err_deg: Option<(f64, f64)>,
    pub sector_top1: Option<f64>,
}

fn pct(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1]
}

/// Errors against labels (position m, % range, roll deg, attitude deg, shift px, sector ok).
fn errors(f: &ReplayFrame, p: &PoseMessage, source_size: u32) -> Option<(f64, f64, f64, f64, f64, bool)> {
    let t = f.truth.as_ref()?;
    if p.status > 1 {
        return None;
    }
    let pe = (Vector3::from(p.position_m) - Vector3::from(t.position_m)).norm();
    let k = f.label_size as f64 / source_size.max(1) as f64;
    let se = (p.shift_px[0] as f64 * k - t.shift_px[0]).hypot(p.shift_px[1] as f64 * k - t.shift_px[1]);
    Some((pe, 100.0 * pe / t.range_m, angle_diff_deg(p.roll_deg, t.roll_deg), attitude_err_deg(p.q_bc, t.q_bc), se, p.sector as u32 == t.sector))
}

pub fn summarise(frames: &[ReplayFrame], run: &ReplayRun, source_size: u32) -> Summary {
    let answered: Vec<&PoseMessage> = run.poses.iter().flatten().collect();
    let lat: Vec<f64> = answered.iter().map(|p| p.total_us as f64).collect();
    let errs: Vec<_> = frames.iter().zip(&run.poses).filter_map(|(f, p)| p.as_ref().and_then(|p| errors(f, p, source_size))).collect();
    let labelled = frames.iter().any(|f| f.truth.is_some());
    let mp = |k: usize| -> Option<(f64, f64)> {
        labelled.then(|| {
            median_p95(errs.iter().map(|e| match k {
                0 => e.0,
                1 => e.1,
                2 => e.2,
                _ => e.3,
            }))
        })
    };
    let names = ["ok", "low_confidence", "target_not_found", "invalid_frame"];
    Summary {
        frames: frames.len(),
        answered: answered.len(),
        unanswered: frames.len() - answered.len(),
        frames_per_s: answered.len() as f64 / run.wall_s.max(1e-9),
        latency_us_p50: pct(&lat, 0.5),
        latency_us_p99: pct(&lat, 0.99),
        latency_us_max: lat.iter().cloned().fold(f64::NAN, f64::max),
        deadline_misses: answered.iter().filter(|p| p.flags & flags::DEADLINE_MISS != 0).count(),
        dropped: answered.iter().map(|p| p.dropped as u64).sum(),
        status: std::array::from_fn(|k| (names[k].to_string(), answered.iter().filter(|p| p.status as usize == k).count())),
        position_err_m: mp(0),
        position_err_pct: mp(1),
        roll_err_deg: mp(2),
        attitude_err_deg: mp(3),
        sector_top1: labelled.then(|| errs.iter().filter(|e| e.5).count() as f64 / frames.len().max(1) as f64),
    }
}

pub const CSV_HEADER: &str = "index,frame_sequence,file,answered,status,fault,flags,dropped,sector,true_sector,confidence,\
x_m,y_m,z_m,true_x_m,true_y_m,true_z_m,position_err_m,roll_deg,true_roll_deg,roll_err_deg,shift_err_px,total_us";

/// Writes replay.csv, summary.json and poses.bin (the pose messages, telemetry framing).
pub fn write_report(out: &Path, frames: &[ReplayFrame], run: &ReplayRun, summary: &Summary, source_size: u32) -> Result<(), ReplayError> {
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
                    "{k},{},{},1,{},{},{},{},{},{},{:.4},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.2},{:.2},{:.2},{:.2},{}",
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
                    e.map_or(f64::NAN, |e| e.0),
                    p.roll_deg,
                    t.map_or(f64::NAN, |t| t.roll_deg),
                    e.map_or(f64::NAN, |e| e.2),
                    e.map_or(f64::NAN, |e| e.4),
                    p.total_us
                );
            }
            None => {
                let _ =
                    writeln!(csv, "{k},,{},0,,,,,,{},,,,,{:.1},{:.1},{:.1},,,,,,", f.file, t.map_or(-1, |t| t.sector as i64), tp[0], tp[1], tp[2]);
            }
        }
    }
    std::fs::write(out.join("replay.csv"), csv).map_err(werr(out.join("replay.csv")))?;
    let json = serde_json::to_string_pretty(summary).unwrap_or_default();
    std::fs::write(out.join("summary.json"), json).map_err(werr(out.join("summary.json")))?;
    let mut w = telemetry::Writer::create(&out.join("poses.bin"))?;
    for p in run.poses.iter().flatten() {
        w.append(&Record::Pose(*p))?;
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
    for (k, v) in &s.status {
        let _ = writeln!(t, "status {k:<31}{v}");
    }
    let _ = writeln!(t, "position error m (median / p95)       {}", pair(s.position_err_m, 0));
    let _ = writeln!(t, "position error % range (median / p95) {}", pair(s.position_err_pct, 2));
    let _ = writeln!(t, "roll error deg (median / p95)         {}", pair(s.roll_err_deg, 1));
    let _ = writeln!(t, "attitude error deg (median / p95)     {}", pair(s.attitude_err_deg, 3));
    let _ = writeln!(t, "sector top-1                          {}", s.sector_top1.map_or("-".into(), |v| format!("{v:.3}")));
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
