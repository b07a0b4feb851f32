//! navd's telemetry log: every pose and heartbeat as a postcard record. The file starts
//! with a header (`MAGIC`, then the records' `MESSAGE_FORMAT` as u32 LE) so that a reader
//! of another format refuses it instead of misreading it. Each record is framed as
//! [u16 length LE][postcard bytes][CRC-32 LE of those bytes], so a file cut short (power
//! loss, a killed process) still reads up to its last whole record.

use super::messages::{HealthMessage, MESSAGE_FORMAT, PoseMessage};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Largest encoded record.
pub const MAX_RECORD: usize = 512;

#[derive(Debug, Error)]
pub enum TelemetryError {
    #[error("cannot open telemetry {path}: {source}")]
    Open { path: PathBuf, source: std::io::Error },
    #[error("cannot write telemetry {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("telemetry record does not encode: {0}")]
    Encode(String),
    #[error(
        "{path} is not a bennunet telemetry file (no header): it was written by a navd older than message format {MESSAGE_FORMAT}, or is another file"
    )]
    NotTelemetry { path: PathBuf },
    #[error("{path} holds message format {got}; this build reads format {want}: read it with the bennunet build that matches the navd that wrote it")]
    Format { path: PathBuf, got: u32, want: u32 },
}

/// First bytes of a telemetry file; the records' format (u32 LE) follows.
pub const MAGIC: [u8; 8] = *b"BNNUTLM\0";
/// Length of the file header (magic and format).
pub const HEADER_LEN: usize = MAGIC.len() + 4;

fn header() -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[..MAGIC.len()].copy_from_slice(&MAGIC);
    h[MAGIC.len()..].copy_from_slice(&MESSAGE_FORMAT.to_le_bytes());
    h
}

/// The format a file's header names; `None` when it has no header.
fn header_format(bytes: &[u8]) -> Option<u32> {
    if bytes.len() < HEADER_LEN || bytes[..MAGIC.len()] != MAGIC {
        return None;
    }
    let f = &bytes[MAGIC.len()..HEADER_LEN];
    Some(u32::from_le_bytes([f[0], f[1], f[2], f[3]]))
}

/// One record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Record {
    Pose(PoseMessage),
    Health(HealthMessage),
}

/// Appends framed records through a fixed buffer (no allocation per record).
pub struct Writer {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    scratch: [u8; MAX_RECORD],
}

impl Writer {
    /// A new file (an existing one is replaced): for reports such as the replay's.
    pub fn create(path: &Path) -> Result<Writer, TelemetryError> {
        let open = |source| TelemetryError::Open { path: path.to_path_buf(), source };
        if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(open)?;
        }
        let mut w = Writer::on(path, std::fs::File::create(path).map_err(open)?);
        w.out.write_all(&header()).map_err(|source| TelemetryError::Write { path: path.to_path_buf(), source })?;
        Ok(w)
    }

    /// The flight record: appends to an existing file of this format, after dropping an
    /// unfinished last record (a crash mid-write); a file of another format, or that is
    /// no telemetry, is kept as `<path>.<n>.old` and a new one started. Never truncates a
    /// whole record. Returns the writer and what it found, for the log.
    pub fn append(path: &Path) -> Result<(Writer, Resumed), TelemetryError> {
        let open = |source| TelemetryError::Open { path: path.to_path_buf(), source };
        let resumed = match std::fs::read(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Resumed::New,
            Err(e) => return Err(open(e)),
            Ok(bytes) if bytes.is_empty() => Resumed::New,
            Ok(bytes) => match header_format(&bytes) {
                Some(MESSAGE_FORMAT) => {
                    let log = parse_records(&bytes[HEADER_LEN..]);
                    let keep = bytes.len() - log.trailing_bytes;
                    if log.trailing_bytes > 0 {
                        let f = std::fs::OpenOptions::new().write(true).open(path).map_err(open)?;
                        f.set_len(keep as u64).map_err(open)?;
                    }
                    Resumed::Appended { records: log.records.len(), dropped_bytes: log.trailing_bytes }
                }
                _ => {
                    let mut n = 1;
                    let kept = loop {
                        let p = PathBuf::from(format!("{}.{n}.old", path.display()));
                        if !p.exists() {
                            break p;
                        }
                        n += 1;
                    };
                    std::fs::rename(path, &kept).map_err(open)?;
                    Resumed::Rotated { kept }
                }
            },
        };
        if matches!(resumed, Resumed::New | Resumed::Rotated { .. }) {
            return Ok((Writer::create(path)?, resumed));
        }
        let f = std::fs::OpenOptions::new().append(true).open(path).map_err(open)?;
        Ok((Writer::on(path, f), resumed))
    }

    /// Records go through a 64 KiB buffer, flushed at navd's heartbeats and at the end.
    fn on(path: &Path, f: std::fs::File) -> Writer {
        Writer { path: path.to_path_buf(), out: std::io::BufWriter::with_capacity(64 * 1024, f), scratch: [0; MAX_RECORD] }
    }

    pub fn append_record(&mut self, r: &Record) -> Result<(), TelemetryError> {
        let n = postcard::to_slice(r, &mut self.scratch).map_err(|e| TelemetryError::Encode(e.to_string()))?.len();
        let crc = crc32fast::hash(&self.scratch[..n]);
        let w = |e| TelemetryError::Write { path: self.path.clone(), source: e };
        self.out.write_all(&(n as u16).to_le_bytes()).map_err(w)?;
        self.out.write_all(&self.scratch[..n]).map_err(|e| TelemetryError::Write { path: self.path.clone(), source: e })?;
        self.out.write_all(&crc.to_le_bytes()).map_err(|e| TelemetryError::Write { path: self.path.clone(), source: e })
    }

    pub fn flush(&mut self) -> Result<(), TelemetryError> {
        self.out.flush().map_err(|source| TelemetryError::Write { path: self.path.clone(), source })
    }
}

/// What `Writer::append` found at the path.
#[derive(Debug, Clone, PartialEq)]
pub enum Resumed {
    /// No file (or an empty one): a new record.
    New,
    /// A record of this format, appended to; an unfinished last record's bytes dropped.
    Appended { records: usize, dropped_bytes: usize },
    /// A file of another format (or no telemetry) was kept under this name.
    Rotated { kept: PathBuf },
}

/// What reading a telemetry file found.
#[derive(Debug, Clone, PartialEq)]
pub struct Log {
    pub records: Vec<Record>,
    /// Bytes after the last whole record (a cut-off write), 0 for a clean file.
    pub trailing_bytes: usize,
    /// A record whose CRC or encoding failed (reading stops there).
    pub corrupt_at: Option<usize>,
}

/// Reads every whole record of a telemetry file of this build's format.
pub fn read(path: &Path) -> Result<Log, TelemetryError> {
    let bytes = std::fs::read(path).map_err(|source| TelemetryError::Open { path: path.to_path_buf(), source })?;
    parse(&bytes).map_err(|e| match e {
        TelemetryError::NotTelemetry { .. } => TelemetryError::NotTelemetry { path: path.to_path_buf() },
        TelemetryError::Format { got, want, .. } => TelemetryError::Format { path: path.to_path_buf(), got, want },
        e => e,
    })
}

/// The records of a telemetry file's bytes (header first); another format, or no
/// header, is refused.
pub fn parse(bytes: &[u8]) -> Result<Log, TelemetryError> {
    match header_format(bytes) {
        None => Err(TelemetryError::NotTelemetry { path: PathBuf::from("<bytes>") }),
        Some(MESSAGE_FORMAT) => Ok(parse_records(&bytes[HEADER_LEN..])),
        Some(got) => Err(TelemetryError::Format { path: PathBuf::from("<bytes>"), got, want: MESSAGE_FORMAT }),
    }
}

/// The framed records after the header; offsets in the `Log` count from the records' start.
fn parse_records(bytes: &[u8]) -> Log {
    let mut records = Vec::new();
    let mut at = 0usize;
    loop {
        if at == bytes.len() {
            return Log { records, trailing_bytes: 0, corrupt_at: None };
        }
        if at + 2 > bytes.len() {
            break;
        }
        let n = u16::from_le_bytes([bytes[at], bytes[at + 1]]) as usize;
        if at + 2 + n + 4 > bytes.len() {
            break;
        }
        let body = &bytes[at + 2..at + 2 + n];
        let crc = u32::from_le_bytes([bytes[at + 2 + n], bytes[at + 3 + n], bytes[at + 4 + n], bytes[at + 5 + n]]);
        match postcard::from_bytes::<Record>(body) {
            Ok(r) if crc32fast::hash(body) == crc => records.push(r),
            _ => return Log { records, trailing_bytes: bytes.len() - at, corrupt_at: Some(at) },
        }
        at += 2 + n + 4;
    }
    Log { records, trailing_bytes: bytes.len() - at, corrupt_at: None }
}

pub const CSV_HEADER: &str = "kind,frame_sequence,capture_time_ns,status,fault,flags,dropped,sector,second_sector,confidence,x_m,y_m,z_m,qw,qx,qy,qz,roll_deg,dx_px,dy_px,\
preprocess_us,shift_us,sector_us,regress_us,pose_us,total_us,missed,format,\
filter_status,filter_gate,filter_x_m,filter_y_m,filter_z_m,filter_vx_mps,filter_vy_mps,filter_vz_mps,filter_sigma_m,filter_nis";

/// One CSV line per pose record (heartbeats are summarised, not listed).
pub fn pose_csv_line(p: &PoseMessage) -> String {
    format!(
        "pose,{},{},{},{},{},{},{},{},{:.5},{:.3},{:.3},{:.3},{:.9},{:.9},{:.9},{:.9},{:.4},{:.3},{:.3},{},{},{},{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.5},{:.5},{:.5},{:.3},{:.4}",
        p.frame_sequence,
        p.capture_time_ns,
        p.status,
        p.fault,
        p.flags,
        p.dropped,
        p.sector,
        p.second_sector,
        p.confidence,
        p.position_m[0],
        p.position_m[1],
        p.position_m[2],
        p.q_bc[0],
        p.q_bc[1],
        p.q_bc[2],
        p.q_bc[3],
        p.roll_deg,
        p.shift_px[0],
        p.shift_px[1],
        p.stage_us[0],
        p.stage_us[1],
        p.stage_us[2],
        p.stage_us[3],
        p.stage_us[4],
        p.total_us,
        p.missed,
        p.format,
        p.filter_status,
        p.filter_gate,
        p.filter_position_m[0],
        p.filter_position_m[1],
        p.filter_position_m[2],
        p.filter_velocity_mps[0],
        p.filter_velocity_mps[1],
        p.filter_velocity_mps[2],
        p.filter_sigma_m(),
        p.filter_nis
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(seq: u64) -> Record {
        Record::Pose(PoseMessage { frame_sequence: seq, position_m: [1.5, -2.0, 3e4], q_bc: [1.0, 0.0, 0.0, 0.0], ..Default::default() })
    }

    #[test]
    fn records_round_trip_and_a_cut_file_reads_to_its_last_whole_record() {
        let dir = std::env::temp_dir().join(format!("bennunet-telemetry-{}", std::process::id()));
        let path = dir.join("t.bin");
        let mut w = Writer::create(&path).unwrap();
        for k in 0..5 {
            w.append_record(&pose(k)).unwrap();
        }
        w.append_record(&Record::Health(HealthMessage { frames_processed: 5, ..Default::default() })).unwrap();
        w.flush().unwrap();
        let log = read(&path).unwrap();
        assert_eq!(log.records.len(), 6);
        assert_eq!(log.records[3], pose(3));
        assert_eq!((log.trailing_bytes, log.corrupt_at), (0, None));
        let bytes = std::fs::read(&path).unwrap();
        for cut in 1..12 {
            let l = parse(&bytes[..bytes.len() - cut]).unwrap();
            assert_eq!(l.records.len(), 5, "cut {cut}");
            assert!(l.trailing_bytes > 0 && l.corrupt_at.is_none());
        }
        let mut bad = bytes.clone();
        bad[HEADER_LEN + 5] ^= 0xff;
        let l = parse(&bad).unwrap();
        assert_eq!((l.records.len(), l.corrupt_at), (0, Some(0)));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn another_format_or_no_header_is_refused_not_misread() {
        let mut w = header().to_vec();
        w[MAGIC.len()..].copy_from_slice(&(MESSAGE_FORMAT + 1).to_le_bytes());
        match parse(&w) {
            Err(TelemetryError::Format { got, want, .. }) => assert_eq!((got, want), (MESSAGE_FORMAT + 1, MESSAGE_FORMAT)),
            other => panic!("{other:?}"),
        }
        // A format-1 file (no header) starts with a record's length.
        let mut old = vec![10u8, 0];
        old.extend_from_slice(&[0u8; 14]);
        assert!(matches!(parse(&old), Err(TelemetryError::NotTelemetry { .. })));
    }

    #[test]
    fn append_keeps_every_whole_record_drops_a_cut_one_and_rotates_another_format() {
        let dir = std::env::temp_dir().join(format!("bennunet-telemetry-append-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = dir.join("t.bin");
        let (mut w, r) = Writer::append(&path).unwrap();
        assert_eq!(r, Resumed::New);
        for k in 0..3 {
            w.append_record(&pose(k)).unwrap();
        }
        w.flush().unwrap();
        drop(w);
        // A crash mid-write: half a record at the end.
        let mut bytes = std::fs::read(&path).unwrap();
        let whole = bytes.len();
        bytes.extend_from_slice(&[40, 0, 1, 2, 3]);
        std::fs::write(&path, &bytes).unwrap();
        let (mut w, r) = Writer::append(&path).unwrap();
        assert_eq!(r, Resumed::Appended { records: 3, dropped_bytes: 5 });
        assert_eq!(std::fs::metadata(&path).unwrap().len() as usize, whole);
        w.append_record(&pose(3)).unwrap();
        w.flush().unwrap();
        drop(w);
        let log = read(&path).unwrap();
        assert_eq!(log.records, (0..4).map(pose).collect::<Vec<_>>());
        assert_eq!((log.trailing_bytes, log.corrupt_at), (0, None));
        // Not a telemetry file of this format: kept aside, never overwritten.
        std::fs::write(&path, b"something else").unwrap();
        let (_, r) = Writer::append(&path).unwrap();
        let kept = dir.join("t.bin.1.old");
        assert_eq!(r, Resumed::Rotated { kept: kept.clone() });
        assert_eq!(std::fs::read(&kept).unwrap(), b"something else");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
