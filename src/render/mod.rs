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
    /// Samples per pixel along each axis for visibility (limb anti-aliasing); 1..=4.
    pub supersample: u32,
    /// `limb`: interior pixels are shaded once at their centre and only pixels the limb
    /// crosses average their samples (coverage anti-aliasing, the fast default);
    /// `full`: every sample is shaded (supersampling of shading too).
    pub antialias: Antialias,
    pub shadows: bool,
    /// Interpolated vertex normals (smooth) or facet normals.
    pub smooth_normals: bool,
    /// Shadow-map texels per shading footprint (a pixel with `limb` anti-aliasing, a
    /// sample with `full`) at the nearest surface point.
    pub shadow_texels_per_footprint: f64,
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
            antialias: Antialias::Limb,
            shadows: true,
            smooth_normals: true,
            shadow_texels_per_footprint: 1.0,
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
            (
                "shadow_texels_per_footprint",
                self.shadow_texels_per_footprint,
                self.shadow_texels_per_footprint > 0.0 && self.shadow_texels_per_footprint <= 8.0,
                "use (0, 8]",
            ),
            (
                "shadow_min_texels",
                self.shadow_min_texels as f64,
                (16..=8192).contains(&self.shadow_min_texels) && self.shadow_min_texels <= self.shadow_max_texels,
                "use 16..=8192 and <= shadow_max_texels",
            ),
            ("shadow_max_texels", self.shadow_max_texels as f64, (16..=8192).contains(&self.shadow_max_texels), "use 16..=8192"),
            (
                "reference_level",
                self.reference_level as f64,
                self.reference_level > 0.0 && self.reference_level.is_finite(),
                "use a positive fraction of full scale, e.g. 0.8",
            ),
        ];
        for (key, value, ok, hint) in checks {
            if !ok {
                return Err(RenderError::BadSetting { key, value, hint });
            }
        }
        Ok(())
    }
}

/// Anti-aliasing mode, see [`RenderSettings::antialias`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "ground", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Antialias {
    Limb,
    Full,
}

/// A mesh prepared for rendering: f32 positions and normals, and per-corner albedo
/// texture coordinates with the longitude seam resolved per triangle.
#[derive(Debug, Clone)]
pub struct RenderModel {
    pub name: String,
    positions: Vec<[f32; 3]>,
    faces: Vec<[u32; 3]>,
    /// Face planes (unit outward normal, offset n.p0): a face is back-facing from a
    /// point x when n.x <= offset, tested before any vertex is touched.
    planes: Vec<[f32; 4]>,
    /// Everything the shader reads about a face, in one record (two cache lines), so
    /// shading a sample touches one place in memory.
    shade: Vec<ShadeFace>,
    bounding_centre: Vector3<f64>,
    bounding_radius: f64,
    max_radius: f64,
    mean_radius: f64,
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
        let corner_uv: Vec<[[f32; 2]; 3]> = mesh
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
        let positions: Vec<[f32; 3]> = mesh.vertices.iter().map(f32v).collect();
        let normals: Vec<[f32; 3]> = mesh.vertex_normals().iter().map(f32v).collect();
        let facet_f64 = mesh.facet_normals();
        let facet: Vec<[f32; 3]> = facet_f64.iter().map(f32v).collect();
        let shade = mesh
            .faces
            .iter()
            .zip(corner_uv)
            .zip(facet)
            .map(|((f, uv), nf)| {
                let c = |k: usize| f[k] as usize;
                ShadeFace { p: [positions[c(0)], positions[c(1)], positions[c(2)]], n: [normals[c(0)], normals[c(1)], normals[c(2)]], nf, uv }
            })
            .collect();
        let planes = mesh
            .faces
            .iter()
            .zip(&facet_f64)
            .map(|(f, n)| {
                let p0 = mesh.vertices[f[0] as usize];
                [n.x as f32, n.y as f32, n.z as f32, n.dot(&p0) as f32]
            })
            .collect();
        RenderModel {
            name: mesh.name.clone(),
            planes,
            positions,
            faces: mesh.faces.clone(),
            shade,
            bounding_centre,
            bounding_radius,
            max_radius: mesh.max_radius_m(),
            mean_radius: mesh.mean_radius_m(),
        }
    }

    pub fn face_count(&self) -> usize {
        self.faces.len()
    }
    pub fn bounding_radius_m(&self) -> f64 {
        self.bounding_radius
    }
    /// Mean distance of the vertices from the body origin, m (`Mesh::mean_radius_m`).
    pub fn mean_radius_m(&self) -> f64 {
        self.mean_radius
    }
}

/// Per-face shading data.
#[derive(Debug, Clone, Copy)]
struct ShadeFace {
    /// Corner positions (B, m).
    p: [[f32; 3]; 3],
    /// Corner (vertex) normals.
    n: [[f32; 3]; 3],
    /// Facet normal.
    nf: [f32; 3],
    /// (u, v) per corner as fractions: u = lon/360 + 0.5 (may exceed 1 across the
    /// seam), v = 0.5 - lat/180.
    uv: [[f32; 2]; 3],
}

/// What is rendered: body, surface albedo and photometry.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    pub model: &'a RenderModel,
    pub albedo: &'a Albedo,
    pub photometry: &'a Photometry,
    /// `photometry.table()`, built once per scene.
    pub phase_table: &'a PhaseTable,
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

impl View {
    /// The phase angle at the body's centre (deg): the Sun against the line of sight.
    pub fn phase_deg(&self) -> f64 {
        self.position_b.normalize().dot(&self.sun_b.normalize()).clamp(-1.0, 1.0).acos().to_degrees()
    }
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

/// What a render covered (`Renderer::render_into`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// The unit Sun direction in B.
    pub sun_b: Vector3<f64>,
    /// Sun-body-camera angle at the body origin, deg.
    pub phase_deg: f64,
    /// Fraction of pixels that show the body, and with a non-zero signal.
    pub body_fraction: f64,
    pub lit_fraction: f64,
    pub shadow_map_texels: u32,
}

/// A renderer with reusable buffers; one per thread.
#[derive(Debug, Default)]
pub struct Renderer {
    depth: Vec<f32>,
    ids: Vec<u32>,
    verts: Vec<RasterVertex>,
    shadow: ShadowMap,
}

/// Near-plane distance (m): triangles with a vertex closer than this are dropped.
const NEAR_M: f32 = 0.5;

impl Renderer {
    pub fn new() -> Renderer {
        Renderer::default()
    }

    pub fn render(&mut self, scene: &Scene, view: &View, settings: &RenderSettings) -> Result<Rendering, RenderError> {
        let mut img = GrayImage::new(view.camera.width, view.camera.height);
        let c = self.render_into(scene, view, settings, &mut img)?;
        let meta = self.meta(scene, view, &c);
        Ok(Rendering { image: img, meta })
    }

    /// Renders into `img` (resized to the camera's size: no allocation once its buffer
    /// is that large, nor in the renderer's own buffers once they have grown to the
    /// largest view): what the onboard refinement needs, without the metadata.
    pub fn render_into(&mut self, scene: &Scene, view: &View, settings: &RenderSettings, img: &mut GrayImage) -> Result<Coverage, RenderError> {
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
        // Shading happens per pixel in the interior with limb anti-aliasing and per
        // sample with full supersampling; shadow map and albedo level follow that footprint.
        let nearest = (r.norm() - model.max_radius).max(1.0);
        let per = if settings.antialias == Antialias::Full { cam.f_px } else { view.camera.f_px };
        let gsd = nearest / per;
        let texels = ((2.0 * model.bounding_radius / gsd * settings.shadow_texels_per_footprint).ceil() as u32)
            .clamp(settings.shadow_min_texels, settings.shadow_max_texels);
        if settings.shadows {
            self.shadow.build(model, &sun, texels);
        }

        // Camera-frame vertices and their projections (f32: differences of metres-scale
        // positions from a camera within ~100 km keep millimetre precision).
        let m = view.attitude_bc.inverse().into_inner().cast::<f32>();
        let rf = [r.x as f32, r.y as f32, r.z as f32];
        let (f_s, cx_s, cy_s) = (cam.f_px as f32, cam.cx as f32, cam.cy as f32);
        self.verts.clear();
        self.verts.extend(model.positions.iter().map(|p| {
            let d = nalgebra::Vector3::new(p[0] - rf[0], p[1] - rf[1], p[2] - rf[2]);
            let c = m * d;
            let iz = 1.0 / c.z;
            RasterVertex::new(cx_s + f_s * c.x * iz, cy_s + f_s * c.y * iz, iz, c.z > NEAR_M)
        }));
        self.depth.clear();
        self.depth.resize(n, 0.0);
        self.ids.clear();
        self.ids.resize(n, NO_ID);
        self.rasterize(model, w, h, rf);

        // Shading and resolve.
        let albedo_map = match scene.albedo {
            Albedo::Uniform => None,
            Albedo::Map(m) => Some(m),
        };
        // Albedo mip level matched to the sample footprint at the nearest surface.
        let level = albedo_map.map(|m| m.level_for(gsd)).unwrap_or(0);
        let (tex_w, tex_h, tex_off) = albedo_map
            .map(|m| {
                let (lw, lh) = m.level_size(level);
                // The offset keeps u positive (u >= 0 after adding one full turn).
                (lw as f32, lh as f32, (m.lon_offset_deg / 360.0).rem_euclid(1.0) as f32)
            })
            .unwrap_or((1.0, 1.0, 0.0));
        let rbc = view.attitude_bc.matrix();
        let col = |k: usize| [rbc[(0, k)] as f32, rbc[(1, k)] as f32, rbc[(2, k)] as f32];
        let shader = Shader {
            model,
            table: scene.phase_table,
            albedo: albedo_map,
            level,
            tex: [tex_w, tex_h, tex_off],
            shadow: if settings.shadows { Some(&self.shadow) } else { None },
            off_m: settings.shadow_normal_offset_texels * self.shadow.texel_m(),
            bias_m: settings.shadow_depth_bias_texels * self.shadow.texel_m(),
            smooth: settings.smooth_normals,
            r: rf,
            s: [sun.x as f32, sun.y as f32, sun.z as f32],
            axes: [col(0), col(1), col(2)],
        };
        let phase_deg = view.phase_deg();
        let exposure = if settings.phase_compensated_exposure { 1.0 / scene.photometry.phase_function(phase_deg.min(170.0)) } else { 1.0 };
        let gain = settings.reference_level * (view.brightness * exposure) as f32;
        let (pw, ph) = (view.camera.width as usize, view.camera.height as usize);
        img.width = pw as u32;
        img.height = ph as u32;
        img.data.clear();
        img.data.resize(pw * ph, 0.0);
        let (mut body_px, mut lit_px) = (0usize, 0usize);
        let s2 = ss as usize;
        let inv_samples = 1.0 / (s2 * s2) as f32;
        let full = settings.antialias == Antialias::Full;
        let f_px = view.camera.f_px as f32;
        let (pcx, pcy) = (view.camera.cx as f32, view.camera.cy as f32);
        for pj in 0..ph {
            for pi in 0..pw {
                let mut covered = 0usize;
                let mut front = NO_ID;
                let mut front_depth = 0.0f32;
                for sj in 0..s2 {
                    let row = (pj * s2 + sj) * w + pi * s2;
                    for si in 0..s2 {
                        let id = self.ids[row + si];
                        if id != NO_ID {
                            covered += 1;
                            if self.depth[row + si] > front_depth {
                                front_depth = self.depth[row + si];
                                front = id;
                            }
                        }
                    }
                }
                if covered == 0 {
                    continue;
                }
                let v = if covered == s2 * s2 && !full {
                    // Interior pixel: one shading sample at the pixel centre, on the
                    // front-most triangle among its samples.
                    shader.shade(front, (pi as f32 + 0.5 - pcx) / f_px, (pj as f32 + 0.5 - pcy) / f_px)
                } else {
                    // Limb pixel (or full supersampling): every covered sample, averaged
                    // over all samples, so the limb is coverage-weighted.
                    let mut acc = 0.0f32;
                    for sj in 0..s2 {
                        let row = (pj * s2 + sj) * w + pi * s2;
                        let yc = ((pj * s2 + sj) as f32 + 0.5 - cy_s) / f_s;
                        for si in 0..s2 {
                            let id = self.ids[row + si];
                            if id != NO_ID {
                                acc += shader.shade(id, ((pi * s2 + si) as f32 + 0.5 - cx_s) / f_s, yc);
                            }
                        }
                    }
                    acc * inv_samples
                };
                let v = v * gain;
                img.data[pj * pw + pi] = v;
                body_px += 1;
                lit_px += (v >= 0.5 / 255.0) as usize;
            }
        }
        let npx = (pw * ph) as f64;
        Ok(Coverage {
            sun_b: sun,
            phase_deg,
            body_fraction: body_px as f64 / npx,
            lit_fraction: lit_px as f64 / npx,
            shadow_map_texels: if settings.shadows { texels } else { 0 },
        })
    }

    #[inline(never)]
    fn rasterize(&mut self, model: &RenderModel, w: usize, h: usize, eye: [f32; 3]) {
        for (fi, (f, pl)) in model.faces.iter().zip(&model.planes).enumerate() {
            if pl[0] * eye[0] + pl[1] * eye[1] + pl[2] * eye[2] <= pl[3] {
                continue;
            }
            let v = [self.verts[f[0] as usize], self.verts[f[1] as usize], self.verts[f[2] as usize]];
            raster::triangle::<true>(v, w, h, &mut self.depth, &mut self.ids, fi as u32, true);
        }
    }

    fn meta(&self, scene: &Scene, view: &View, c: &Coverage) -> RenderMeta {
        let r = view.position_b;
        let ll = crate::geometry::LatLon::of(&r).unwrap_or(crate::geometry::LatLon { lat_deg: 0.0, lon_deg: 0.0 });
        let q = attitude::quaternion(&view.attitude_bc);
        let origin_c = view.attitude_bc.inverse() * (-r);
        let origin_px = view.camera.project(&origin_c).map(|(u, v)| [u, v]);
        RenderMeta {
            width: view.camera.width,
            height: view.camera.height,
            fov_deg: view.camera.fov_deg(),
            f_px: view.camera.f_px,
            position_m: [r.x, r.y, r.z],
            lat_deg: ll.lat_deg,
            lon_deg: ll.lon_deg,
            range_m: r.norm(),
            q_bc_wxyz: crate::attitude::wxyz(&q),
            sun_dir: [c.sun_b.x, c.sun_b.y, c.sun_b.z],
            phase_deg: c.phase_deg,
            origin_px,
            body_fraction: c.body_fraction,
            lit_fraction: c.lit_fraction,
            shadow_map_texels: c.shadow_map_texels,
            shape: scene.model.name.clone(),
        }
    }
}

/// Per-image shading constants.
struct Shader<'a> {
    model: &'a RenderModel,
    table: &'a PhaseTable,
    albedo: Option<&'a crate::albedo::AlbedoMap>,
    level: usize,
    /// Albedo level width, height (texels) and longitude offset (turns).
    tex: [f32; 3],
    shadow: Option<&'a ShadowMap>,
    off_m: f32,
    bias_m: f32,
    smooth: bool,
    /// Camera position and Sun direction in B.
    r: [f32; 3],
    s: [f32; 3],
    /// Camera axes in B (columns of R_BC).
    axes: [[f32; 3]; 3],
}

impl Shader<'_> {
    /// Reflectance (before exposure) of face `fi` along the camera ray through
    /// normalised image coordinates (xc, yc).
    #[inline(always)]
    fn shade(&self, fi: u32, xc: f32, yc: f32) -> f32 {
        let [ex, ey, ez] = &self.axes;
        let d = [ex[0] * xc + ey[0] * yc + ez[0], ex[1] * xc + ey[1] * yc + ez[1], ex[2] * xc + ey[2] * yc + ez[2]];
        let sf = &self.model.shade[fi as usize];
        let rf = &self.r;
        let s = &self.s;
        // Perspective-correct barycentrics: the ray against the corners relative to the camera.
        let rel = |k: usize| [sf.p[k][0] - rf[0], sf.p[k][1] - rf[1], sf.p[k][2] - rf[2]];
        let Some(b) = ray_barycentrics(&d, &[rel(0), rel(1), rel(2)]) else { return 0.0 };
        let p = lerp3(&b, &sf.p);
        let nf = sf.nf;
        let nrm = if self.smooth { normalize(lerp3(&b, &sf.n)) } else { nf };
        let mu0 = dot(&nrm, s);
        if mu0 <= 0.0 {
            return 0.0;
        }
        let e = normalize([rf[0] - p[0], rf[1] - p[1], rf[2] - p[2]]);
        let mu = dot(&nrm, &e).max(0.0);
        let lit = match self.shadow {
            Some(sm) => {
                let q = [p[0] + nf[0] * self.off_m, p[1] + nf[1] * self.off_m, p[2] + nf[2] * self.off_m];
                sm.lit_fraction(&q, self.bias_m)
            }
            None => 1.0,
        };
        if lit <= 0.0 {
            return 0.0;
        }
        let a = match self.albedo {
            None => 1.0,
            Some(map) => {
                let uv = &sf.uv;
                let u = b[0] * uv[0][0] + b[1] * uv[1][0] + b[2] * uv[2][0];
                let v = b[0] * uv[0][1] + b[1] * uv[1][1] + b[2] * uv[2][1];
                map.sample_level(self.level, (u + self.tex[2]) * self.tex[0], v * self.tex[1])
            }
        };
        a * lit * self.table.reflectance(mu0, mu, dot(s, &e))
    }
}

#[inline]
fn dot(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n2 = dot(&a, &a);
    if n2 > 0.0 {
        let k = 1.0 / n2.sqrt();
        [a[0] * k, a[1] * k, a[2] * k]
    } else {
        [0.0, 0.0, 1.0]
    }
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
/// plane of triangle `p` (camera frame), clamped to be non-negative; None when the ray
/// is parallel to the plane.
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
    let inv = 1.0 / sum;
    // Samples on the triangle's edge can fall a hair outside; clamping is enough there.
    Some([(w0 * inv).max(0.0), (w1 * inv).max(0.0), (w2 * inv).max(0.0)])
}
