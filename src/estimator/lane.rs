//! The roll lane: the roll nets on a helper thread, so that on a dual-core flight computer
//! a frame's position and roll regressions run at the same time (`lanes = 2`).
//!
//! One job buffer, made at start-up, changes hands through a two-slot mailbox (a mutex
//! and a condition variable, futex-based: no allocation and no per-thread state made on
//! first use, unlike std's channels): the estimator puts the job in (centred image,
//! statistics, sectors), runs the position nets, and waits for it to come back with the
//! rolls. At most one job is in flight, and the rolls are the same bits as on one thread
//! (the same sessions run on the same input; only the thread differs).

use super::preprocess::Stats;
use super::{InputCache, Slot, SlotSpec};
use crate::nn::NnError;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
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

#[derive(Debug, Default)]
struct Mailbox {
    to_helper: Option<Box<Job>>,
    to_caller: Option<Box<Job>>,
    /// The estimator is being dropped: the helper ends.
    closed: bool,
    /// The helper has ended (or unwound): nothing will come back.
    gone: bool,
    /// Start-up outcome of the helper's sessions.
    ready: Option<Result<(), String>>,
}

#[derive(Debug, Default)]
struct Shared {
    mail: Mutex<Mailbox>,
    cv: Condvar,
}

impl Shared {
    /// The mailbox; a poisoned lock (a thread panicked holding it) still holds valid
    /// flags, so it is used as is.
    fn lock(&self) -> MutexGuard<'_, Mailbox> {
        self.mail.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn wait<'a>(&self, g: MutexGuard<'a, Mailbox>) -> MutexGuard<'a, Mailbox> {
        self.cv.wait(g).unwrap_or_else(|e| e.into_inner())
    }
}

/// Marks the helper gone when its thread ends, by return or by unwinding.
struct GoneOnDrop(Arc<Shared>);

impl Drop for GoneOnDrop {
    fn drop(&mut self) {
        self.0.lock().gone = true;
        self.0.cv.notify_all();
    }
}

/// The estimator's end of the lane.
#[derive(Debug)]
pub(super) struct Lane {
    shared: Arc<Shared>,
    /// Here between frames; with the helper while it works.
    job: Option<Box<Job>>,
    handle: Option<JoinHandle<()>>,
}

impl Lane {
    /// Starts the helper thread with sessions of the roll nets `roll` (one per sector) and
    /// waits until it has built them.
    pub(super) fn spawn(roll: Vec<SlotSpec>, source_size: usize) -> Result<Lane, String> {
        let shared = Arc::new(Shared::default());
        let n = source_size * source_size;
        let job = Box::new(Job { centred: vec![0.0; n], stats: Stats::default(), sectors: [0; 2], count: 0, rolls: [0.0; 2], fault: None });
        let sh = shared.clone();
        let handle = std::thread::Builder::new().name("bennunet-roll".into()).spawn(move || {
            let _gone = GoneOnDrop(sh.clone());
            let built: Result<Vec<Slot>, NnError> = roll.into_iter().map(SlotSpec::build).collect();
            let ok = built.as_ref().map(|_| ()).map_err(|e| e.to_string());
            sh.lock().ready = Some(ok);
            sh.cv.notify_all();
            let Ok(mut roll) = built else { return };
            let mut cache = InputCache { key: None, data: Vec::with_capacity(n) };
            loop {
                let mut job = {
                    let mut g = sh.lock();
                    loop {
                        if g.closed {
                            return;
                        }
                        if let Some(j) = g.to_helper.take() {
                            break j;
                        }
                        g = sh.wait(g);
                    }
                };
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
                sh.lock().to_caller = Some(job);
                sh.cv.notify_all();
            }
        });
        let handle = handle.map_err(|e| e.to_string())?;
        let lane = Lane { shared, job: Some(job), handle: Some(handle) };
        let mut g = lane.shared.lock();
        let ready = loop {
            if let Some(r) = g.ready.take() {
                break r;
            }
            if g.gone {
                break Err("the roll thread ended while building its nets".into());
            }
            g = lane.shared.wait(g);
        };
        drop(g);
        ready.map(|()| lane)
    }

    /// Hands sectors `sectors[..count]` to the helper; `collect` takes the rolls back.
    pub(super) fn start(&mut self, centred: &[f32], stats: &Stats, sectors: [usize; 2], count: usize) -> Result<(), LaneFault> {
        let Some(mut job) = self.job.take() else { return Err(LaneFault::Gone) };
        job.centred.copy_from_slice(centred);
        job.stats = *stats;
        job.sectors = sectors;
        job.count = count;
        let mut g = self.shared.lock();
        if g.gone {
            drop(g);
            self.job = Some(job);
            return Err(LaneFault::Gone);
        }
        g.to_helper = Some(job);
        drop(g);
        self.shared.cv.notify_all();
        Ok(())
    }

    /// Waits for the job handed over by `start` and returns its rolls (degrees).
    pub(super) fn collect(&mut self) -> Result<[f64; 2], LaneFault> {
        let mut g = self.shared.lock();
        let mut job = loop {
            if let Some(j) = g.to_caller.take() {
                break j;
            }
            if g.gone {
                return Err(LaneFault::Gone);
            }
            g = self.shared.wait(g);
        };
        drop(g);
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
        self.shared.lock().closed = true;
        self.shared.cv.notify_all();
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
