//! Gaskell/SPC SUMFILE: the camera geometry of one real frame.
//!
//! Fields used: NPX/NLN (image size), MMFL (focal length, mm), CTR (principal point,
//! 1-based pixels), SCOBJ (spacecraft-to-body-centre vector in B, km), CX/CY/CZ (camera
//! axes in B), SZ (Sun direction in B), K-MATRIX (px/mm). The K-matrix's negative line
//! scale describes FITS storage (bottom row first); PNG frames exported top row first,
//! like the Terrasaur one, have lines along +CY, so R_BC = [CX CY CZ] in our camera
//! frame. docs/renderer.md records the check against the real frame.

use crate::camera::{Camera, CameraError};
use nalgebra::{Matrix3, Rotation3, Vector3};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the SUMFILE reader.
#[derive(Debug, Error)]
pub enum SumFileError {
    #[error("cannot read SUMFILE {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: {message}")]
    Parse { path: PathBuf, line: usize, message: String },
    #[error("{path}: missing the {field} record")]
    Missing { path: PathBuf, field: &'static str },
    #[error("{path}: camera axes CX, CY, CZ are not orthonormal and right-handed (det {det:.6})")]
    NotOrthonormal { path: PathBuf, det: f64 },
    #[error("{path}: {source}")]
    Camera { path: PathBuf, source: CameraError },
}

/// A parsed SUMFILE.
#[derive(Debug, Clone, PartialEq)]
pub struct SumFile {
    pub name: String,
    pub time: String,
    pub npx: u32,
    pub nln: u32,
    pub mmfl: f64,
    pub ctr: [f64; 2],
    pub scobj_km: Vector3<f64>,
    pub cx: Vector3<f64>,
    pub cy: Vector3<f64>,
    pub cz: Vector3<f64>,
    pub sz: Vector3<f64>,
    pub kmat: [f64; 6],
}

impl SumFile {
    pub fn load(path: &Path) -> Result<SumFile, SumFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| SumFileError::Io { path: path.to_path_buf(), source })?;
        SumFile::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<SumFile, SumFileError> {
        let lines: Vec<&str> = text.lines().collect();
        let perr = |line: usize, message: String| SumFileError::Parse { path: path.to_path_buf(), line, message };
        let nums = |ln: usize, n: usize| -> Result<Vec<f64>, SumFileError> {
            let toks: Vec<&str> = lines[ln].split_whitespace().collect();
            if toks.len() < n {
                return Err(perr(ln + 1, format!("expected {n} numbers, found {}", toks.len())));
            }
            toks[..n].iter().map(|t| t.replace(['D', 'd'], "E").parse::<f64>().map_err(|_| perr(ln + 1, format!("bad number '{t}'")))).collect()
        };
        let find = |label: &'static str| -> Result<usize, SumFileError> {
            lines
                .iter()
                .position(|l| l.split_whitespace().any(|t| t.trim_end_matches(',') == label))
                .ok_or(SumFileError::Missing { path: path.to_path_buf(), field: label })
        };
        if lines.len() < 4 {
            return Err(perr(lines.len(), "file too short for a SUMFILE header".into()));
        }
        let v3 = |label: &'static str| -> Result<Vector3<f64>, SumFileError> {
            let v = nums(find(label)?, 3)?;
            Ok(Vector3::new(v[0], v[1], v[2]))
        };
        let size = nums(find("NPX")?, 2)?;
        let mm = nums(find("MMFL")?, 3)?;
        let k = nums(find("K-MATRIX")?, 6)?;
        let s = SumFile {
            name: lines[0].trim().to_string(),
            time: lines[1].trim().to_string(),
            npx: size[0] as u32,
            nln: size[1] as u32,
            mmfl: mm[0],
            ctr: [mm[1], mm[2]],
            scobj_km: v3("SCOBJ")?,
            cx: v3("CX")?,
            cy: v3("CY")?,
            cz: v3("CZ")?,
            sz: v3("SZ")?,
            kmat: [k[0], k[1], k[2], k[3], k[4], k[5]],
        };
        let det = Matrix3::from_columns(&[s.cx, s.cy, s.cz]).determinant();
        let ortho = (s.cx.dot(&s.cy)).abs() < 1e-4 && (s.cy.dot(&s.cz)).abs() < 1e-4 && (s.cx.dot(&s.cz)).abs() < 1e-4;
        if !ortho || (det - 1.0).abs() > 1e-4 {
            return Err(SumFileError::NotOrthonormal { path: path.to_path_buf(), det });
        }
        Ok(s)
    }

    /// The pinhole camera: focal length from MMFL and the mean of |Kxx| and |Kyy| (the
    /// two differ by 0.01 %), principal point from CTR (1-based, so minus one half).
    pub fn camera(&self, path: &Path) -> Result<Camera, SumFileError> {
        let f = self.mmfl * 0.5 * (self.kmat[0].abs() + self.kmat[4].abs());
        Camera::with_focal(f, self.npx, self.nln, self.ctr[0] - 0.5, self.ctr[1] - 0.5)
            .map_err(|source| SumFileError::Camera { path: path.to_path_buf(), source })
    }

    /// Camera position in B (m).
    pub fn position_b(&self) -> Vector3<f64> {
        -self.scobj_km * 1000.0
    }

    /// R_BC with image lines along +CY (PNG row order).
    pub fn attitude_bc(&self) -> Rotation3<f64> {
        Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[self.cx, self.cy, self.cz]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SUM: &str = "TEST01\n2019 MAR 14 19:01:23.961\n  1024  1024  3000 65535   NPX, NLN, THRSH\n\
    1.25D+02 5.13D+02 5.13D+02  MMFL, CTR\n 1.0 2.0 0.5  SCOBJ\n 1 0 0  CX\n 0 1 0  CY\n 0 0 1  CZ\n 0.6 0.8 0  SZ\n\
    100.0 0.0 0.0 0.0 -100.0 0.0  K-MATRIX\nEND FILE\n";

    #[test]
    fn parses_fortran_numbers_and_labels() {
        let s = SumFile::parse(SUM, Path::new("t.SUM")).unwrap();
        assert_eq!((s.npx, s.nln), (1024, 1024));
        assert_eq!(s.mmfl, 125.0);
        assert_eq!(s.position_b(), Vector3::new(-1000.0, -2000.0, -500.0));
        let cam = s.camera(Path::new("t.SUM")).unwrap();
        assert_eq!((cam.f_px, cam.cx, cam.cy), (12500.0, 512.5, 512.5));
        assert_eq!(s.attitude_bc().matrix(), &Matrix3::identity());
    }

    #[test]
    fn errors_name_the_record() {
        let no_cz = SUM.replace(" 0 0 1  CZ\n", "");
        let e = SumFile::parse(&no_cz, Path::new("t.SUM")).unwrap_err();
        assert!(e.to_string().contains("missing the CZ record"), "{e}");
        let skew = SUM.replace(" 0 1 0  CY", " 0.5 1 0  CY");
        assert!(matches!(SumFile::parse(&skew, Path::new("t.SUM")), Err(SumFileError::NotOrthonormal { .. })));
        let bad = SUM.replace("1.0 2.0 0.5  SCOBJ", "1.0 x 0.5  SCOBJ");
        let e = SumFile::parse(&bad, Path::new("t.SUM")).unwrap_err().to_string();
        assert!(e.contains("t.SUM:5") && e.contains("'x'"), "{e}");
    }
}
