//! The lane: one role's per-sector regressors on a helper thread, so that on a dual-core
//! flight computer two regressions of a frame run at the same time (`lanes = 2`): the
//! roll nets beside the position nets, or, when the roll comes from the prior, a border
//! frame's second position net beside the first.
//!
//! One job buffer, made at start-up, changes hands through a two-slot mailbox (a mutex
//! and a condition variable, futex-based: no allocation and no per-thread state made on
//! first use, unlike std's channels): the estimator puts the job in (the nets' inputs,
//! which it has already prepared for its own nets, and the sectors), runs its own nets,
//! and waits for the job to come back with the outputs. At most one job is in flight, and
//! the outputs are the same bits as on one thread (the same sessions run on the same
//! input; only the thread differs).

use super::super::slot::{Io, RunError, Slot, SlotSpec};
use crate::nn::NnError;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

/// Raw outputs kept per net (position 3, roll 2).
pub(super) const OUTPUTS: usize = 3;

/// What travels: the inputs of a frame's lane nets and, on the way back, their raw outputs.
#[derive(Debug)]
struct Job {
    /// One per sector, each with capacity source_size^2 (made at start-up).
    inputs: [Vec<f32>; 2],
    sectors: [usize; 2],
    count: usize,
    /// The first OUTPUTS outputs of each net (NaN where a net has fewer).
    outputs: [[f32; OUTPUTS]; 2],
    /// A net's run failed.
    failed: bool,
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
    /// How each sector's net is fed (the helper holds the sessions).
    io: Vec<Io>,
    /// Here between frames; with the helper while it works.
    job: Option<Box<Job>>,
    handle: Option<JoinHandle<()>>,
}

impl Lane {
    /// Starts the helper thread with sessions of `nets` (one per sector) and waits until
    /// it has built them.
    pub(super) fn spawn(nets: Vec<SlotSpec>, source_size: usize) -> Result<Lane, String> {
        let shared = Arc::new(Shared::default());
        let n = source_size * source_size;
        let job = Box::new(Job {
            inputs: [Vec::with_capacity(n), Vec::with_capacity(n)],
            sectors: [0; 2],
            count: 0,
            outputs: [[f32::NAN; OUTPUTS]; 2],
            failed: false,
        });
        let io = nets.iter().map(|r| r.io).collect();
        let sh = shared.clone();
        let handle = std::thread::Builder::new().name("bennunet-lane".into()).spawn(move || {
            let _gone = GoneOnDrop(sh.clone());
            let built: Result<Vec<Slot>, NnError> = nets.into_iter().map(SlotSpec::build).collect();
            let ok = built.as_ref().map(|_| ()).map_err(|e| e.to_string());
            sh.lock().ready = Some(ok);
            sh.cv.notify_all();
            let Ok(mut nets) = built else { return };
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
                job.failed = false;
                for i in 0..job.count.min(2) {
                    job.outputs[i] = [f32::NAN; OUTPUTS];
                    match nets.get_mut(job.sectors[i]) {
                        Some(r) => match r.run_on(&job.inputs[i]) {
                            Ok(()) => {
                                for (o, &v) in job.outputs[i].iter_mut().zip(r.output()) {
                                    *o = v;
                                }
                            }
                            Err(_) => {
                                job.failed = true;
                                break;
                            }
                        },
                        // Sectors come from top2 over SECTOR_COUNT nets: cannot happen
                        // (and NaN outputs become a non-finite fault).
                        None => {}
                    }
                }
                sh.lock().to_caller = Some(job);
                sh.cv.notify_all();
            }
        });
        let handle = handle.map_err(|e| e.to_string())?;
        let lane = Lane { shared, io, job: Some(job), handle: Some(handle) };
        let mut g = lane.shared.lock();
        let ready = loop {
            if let Some(r) = g.ready.take() {
                break r;
            }
            if g.gone {
                break Err("the lane thread ended while building its nets".into());
            }
            g = lane.shared.wait(g);
        };
        drop(g);
        ready.map(|()| lane)
    }

    /// How many nets the helper holds (one per sector).
    pub(super) fn nets(&self) -> usize {
        self.io.len()
    }

    /// Hands sectors `sectors[..count]` to the helper, `fill` writing each one's net input
    /// (given how that net is fed) into the job; `collect` takes the outputs back.
    pub(super) fn start(&mut self, sectors: [usize; 2], count: usize, mut fill: impl FnMut(Io, &mut Vec<f32>)) -> Result<(), RunError> {
        let Some(mut job) = self.job.take() else { return Err(RunError::LaneGone) };
        for (i, buf) in job.inputs.iter_mut().enumerate().take(count.min(2)) {
            if let Some(&io) = self.io.get(sectors[i]) {
                fill(io, buf);
            }
        }
        job.sectors = sectors;
        job.count = count;
        let mut g = self.shared.lock();
        if g.gone {
            drop(g);
            self.job = Some(job);
            return Err(RunError::LaneGone);
        }
        g.to_helper = Some(job);
        drop(g);
        self.shared.cv.notify_all();
        Ok(())
    }

    /// Waits for the job handed over by `start` and returns its nets' raw outputs.
    pub(super) fn collect(&mut self) -> Result<[[f32; OUTPUTS]; 2], RunError> {
        let mut g = self.shared.lock();
        let job = loop {
            if let Some(j) = g.to_caller.take() {
                break j;
            }
            if g.gone {
                return Err(RunError::LaneGone);
            }
            g = self.shared.wait(g);
        };
        drop(g);
        let (out, failed) = (job.outputs, job.failed);
        self.job = Some(job);
        if failed { Err(RunError::Net) } else { Ok(out) }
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

/// Roll (deg) from a roll net's raw outputs: atan2 of its (sin, cos).
pub(super) fn roll_deg(out: &[f32]) -> f64 {
    let (sin, cos) = (out.first().copied().unwrap_or(0.0), out.get(1).copied().unwrap_or(1.0));
    (sin as f64).atan2(cos as f64).to_degrees()
}
