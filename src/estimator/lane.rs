//! The roll lane: the roll nets on a helper thread, so that on a dual-core flight computer
//! a frame's position and roll regressions run at the same time (`lanes = 2`).
//!
//! One job buffer, made at start-up, changes hands over two bounded channels of capacity
//! one: the estimator fills it (centred image, statistics, sectors) and sends it, runs the
//! position nets, and takes it back with the rolls. Nothing is allocated or locked per
//! frame, at most one job is in flight, and the rolls are the same bits as on one thread
//! (the same sessions run on the same input; only the thread differs).

use super::preprocess::Stats;
use super::{InputCache, Slot, SlotSpec};
use crate::nn::NnError;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

/// Why the lane gave no roll.
#[derive(Debug)]
pub(super) enum LaneFault {
    /// A roll net's run failed (the error names its file).
    Net(NnError),
    /// The helper thread is gone (it cannot come back; the frame gets an inference fault).
    Gone,
}

/// What travels: the input of a frame's roll nets and, on the way back, their outputs.
#[derive(Debug)]
struct Job {
    centred: Vec<f32>,
    stats: Stats,
    sectors: [usize; 2],
    count: usize,
    rolls: [f64; 2],
    fault: Option<NnError>,
}

/// The estimator's end of the lane.
#[derive(Debug)]
pub(super) struct Lane {
    to: Option<SyncSender<Box<Job>>>,
    from: Receiver<Box<Job>>,
    /// Here between frames; with the helper while it works.
    job: Option<Box<Job>>,
    handle: Option<JoinHandle<()>>,
}

impl Lane {
    /// Starts the helper thread with sessions of the roll nets `roll` (one per sector) and
    /// waits until it has built them.
    pub(super) fn spawn(roll: Vec<SlotSpec>, source_size: usize) -> Result<Lane, String> {
        let (ready_tx, ready) = sync_channel::<Result<(), NnError>>(1);
        let (to, jobs) = sync_channel::<Box<Job>>(1);
        let (done, from) = sync_channel::<Box<Job>>(1);
        let n = source_size * source_size;
        let job = Box::new(Job { centred: vec![0.0; n], stats: Stats::default(), sectors: [0; 2], count: 0, rolls: [0.0; 2], fault: None });
        let handle = std::thread::Builder::new().name("bennunet-roll".into()).spawn(move || {
            let built: Result<Vec<Slot>, NnError> = roll.into_iter().map(SlotSpec::build).collect();
            let mut roll = match built {
                Ok(r) => {
                    let _ = ready_tx.send(Ok(()));
                    r
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            let mut cache = InputCache { key: None, data: Vec::with_capacity(n) };
            while let Ok(mut job) = jobs.recv() {
                cache.key = None;
                job.fault = None;
                for i in 0..job.count.min(2) {
                    let k = job.sectors[i];
                    match roll.get_mut(k) {
                        Some(r) => match roll_deg(r, &job.centred, source_size, &job.stats, &mut cache) {
                            Ok(deg) => job.rolls[i] = deg,
                            Err(e) => {
                                job.fault = Some(e);
                                break;
                            }
                        },
                        // Sectors come from top2 over SECTOR_COUNT nets: cannot happen.
                        None => job.rolls[i] = f64::NAN,
                    }
                }
                if done.send(job).is_err() {
                    break;
                }
            }
        });
        let handle = handle.map_err(|e| e.to_string())?;
        match ready.recv() {
            Ok(Ok(())) => Ok(Lane { to: Some(to), from, job: Some(job), handle: Some(handle) }),
            Ok(Err(e)) => Err(e.to_string()),
            Err(_) => Err("the roll thread ended while building its nets".into()),
        }
    }

    /// Hands sectors `sectors[..count]` to the helper; `collect` takes the rolls back.
    pub(super) fn start(&mut self, centred: &[f32], stats: &Stats, sectors: [usize; 2], count: usize) -> Result<(), LaneFault> {
        let (Some(mut job), Some(to)) = (self.job.take(), self.to.as_ref()) else { return Err(LaneFault::Gone) };
        job.centred.copy_from_slice(centred);
        job.stats = *stats;
        job.sectors = sectors;
        job.count = count;
        to.send(job).map_err(|_| LaneFault::Gone)
    }

    /// Waits for the job handed over by `start` and returns its rolls (degrees).
    pub(super) fn collect(&mut self) -> Result<[f64; 2], LaneFault> {
        let mut job = self.from.recv().map_err(|_| LaneFault::Gone)?;
        let out = job.rolls;
        let fault = job.fault.take();
        self.job = Some(job);
        match fault {
            Some(e) => Err(LaneFault::Net(e)),
            None => Ok(out),
        }
    }
}

impl Drop for Lane {
    fn drop(&mut self) {
        // Closing the job channel ends the helper's loop.
        self.to = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Roll (deg) of a roll net on the centred image: atan2 of its (sin, cos) outputs.
pub(super) fn roll_deg(r: &mut Slot, centred: &[f32], s: usize, st: &Stats, cache: &mut InputCache) -> Result<f64, NnError> {
    r.feed_centred(centred, s, st, cache)?;
    let (sin, cos) = (r.output().first().copied().unwrap_or(0.0), r.output().get(1).copied().unwrap_or(1.0));
    Ok((sin as f64).atan2(cos as f64).to_degrees())
}
