//! Wavefront OBJ reader: `v` and `f` records (any of `i`, `i/t`, `i//n`, `i/t/n`,
//! negative relative indices, polygons fanned into triangles); other records ignored.

use super::ShapeError;
use nalgebra::Vector3;
use std::path::Path;

pub(super) fn parse(bytes: &[u8], path: &Path) -> Result<(Vec<Vector3<f64>>, Vec<[u32; 3]>), ShapeError> {
    let text = std::str::from_utf8(bytes).map_err(|e| ShapeError::Parse {
        path: path.to_path_buf(),
        line: 1 + bytes[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count(),
        message: "not UTF-8 text; is this a binary file?".into(),
    })?;
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    let mut poly: Vec<u32> = Vec::with_capacity(8);
    for (ln, raw) in text.lines().enumerate() {
        let line = ln + 1;
        let err = |message: String| ShapeError::Parse { path: path.to_path_buf(), line, message };
        let content = raw.split('#').next().unwrap_or("").trim();
        let mut tok = content.split_whitespace();
        match tok.next() {
            Some("v") => {
                let mut xyz = [0.0f64; 3];
                for (k, c) in xyz.iter_mut().enumerate() {
                    let t = tok.next().ok_or_else(|| err(format!("vertex has {k} coordinates, needs 3")))?;
                    *c = t.parse().map_err(|_| err(format!("bad vertex coordinate '{t}'")))?;
                    if !c.is_finite() {
                        return Err(err(format!("non-finite vertex coordinate '{t}'")));
                    }
                }
                vertices.push(Vector3::new(xyz[0], xyz[1], xyz[2]));
            }
            Some("f") => {
                poly.clear();
                for t in tok {
                    let first = t.split('/').next().unwrap_or("");
                    let idx: i64 = first.parse().map_err(|_| err(format!("bad face index '{t}'")))?;
                    let n = vertices.len() as i64;
                    let zero_based = if idx > 0 {
                        idx - 1
                    } else if idx < 0 {
                        n + idx
                    } else {
                        -1
                    };
                    if zero_based < 0 || zero_based >= n {
                        return Err(ShapeError::BadIndex { path: path.to_path_buf(), line, index: idx, count: vertices.len() });
                    }
                    poly.push(zero_based as u32);
                }
                if poly.len() < 3 {
                    return Err(err(format!("face has {} vertices, needs at least 3", poly.len())));
                }
                for k in 1..poly.len() - 1 {
                    faces.push([poly[0], poly[k], poly[k + 1]]);
                }
            }
            _ => {}
        }
    }
    Ok((vertices, faces))
}
