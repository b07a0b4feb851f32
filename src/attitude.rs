//! Camera attitude conventions: nadir pointing, roll about the boresight and the
//! off-nadir shift of the target in the image.
//!
//! Attitudes are rotations R_BC that take camera-frame vectors into the body frame
//! (columns: camera X, Y, Z axes in B); the pose output is the same as a unit
//! quaternion q_BC. The composition used everywhere is
//! R_BC = R_nadir(r) * Rz(roll) * R_off(shift), so the same three numbers label a
//! rendered image and rebuild the attitude from network outputs (unless the attitude
//! system gives the whole attitude: `[estimator] attitude_use = "full"`).

use crate::camera::Camera;
use crate::geometry::GeometryError;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Below this |projection of body +Z on the image plane| the nadir attitude uses +X_B
/// as its "up" reference instead (within about 0.06 deg of a pole).
pub const POLE_SWITCH: f64 = 1e-3;

/// Pointing of the camera relative to nadir, as the data sets label it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct Pointing {
    /// Rotation about +Z_C away from the nadir attitude, degrees in [0, 360).
    pub roll_deg: f64,
    /// Projection of the body origin minus the image centre, pixels (dx right, dy down).
    pub shift_px: [f64; 2],
}

/// The nadir attitude at body-fixed position `r`: boresight towards the body origin,
/// image up (-Y_C) along the projection of body +Z onto the image plane (near a pole,
/// of body +X).
pub fn nadir(r: &Vector3<f64>) -> Result<Rotation3<f64>, GeometryError> {
    let n = r.norm();
    if !(n.is_finite() && n > 0.0) {
        return Err(GeometryError::DegeneratePosition([r.x, r.y, r.z]));
    }
    let z_c = -r / n;
    let mut up = Vector3::z() - z_c * z_c.z;
    if up.norm() < POLE_SWITCH {
        up = Vector3::x() - z_c * z_c.x;
    }
    let up = up.normalize();
    let y_c = -up;
    let x_c = y_c.cross(&z_c);
    Ok(Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_c, y_c, z_c])))
}

/// Rotation about the camera +Z axis by `roll_deg` (camera-to-rolled-camera).
pub fn roll_rotation(roll_deg: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians())
}

/// The off-pointing rotation R_off that makes the body origin project at the given
/// shift: R_off maps the camera-frame direction of the target to +Z. It is the
/// minimal rotation between the two, so pitch = atan(dy/f) and yaw = atan(dx/f)
/// describe it to first order.
pub fn offpoint_rotation(camera: &Camera, shift_px: [f64; 2]) -> Rotation3<f64> {
    let d = target_direction_c(camera, shift_px);
    Rotation3::rotation_between(&d, &Vector3::z()).unwrap_or_else(Rotation3::identity)
}

/// The camera-frame unit direction of the body origin seen at `shift_px` from the image
/// centre.
pub fn target_direction_c(camera: &Camera, shift_px: [f64; 2]) -> Vector3<f64> {
    Vector3::new(shift_px[0] / camera.f_px, shift_px[1] / camera.f_px, 1.0).normalize()
}

/// The body-frame unit direction from the body origin to a camera of attitude `r_bc` that
/// sees the origin at `shift_px`: the line of sight a known attitude and the target's
/// place in the image fix together, whatever the range.
pub fn line_of_sight_b(camera: &Camera, r_bc: &Rotation3<f64>, shift_px: [f64; 2]) -> Vector3<f64> {
    -(r_bc * target_direction_c(camera, shift_px))
}

/// Full attitude R_BC from position, roll and shift.
pub fn attitude(r: &Vector3<f64>, pointing: &Pointing, camera: &Camera) -> Result<Rotation3<f64>, GeometryError> {
    for (what, v) in [("roll", pointing.roll_deg), ("shift dx", pointing.shift_px[0]), ("shift dy", pointing.shift_px[1])] {
        if !v.is_finite() {
            return Err(GeometryError::NotFinite { what, value: v });
        }
    }
    Ok(nadir(r)? * roll_rotation(pointing.roll_deg) * offpoint_rotation(camera, pointing.shift_px))
}

/// Inverse of [`attitude`]: the roll and shift that label an arbitrary attitude R_BC
/// at position `r`. Returns None when the body origin is behind the camera.
pub fn pointing_of(r: &Vector3<f64>, r_bc: &Rotation3<f64>, camera: &Camera) -> Result<Option<Pointing>, GeometryError> {
    let nad = nadir(r)?;
    let target_c = r_bc.inverse() * (-r);
    if target_c.z <= 0.0 {
        return Ok(None);
    }
    let shift = [camera.f_px * target_c.x / target_c.z, camera.f_px * target_c.y / target_c.z];
    let off = offpoint_rotation(camera, shift);
    let rolled = r_bc * off.inverse();
    let r_roll = nad.inverse() * rolled;
    // r_roll is a rotation about Z: its first column is (cos, sin, 0).
    let m = r_roll.matrix();
    let roll = crate::geometry::wrap_lon(m[(1, 0)].atan2(m[(0, 0)]).to_degrees());
    Ok(Some(Pointing { roll_deg: roll, shift_px: shift }))
}

/// Pitch and yaw (degrees) of the boresight away from the target for a shift:
/// yaw = atan(dx/f) (about Y_C), pitch = atan(dy/f) (about X_C).
pub fn pitch_yaw_deg(camera: &Camera, shift_px: [f64; 2]) -> (f64, f64) {
    (camera.pixels_to_angle(shift_px[1]).to_degrees(), camera.pixels_to_angle(shift_px[0]).to_degrees())
}

/// Quaternion q_BC of an attitude.
pub fn quaternion(r_bc: &Rotation3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(r_bc)
}

/// A quaternion as the labels and messages write it, (w, x, y, z), normalised.
pub fn quaternion_wxyz(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// `q` (w, x, y, z) as an attitude where it is a unit quaternion to within `tolerance` of
/// its norm (a frame's attitude: anything else is none).
pub fn unit_quaternion(q: [f64; 4], tolerance: f64) -> Option<UnitQuaternion<f64>> {
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    (norm.is_finite() && (norm - 1.0).abs() <= tolerance).then(|| quaternion_wxyz(q))
}

/// A quaternion in the labels' and messages' order (w, x, y, z): `quaternion_wxyz`'s inverse.
pub fn wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// The attitude system's roll from north-up as ground runs simulate it (eval, replay):
/// the true roll plus a Gaussian error of `sigma_deg` (star tracker and spin-axis
/// knowledge), the same draw for the same seed and frame index, so runs repeat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RollPriorSim {
    pub sigma_deg: f64,
    pub seed: u64,
}

impl Default for RollPriorSim {
    fn default() -> Self {
        RollPriorSim { sigma_deg: 1.0, seed: 0x005E_ED0F_A771 }
    }
}

/// The simulated attitude system's camera attitude (issue "Refine": the pointing as a
/// measurement): the true R_BC turned by a small rotation of a Gaussian angle of
/// `sigma_deg` about each camera axis (star tracker and the body's rotation knowledge),
/// the same draw for the same seed and frame index, so runs repeat.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AttitudeSim {
    pub sigma_deg: f64,
    pub seed: u64,
}

impl AttitudeSim {
    /// The seed the ground tools use unless told another.
    pub const SEED: u64 = 0x0A77_17DE_5EED;

    /// The attitude q_BC (w, x, y, z, as labels and messages write it) the system gives
    /// for frame `index` of true attitude `q_bc`.
    pub fn known_q_bc(&self, q_bc: [f64; 4], index: u64) -> [f64; 4] {
        let truth = quaternion_wxyz(q_bc);
        if self.sigma_deg <= 0.0 {
            return wxyz(&truth);
        }
        let mut rng = crate::rng::SplitMix64::stream(self.seed, index);
        let e = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * self.sigma_deg.to_radians();
        wxyz(&(truth * UnitQuaternion::from_scaled_axis(e)))
    }
}

impl RollPriorSim {
    /// The prior (deg, wrapped to [0, 360)) of frame `index` whose true roll is given.
    pub fn prior_deg(&self, true_roll_deg: f64, index: u64) -> f64 {
        let err = if self.sigma_deg > 0.0 { crate::rng::SplitMix64::stream(self.seed, index).normal() * self.sigma_deg } else { 0.0 };
        crate::geometry::wrap_lon(true_roll_deg + err)
    }
}
