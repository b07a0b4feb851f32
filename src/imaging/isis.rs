//! ISIS3 cubes (the real MapCam frames of ../shared/data, SOURCES.md 3c): the label's core
//! (start byte, size, tiling, pixel type) and the one band as stored, Real32 or
//! SignedWord / UnsignedByte with Base + Multiplier, ISIS special pixels as NaN.

use super::ImagingError;
use std::path::Path;

/// Below this a Real32 value is one of ISIS's special pixels (NULL, LRS, LIS, HIS, HRS).
const SPECIAL_BELOW: f32 = -3.0e38;

/// One band of a cube as stored (line 1 first), in the cube's own units.
#[derive(Debug, Clone)]
pub struct Cube {
    pub samples: usize,
    pub lines: usize,
    /// samples * lines values, row-major; NaN for special pixels.
    pub values: Vec<f32>,
}

fn bad(path: &Path, message: String) -> ImagingError {
    ImagingError::Cube { path: path.to_path_buf(), message }
}

/// The value of `key = value` in the label's core object (the first occurrence).
fn key<'a>(label: &'a str, name: &str) -> Option<&'a str> {
    label.lines().find_map(|l| {
        let (k, v) = l.split_once('=')?;
        (k.trim() == name).then(|| v.trim())
    })
}

/// A cube's bytes and the text of its label (the first 64 KiB).
fn read_cube(path: &Path) -> Result<(Vec<u8>, String), ImagingError> {
    let bytes = std::fs::read(path).map_err(|e| bad(path, e.to_string()))?;
    let head = String::from_utf8_lossy(&bytes[..bytes.len().min(65536)]).into_owned();
    if !head.starts_with("Object = IsisCube") {
        return Err(bad(path, "not an ISIS3 cube (no 'Object = IsisCube' label)".into()));
    }
    Ok((bytes, head))
}

/// Reads the first band of an ISIS3 cube.
pub fn load_cube(path: &Path) -> Result<Cube, ImagingError> {
    let (bytes, head) = read_cube(path)?;
    let label = head.split("End_Object").next().unwrap_or("");
    let num = |name: &str| -> Result<usize, ImagingError> {
        key(label, name).and_then(|v| v.parse().ok()).ok_or_else(|| bad(path, format!("label: no integer '{name}'")))
    };
    let float = |name: &str, d: f64| key(label, name).and_then(|v| v.parse::<f64>().ok()).unwrap_or(d);
    let (start, samples, lines) = (num("StartByte")?, num("Samples")?, num("Lines")?);
    let format = key(label, "Format").unwrap_or("");
    if format == "Tile" && (num("TileSamples")? != samples || num("TileLines")? != lines) {
        return Err(bad(path, "tiled cubes of more than one tile are not supported".into()));
    }
    if key(label, "ByteOrder") != Some("Lsb") {
        return Err(bad(path, "only Lsb byte order is supported".into()));
    }
    let (base, mult) = (float("Base", 0.0), float("Multiplier", 1.0));
    let kind = key(label, "Type").unwrap_or("");
    let width = match kind {
        "Real" => 4,
        "SignedWord" => 2,
        "UnsignedByte" => 1,
        other => return Err(bad(path, format!("pixel type '{other}' is not supported"))),
    };
    let n = samples * lines;
    let data = start
        .checked_sub(1)
        .and_then(|s| bytes.get(s..s + n * width))
        .ok_or_else(|| bad(path, format!("{} bytes, the label's core needs {} from byte {start}", bytes.len(), n * width)))?;
    let values = data
        .chunks_exact(width)
        .map(|c| match width {
            4 => {
                let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                if v < SPECIAL_BELOW { f32::NAN } else { v }
            }
            2 => (i16::from_le_bytes([c[0], c[1]]) as f64 * mult + base) as f32,
            _ => (c[0] as f64 * mult + base) as f32,
        })
        .collect();
    Ok(Cube { samples, lines, values })
}

/// The camera model a cube's label carries (spiceinit's NaifKeywords: the OpenCV focal
/// length and radial distortion of the instrument kernel; the AlphaCube group of a reduced
/// cube), at the cube's stored resolution.
#[derive(Debug, Clone, PartialEq)]
pub struct CubeCamera {
    /// The label's InstrumentId (e.g. `NAVCam`, `NFTCam`, `MapCam`).
    pub instrument: String,
    pub samples: usize,
    pub lines: usize,
    /// Focal length in pixels of the stored cube (the kernel's, times stored / original samples).
    pub f_px: f64,
    /// Full field of view across the samples (deg), of the pinhole with that focal length.
    pub fov_deg: f64,
    /// OpenCV radial distortion k1, k2, k3 (zero where the kernel has none).
    pub radial_k: [f64; 3],
}

/// A parenthesised number list `name = (a, b, ...)`, possibly over several lines.
fn tuple(label: &str, name: &str) -> Option<Vec<f64>> {
    let at = label.lines().position(|l| l.split_once('=').is_some_and(|(k, _)| k.trim() == name))?;
    let mut text = String::new();
    for l in label.lines().skip(at) {
        text.push_str(l.split_once('=').map_or(l, |(k, v)| if k.trim() == name { v } else { l }));
        if l.contains(')') {
            break;
        }
    }
    text.trim().trim_start_matches('(').split(')').next()?.split(',').map(|v| v.trim().parse().ok()).collect()
}

/// Reads the camera model of an ISIS3 cube's label (after spiceinit); an error names what
/// is missing.
pub fn load_camera(path: &Path) -> Result<CubeCamera, ImagingError> {
    let (_, label) = read_cube(path)?;
    let num = |name: &str| key(&label, name).and_then(|v| v.parse::<usize>().ok());
    let (samples, lines) = match (num("Samples"), num("Lines")) {
        (Some(s), Some(l)) => (s, l),
        _ => return Err(bad(path, "label: no Samples / Lines".into())),
    };
    let instrument = key(&label, "InstrumentId").unwrap_or("unknown").to_string();
    // INS-<code>_OPENCV_OD_F: the focal length (px) of the full-resolution frame.
    let named =
        |suffix: &str| label.lines().find_map(|l| l.split_once('=').map(|(k, _)| k.trim()).filter(|k| k.starts_with("INS-") && k.ends_with(suffix)));
    let f_full = named("_OPENCV_OD_F").and_then(|k| tuple(&label, k)).and_then(|v| v.first().copied());
    let Some(f_full) = f_full.filter(|f| *f > 0.0) else {
        return Err(bad(path, "label: no INS-*_OPENCV_OD_F focal length (run spiceinit with the instrument kernel)".into()));
    };
    let scale = match (num("AlphaSamples"), num("BetaSamples")) {
        (Some(a), Some(b)) if a > 0 => b as f64 / a as f64,
        _ => 1.0,
    };
    let f_px = f_full * scale;
    let mut radial_k = [0.0; 3];
    if let Some(k) = named("_OPENCV_OD_K").and_then(|k| tuple(&label, k)) {
        for (d, s) in radial_k.iter_mut().zip(k) {
            *d = s;
        }
    }
    let fov_deg = 2.0 * (samples as f64 / 2.0 / f_px).atan().to_degrees();
    Ok(CubeCamera { instrument, samples, lines, f_px, fov_deg, radial_k })
}
