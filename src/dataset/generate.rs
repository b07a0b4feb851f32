//! Rendering a data set to disk, resumably, and verifying one.

use super::labels::{self, HEADER, LabelRow, Split};
use super::spec::{DatasetSpec, SetKind};
use super::{Counts, DatasetError, MANIFEST_FORMAT, Manifest, Sample, is_val, sample_frames};
use crate::attitude;
use crate::augment::{self, AugmentLabel};
use crate::geometry::{LatLon, SectorId, extended_sector_mask};
use crate::photometry::Photometry;
use crate::render::{RenderSettings, Renderer, View};
use crate::scene::SceneAssets;
use rayon::prelude::*;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

/// Items (images, or sequences) per committed chunk by default.
pub const CHUNK_ITEMS: usize = 256;

/// How to run a generation.
pub struct GenerateOptions<'a> {
    /// Continue an unfinished set instead of refusing to touch it.
    pub resume: bool,
    /// Set by a Ctrl-C handler: stop after the chunk in progress.
    pub stop: &'a AtomicBool,
    /// Called with the number of images finished since the last call.
    pub progress: &'a (dyn Fn(u64) + Sync),
    /// Items per committed chunk (what an interruption can lose); [`CHUNK_ITEMS`].
    pub chunk_items: usize,
}

#[derive(Debug, Clone)]
pub struct GenerateReport {
    pub dir: PathBuf,
    pub counts: Counts,
    /// Images rendered by this run (fewer than the total when resuming).
    pub rendered: usize,
    pub seconds: f64,
    pub already_complete: bool,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io { path: path.to_path_buf(), source }
}

/// Writes a file atomically (temporary name, then rename).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

fn hex(d: &[u8]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}

pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

/// One unit of work: an item of a split.
#[derive(Clone, Copy)]
struct Item {
    split: Split,
    /// Index within its stream (train/val share one stream, test has its own).
    index: usize,
}

fn items(spec: &DatasetSpec) -> Vec<Item> {
    let mut v: Vec<Item> =
        (0..spec.count).map(|i| Item { split: if is_val(i, spec.val_fraction) { Split::Val } else { Split::Train }, index: i }).collect();
    v.extend((0..spec.test_count).map(|i| Item { split: Split::Test, index: i }));
    v
}

fn file_name(spec: &DatasetSpec, item: Item, frame: u32) -> String {
    let prefix = if item.split == Split::Test { "test_" } else { "" };
    if spec.frames() > 1 { format!("images/{prefix}{:06}_{frame}.png", item.index) } else { format!("images/{prefix}{:06}.png", item.index) }
}

struct Ctx<'a> {
    spec: &'a DatasetSpec,
    assets: &'a SceneAssets,
    settings: &'a RenderSettings,
    camera: crate::camera::Camera,
    dir: &'a Path,
}

/// Renders, augments and writes the frames of one item; returns (digest, row) per frame.
fn render_item(ctx: &Ctx, r: &mut Renderer, item: Item) -> Result<Vec<(String, LabelRow)>, DatasetError> {
    let spec = ctx.spec;
    let seed = if item.split == Split::Test { spec.test_seed() } else { spec.seed };
    let frames: Vec<Sample> = sample_frames(spec, &ctx.camera, seed, item.index as u64);
    let mut out = Vec::with_capacity(frames.len());
    for (f, s) in frames.iter().enumerate() {
        let file = file_name(spec, item, f as u32);
        let att = attitude::attitude(&s.position_b, &s.pointing, &ctx.camera)
            .map_err(|e| DatasetError::Spec { path: ctx.dir.to_path_buf(), message: format!("{file}: {e}") })?;
        let view = View { camera: ctx.camera, position_b: s.position_b, attitude_bc: att, sun_b: s.sun_b, brightness: 1.0 };
        let mut rendering =
            r.render(&ctx.assets.scene(), &view, ctx.settings).map_err(|source| DatasetError::Render { file: file.clone(), source })?;
        let img = &mut rendering.image;
        let mut label = AugmentLabel::new(s.pointing.roll_deg, s.pointing.shift_px);
        augment::brightness(img, s.brightness, &mut label);
        augment::erase(img, s.eraser, &mut label);
        augment::noise(img, s.noise_sigma, s.noise_seed, &mut label);
        let mut png = Vec::with_capacity(16 * 1024);
        let path = ctx.dir.join(&file);
        image::GrayImage::from_raw(img.width, img.height, img.to_u8())
            .ok_or_else(|| DatasetError::Manifest { path: path.clone(), message: "image buffer size mismatch".into() })?
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .map_err(|source| DatasetError::Png { path: path.clone(), source })?;
        write_atomic(&path, &png)?;
        let ll = LatLon::of(&s.position_b).unwrap_or(LatLon { lat_deg: 0.0, lon_deg: 0.0 });
        let m = &rendering.meta;
        let row = LabelRow {
            file,
            split: item.split,
            position_m: m.position_m,
            lat_deg: m.lat_deg,
            lon_deg: m.lon_deg,
            altitude_m: m.range_m - spec.body_radius_m,
            range_m: m.range_m,
            sector: SectorId::from_lat_lon(ll).into(),
            ext_sector_mask: extended_sector_mask(ll),
            q_bc: m.q_bc_wxyz,
            roll_deg: label.roll_deg,
            shift_px: label.shift_px,
            sun_dir: m.sun_dir,
            phase_deg: m.phase_deg,
            brightness: label.brightness,
            noise_sigma: label.noise_sigma,
            eraser_sides: label.eraser.sides(),
            eraser_px: [label.eraser.left, label.eraser.top, label.eraser.right, label.eraser.bottom],
            lit_fraction: m.lit_fraction,
            body_fraction: m.body_fraction,
            camera: spec.camera.preset.name().to_string(),
            fov_deg: m.fov_deg,
            size: spec.camera.size,
            shape: spec.scene.shape.clone(),
            albedo: spec.scene.albedo,
            sequence_id: match spec.kind {
                SetKind::Trajectory => 0,
                _ if spec.frames() > 1 => item.index as i64,
                _ => -1,
            },
            frame_index: if spec.kind == SetKind::Trajectory { item.index as u32 } else { f as u32 },
            time_s: s.time_s,
            velocity_mps: [s.velocity_b.x, s.velocity_b.y, s.velocity_b.z],
        };
        out.push((sha256_hex(&png), row));
    }
    Ok(out)
}

fn read_manifest(path: &Path) -> Result<Manifest, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| DatasetError::Manifest { path: path.to_path_buf(), message: e.to_string() })
}

fn write_manifest(path: &Path, m: &Manifest) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(m).map_err(|e| DatasetError::Manifest { path: path.to_path_buf(), message: e.to_string() })?;
    write_atomic(path, text.as_bytes())
}

/// Renders a data set into `out/<spec.name>/` (a regional spec must be expanded first).
pub fn generate(
    spec: &DatasetSpec,
    assets: &SceneAssets,
    settings: &RenderSettings,
    photometry: &Photometry,
    out: &Path,
    opts: &GenerateOptions,
) -> Result<GenerateReport, DatasetError> {
    let t0 = std::time::Instant::now();
    let dir = out.join(&spec.name);
    let body_set = spec.trajectory.as_ref().is_some_and(|t| t.gm_m3_s2.is_some() && t.rotation_period_h.is_some());
    if spec.kind == SetKind::Trajectory && !body_set {
        return Err(DatasetError::Key {
            path: dir,
            key: "trajectory.gm_m3_s2".into(),
            message: "the body's GM and rotation period are not set: give them in the spec's [trajectory], or fill them with TrajectorySpec::with_body (`bennunet dataset` takes config/bennunet.toml's [body])".into(),
        });
    }
    let manifest_path = dir.join("manifest.json");
    let camera = spec.camera().map_err(|e| DatasetError::Key { path: dir.clone(), key: "camera".into(), message: e.to_string() })?;
    let frames = spec.frames() as usize;
    let all = items(spec);
    let counts = Counts {
        train: all.iter().filter(|i| i.split == Split::Train).count() * frames,
        val: all.iter().filter(|i| i.split == Split::Val).count() * frames,
        test: spec.test_count * frames,
        images: all.len() * frames,
    };
    let mut manifest = Manifest {
        format: MANIFEST_FORMAT,
        tool: format!("bennunet {}", env!("CARGO_PKG_VERSION")),
        status: "in-progress".into(),
        spec: spec.clone(),
        render: settings.clone(),
        photometry: photometry.clone(),
        shape: assets.mesh.name.clone(),
        shape_faces: assets.mesh.faces.len(),
        seed: spec.seed,
        test_seed: spec.test_seed(),
        counts,
        labels_sha256: String::new(),
        images_sha256: String::new(),
    };
    if manifest_path.exists() {
        let old = read_manifest(&manifest_path)?;
        let same = Manifest {
            status: old.status.clone(),
            labels_sha256: old.labels_sha256.clone(),
            images_sha256: old.images_sha256.clone(),
            ..manifest.clone()
        } == old;
        if !same {
            return Err(DatasetError::SpecMismatch { path: dir });
        }
        if old.status == "complete" {
            return Ok(GenerateReport { dir, counts, rendered: 0, seconds: 0.0, already_complete: true });
        }
        if !opts.resume {
            return Err(DatasetError::Unfinished { path: dir });
        }
    } else if dir.exists() && std::fs::read_dir(&dir).map_err(io(&dir))?.next().is_some() {
        return Err(DatasetError::NotADataset { path: dir });
    }
    let chunks_dir = dir.join(".chunks");
    std::fs::create_dir_all(dir.join("images")).map_err(io(&dir))?;
    std::fs::create_dir_all(&chunks_dir).map_err(io(&chunks_dir))?;
    write_manifest(&manifest_path, &manifest)?;

    let ctx = Ctx { spec, assets, settings, camera, dir: &dir };
    let chunk = opts.chunk_items.max(1);
    let n_chunks = all.len().div_ceil(chunk);
    let chunk_path = |k: usize| chunks_dir.join(format!("chunk_{k:06}.csv"));
    let mut rendered = 0usize;
    let mut done_images = 0usize;
    for k in 0..n_chunks {
        let range = k * chunk..((k + 1) * chunk).min(all.len());
        let n_images = range.len() * frames;
        if chunk_path(k).exists() {
            done_images += n_images;
            (opts.progress)(n_images as u64);
            continue;
        }
        if opts.stop.load(Ordering::SeqCst) {
            return Err(DatasetError::Interrupted { path: dir, done: done_images, total: counts.images });
        }
        let results: Result<Vec<Vec<(String, LabelRow)>>, DatasetError> = all[range]
            .par_iter()
            .map_init(Renderer::new, |r, &item| {
                let res = render_item(&ctx, r, item);
                (opts.progress)(frames as u64);
                res
            })
            .collect();
        let mut text = String::new();
        for (digest, row) in results?.into_iter().flatten() {
            text.push_str(&digest);
            text.push(',');
            text.push_str(&row.to_csv());
            text.push('\n');
        }
        write_atomic(&chunk_path(k), text.as_bytes())?;
        rendered += n_images;
        done_images += n_images;
    }

    // Finalise: labels.csv, checksums, manifest complete, chunks removed.
    let mut labels_text = String::with_capacity(counts.images * 360);
    labels_text.push_str(HEADER);
    labels_text.push('\n');
    let mut digests = String::with_capacity(counts.images * 64);
    for k in 0..n_chunks {
        let p = chunk_path(k);
        let text = std::fs::read_to_string(&p).map_err(io(&p))?;
        for line in text.lines() {
            let (d, row) = line.split_once(',').ok_or_else(|| DatasetError::Manifest { path: p.clone(), message: "malformed chunk line".into() })?;
            digests.push_str(d);
            labels_text.push_str(row);
            labels_text.push('\n');
        }
    }
    let labels_path = dir.join("labels.csv");
    write_atomic(&labels_path, labels_text.as_bytes())?;
    manifest.labels_sha256 = sha256_hex(labels_text.as_bytes());
    manifest.images_sha256 = sha256_hex(digests.as_bytes());
    manifest.status = "complete".into();
    write_manifest(&manifest_path, &manifest)?;
    std::fs::remove_dir_all(&chunks_dir).map_err(io(&chunks_dir))?;
    Ok(GenerateReport { dir, counts, rendered, seconds: t0.elapsed().as_secs_f64(), already_complete: false })
}

/// Re-checks a finished set: manifest complete, labels checksum, row and split counts,
/// every image present, images checksum. Returns the manifest.
pub fn verify(dir: &Path) -> Result<Manifest, DatasetError> {
    let mpath = dir.join("manifest.json");
    if !mpath.exists() {
        return Err(DatasetError::NotADataset { path: dir.to_path_buf() });
    }
    let m = read_manifest(&mpath)?;
    let fail = |message: String| DatasetError::Verify { path: dir.to_path_buf(), message };
    if m.status != "complete" {
        let chunks = std::fs::read_dir(dir.join(".chunks")).map(|r| r.count()).unwrap_or(0);
        return Err(DatasetError::Incomplete { path: dir.to_path_buf(), chunks, total: m.counts.images });
    }
    let lpath = dir.join("labels.csv");
    let bytes = std::fs::read(&lpath).map_err(io(&lpath))?;
    let sum = sha256_hex(&bytes);
    if sum != m.labels_sha256 {
        return Err(fail(format!("labels.csv sha256 {sum} differs from the manifest's {}", m.labels_sha256)));
    }
    let rows = labels::read(&lpath)?;
    let count = |s: Split| rows.iter().filter(|r| r.split == s).count();
    let got = Counts { train: count(Split::Train), val: count(Split::Val), test: count(Split::Test), images: rows.len() };
    if got != m.counts {
        return Err(fail(format!("labels.csv has {got:?}, the manifest says {:?}", m.counts)));
    }
    let digests: Result<Vec<String>, DatasetError> = rows
        .par_iter()
        .map(|r| {
            let p = dir.join(&r.file);
            let b = std::fs::read(&p).map_err(|_| fail(format!("image {} listed in labels.csv is missing", r.file)))?;
            Ok(sha256_hex(&b))
        })
        .collect();
    let all: String = digests?.concat();
    let isum = sha256_hex(all.as_bytes());
    if isum != m.images_sha256 {
        return Err(fail(format!("images sha256 {isum} differs from the manifest's {}: an image was changed", m.images_sha256)));
    }
    Ok(m)
}
