//! Watertight triangle rasterizer: fixed-point vertices (1/16 sample), integer edge
//! functions with a direction-based tie rule, so a sample on an edge shared by two
//! triangles is drawn by exactly one of them (no cracks, no double coverage), and the
//! result depends on nothing but the inputs.

/// Sub-sample precision of vertex positions (bits).
pub const SUB_BITS: i64 = 4;
pub const SUB: i64 = 1 << SUB_BITS;
/// Vertices farther than this many samples outside the buffer are not rasterized
/// (their triangle is dropped); it keeps the integer edge functions well inside i64.
pub const GUARD_SAMPLES: f32 = 65536.0;
/// x of a vertex that must not be rasterized (behind the camera or out of the guard band).
const INVALID: i32 = i32::MIN;
/// Marks a sample that no triangle covers.
pub const NO_ID: u32 = u32::MAX;

/// A projected vertex: fixed-point sample coordinates and the value the depth test keeps
/// the largest of (1/z for perspective, height towards the light for orthographic).
#[derive(Debug, Clone, Copy, Default)]
pub struct RasterVertex {
    pub x: i32,
    pub y: i32,
    pub depth: f32,
}

impl RasterVertex {
    #[inline]
    pub fn new(sx: f32, sy: f32, depth: f32, valid: bool) -> RasterVertex {
        let ok = valid && sx.abs() < GUARD_SAMPLES && sy.abs() < GUARD_SAMPLES && depth.is_finite();
        if !ok {
            return RasterVertex { x: INVALID, y: 0, depth: 0.0 };
        }
        RasterVertex { x: crate::albedo::fast_floor(sx * SUB as f32 + 0.5), y: crate::albedo::fast_floor(sy * SUB as f32 + 0.5), depth }
    }

    #[inline]
    pub fn valid(&self) -> bool {
        self.x != INVALID
    }
}

#[derive(Clone, Copy)]
struct V {
    x: i64,
    y: i64,
    depth: f32,
}

/// Whether samples exactly on edge (dx, dy) belong to the triangle. Exactly one of an
/// edge and its reverse is included.
#[inline]
fn owns_edge(dx: i64, dy: i64) -> bool {
    dy > 0 || (dy == 0 && dx < 0)
}

/// Draws one triangle into a depth buffer (and id buffer when `WRITE_ID`), keeping the
/// largest depth. `cull_positive` drops triangles of positive signed area (back faces
/// in the camera's y-down screen); otherwise triangles of negative area are dropped.
#[inline]
pub fn triangle<const WRITE_ID: bool>(
    v: [RasterVertex; 3],
    width: usize,
    height: usize,
    depth: &mut [f32],
    ids: &mut [u32],
    id: u32,
    cull_positive: bool,
) {
    if !(v[0].valid() && v[1].valid() && v[2].valid()) {
        return;
    }
    let w = |r: RasterVertex| V { x: r.x as i64, y: r.y as i64, depth: r.depth };
    let (a, mut b, mut c) = (w(v[0]), w(v[1]), w(v[2]));
    // Bounding box of covered sample indices (sample centres at 16 i + 8); most
    // triangles of a fine mesh cover no sample centre and leave here.
    let half = SUB / 2;
    let min_x = a.x.min(b.x).min(c.x);
    let max_x = a.x.max(b.x).max(c.x);
    let min_y = a.y.min(b.y).min(c.y);
    let max_y = a.y.max(b.y).max(c.y);
    let i0 = ((min_x - half + SUB - 1) >> SUB_BITS).max(0);
    let i1 = ((max_x - half) >> SUB_BITS).min(width as i64 - 1);
    let j0 = ((min_y - half + SUB - 1) >> SUB_BITS).max(0);
    let j1 = ((max_y - half) >> SUB_BITS).min(height as i64 - 1);
    if i0 > i1 || j0 > j1 {
        return;
    }
    let area = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
    if area == 0 || (area > 0) == cull_positive {
        return;
    }
    if area < 0 {
        std::mem::swap(&mut b, &mut c);
    }
    let area = area.abs();
    // Edge k is opposite vertex k: e0 = b->c, e1 = c->a, e2 = a->b.
    let (p, q, r) = (a, b, c);
    let edges = [(q, r), (r, p), (p, q)];
    let mut e_row = [0i64; 3];
    let mut step_x = [0i64; 3];
    let mut step_y = [0i64; 3];
    let sx0 = i0 * SUB + half;
    let sy0 = j0 * SUB + half;
    for k in 0..3 {
        let (s, t) = edges[k];
        let dx = t.x - s.x;
        let dy = t.y - s.y;
        let bias = if owns_edge(dx, dy) { 0 } else { -1 };
        e_row[k] = dx * (sy0 - s.y) - dy * (sx0 - s.x) + bias;
        step_x[k] = -dy * SUB;
        step_y[k] = dx * SUB;
    }
    let inv_area = 1.0 / area as f32;
    let (da, db, dc) = (a.depth * inv_area, b.depth * inv_area, c.depth * inv_area);
    for j in j0..=j1 {
        let mut e = e_row;
        let row = j as usize * width;
        for i in i0..=i1 {
            if (e[0] | e[1] | e[2]) >= 0 {
                let z = e[0] as f32 * da + e[1] as f32 * db + e[2] as f32 * dc;
                let idx = row + i as usize;
                if z > depth[idx] {
                    depth[idx] = z;
                    if WRITE_ID {
                        ids[idx] = id;
                    }
                }
            }
            e[0] += step_x[0];
            e[1] += step_x[1];
            e[2] += step_x[2];
        }
        e_row[0] += step_y[0];
        e_row[1] += step_y[1];
        e_row[2] += step_y[2];
    }
}
