//! Shadow map: the body rasterized orthographically along the Sun direction.

use super::raster::{self, RasterVertex};
use super::{RenderModel, dot};
use nalgebra::Vector3;

#[derive(Debug, Default)]
pub(super) struct ShadowMap {
    n: usize,
    texel: f32,
    /// Light frame: a, b span the map, s points to the Sun; (a, b, -s) is right-handed
    /// so the camera's back-face rule applies unchanged.
    a: [f32; 3],
    b: [f32; 3],
    s: [f32; 3],
    /// Map coordinate offsets: x = P.a * inv_texel + off_a.
    off_a: f32,
    off_b: f32,
    depth: Vec<f32>,
    verts: Vec<RasterVertex>,
    dummy: Vec<u32>,
}

impl ShadowMap {
    pub(super) fn texel_m(&self) -> f32 {
        self.texel
    }

    #[inline(never)]
    pub(super) fn build(&mut self, model: &RenderModel, sun: &Vector3<f64>, n: u32) {
        let s = *sun;
        let helper = if s.z.abs() < 0.9 { Vector3::z() } else { Vector3::x() };
        let a = s.cross(&helper).normalize();
        let b = a.cross(&s);
        let c = model.bounding_centre;
        let radius = model.bounding_radius * 1.001 + 1e-3;
        let n = n as usize;
        let texel = 2.0 * radius / n as f64;
        self.n = n;
        self.texel = texel as f32;
        self.a = [a.x as f32, a.y as f32, a.z as f32];
        self.b = [b.x as f32, b.y as f32, b.z as f32];
        self.s = [s.x as f32, s.y as f32, s.z as f32];
        self.off_a = (-c.dot(&a) / texel + n as f64 / 2.0) as f32;
        self.off_b = (-c.dot(&b) / texel + n as f64 / 2.0) as f32;
        let inv = 1.0 / texel as f32;
        self.verts.clear();
        for p in &model.positions {
            let x = dot(p, &self.a) * inv + self.off_a;
            let y = dot(p, &self.b) * inv + self.off_b;
            self.verts.push(RasterVertex::new(x, y, dot(p, &self.s), true));
        }
        self.depth.clear();
        self.depth.resize(n * n, f32::NEG_INFINITY);
        let sd = self.s;
        for (f, pl) in model.faces.iter().zip(&model.planes) {
            // Faces turned away from the Sun cast no shadow the lit side can see.
            if pl[0] * sd[0] + pl[1] * sd[1] + pl[2] * sd[2] <= 0.0 {
                continue;
            }
            let v = [self.verts[f[0] as usize], self.verts[f[1] as usize], self.verts[f[2] as usize]];
            raster::triangle::<false>(v, n, n, &mut self.depth, &mut self.dummy, 0, true);
        }
    }

    /// Fraction (0..=1) of the 2x2 nearest texels for which `q` is not behind the
    /// surface closest to the Sun (percentage-closer filtering, bilinear weights).
    #[inline]
    pub(super) fn lit_fraction(&self, q: &[f32; 3], bias: f32) -> f32 {
        let inv = 1.0 / self.texel;
        let x = dot(q, &self.a) * inv + self.off_a - 0.5;
        let y = dot(q, &self.b) * inv + self.off_b - 0.5;
        let d = dot(q, &self.s) + bias;
        let (xi, yi) = (crate::albedo::fast_floor(x) as i64, crate::albedo::fast_floor(y) as i64);
        let (fx, fy) = (x - xi as f32, y - yi as f32);
        let n = self.n as i64;
        let lit = |i: i64, j: i64| -> f32 {
            if i < 0 || j < 0 || i >= n || j >= n {
                return 1.0;
            }
            if d >= self.depth[(j * n + i) as usize] { 1.0 } else { 0.0 }
        };
        let top = lit(xi, yi) * (1.0 - fx) + lit(xi + 1, yi) * fx;
        let bot = lit(xi, yi + 1) * (1.0 - fx) + lit(xi + 1, yi + 1) * fx;
        top * (1.0 - fy) + bot * fy
    }
}
