//! The spacecraft's motion about the body, in one place for the trajectory data sets
//! (truth) and the navigation filter (its model): two-body gravity of a point mass in an
//! inertial frame, and the body's uniform rotation about its +Z axis.
//!
//! The inertial frame is the body frame frozen at the epoch t = 0, so
//! `r_B(t) = Rz(-w t) r_I(t)` and `v_B = Rz(-w t) (v_I - w x r_I)`: a point at rest in
//! the inertial frame drifts westward in the body frame once per rotation period.
//! No allocation; every function is pure.

use nalgebra::{Matrix3, Matrix6, Rotation3, Vector3, Vector6};

/// Gravity and rotation of the body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamics {
    /// GM, m^3/s^2.
    pub gm_m3_s2: f64,
    /// Sidereal rotation rate about the body's +Z axis, rad/s.
    pub spin_rad_s: f64,
}

/// Position (m) and velocity (m/s), one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    pub r: Vector3<f64>,
    pub v: Vector3<f64>,
}

impl State {
    pub fn as_vector(&self) -> Vector6<f64> {
        Vector6::new(self.r.x, self.r.y, self.r.z, self.v.x, self.v.y, self.v.z)
    }
    pub fn of_vector(x: &Vector6<f64>) -> State {
        State { r: Vector3::new(x[0], x[1], x[2]), v: Vector3::new(x[3], x[4], x[5]) }
    }
}

impl Dynamics {
    /// From GM and the rotation period in hours.
    pub fn new(gm_m3_s2: f64, rotation_period_h: f64) -> Dynamics {
        Dynamics { gm_m3_s2, spin_rad_s: std::f64::consts::TAU / (rotation_period_h * 3600.0) }
    }

    /// Point-mass acceleration at inertial position `r`.
    pub fn accel(&self, r: &Vector3<f64>) -> Vector3<f64> {
        let d = r.norm();
        if d <= 0.0 { Vector3::zeros() } else { -self.gm_m3_s2 / (d * d * d) * r }
    }

    /// d accel / d r (the gravity gradient) at `r`.
    pub fn gradient(&self, r: &Vector3<f64>) -> Matrix3<f64> {
        let d = r.norm();
        if d <= 0.0 {
            return Matrix3::zeros();
        }
        let d3 = d * d * d;
        self.gm_m3_s2 / d3 * (3.0 / (d * d) * r * r.transpose() - Matrix3::identity())
    }

    /// Speed of a circular orbit at distance `d` (m).
    pub fn circular_speed(&self, d: f64) -> f64 {
        (self.gm_m3_s2 / d).sqrt()
    }

    fn deriv(&self, s: &State) -> State {
        State { r: s.v, v: self.accel(&s.r) }
    }

    /// One classical Runge-Kutta step of `dt` seconds (inertial frame).
    pub fn rk4(&self, s: &State, dt: f64) -> State {
        let add = |a: &State, k: &State, h: f64| State { r: a.r + k.r * h, v: a.v + k.v * h };
        let k1 = self.deriv(s);
        let k2 = self.deriv(&add(s, &k1, dt / 2.0));
        let k3 = self.deriv(&add(s, &k2, dt / 2.0));
        let k4 = self.deriv(&add(s, &k3, dt));
        State { r: s.r + (k1.r + 2.0 * k2.r + 2.0 * k3.r + k4.r) * (dt / 6.0), v: s.v + (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v) * (dt / 6.0) }
    }

    /// The state `dt` seconds later (negative: earlier), in equal RK4 steps of at most
    /// `max_step_s`, and the state-transition matrix of the linearised motion over the
    /// same steps (each step's `exp(F h)` to second order, F at the step's start).
    pub fn propagate(&self, s: &State, dt: f64, max_step_s: f64) -> (State, Matrix6<f64>) {
        let n = (dt.abs() / max_step_s.max(1e-3)).ceil().clamp(1.0, 1e6) as usize;
        let h = dt / n as f64;
        let mut cur = *s;
        let mut phi = Matrix6::identity();
        for _ in 0..n {
            let mut f = Matrix6::zeros();
            f.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
            f.fixed_view_mut::<3, 3>(3, 0).copy_from(&self.gradient(&cur.r));
            let step = Matrix6::identity() + f * h + f * f * (h * h / 2.0);
            phi = step * phi;
            cur = self.rk4(&cur, h);
        }
        (cur, phi)
    }

    /// The rotation taking inertial vectors to body-frame vectors at time `t_s`.
    pub fn body_from_inertial(&self, t_s: f64) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), -self.spin_rad_s * t_s)
    }

    /// An inertial state seen in the body frame at `t_s` (velocity relative to the
    /// rotating surface).
    pub fn to_body(&self, s: &State, t_s: f64) -> State {
        let rot = self.body_from_inertial(t_s);
        let w = Vector3::new(0.0, 0.0, self.spin_rad_s);
        State { r: rot * s.r, v: rot * (s.v - w.cross(&s.r)) }
    }

    /// The inverse of [`Dynamics::to_body`].
    pub fn to_inertial(&self, s: &State, t_s: f64) -> State {
        let rot = self.body_from_inertial(t_s).inverse();
        let w = Vector3::new(0.0, 0.0, self.spin_rad_s);
        let r = rot * s.r;
        State { r, v: rot * s.v + w.cross(&r) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bennu() -> Dynamics {
        Dynamics::new(4.892, 4.296)
    }

    #[test]
    fn a_circular_orbit_keeps_its_radius_and_energy() {
        let d = bennu();
        let r0 = 2000.0;
        let s = State { r: Vector3::new(r0, 0.0, 0.0), v: Vector3::new(0.0, d.circular_speed(r0), 0.0) };
        let period = std::f64::consts::TAU * (r0.powi(3) / d.gm_m3_s2).sqrt();
        let (end, _) = d.propagate(&s, period, 60.0);
        // After one period it is back where it started (closed Kepler orbit).
        assert!((end.r - s.r).norm() < 1e-3 * r0, "{:?}", end.r);
        let energy = |s: &State| s.v.norm_squared() / 2.0 - d.gm_m3_s2 / s.r.norm();
        assert!((energy(&end) - energy(&s)).abs() < 1e-9 * energy(&s).abs().max(1e-12) + 1e-12);
    }

    #[test]
    fn the_transition_matrix_matches_finite_differences() {
        let d = bennu();
        let s = State { r: Vector3::new(900.0, -300.0, 200.0), v: Vector3::new(0.01, 0.03, -0.02) };
        let (_, phi) = d.propagate(&s, 600.0, 60.0);
        for k in 0..6 {
            let eps = if k < 3 { 1.0 } else { 1e-3 };
            let mut x = s.as_vector();
            x[k] += eps;
            let (a, _) = d.propagate(&State::of_vector(&x), 600.0, 60.0);
            x[k] -= 2.0 * eps;
            let (b, _) = d.propagate(&State::of_vector(&x), 600.0, 60.0);
            let col = (a.as_vector() - b.as_vector()) / (2.0 * eps);
            let err = (col - phi.column(k)).norm() / col.norm();
            assert!(err < 1e-3, "column {k}: relative error {err}");
        }
    }

    #[test]
    fn body_and_inertial_frames_round_trip_and_rotate_once_a_period() {
        let d = bennu();
        let s = State { r: Vector3::new(1000.0, 200.0, 50.0), v: Vector3::new(0.1, -0.2, 0.05) };
        let t = 1234.5;
        let back = d.to_inertial(&d.to_body(&s, t), t);
        assert!((back.r - s.r).norm() < 1e-9 && (back.v - s.v).norm() < 1e-12);
        // A point at rest inertially: after a full period it is where it was in the body frame.
        let rest = State { r: s.r, v: Vector3::zeros() };
        let p = 4.296 * 3600.0;
        assert!((d.to_body(&rest, p).r - s.r).norm() < 1e-6);
        // ... and at a quarter period it has moved 90 deg westward (about -Z).
        let q = d.to_body(&rest, p / 4.0).r;
        assert!((q - Vector3::new(200.0, -1000.0, 50.0)).norm() < 1e-6, "{q:?}");
    }
}
