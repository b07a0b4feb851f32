//! Stage 4: the chosen sector's per-sector regressors (position, and roll unless the roll
//! is the prior) on the centred frame, both sectors' on a border frame. With two lanes a
//! helper thread runs one role's nets beside the other's (`lane`): the roll nets beside
//! the position nets, or, with the roll from the prior, a border frame's second position
//! net beside the first. The answers are the same bits on one thread or two.

mod lane;

use super::config::{EstimatorError, Precision};
use super::preprocess::Stats;
use super::slot::{InputCache, RunError, Slot, SlotSpec};
use crate::bundle::{Bundle, BundleError, Role};
use crate::geometry::SECTOR_COUNT;
use lane::Lane;
use nalgebra::Vector3;

/// Which regressors run where, beside the position nets on the caller's thread.
#[derive(Debug)]
enum Work {
    /// Every net on the caller's thread: the roll nets, or none when the roll is the prior.
    Here(Option<Vec<Slot>>),
    /// The roll nets on the lane.
    RollLane(Lane),
    /// No roll nets (the roll is the prior); a border frame's second position net on the
    /// lane (its own sessions of the position nets).
    PositionLane(Lane),
}

/// The per-sector regressors and the thread they run on.
#[derive(Debug)]
pub(super) struct RegressStage {
    position: Vec<Slot>,
    work: Work,
}

impl RegressStage {
    /// Every sector's position net, and its roll net unless `roll_from_prior`; `lanes`
    /// (1 or 2) threads.
    pub(super) fn new(
        bundle: &Bundle,
        precision: Precision,
        roll_from_prior: bool,
        lanes: u8,
        source_size: usize,
    ) -> Result<RegressStage, EstimatorError> {
        let need = |role: Role, s: u32| {
            bundle
                .net(role, Some(s))
                .ok_or(BundleError::Incomplete { path: bundle.dir.join("manifest.toml"), message: format!("no {role:?} net for sector {s}") })
        };
        let mut position = Vec::with_capacity(SECTOR_COUNT);
        let mut roll = Vec::with_capacity(SECTOR_COUNT);
        for s in 0..SECTOR_COUNT as u32 {
            position.push(Slot::load(bundle, need(Role::Position, s)?, precision)?);
            // Bundle::load has checked that every sector has its roll net; build it only
            // when it runs.
            if !roll_from_prior {
                roll.push(Slot::load(bundle, need(Role::Roll, s)?, precision)?);
            }
        }
        let lane = |nets: &[Slot]| {
            Lane::spawn(nets.iter().map(SlotSpec::of).collect(), source_size)
                .map_err(|e| EstimatorError::Config { key: "lanes", message: format!("cannot start the lane thread: {e}; set lanes = 1") })
        };
        let work = match (lanes, roll_from_prior) {
            (1, true) => Work::Here(None),
            (1, false) => Work::Here(Some(roll)),
            (_, true) => Work::PositionLane(lane(&position)?),
            (_, false) => Work::RollLane(lane(&roll)?),
        };
        Ok(RegressStage { position, work })
    }

    /// Position (m, B) and roll (deg; 0 when the roll is the prior alone) of the
    /// regressors of `sectors[..count]` on the centred frame. A lane runs its nets on the
    /// inputs the cache has made for this thread's nets, while these run.
    pub(super) fn run(
        &mut self,
        sectors: [usize; 2],
        count: usize,
        centred: &[u8],
        s: usize,
        st: &Stats,
        cache: &mut InputCache,
    ) -> Result<[(Vector3<f64>, f64); 2], RunError> {
        let count = count.min(2);
        // Which of `sectors[..count]` run here (the position nets) and on the lane.
        let (here, lane_job) = match &self.work {
            Work::Here(_) => (count, None),
            Work::RollLane(_) => (count, Some((sectors, count))),
            Work::PositionLane(_) if count == 2 => (1, Some(([sectors[1], 0], 1))),
            Work::PositionLane(_) => (count, None),
        };
        if let (Some((job_sectors, job_count)), Work::RollLane(lane) | Work::PositionLane(lane)) = (lane_job, &mut self.work) {
            lane.start(job_sectors, job_count, |io, buf| {
                buf.clear();
                buf.extend_from_slice(cache.get(centred, s, io.input_size, io.norm, st));
            })?;
        }
        let mut out = [(Vector3::zeros(), 0.0); 2];
        let mut ran = Ok(());
        for i in 0..here {
            let p = &mut self.position[sectors[i]];
            if let Err(e) = p.feed_centred(centred, s, st, cache) {
                ran = Err(e);
                break;
            }
            out[i].0 = p.io.position(p.output());
        }
        match &mut self.work {
            Work::RollLane(lane) => {
                // The job comes back before any error returns: its buffers are the lane's.
                let raw = lane.collect()?;
                ran?;
                for i in 0..count {
                    out[i].1 = lane::roll_deg(&raw[i]);
                }
            }
            Work::PositionLane(lane) => {
                let raw = if here < count { Some(lane.collect()?) } else { None };
                ran?;
                if let Some(raw) = raw {
                    out[1].0 = self.position[sectors[1]].io.position(&raw[0]);
                }
            }
            Work::Here(Some(roll)) => {
                ran?;
                for i in 0..count {
                    let r = &mut roll[sectors[i]];
                    r.feed_centred(centred, s, st, cache)?;
                    out[i].1 = lane::roll_deg(r.output());
                }
            }
            Work::Here(None) => ran?,
        }
        Ok(out)
    }

    /// How many nets run in flight (the lane's copies of the position nets not counted
    /// twice).
    pub(super) fn net_count(&self) -> usize {
        let roll = match &self.work {
            Work::Here(Some(r)) => r.len(),
            Work::RollLane(lane) => lane.nets(),
            Work::Here(None) | Work::PositionLane(_) => 0,
        };
        self.position.len() + roll
    }

    /// Whether the reported roll is the frame's prior alone (the roll nets do not run).
    pub(super) fn roll_from_prior(&self) -> bool {
        matches!(self.work, Work::Here(None) | Work::PositionLane(_))
    }
}

#[cfg(all(test, feature = "ground"))]
mod tests {
    use super::*;
    use crate::estimator::{preprocess, testing};

    /// One and two threads give the same bits, for one sector and for a border pair, and
    /// a border pair's answers are each sector's own answer.
    #[test]
    fn the_regress_stage_gives_the_same_bits_on_one_or_two_lanes() {
        let b = testing::bundle();
        let s = b.nets[0].source_size as usize;
        let frames = testing::sample(6, s);
        for roll_from_prior in [true, false] {
            let mut one = RegressStage::new(&b, Precision::Int8, roll_from_prior, 1, s).unwrap();
            let mut two = RegressStage::new(&b, Precision::Int8, roll_from_prior, 2, s).unwrap();
            assert_eq!(one.roll_from_prior(), roll_from_prior);
            assert_eq!(one.net_count(), if roll_from_prior { SECTOR_COUNT } else { 2 * SECTOR_COUNT });
            for (row, src) in &frames {
                let st = preprocess::stats(src);
                let (a, c) = (row.sector as usize, (row.sector as usize + 1) % SECTOR_COUNT);
                let mut cache = InputCache::new(s);
                let pair1 = one.run([a, c], 2, src, s, &st, &mut cache).unwrap();
                let mut cache = InputCache::new(s);
                let pair2 = two.run([a, c], 2, src, s, &st, &mut cache).unwrap();
                let bits = |p: &[(Vector3<f64>, f64); 2]| {
                    p.iter().flat_map(|(v, r)| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits(), r.to_bits()]).collect::<Vec<_>>()
                };
                assert_eq!(bits(&pair1), bits(&pair2));
                let mut cache = InputCache::new(s);
                let single = two.run([c, a], 1, src, s, &st, &mut cache).unwrap();
                assert_eq!(bits(&[single[0], single[0]])[..4], bits(&pair1)[4..], "the runner-up alone gives its border answer");
                // A position regressor answers a camera position at a MapCam range.
                let r = pair1[0].0.norm();
                assert!((1_000.0..60_000.0).contains(&r), "range {r} m");
                if roll_from_prior {
                    assert_eq!((pair1[0].1, pair1[1].1), (0.0, 0.0), "no roll nets run");
                }
            }
        }
    }
}
