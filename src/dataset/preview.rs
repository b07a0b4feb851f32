//! Contact sheets: a grid of thumbnails of a set, each with a cross at the projected
//! body origin (the shift label), a tick along image "north" of the roll label, and a
//! caption with sector, roll and brightness.

use super::DatasetError;
use super::labels::{self, LabelRow};
use crate::imaging::GrayImage;
use std::path::{Path, PathBuf};

/// 3x5 glyphs, rows top to bottom, 3 bits each (MSB left).
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        's' => [3, 4, 2, 1, 6],
        'r' => [0, 6, 5, 4, 4],
        'b' => [4, 4, 6, 5, 6],
        't' => [2, 7, 2, 2, 1],
        'v' => [0, 5, 5, 5, 2],
        'e' => [7, 4, 6, 4, 7],
        'n' => [0, 6, 5, 5, 5],
        _ => [0, 0, 0, 0, 0],
    }
}

/// Draws text at (x, y) with `scale`-pixel dots.
pub fn draw_text(img: &mut GrayImage, x: u32, y: u32, text: &str, scale: u32, value: f32) {
    for (k, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            let px = x + (k as u32 * 4 + col) * scale + dx;
                            let py = y + row as u32 * scale + dy;
                            if px < img.width && py < img.height {
                                img.data[(py * img.width + px) as usize] = value;
                            }
                        }
                    }
                }
            }
        }
    }
}

fn put(img: &mut GrayImage, x: i64, y: i64, v: f32) {
    if x >= 0 && y >= 0 && (x as u32) < img.width && (y as u32) < img.height {
        img.data[(y as u32 * img.width + x as u32) as usize] = v;
    }
}

/// Writes `<dir>/preview.png`: up to rows x cols thumbnails of `thumb` px, evenly spread
/// over the set's labels.
pub fn contact_sheet(dir: &Path, cols: u32, rows: u32, thumb: u32) -> Result<PathBuf, DatasetError> {
    let labels: Vec<LabelRow> = labels::read(&dir.join("labels.csv"))?;
    let n = (cols * rows) as usize;
    let step = (labels.len() as f64 / n as f64).max(1.0);
    let cap = 12u32;
    let (cw, ch) = (thumb + 4, thumb + cap + 4);
    let mut sheet = GrayImage::new(cols * cw, rows * ch);
    // Dark grey between cells, so black sky and black margins differ.
    sheet.data.fill(0.15);
    for k in 0..n.min(labels.len()) {
        let l = &labels[((k as f64 * step) as usize).min(labels.len() - 1)];
        let p = dir.join(&l.file);
        let img = GrayImage::load(&p).map_err(|e| DatasetError::Manifest { path: p.clone(), message: e.to_string() })?;
        let t = img.resize(thumb, thumb);
        let (x0, y0) = ((k as u32 % cols) * cw + 2, (k as u32 / cols) * ch + 2);
        for j in 0..thumb {
            for i in 0..thumb {
                sheet.data[((y0 + j) * sheet.width + x0 + i) as usize] = t.get(i, j);
            }
        }
        // Cross at the projected body origin; tick from it along the image "north" of
        // the roll label (body +Z projected, which rolls by -roll in the image).
        let k_px = thumb as f64 / l.size as f64;
        let (ox, oy) = ((l.size as f64 / 2.0 + l.shift_px[0]) * k_px, (l.size as f64 / 2.0 + l.shift_px[1]) * k_px);
        for d in -3i64..=3 {
            put(&mut sheet, x0 as i64 + ox as i64 + d, y0 as i64 + oy as i64, 1.0);
            put(&mut sheet, x0 as i64 + ox as i64, y0 as i64 + oy as i64 + d, 1.0);
        }
        let a = (-90.0 - l.roll_deg).to_radians();
        for s in 4..12 {
            put(&mut sheet, x0 as i64 + (ox + s as f64 * a.cos()) as i64, y0 as i64 + (oy + s as f64 * a.sin()) as i64, 0.6);
        }
        let caption = format!("s{} r{:.0} b{:.1}", l.sector, l.roll_deg, l.brightness);
        draw_text(&mut sheet, x0, y0 + thumb + 2, &caption, 2, 1.0);
    }
    let out = dir.join("preview.png");
    sheet.save_png(&out, 8).map_err(|e| DatasetError::Manifest { path: out.clone(), message: e.to_string() })?;
    Ok(out)
}
