//! Photometric model of dark rubble-pile regolith.
//!
//! Reflectance relative to the normal albedo (I/F divided by A at i = e = alpha = 0):
//!
//!   r = (A / A_mean) * f(alpha) * [ 2 L(alpha) mu0 / (mu0 + mu) + (1 - L(alpha)) mu0 ]
//!
//! the McEwen (1991) lunar-Lambert law, with L(alpha) = 1 + a1 alpha + a2 alpha^2 +
//! a3 alpha^3 (alpha in degrees, clamped to [0, 1]) and the disk-integrated phase
//! function f(alpha) = 10^(-0.4 beta alpha), beta the phase slope in mag/deg
//! (Bennu: 0.040 mag/deg, Hergenrother et al. 2019). L = 1 everywhere is pure
//! Lommel-Seeliger, L = 0 pure Lambert.

use serde::{Deserialize, Serialize};

/// Photometric parameters (config key `[photometry]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Photometry {
    pub model: PhotometricModel,
    /// McEwen's L(alpha) polynomial coefficients a1, a2, a3 (alpha in degrees).
    pub limb_darkening_poly: [f64; 3],
    /// Linear phase slope beta of f(alpha), magnitudes per degree.
    pub phase_slope_mag_per_deg: f64,
}

/// Which reflectance law to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PhotometricModel {
    LunarLambert,
    LommelSeeliger,
    Lambert,
}

impl Default for Photometry {
    fn default() -> Self {
        Photometry {
            model: PhotometricModel::LunarLambert,
            // McEwen (1991), lunar values; fits low-albedo regolith in general.
            limb_darkening_poly: [-0.019, 2.42e-4, -1.46e-6],
            phase_slope_mag_per_deg: 0.040,
        }
    }
}

impl Photometry {
    /// L(alpha) in [0, 1].
    pub fn l(&self, phase_deg: f64) -> f64 {
        match self.model {
            PhotometricModel::LommelSeeliger => 1.0,
            PhotometricModel::Lambert => 0.0,
            PhotometricModel::LunarLambert => {
                let [a1, a2, a3] = self.limb_darkening_poly;
                let a = phase_deg;
                (1.0 + a1 * a + a2 * a * a + a3 * a * a * a).clamp(0.0, 1.0)
            }
        }
    }

    /// Phase function f(alpha), 1 at zero phase.
    pub fn phase_function(&self, phase_deg: f64) -> f64 {
        10f64.powf(-0.4 * self.phase_slope_mag_per_deg * phase_deg)
    }

    /// Reflectance relative to the normal albedo, for the mean albedo.
    pub fn reflectance(&self, mu0: f64, mu: f64, phase_deg: f64) -> f64 {
        if mu0 <= 0.0 || mu <= 0.0 {
            return 0.0;
        }
        let l = self.l(phase_deg);
        self.phase_function(phase_deg) * (2.0 * l * mu0 / (mu0 + mu) + (1.0 - l) * mu0)
    }

    /// A lookup table over cos(alpha) for the renderer's inner loop.
    pub fn table(&self) -> PhaseTable {
        let n = PhaseTable::SIZE;
        let mut ls = Vec::with_capacity(n + 1);
        let mut lam = Vec::with_capacity(n + 1);
        for k in 0..=n {
            let cos_a = -1.0 + 2.0 * k as f64 / n as f64;
            let a = cos_a.clamp(-1.0, 1.0).acos().to_degrees();
            let f = self.phase_function(a);
            let l = self.l(a);
            ls.push((f * 2.0 * l) as f32);
            lam.push((f * (1.0 - l)) as f32);
        }
        PhaseTable { ls, lam }
    }
}

/// f(alpha) 2 L(alpha) and f(alpha) (1 - L(alpha)) tabulated over cos(alpha) in [-1, 1].
#[derive(Debug, Clone)]
pub struct PhaseTable {
    ls: Vec<f32>,
    lam: Vec<f32>,
}

impl PhaseTable {
    pub const SIZE: usize = 2048;

    /// Reflectance for the mean albedo (linear interpolation in the table).
    #[inline]
    pub fn reflectance(&self, mu0: f32, mu: f32, cos_alpha: f32) -> f32 {
        let x = (cos_alpha.clamp(-1.0, 1.0) + 1.0) * 0.5 * Self::SIZE as f32;
        let i = (x as usize).min(Self::SIZE - 1);
        let t = x - i as f32;
        let ls = self.ls[i] + (self.ls[i + 1] - self.ls[i]) * t;
        let lam = self.lam[i] + (self.lam[i + 1] - self.lam[i]) * t;
        ls * mu0 / (mu0 + mu) + lam * mu0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laws_reduce_to_their_limits() {
        let p = Photometry::default();
        // Normal albedo: i = e = alpha = 0 gives 1.
        assert!((p.reflectance(1.0, 1.0, 0.0) - 1.0).abs() < 1e-12);
        // Bennu's phase slope: 0.04 mag/deg -> 0.4 mag, a factor 10^(-0.16), at 10 deg.
        assert!((p.phase_function(10.0) - 10f64.powf(-0.16)).abs() < 1e-12);
        let lam = Photometry { model: PhotometricModel::Lambert, ..p.clone() };
        assert!((lam.reflectance(0.5, 0.9, 0.0) - 0.5).abs() < 1e-12);
        let ls = Photometry { model: PhotometricModel::LommelSeeliger, ..p.clone() };
        assert!((ls.reflectance(0.5, 0.5, 0.0) - 1.0).abs() < 1e-12);
        assert_eq!(p.reflectance(-0.1, 0.5, 10.0), 0.0);
        // The table agrees with the direct formula.
        let t = p.table();
        for (mu0, mu, a) in [(0.9f64, 0.8f64, 5.0f64), (0.3, 0.95, 40.0), (0.7, 0.2, 100.0)] {
            let direct = p.reflectance(mu0, mu, a);
            let tab = t.reflectance(mu0 as f32, mu as f32, a.to_radians().cos() as f32) as f64;
            assert!((direct - tab).abs() < 2e-3 * direct.max(0.01), "{mu0} {mu} {a}: {direct} vs {tab}");
        }
    }
}
