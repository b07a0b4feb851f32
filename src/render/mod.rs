//! Deterministic CPU renderer of a small body under directional sunlight.
//!
//! Pipeline per image (single thread; parallelism is over images):
//! 1. shadow map: the mesh rasterized orthographically along the Sun direction,
//!    resolution matched to the camera's ground sample distance;
//! 2. visibility: the mesh rasterized from the camera into a depth + triangle-id buffer
//!    at `supersample`^2 samples per pixel (watertight fixed-point rasterizer);
//! 3. shading per covered sample: the exact surface point from perspective-correct
//!    barycentrics, interpolated normal, albedo map by longitude/latitude, lunar-Lambert
//!    reflectance, shadow test with 2x2 percentage-closer filtering;
//! 4. box filter of the samples to pixels (limb anti-aliasing).

mod raster;
mod shadow;

use crate::albedo::Albedo;
use crate::attitude;
use crate::camera::Camera;
use crate::imaging::GrayImage;
use crate::photometry::{PhaseTable, Photometry};
use crate::shape::Mesh;
use nalgebra::{Rotation3, Vector3};
use raster::{NO_ID, RasterVertex};
use serde::{Deserialize, Serialize};
use shadow::ShadowMap;
use thiserror::Error;

/// Errors of the render module.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum RenderError {
    #[error("the Sun direction {0:?} is zero or not finite; give a body-fixed vector towards the Sun")]
    BadSun([f64; 3]),
    #[error("the camera position {0:?} is zero or not finite")]
    BadPosition([f64; 3]),
    #[error("supersample factor {0} is not in 1..=4")]
    BadSupersample(u32),
    #[error("render setting {key} = {value} is out of range: {hint}")]
    BadSetting { key: &'static str, value: f64, hint: &'static str },
}

/// Renderer settings (config key `[render]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderSettings {
    /// Samples per pixel along each axis (limb anti-aliasing); 1..=4.
    pub supersample: u32,
    pub shadows: bool,
    /// Interpolated vertex normals (smooth) or facet normals.
    pub smooth_normals: bool,
    /// Shadow-map texels per camera sample at the nearest surface point.
    pub shadow_texels_per_sample: f64,
    pub shadow_min_texels: u32,
    pub shadow_max_texels: u32,
    /// Normal offset of the shadow lookup, in shadow-map texels (against acne).
    pub shadow_normal_offset_texels: f32,
    /// Depth tolerance of the shadow test, in shadow-map texels.
    pub shadow_depth_bias_texels: f32,
    /// Grey level (fraction of full scale) of a surface of mean albedo seen at
    /// incidence = emission = phase = 0, at brightness factor 1.
    pub reference_level: f32,
    /// Exposure compensates the phase function at the body centre (as a camera's
    /// exposure control would), so images at any phase use the full 8-bit range;
    /// false keeps absolute radiometry.
    pub phase_compensated_exposure: bool,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            supersample: 2,
            shadows: true,
            smooth_normals: true,
            shadow_texels_per_sample: 1.0,
            shadow_min_texels: 256,
            shadow_max_texels: 4096,
            shadow_normal_offset_texels: 1.0,
            shadow_depth_bias_texels: 1.0,
            reference_level: 0.8,
            phase_compensated_exposure: true,
        }
    }
}

impl RenderSettings {
    pub fn validate(&self) -> Result<(), RenderError> {
        if !(1..=4).contains(&self.supersample) {
            return Err(RenderError::BadSupersample(self.supersample));
        }
        let checks: [(&'static str, f64, bool, &'static str); 4] = [
            ("shadow_texels_per_sample", self.shadow_texels_per_sample, self.shadow_texels_per_sample > 0.0 && self.shadow_texels_per_sample <= 8.0, "use (0, 8]"),
            ("shadow_min_texels", self.shadow_min_texels as f64, (16..=8192).contains(&self.shadow_min_texels) && self.shadow_min_texels <= self.shadow_max_texels, "use 16..=8192 and <= shadow_max_texels"),
            ("shadow_max_texels", self.shadow_max_texels as f64, (16..=8192).contains(&self.shadow_max_texels), "use 16..=8192"),
            ("reference_level", self.reference_level as f64, self.reference_level > 0.0 && self.reference_level.is_finite(), "use a positive fraction of full scale, e.g. 0.8"),
        ];
        for (key, value, ok, hint) in checks {
            if !ok {
                return Err(RenderError::BadSetting { key, value, hint });
            }
        }
        Ok(())
    }
}

/// A mesh prepared for rendering: f32 positions and normals, and per-corner albedo
/// texture coordinates with the longitude seam resolved per triangle.
#[derive(Debug, Clone)]
pub struct RenderModel {
    pub name: String,
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    facet_normals: Vec<[f32; 3]>,
    faces: Vec<[u32; 3]>,
    /// (u, v) per corner as fractions: u = lon/360 + 0.5 (may exceed 1 across the
    /// seam), v = 0.5 - lat/180.
    corner_uv: Vec<[[f32; 2]; 3]>,
    bounding_centre: Vector3<f64>,
    bounding_radius: f64,
    max_radius: f64,
}

impl RenderModel {
    pub fn new(mesh: &Mesh) -> RenderModel {
        let f32v = |v: &Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
        let uv_of = |v: &Vector3<f64>| {
            let lon = v.y.atan2(v.x).to_degrees();
            let lat = (v.z / v.norm().max(1e-12)).clamp(-1.0, 1.0).asin().to_degrees();
            [(lon / 360.0 + 0.5) as f32, (0.5 - lat / 180.0) as f32, (v.x * v.x + v.y * v.y).sqrt() as f32]
        };
        let vuv: Vec<[f32; 3]> = mesh.vertices.iter().map(uv_of).collect();
        let corner_uv = mesh
            .faces
            .iter()
            .map(|f| {
                let mut c = [vuv[f[0] as usize], vuv[f[1] as usize], vuv[f[2] as usize]];
                let umin = c.iter().map(|x| x[0]).fold(f32::INFINITY, f32::min);
                let umax = c.iter().map(|x| x[0]).fold(f32::NEG_INFINITY, f32::max);
                if umax - umin > 0.5 {
                    for x in &mut c {
                        if x[0] < 0.5 {
                            x[0] += 1.0;
                        }
                    }
                }
                // A vertex on the spin axis has no longitude: take its neighbours'.
                for k in 0..3 {
                    if c[k][2] < 1e-6 {
                        c[k][0] = 0.5 * (c[(k + 1) % 3][0] + c[(k + 2) % 3][0]);
                    }
                }
                [[c[0][0], c[0][1]], [c[1][0], c[1][1]], [c[2][0], c[2][1]]]
            })
            .collect();
        let (bounding_centre, bounding_radius) = mesh.bounding_sphere();
        RenderModel {
            name: mesh.name.clone(),
            positions: mesh.vertices.iter().map(f32v).collect(),
            normals: mesh.vertex_normals().iter().map(f32v).collect(),
            facet_normals: mesh.facet_normals().iter().map(f32v).collect(),
            faces: mesh.faces.clone(),
            corner_uv,
            bounding_centre,
            bounding_radius,
            max_radius: mesh.max_radius_m(),
        }
    }

    pub fn face_count(&self) -> usize {
        self.faces.len()
    }
    pub fn bounding_radius_m(&self) -> f64 {
        self.bounding_radius
    }
}

/// What is rendered: body, surface albedo and photometry.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    pub model: &'a RenderModel,
    pub albedo: &'a Albedo,
    pub photometry: &'a Photometry,
}

/// Where from and under what light.
#[derive(Debug, Clone)]
pub struct View {
    pub camera: Camera,
    /// Camera position in B (m).
    pub position_b: Vector3<f64>,
    /// R_BC: camera vectors into B.
    pub attitude_bc: Rotation3<f64>,
    /// Direction towards the Sun in B (any length).
    pub sun_b: Vector3<f64>,
    /// Exposure/brightness factor (1 + b in the paper's terms).
    pub brightness: f64,
}

/// The geometry of one rendered image.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RenderMeta {
    pub width: u32,
    pub height: u32,
    pub fov_deg: f64,
    pub f_px: f64,
    pub position_m: [f64; 3],
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub range_m: f64,
    pub altitude_m: f64,
    /// q_BC as (w, x, y, z).
    pub q_bc_wxyz: [f64; 4],
    pub sun_dir: [f64; 3],
    /// Sun-body-camera angle at the body origin.
    pub phase_deg: f64,
    /// Projection of the body origin (continuous pixel coordinates), if in front.
    pub origin_px: Option<[f64; 2]>,
    /// Fraction of pixels that show the body at all.
    pub body_fraction: f64,
    /// Fraction of pixels with a non-zero signal (lit surface).
    pub lit_fraction: f64,
    pub shadow_map_texels: u32,
    pub shape: String,
}

/// A rendered image (linear, 1.0 = full scale; values above 1 saturate on output).
#[derive(Debug, Clone)]
pub struct Rendering {
    pub image: GrayImage,
    pub meta: RenderMeta,
}

/// A renderer with reusable buffers; one per thread.
#[derive(Debug, Default)]
pub struct Renderer {
    depth: Vec<f32>,
    ids: Vec<u32>,
    verts: Vec<RasterVertex>,
    cam_pts: Vec<[f32; 3]>,
    samples: Vec<f32>,
    shadow: ShadowMap,
}

/// Near-plane distance (m): triangles with a vertex closer than this are dropped.
const NEAR_M: f64 = 0.5;

impl Renderer {
    pub fn new() -> Renderer {
        Renderer::default()
    }

    pub fn render(&mut self, scene: &Scene, view: &View, settings: &RenderSettings) -> Result<Rendering, RenderError> {
        settings.validate()?;
        let r = view.position_b;
        if !(r.iter().all(|c| c.is_finite()) && r.norm() > 0.0) {
            return Err(RenderError::BadPosition([r.x, r.y, r.z]));
        }
        let sun = view.sun_b.try_normalize(1e-300).filter(|s| s.iter().all(|c| c.is_finite()));
        let Some(sun) = sun else { return Err(RenderError::BadSun([view.sun_b.x, view.sun_b.y, view.sun_b.z])) };
        let model = scene.model;
        let ss = settings.supersample;
        let cam = view.camera.scaled(ss);
        let (w, h) = (cam.width as usize, cam.height as usize);
        let n = w * h;

        // Shadow map resolution from the ground sample distance at the nearest surface.
        let nearest = (r.norm() - model.max_radius).max(1.0);
        let gsd = nearest / cam.f_px;
        let texels = ((2.0 * model.bounding_radius / gsd * settings.shadow_texels_per_sample).ceil() as u32)
            .clamp(settings.shadow_min_texels, settings.shadow_max_texels);
        if settings.shadows {
            self.shadow.build(model, &sun, texels);
        }

        // Camera-frame vertices and their projections.
        let r_cb = view.attitude_bc.inverse();
        let m = r_cb.matrix();
        self.verts.clear();
        self.cam_pts.clear();
        for p in &model.positions {
            let d = Vector3::new(p[0] as f64 - r.x, p[1] as f64 - r.y, p[2] as f64 - r.z);
            let c = m * d;
            self.cam_pts.push([c.x as f32, c.y as f32, c.z as f32]);
            let valid = c.z > NEAR_M;
            let iz = 1.0 / c.z;
            let sx = cam.cx + cam.f_px * c.x * iz;
            let sy = cam.cy + cam.f_px * c.y * iz;
            self.verts.push(RasterVertex::new(sx as f32, sy as f32, iz as f32, valid));
        }
        self.depth.clear();
        self.depth.resize(n, 0.0);
        self.ids.clear();
        self.ids.resize(n, NO_ID);
        for (fi, f) in model.faces.iter().enumerate() {
            let v = [self.verts[f[0] as usize], self.verts[f[1] as usize], self.verts[f[2] as usize]];
            raster::triangle::<true>(v, w, h, &mut self.depth, &mut self.ids, fi as u32, true);
        }

        // Shading.
        let table: PhaseTable = scene.photometry.table();
        let rf = [r.x as f32, r.y as f32, r.z as f32];
        let s = [sun.x as f32, sun.y as f32, sun.z as f32];
        let (fx, cx, cy) = (cam.f_px as f32, cam.cx as f32, cam.cy as f32);
        let albedo_map = match scene.albedo {
            Albedo::Uniform => None,
            Albedo::Map(m) => Some(m),
        };
        let (tex_w, tex_h, tex_off) = albedo_map.map(|m| (m.width as f32, m.height as f32, (m.lon_offset_deg / 360.0) as f32)).unwrap_or((1.0, 1.0, 0.0));
        let shadows = settings.shadows;
        let off_m = settings.shadow_normal_offset_texels * self.shadow.texel_m();
        let bias_m = settings.shadow_depth_bias_texels * self.shadow.texel_m();
        self.samples.clear();
        self.samples.resize(n, 0.0);
        let samples = &mut self.samples;
        for j in 0..h {
            for i in 0..w {
                let idx = j * w + i;
                let fi = self.ids[idx];
                if fi == NO_ID {
                    continue;
                }
                let f = model.faces[fi as usize];
                // Perspective-correct barycentrics from the camera-frame corners.
                let ray = [(i as f32 + 0.5 - cx) / fx, (j as f32 + 0.5 - cy) / fx, 1.0];
                let pc = [self.cam_pts[f[0] as usize], self.cam_pts[f[1] as usize], self.cam_pts[f[2] as usize]];
                let Some(b) = ray_barycentrics(&ray, &pc) else { continue };
                let vp = [model.positions[f[0] as usize], model.positions[f[1] as usize], model.positions[f[2] as usize]];
                let p = lerp3(&b, &vp);
                let nf = model.facet_normals[fi as usize];
                let nrm = if settings.smooth_normals {
                    let vn = [model.normals[f[0] as usize], model.normals[f[1] as usize], model.normals[f[2] as usize]];
                    normalize(lerp3(&b, &vn))
                } else {
                    nf
                };
                let mu0 = dot(&nrm, &s);
                if mu0 <= 0.0 {
                    continue;
                }
                let e = normalize([rf[0] - p[0], rf[1] - p[1], rf[2] - p[2]]);
                let mu = dot(&nrm, &e).max(0.0);
                let lit = if shadows {
                    let q = [p[0] + nf[0] * off_m, p[1] + nf[1] * off_m, p[2] + nf[2] * off_m];
                    self.shadow.lit_fraction(&q, bias_m)
                } else {
                    1.0
                };
                if lit <= 0.0 {
                    continue;
                }
                let a = match albedo_map {
                    None => 1.0,
                    Some(map) => {
                        let uv = model.corner_uv[fi as usize];
                        let u = b[0] * uv[0][0] + b[1] * uv[1][0] + b[2] * uv[2][0];
                        let v = b[0] * uv[0][1] + b[1] * uv[1][1] + b[2] * uv[2][1];
                        map.sample_texels((u + tex_off) * tex_w, v * tex_h)
                    }
                };
                samples[idx] = a * lit * table.reflectance(mu0, mu, dot(&s, &e));
            }
        }

        // Box filter to pixels.
        let (pw, ph) = (view.camera.width as usize, view.camera.height as usize);
        let phase_deg = r.normalize().dot(&sun).clamp(-1.0, 1.0).acos().to_degrees();
        let exposure = if settings.phase_compensated_exposure { 1.0 / scene.photometry.phase_function(phase_deg.min(170.0)) } else { 1.0 };
        let gain = settings.reference_level * (view.brightness * exposure) as f32 / (ss * ss) as f32;
        let mut img = GrayImage::new(pw as u32, ph as u32);
        let mut body_px = 0usize;
        let mut lit_px = 0usize;
        let s2 = ss as usize;
        for pj in 0..ph {
            for pi in 0..pw {
                let mut acc = 0.0f32;
                let mut any = false;
                for sj in 0..s2 {
                    let row = (pj * s2 + sj) * w + pi * s2;
                    for si in 0..s2 {
                        acc += self.samples[row + si];
                        any |= self.ids[row + si] != NO_ID;
                    }
                }
                let v = acc * gain;
                img.data[pj * pw + pi] = v;
                body_px += any as usize;
                lit_px += (v >= 0.5 / 255.0) as usize;
            }
        }
        let npx = (pw * ph) as f64;
        let meta = self.meta(scene, view, &sun, body_px as f64 / npx, lit_px as f64 / npx, if shadows { texels } else { 0 });
        Ok(Rendering { image: img, meta })
    }

    fn meta(&self, scene: &Scene, view: &View, sun: &Vector3<f64>, body_fraction: f64, lit_fraction: f64, texels: u32) -> RenderMeta {
        let r = view.position_b;
        let ll = crate::geometry::LatLon::of(&r).unwrap_or(crate::geometry::LatLon { lat_deg: 0.0, lon_deg: 0.0 });
        let q = attitude::quaternion(&view.attitude_bc);
        let origin_c = view.attitude_bc.inverse() * (-r);
        let origin_px = view.camera.project(&origin_c).map(|(u, v)| [u, v]);
        let phase = r.normalize().dot(sun).clamp(-1.0, 1.0).acos().to_degrees();
        RenderMeta {
            width: view.camera.width,
            height: view.camera.height,
            fov_deg: view.camera.fov_deg(),
            f_px: view.camera.f_px,
            position_m: [r.x, r.y, r.z],
            lat_deg: ll.lat_deg,
            lon_deg: ll.lon_deg,
            range_m: r.norm(),
            altitude_m: crate::geometry::altitude_m(&r),
            q_bc_wxyz: [q.w, q.i, q.j, q.k],
            sun_dir: [sun.x, sun.y, sun.z],
            phase_deg: phase,
            origin_px,
            body_fraction,
            lit_fraction,
            shadow_map_texels: texels,
            shape: scene.model.name.clone(),
        }
    }
}

#[inline]
fn dot(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = dot(&a, &a).sqrt();
    if n > 0.0 { [a[0] / n, a[1] / n, a[2] / n] } else { [0.0, 0.0, 1.0] }
}

#[inline]
fn lerp3(b: &[f32; 3], v: &[[f32; 3]; 3]) -> [f32; 3] {
    [
        b[0] * v[0][0] + b[1] * v[1][0] + b[2] * v[2][0],
        b[0] * v[0][1] + b[1] * v[1][1] + b[2] * v[2][1],
        b[0] * v[0][2] + b[1] * v[1][2] + b[2] * v[2][2],
    ]
}

/// Barycentrics of the intersection of a ray from the origin with direction `d` and the
/// plane of triangle `p` (camera frame), clamped into the triangle; None when parallel.
#[inline]
fn ray_barycentrics(d: &[f32; 3], p: &[[f32; 3]; 3]) -> Option<[f32; 3]> {
    // Signed volumes of the tetrahedra (origin, d, edge): Cramer's rule on the ray.
    let c = |a: &[f32; 3], b: &[f32; 3]| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let w0 = dot(d, &c(&p[1], &p[2]));
    let w1 = dot(d, &c(&p[2], &p[0]));
    let w2 = dot(d, &c(&p[0], &p[1]));
    let sum = w0 + w1 + w2;
    if sum == 0.0 || !sum.is_finite() {
        return None;
    }
    let b = [(w0 / sum).max(0.0), (w1 / sum).max(0.0), (w2 / sum).max(0.0)];
    let t = b[0] + b[1] + b[2];
    Some([b[0] / t, b[1] / t, b[2] / t])
}
