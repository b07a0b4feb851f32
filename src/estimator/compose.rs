//! Stage 5's pure part: one pose from the top-1 sector's regressor answer and, on a border
//! frame, the runner-up's (docs/estimator.md "Border frames").

use crate::geometry::{LatLon, SectorId};
use nalgebra::Vector3;

/// A blend shorter than this fraction of the weighted mean range of its two answers
/// (answers more than ~90 deg apart at equal weights, cos 45 deg) is not taken.
const BLEND_MIN_RANGE_RATIO: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// One sector's regressor answer: (position in B, roll deg), its sector, its probability.
pub(super) type SectorAnswer = ((Vector3<f64>, f64), usize, f32);

/// The pose from the top-1 sector's answer and, on a border frame, the runner-up's:
/// (position, roll deg, confidence, blended). A position must lie in the extended sector
/// of the net that produced it; two consistent answers blend with probability weights
/// (roll as a circular mean) when the blend itself lies in either extended sector and
/// is not pulled into the body.
pub(super) fn compose(top: SectorAnswer, second: Option<SectorAnswer>) -> (Vector3<f64>, f64, f32, bool) {
    // Sector k's extended bounds alone (not every sector's, as extended_sector_mask would).
    let inside = |c: &(Vector3<f64>, f64), k: usize| match (LatLon::of(&c.0), SectorId::new(k as u32)) {
        (Ok(ll), Ok(s)) => s.extended_bounds().contains(ll),
        _ => false,
    };
    let (ca, a, pa) = top;
    let Some((cb, b, pb)) = second else {
        return (ca.0, ca.1, if inside(&ca, a) { pa } else { pa * 0.5 }, false);
    };
    match (inside(&ca, a), inside(&cb, b)) {
        (true, true) => {
            let (wa, wb) = (pa as f64 / (pa + pb) as f64, pb as f64 / (pa + pb) as f64);
            let (ra, rb) = (ca.1.to_radians(), cb.1.to_radians());
            let roll = (wa * ra.sin() + wb * rb.sin()).atan2(wa * ra.cos() + wb * rb.cos()).to_degrees();
            let blend = (ca.0 * wa + cb.0 * wb, roll);
            // Two far-apart sectors (the classifier torn between two sides of the body)
            // average to a point that neither sector admits, or (near-antipodal answers)
            // to one deep inside the body: the top-1 alone is then the better answer.
            let shrink = blend.0.norm() / (wa * ca.0.norm() + wb * cb.0.norm());
            let ok = (inside(&blend, a) || inside(&blend, b)) && shrink >= BLEND_MIN_RANGE_RATIO;
            if ok { (blend.0, blend.1, pa + pb, true) } else { (ca.0, ca.1, pa, false) }
        }
        (true, false) => (ca.0, ca.1, pa, false),
        (false, true) => (cb.0, cb.1, pb, false),
        (false, false) => (ca.0, ca.1, pa * 0.5, false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A position at the centre of `sector` (10 km from the body origin), pushed `dlon`
    /// degrees east.
    fn at(sector: u32, dlon: f64) -> Vector3<f64> {
        let c = SectorId::new(sector).unwrap().centre();
        LatLon { lat_deg: c.lat_deg, lon_deg: c.lon_deg + dlon }.at_range(10_000.0)
    }

    #[test]
    fn neighbours_on_their_border_blend_with_probability_weights() {
        // Sectors 12 and 13 share the longitude 225 deg border (centres 202.5, 247.5).
        let (pa, pb) = (0.5f32, 0.25f32);
        let (a, b) = (at(12, 20.0), at(13, -20.0));
        let (pos, roll, conf, blended) = compose(((a, 350.0), 12, pa), Some(((b, 20.0), 13, pb)));
        assert!(blended);
        let want = (a * 2.0 + b) / 3.0;
        assert!((pos - want).norm() < 1e-6, "{pos} vs {want}");
        assert_eq!(conf, 0.75);
        // The circular mean of 350 and 20 weighted 2:1 lies between them, across 0.
        let r = crate::geometry::wrap_lon(roll);
        assert!(!(20.0..=350.0).contains(&r), "roll {r}");
    }

    #[test]
    fn far_apart_sectors_do_not_blend() {
        // Sector 25 (67.5 N, 67.5 E) and sector 1 (67.5 S, 67.5 E): each answer lies in its
        // own sector, their mean on the equator in neither.
        let (a, b) = (at(25, 0.0), at(1, 0.0));
        let (pos, roll, conf, blended) = compose(((a, 10.0), 25, 0.3), Some(((b, 200.0), 1, 0.3)));
        assert!(!blended);
        assert_eq!((pos, roll, conf), (a, 10.0, 0.3));
        // Sector 5 (67.5 S, 247.5 E) is sector 25's antipode: the mean keeps sector 25's
        // direction but lies deep inside the body (a tenth of the range).
        let b = at(5, 0.0);
        let (pos, _, conf, blended) = compose(((a, 10.0), 25, 0.3), Some(((b, 200.0), 5, 0.25)));
        assert!(!blended);
        assert_eq!((pos, conf), (a, 0.3));
    }

    #[test]
    fn an_answer_outside_its_own_sector_yields_to_the_other_or_halves_the_confidence() {
        let (a_out, b_in) = (at(20, 0.0), at(13, 0.0)); // sector 12's net answering sector 20
        let (pos, _, conf, blended) = compose(((a_out, 0.0), 12, 0.4), Some(((b_in, 0.0), 13, 0.35)));
        assert_eq!((pos, conf, blended), (b_in, 0.35, false));
        let (pos, _, conf, _) = compose(((a_out, 0.0), 12, 0.4), None);
        assert_eq!((pos, conf), (a_out, 0.2));
        let (pos, _, conf, _) = compose(((a_out, 0.0), 12, 0.4), Some(((at(0, 0.0), 0.0), 13, 0.35)));
        assert_eq!((pos, conf), (a_out, 0.2));
    }
}
