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

/// Reads the first band of an ISIS3 cube.
pub fn load_cube(path: &Path) -> Result<Cube, ImagingError> {
    let bytes = std::fs::read(path).map_err(|e| bad(path, e.to_string()))?;
    let head = String::from_utf8_lossy(&bytes[..bytes.len().min(65536)]);
    let label = head.split("End_Object").next().unwrap_or("");
    if !head.starts_with("Object = IsisCube") {
        return Err(bad(path, "not an ISIS3 cube (no 'Object = IsisCube' label)".into()));
    }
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
