//! navd's telemetry log: every pose and heartbeat as a postcard record. Each record is
//! framed as [u16 length LE][postcard bytes][CRC-32 LE of those bytes], so a file cut
//! short (power loss, a killed process) still reads up to its last whole record.

use super::messages::{HealthMessage, PoseMessage};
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
    pub fn create(path: &Path) -> Result<Writer, TelemetryError> {
        if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d).map_err(|source| TelemetryError::Open { path: path.to_path_buf(), source })?;
        }
        let f = std::fs::File::create(path).map_err(|source| TelemetryError::Open { path: path.to_path_buf(), source })?;
        Ok(Writer { path: path.to_path_buf(), out: std::io::BufWriter::with_capacity(64 * 1024, f), scratch: [0; MAX_RECORD] })
    }

    pub fn append(&mut self, r: &Record) -> Result<(), TelemetryError> {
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

/// What reading a telemetry file found.
#[derive(Debug, Clone, PartialEq)]
pub struct Log {
    pub records: Vec<Record>,
    /// Bytes after the last whole record (a cut-off write), 0 for a clean file.
    pub trailing_bytes: usize,
    /// A record whose CRC or encoding failed (reading stops there).
    pub corrupt_at: Option<usize>,
}

/// Reads every whole record of a telemetry file.
pub fn read(path: &Path) -> Result<Log, TelemetryError> {
    let bytes = std::fs::read(path).map_err(|source| TelemetryError::Open { path: path.to_path_buf(), source })?;
    Ok(parse(&bytes))
}

pub fn parse(bytes: &[u8]) -> Log {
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
preprocess_us,shift_us,sector_us,regress_us,pose_us,total_us";

/// One CSV line per pose record (heartbeats are summarised, not listed).
pub fn pose_csv_line(p: &PoseMessage) -> String {
    format!(
        "pose,{},{},{},{},{},{},{},{},{:.5},{:.3},{:.3},{:.3},{:.9},{:.9},{:.9},{:.9},{:.4},{:.3},{:.3},{},{},{},{},{},{}",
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
        p.total_us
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
            w.append(&pose(k)).unwrap();
        }
        w.append(&Record::Health(HealthMessage { frames_processed: 5, ..Default::default() })).unwrap();
        w.flush().unwrap();
        let log = read(&path).unwrap();
        assert_eq!(log.records.len(), 6);
        assert_eq!(log.records[3], pose(3));
        assert_eq!((log.trailing_bytes, log.corrupt_at), (0, None));
        let bytes = std::fs::read(&path).unwrap();
        for cut in 1..12 {
            let l = parse(&bytes[..bytes.len() - cut]);
            assert_eq!(l.records.len(), 5, "cut {cut}");
            assert!(l.trailing_bytes > 0 && l.corrupt_at.is_none());
        }
        let mut bad = bytes.clone();
        bad[5] ^= 0xff;
        let l = parse(&bad);
        assert_eq!((l.records.len(), l.corrupt_at), (0, Some(0)));
    }
}
