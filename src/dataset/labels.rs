//! The labels file of a data set: one CSV row per image, columns documented in
//! docs/datasets.md. Numbers are written with fixed precision so the same spec and seed
//! give the same bytes.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

use super::DatasetError;

/// Which split an image belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    /// Held out: drawn from its own seed, never read by training.
    Test,
}

impl Split {
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
    /// `train`, `val` or `test`.
    pub fn parse(s: &str) -> Option<Split> {
        match s {
            "train" => Some(Split::Train),
            "val" => Some(Split::Val),
            "test" => Some(Split::Test),
            _ => None,
        }
    }
}

/// One image's labels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelRow {
    pub file: String,
    pub split: Split,
    pub position_m: [f64; 3],
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub altitude_m: f64,
    pub range_m: f64,
    pub sector: u32,
    /// Bit k set when the position is inside extended sector k.
    pub ext_sector_mask: u32,
    /// q_BC (w, x, y, z).
    pub q_bc: [f64; 4],
    pub roll_deg: f64,
    pub shift_px: [f64; 2],
    pub sun_dir: [f64; 3],
    pub phase_deg: f64,
    pub brightness: f64,
    pub noise_sigma: f64,
    pub eraser_sides: String,
    /// Pixels erased from the left, top, right, bottom.
    pub eraser_px: [u32; 4],
    pub lit_fraction: f64,
    pub body_fraction: f64,
    pub camera: String,
    pub fov_deg: f64,
    pub size: u32,
    pub shape: String,
    pub albedo: bool,
    /// Sequence id and frame index (-1 and 0 outside sequence and trajectory sets; a
    /// trajectory is sequence 0 with the frame's index along the arc).
    pub sequence_id: i64,
    pub frame_index: u32,
    /// Seconds since the arc's start (trajectory sets; 0 otherwise).
    pub time_s: f64,
    /// Velocity relative to the rotating body, body frame, m/s (trajectory sets; 0 otherwise).
    pub velocity_mps: [f64; 3],
}

/// The columns of labels files before the time and velocity: [`HEADER_V1`], and the
/// start of [`HEADER`].
macro_rules! columns_v1 {
    () => {
        "file,split,x_m,y_m,z_m,lat_deg,lon_deg,altitude_m,range_m,sector,ext_sector_mask,\
qw,qx,qy,qz,roll_deg,shift_dx_px,shift_dy_px,sun_x,sun_y,sun_z,phase_deg,brightness,noise_sigma,\
eraser_sides,erase_left_px,erase_top_px,erase_right_px,erase_bottom_px,lit_fraction,body_fraction,\
camera,fov_deg,size,shape,albedo,sequence_id,frame_index"
    };
}

/// The CSV header, in column order.
pub const HEADER: &str = concat!(columns_v1!(), ",time_s,vx_mps,vy_mps,vz_mps");

/// The header of labels files written before the time and velocity columns (read with
/// those as zero).
pub const HEADER_V1: &str = columns_v1!();

impl LabelRow {
    /// The frame header's camera id of the label's camera (`CameraPreset::id`; None: a
    /// camera name that is no preset).
    pub fn camera_id(&self) -> Option<u32> {
        self.camera.parse::<crate::camera::CameraPreset>().ok().map(|c| c.id())
    }

    /// The CSV line (no newline).
    pub fn to_csv(&self) -> String {
        let mut s = String::with_capacity(360);
        let p = &self.position_m;
        let q = &self.q_bc;
        let e = &self.eraser_px;
        let _ = write!(
            s,
            "{},{},{:.4},{:.4},{:.4},{:.6},{:.6},{:.4},{:.4},{},{},{:.9},{:.9},{:.9},{:.9},{:.6},{:.4},{:.4},{:.9},{:.9},{:.9},{:.4},{:.6},{:.6},{},{},{},{},{},{:.6},{:.6},{},{:.4},{},{},{},{},{},{:.3},{:.6},{:.6},{:.6}",
            self.file,
            self.split.as_str(),
            p[0],
            p[1],
            p[2],
            self.lat_deg,
            self.lon_deg,
            self.altitude_m,
            self.range_m,
            self.sector,
            self.ext_sector_mask,
            q[0],
            q[1],
            q[2],
            q[3],
            self.roll_deg,
            self.shift_px[0],
            self.shift_px[1],
            self.sun_dir[0],
            self.sun_dir[1],
            self.sun_dir[2],
            self.phase_deg,
            self.brightness,
            self.noise_sigma,
            self.eraser_sides,
            e[0],
            e[1],
            e[2],
            e[3],
            self.lit_fraction,
            self.body_fraction,
            self.camera,
            self.fov_deg,
            self.size,
            self.shape,
            self.albedo as u8,
            self.sequence_id,
            self.frame_index,
            self.time_s,
            self.velocity_mps[0],
            self.velocity_mps[1],
            self.velocity_mps[2]
        );
        s
    }

    /// Parses one CSV line written by [`LabelRow::to_csv`].
    pub fn from_csv(line: &str) -> Result<LabelRow, String> {
        LabelRow::parse(line, HEADER.split(',').count())
    }

    /// One line of a file with `n` columns: [`HEADER`]'s, or [`HEADER_V1`]'s.
    fn parse(line: &str, n: usize) -> Result<LabelRow, String> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != n {
            return Err(format!("{} columns, expected {n}", f.len()));
        }
        let num = |i: usize| -> Result<f64, String> { f[i].parse::<f64>().map_err(|_| format!("column {} ('{}') is not a number", i + 1, f[i])) };
        let int = |i: usize| -> Result<i64, String> { f[i].parse::<i64>().map_err(|_| format!("column {} ('{}') is not an integer", i + 1, f[i])) };
        Ok(LabelRow {
            file: f[0].to_string(),
            split: Split::parse(f[1]).ok_or_else(|| format!("unknown split '{}'", f[1]))?,
            position_m: [num(2)?, num(3)?, num(4)?],
            lat_deg: num(5)?,
            lon_deg: num(6)?,
            altitude_m: num(7)?,
            range_m: num(8)?,
            sector: int(9)? as u32,
            ext_sector_mask: int(10)? as u32,
            q_bc: [num(11)?, num(12)?, num(13)?, num(14)?],
            roll_deg: num(15)?,
            shift_px: [num(16)?, num(17)?],
            sun_dir: [num(18)?, num(19)?, num(20)?],
            phase_deg: num(21)?,
            brightness: num(22)?,
            noise_sigma: num(23)?,
            eraser_sides: f[24].to_string(),
            eraser_px: [int(25)? as u32, int(26)? as u32, int(27)? as u32, int(28)? as u32],
            lit_fraction: num(29)?,
            body_fraction: num(30)?,
            camera: f[31].to_string(),
            fov_deg: num(32)?,
            size: int(33)? as u32,
            shape: f[34].to_string(),
            albedo: int(35)? != 0,
            sequence_id: int(36)?,
            frame_index: int(37)? as u32,
            time_s: if n > 38 { num(38)? } else { 0.0 },
            velocity_mps: if n > 38 { [num(39)?, num(40)?, num(41)?] } else { [0.0; 3] },
        })
    }
}

/// Whether rows carry their frames' time (a trajectory set's; its first frame's is 0).
pub fn timed(rows: &[LabelRow]) -> bool {
    rows.iter().any(|r| r.time_s > 0.0)
}

/// The rows of one split of the set in `set_dir`, in sequence order (sequence id, then
/// frame index; file order for global sets), at most `limit`.
pub fn read_split(set_dir: &Path, split: Split, limit: Option<usize>) -> Result<Vec<LabelRow>, DatasetError> {
    let mut rows: Vec<LabelRow> = read(&set_dir.join("labels.csv"))?.into_iter().filter(|r| r.split == split).collect();
    rows.sort_by_key(|r| (r.sequence_id, r.frame_index));
    rows.truncate(limit.unwrap_or(usize::MAX));
    Ok(rows)
}

/// Reads a labels file; errors name the file and line.
pub fn read(path: &Path) -> Result<Vec<LabelRow>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
    let mut lines = text.lines();
    let n = match lines.next() {
        Some(HEADER) => HEADER.split(',').count(),
        Some(HEADER_V1) => HEADER_V1.split(',').count(),
        _ => {
            return Err(DatasetError::Labels {
                path: path.to_path_buf(),
                line: 1,
                message: "header differs from the documented one (docs/datasets.md)".into(),
            });
        }
    };
    lines
        .enumerate()
        .map(|(i, l)| LabelRow::parse(l, n).map_err(|message| DatasetError::Labels { path: path.to_path_buf(), line: i + 2, message }))
        .collect()
}
