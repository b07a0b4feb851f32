//! PLY reader (ascii, binary little- and big-endian): `vertex` elements with x, y, z
//! (float or double, other properties skipped) and `face` elements with a
//! `vertex_indices` (or `vertex_index`) list; other elements skipped.

use super::ShapeError;
use nalgebra::Vector3;
use std::path::Path;

#[derive(Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    Le,
    Be,
}

#[derive(Clone, Copy, PartialEq, Debug)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

enum Property {
    Scalar { name: String, ty: Scalar },
    List { name: String, count: Scalar, item: Scalar },
}

struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
    line: usize,
}

/// Reads binary scalars from a byte slice with bounds checks.
struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
    fmt: Format,
}

impl Reader<'_> {
    fn read(&mut self, ty: Scalar) -> Option<f64> {
        let n = ty.size();
        let b = self.data.get(self.pos..self.pos + n)?;
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if self.fmt == Format::Be {
            a[..n].reverse();
        }
        Some(match ty {
            Scalar::I8 => a[0] as i8 as f64,
            Scalar::U8 => a[0] as f64,
            Scalar::I16 => i16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::U16 => u16::from_le_bytes([a[0], a[1]]) as f64,
            Scalar::I32 => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::U32 => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F32 => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
            Scalar::F64 => f64::from_le_bytes(a),
        })
    }
}

pub(super) fn parse(bytes: &[u8], path: &Path) -> Result<(Vec<Vector3<f64>>, Vec<[u32; 3]>), ShapeError> {
    let perr = |line: usize, message: String| ShapeError::Parse { path: path.to_path_buf(), line, message };
    // Header: text lines up to "end_header".
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut fmt = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut header_done = false;
    while pos < bytes.len() {
        let end = bytes[pos..].iter().position(|&b| b == b'\n').map(|e| pos + e).unwrap_or(bytes.len());
        let line = String::from_utf8_lossy(&bytes[pos..end]).trim().to_string();
        pos = (end + 1).min(bytes.len());
        line_no += 1;
        if line_no == 1 {
            if line != "ply" {
                return Err(perr(1, "not a PLY file: the first line must be 'ply'".into()));
            }
            continue;
        }
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.first().copied() {
            Some("format") => {
                fmt = Some(match t.get(1).copied() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::Le,
                    Some("binary_big_endian") => Format::Be,
                    other => return Err(perr(line_no, format!("unknown PLY format {other:?}"))),
                })
            }
            Some("element") => {
                let (Some(name), Some(count)) = (t.get(1), t.get(2)) else {
                    return Err(perr(line_no, "element line needs a name and a count".into()));
                };
                let count = count.parse().map_err(|_| perr(line_no, format!("bad element count '{count}'")))?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new(), line: line_no });
            }
            Some("property") => {
                let el = elements.last_mut().ok_or_else(|| perr(line_no, "property before any element".into()))?;
                let bad = || perr(line_no, format!("malformed property line '{line}'"));
                if t.get(1) == Some(&"list") {
                    let count = t.get(2).and_then(|s| Scalar::parse(s)).ok_or_else(bad)?;
                    let item = t.get(3).and_then(|s| Scalar::parse(s)).ok_or_else(bad)?;
                    let name = t.get(4).ok_or_else(bad)?.to_string();
                    el.props.push(Property::List { name, count, item });
                } else {
                    let ty = t.get(1).and_then(|s| Scalar::parse(s)).ok_or_else(bad)?;
                    let name = t.get(2).ok_or_else(bad)?.to_string();
                    el.props.push(Property::Scalar { name, ty });
                }
            }
            Some("end_header") => {
                header_done = true;
                break;
            }
            _ => {} // comment, obj_info, blank
        }
    }
    if !header_done {
        return Err(perr(line_no, "no 'end_header' line".into()));
    }
    let fmt = fmt.ok_or_else(|| perr(line_no, "no 'format' line in the header".into()))?;

    let body = &bytes[pos..];
    // Each entry of an element takes at least one byte per property (binary: its size;
    // ASCII: a digit): a header that declares more entries than the data can hold, or
    // entries without properties, is refused before any loop runs over its count.
    for el in &elements {
        let min_bytes: usize = el
            .props
            .iter()
            .map(|p| match (fmt, p) {
                (Format::Ascii, _) => 1,
                (_, Property::Scalar { ty, .. }) => ty.size(),
                (_, Property::List { count, .. }) => count.size(),
            })
            .sum();
        if el.count > 0 && min_bytes == 0 {
            return Err(perr(el.line, format!("element '{}' declares {} entries and no properties", el.name, el.count)));
        }
        if el.count.saturating_mul(min_bytes) > body.len() {
            return Err(perr(
                el.line,
                format!("element '{}' declares {} entries, more than the {} bytes after the header can hold", el.name, el.count, body.len()),
            ));
        }
    }
    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    let mut reader = Reader { data: body, pos: 0, fmt };
    let text = if fmt == Format::Ascii { Some(String::from_utf8_lossy(body).into_owned()) } else { None };
    let mut words = text.as_deref().map(|t| t.split_ascii_whitespace());
    let mut next_value = |ty: Scalar, el: &Element| -> Result<f64, ShapeError> {
        let truncated = || ShapeError::Invalid {
            path: path.to_path_buf(),
            message: format!("data of element '{}' (declared on header line {}) ends early or is malformed", el.name, el.line),
        };
        match words.as_mut() {
            Some(w) => w.next().and_then(|s| s.parse::<f64>().ok()).ok_or_else(truncated),
            None => reader.read(ty).ok_or_else(truncated),
        }
    };
    for el in &elements {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        let xyz_idx: Vec<Option<usize>> =
            ["x", "y", "z"].iter().map(|n| el.props.iter().position(|p| matches!(p, Property::Scalar { name, .. } if name == n))).collect();
        if is_vertex && xyz_idx.iter().any(|i| i.is_none()) {
            return Err(perr(el.line, "vertex element lacks an x, y or z property".into()));
        }
        if is_face && !el.props.iter().any(|p| matches!(p, Property::List { name, .. } if name == "vertex_indices" || name == "vertex_index")) {
            return Err(perr(el.line, "face element lacks a vertex_indices list".into()));
        }
        let mut poly: Vec<u32> = Vec::new();
        for _ in 0..el.count {
            let mut xyz = [0.0; 3];
            for (pi, p) in el.props.iter().enumerate() {
                match p {
                    Property::Scalar { ty, .. } => {
                        let v = next_value(*ty, el)?;
                        if is_vertex {
                            for k in 0..3 {
                                if xyz_idx[k] == Some(pi) {
                                    xyz[k] = v;
                                }
                            }
                        }
                    }
                    Property::List { name, count, item } => {
                        let n = next_value(*count, el)?;
                        if !(0.0..=1e6).contains(&n) {
                            return Err(ShapeError::Invalid {
                                path: path.to_path_buf(),
                                message: format!("list '{name}' of element '{}' has a bad length {n}", el.name),
                            });
                        }
                        let take = is_face && (name == "vertex_indices" || name == "vertex_index");
                        poly.clear();
                        for _ in 0..n as usize {
                            let v = next_value(*item, el)?;
                            if take {
                                if v < 0.0 || v.fract() != 0.0 {
                                    return Err(ShapeError::Invalid {
                                        path: path.to_path_buf(),
                                        message: format!("face index {v} is not a non-negative integer"),
                                    });
                                }
                                poly.push(v as u32);
                            }
                        }
                        if take {
                            if poly.len() < 3 {
                                return Err(ShapeError::Invalid {
                                    path: path.to_path_buf(),
                                    message: format!("face {} has {} vertices, needs at least 3", faces.len(), poly.len()),
                                });
                            }
                            for k in 1..poly.len() - 1 {
                                faces.push([poly[0], poly[k], poly[k + 1]]);
                            }
                        }
                    }
                }
            }
            if is_vertex {
                if !xyz.iter().all(|c| c.is_finite()) {
                    return Err(ShapeError::Invalid {
                        path: path.to_path_buf(),
                        message: format!("vertex {} has a non-finite coordinate", vertices.len()),
                    });
                }
                vertices.push(Vector3::new(xyz[0], xyz[1], xyz[2]));
            }
        }
    }
    let n = vertices.len();
    if let Some(f) = faces.iter().find(|f| f.iter().any(|&i| i as usize >= n)) {
        return Err(ShapeError::Invalid { path: path.to_path_buf(), message: format!("face {f:?} refers to a vertex beyond the {n} defined") });
    }
    Ok((vertices, faces))
}
