//! Body-fixed geometry: latitude/longitude, altitude and the 32 navigation sectors.
//!
//! Body frame B: Bennu body-fixed, origin at the centre of mass, +Z the spin axis
//! (north), +X the prime meridian, metres. See docs/conventions.md; this module is
//! the single source of those conventions in code.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Bennu's mean radius (m): the default of the project's `[body] mean_radius_m`, which
/// altitudes are above.
pub const BENNU_MEAN_RADIUS_M: f64 = 245.0;

/// Bennu's GM (m^3/s^2) and sidereal rotation period (h): the defaults of the project's
/// `[body]` (ground) and navd's `[filter]` (flight), which the config files set.
pub const BENNU_GM_M3_S2: f64 = 4.892;
pub const BENNU_ROTATION_PERIOD_H: f64 = 4.296;

/// Number of navigation sectors (8 longitude bins x 4 latitude bins of 45 deg).
pub const SECTOR_COUNT: usize = 32;
/// Width of one sector bin in degrees, in latitude and in longitude.
pub const SECTOR_WIDTH_DEG: f64 = 45.0;
/// An extended sector widens each bound by this fraction of the bin width (20 % = 9 deg).
pub const SECTOR_EXTENSION: f64 = 0.20;

/// Errors of the geometry module.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeometryError {
    #[error("sector id {0} is out of range: sector ids are 0..=31 (8 * lat_bin + lon_bin)")]
    SectorOutOfRange(u32),
    #[error("the position vector is zero or not finite ({0:?}); a camera position must be a finite, non-zero vector in metres")]
    DegeneratePosition([f64; 3]),
    #[error("latitude {0} deg is outside [-90, 90]")]
    LatitudeOutOfRange(f64),
    #[error("{what} must be finite, got {value}")]
    NotFinite { what: &'static str, value: f64 },
}

/// Planetocentric latitude and east longitude of a body-fixed direction, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatLon {
    /// asin(z/|r|), in [-90, 90].
    pub lat_deg: f64,
    /// atan2(y, x), in [0, 360).
    pub lon_deg: f64,
}

impl LatLon {
    /// Latitude/longitude of a body-fixed vector.
    pub fn of(r: &Vector3<f64>) -> Result<LatLon, GeometryError> {
        let n = r.norm();
        if !(n.is_finite() && n > 0.0) {
            return Err(GeometryError::DegeneratePosition([r.x, r.y, r.z]));
        }
        let lat_deg = (r.z / n).clamp(-1.0, 1.0).asin().to_degrees();
        Ok(LatLon { lat_deg, lon_deg: wrap_lon(r.y.atan2(r.x).to_degrees()) })
    }

    /// Unit vector of this direction in B.
    pub fn unit_vector(&self) -> Vector3<f64> {
        let (lat, lon) = (self.lat_deg.to_radians(), self.lon_deg.to_radians());
        Vector3::new(lat.cos() * lon.cos(), lat.cos() * lon.sin(), lat.sin())
    }

    /// Body-fixed position at `range_m` from the origin in this direction.
    pub fn at_range(&self, range_m: f64) -> Vector3<f64> {
        self.unit_vector() * range_m
    }

    /// The sector this direction falls in.
    pub fn sector(&self) -> SectorId {
        SectorId::from_lat_lon(*self)
    }

    /// Great-circle distance (deg) to the nearest sector border: the parallels at
    /// -45, 0 and 45 deg and the meridians every 45 deg (pole to pole, since every
    /// latitude band has the same longitude bins), where a wrong sector is likeliest.
    pub fn border_distance_deg(&self) -> f64 {
        let lat = self.lat_deg;
        let to_parallel = [-SECTOR_WIDTH_DEG, 0.0, SECTOR_WIDTH_DEG].iter().map(|b| (lat - b).abs()).fold(f64::INFINITY, f64::min);
        // the nearest meridian is at most half a bin away in longitude
        let into_bin = wrap_lon(self.lon_deg) % SECTOR_WIDTH_DEG;
        let dlon = into_bin.min(SECTOR_WIDTH_DEG - into_bin);
        let to_meridian = (lat.to_radians().cos() * dlon.to_radians().sin()).clamp(0.0, 1.0).asin().to_degrees();
        to_parallel.min(to_meridian)
    }
}

/// A covariance `c` split along the unit direction `u` (a line of sight) and across it:
/// (the variance along, the variances across summed over their two axes).
pub fn along_across(c: &Matrix3<f64>, u: &Vector3<f64>) -> (f64, f64) {
    let along = (u.transpose() * c * u)[0];
    (along, c.trace() - along)
}

/// The symmetric matrix that is `across` across the unit direction `u` and `along` along
/// it: across I + (along - across) u u^T, exactly across I where the two agree.
pub fn along_across_matrix(u: &Vector3<f64>, across: f64, along: f64) -> Matrix3<f64> {
    Matrix3::identity() * across + u * u.transpose() * (along - across)
}

/// Wraps a longitude in degrees into [0, 360).
pub fn wrap_lon(lon_deg: f64) -> f64 {
    let w = lon_deg.rem_euclid(360.0);
    // rem_euclid can return 360.0 for tiny negative inputs through rounding.
    if w >= 360.0 { 0.0 } else { w }
}

/// Latitude and longitude bounds of a (possibly extended) sector, degrees.
/// Longitudes may leave [0, 360) for extended sectors: `lon_lo_deg` can be negative and
/// `lon_hi_deg` above 360 (the interval wraps).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SectorBounds {
    pub lat_lo_deg: f64,
    pub lat_hi_deg: f64,
    pub lon_lo_deg: f64,
    pub lon_hi_deg: f64,
}

impl SectorBounds {
    /// Whether a direction lies inside these bounds (lower bounds inclusive, upper
    /// bounds exclusive except latitude +90).
    pub fn contains(&self, ll: LatLon) -> bool {
        let lat_ok = ll.lat_deg >= self.lat_lo_deg && (ll.lat_deg < self.lat_hi_deg || (self.lat_hi_deg >= 90.0 && ll.lat_deg <= 90.0));
        if !lat_ok {
            return false;
        }
        let width = self.lon_hi_deg - self.lon_lo_deg;
        if width >= 360.0 {
            return true;
        }
        // Offset of the longitude from the lower bound, in [0, 360).
        let off = wrap_lon(ll.lon_deg - self.lon_lo_deg);
        off < width
    }
}

/// One of the 32 navigation sectors: id = 8 * lat_bin + lon_bin, lat_bin 0 = [-90, -45)
/// ... 3 = [45, 90], lon_bin k = [45k, 45k + 45).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "u32", into = "u32")]
pub struct SectorId(u8);

impl TryFrom<u32> for SectorId {
    type Error = GeometryError;
    fn try_from(id: u32) -> Result<Self, Self::Error> {
        SectorId::new(id)
    }
}

impl From<SectorId> for u32 {
    fn from(s: SectorId) -> u32 {
        s.0 as u32
    }
}

impl std::fmt::Display for SectorId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)
    }
}

impl SectorId {
    pub fn new(id: u32) -> Result<SectorId, GeometryError> {
        if (id as usize) < SECTOR_COUNT { Ok(SectorId(id as u8)) } else { Err(GeometryError::SectorOutOfRange(id)) }
    }

    /// The sector of a direction.
    pub fn from_lat_lon(ll: LatLon) -> SectorId {
        let lat_bin = (((ll.lat_deg + 90.0) / SECTOR_WIDTH_DEG).floor() as i64).clamp(0, 3) as u8;
        let lon_bin = ((wrap_lon(ll.lon_deg) / SECTOR_WIDTH_DEG).floor() as i64).clamp(0, 7) as u8;
        SectorId(8 * lat_bin + lon_bin)
    }

    /// The sector of a body-fixed position.
    pub fn of_position(r: &Vector3<f64>) -> Result<SectorId, GeometryError> {
        Ok(LatLon::of(r)?.sector())
    }

    pub fn index(self) -> usize {
        self.0 as usize
    }
    pub fn lat_bin(self) -> u8 {
        self.0 / 8
    }
    pub fn lon_bin(self) -> u8 {
        self.0 % 8
    }

    /// All 32 sectors in id order.
    pub fn all() -> impl Iterator<Item = SectorId> {
        (0..SECTOR_COUNT as u8).map(SectorId)
    }

    /// The sector's own bounds.
    pub fn bounds(self) -> SectorBounds {
        let lat_lo = -90.0 + SECTOR_WIDTH_DEG * self.lat_bin() as f64;
        let lon_lo = SECTOR_WIDTH_DEG * self.lon_bin() as f64;
        SectorBounds { lat_lo_deg: lat_lo, lat_hi_deg: lat_lo + SECTOR_WIDTH_DEG, lon_lo_deg: lon_lo, lon_hi_deg: lon_lo + SECTOR_WIDTH_DEG }
    }

    /// The extended sector: every bound widened by 20 % of the bin width (9 deg);
    /// longitude wraps, latitude clamps to [-90, 90].
    pub fn extended_bounds(self) -> SectorBounds {
        let b = self.bounds();
        let e = SECTOR_EXTENSION * SECTOR_WIDTH_DEG;
        SectorBounds {
            lat_lo_deg: (b.lat_lo_deg - e).max(-90.0),
            lat_hi_deg: (b.lat_hi_deg + e).min(90.0),
            lon_lo_deg: b.lon_lo_deg - e,
            lon_hi_deg: b.lon_hi_deg + e,
        }
    }

    /// Centre direction of the sector.
    pub fn centre(self) -> LatLon {
        let b = self.bounds();
        LatLon { lat_deg: 0.5 * (b.lat_lo_deg + b.lat_hi_deg), lon_deg: 0.5 * (b.lon_lo_deg + b.lon_hi_deg) }
    }
}

/// Bit mask of the extended sectors (bit k = sector k) that contain a direction.
pub fn extended_sector_mask(ll: LatLon) -> u32 {
    SectorId::all().filter(|s| s.extended_bounds().contains(ll)).fold(0u32, |m, s| m | (1 << s.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The split and the matrix are each other's inverse, along and across are its
    /// eigenvalues, and equal parts give the identity's multiple to the bit (what keeps an
    /// isotropic answer's covariance the former one).
    #[test]
    fn along_and_across_a_line_of_sight_compose_and_split_back() {
        let u = Vector3::new(3.0, -5.0, 7.0).normalize();
        let m = along_across_matrix(&u, 4.0, 0.25);
        let (along, across) = along_across(&m, &u);
        assert!((along - 0.25).abs() < 1e-12 && (across - 8.0).abs() < 1e-12, "{along} {across}");
        let w = Vector3::new(7.0, 0.0, -3.0).normalize(); // across u
        assert!((m * u - u * 0.25).norm() < 1e-12 && (m * w - w * 4.0).norm() < 1e-12);
        assert_eq!(along_across_matrix(&u, 2.5, 2.5), Matrix3::identity() * 2.5);
    }
}
