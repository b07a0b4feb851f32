//! The per-frame path after warm-up: a counting global allocator shows that the
//! estimator's own code (frame checks, resampling, statistics, de-shift, net inputs,
//! dispatch, pose) allocates nothing, that every allocation of a frame is one tract makes
//! inside a network run (the frame's count equals the sum of its nets' counts, each
//! measured alone), and that every frame gives back all it took (no growth).

mod common;

use bennunet::bundle::{Bundle, Role};
use bennunet::estimator::frame::Frame;
use bennunet::estimator::{AttitudeUse, Estimator, EstimatorConfig, RollSource, Status};
use bennunet::nn::{Net, Session};
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::Ordering::{Relaxed, SeqCst};
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64};

struct Counting;

// Global, not per thread: with `lanes = 2` the roll nets run on the estimator's helper
// thread, and their allocations belong to the frame too. One test in this binary, so
// nothing else allocates while counting is on.
static ON: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicU64 = AtomicU64::new(0);
static LIVE: AtomicI64 = AtomicI64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if ON.load(Relaxed) {
            ALLOCS.fetch_add(1, Relaxed);
            LIVE.fetch_add(l.size() as i64, Relaxed);
        }
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        if ON.load(Relaxed) {
            LIVE.fetch_sub(l.size() as i64, Relaxed);
        }
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        if ON.load(Relaxed) {
            ALLOCS.fetch_add(1, Relaxed);
            LIVE.fetch_add(new as i64 - l.size() as i64, Relaxed);
        }
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// (allocations, net bytes) of `f`, on every thread.
fn count<R>(f: impl FnOnce() -> R) -> (u64, i64, R) {
    ALLOCS.store(0, SeqCst);
    LIVE.store(0, SeqCst);
    ON.store(true, SeqCst);
    let r = f();
    ON.store(false, SeqCst);
    (ALLOCS.load(SeqCst), LIVE.load(SeqCst), r)
}

#[test]
fn per_frame_path_allocates_only_inside_tract_and_frees_it_all() {
    // The roll from the prior (the committed north-up bundle's default) and from the nets.
    for roll_source in [RollSource::Auto, RollSource::Nets] {
        for lanes in [1, 2] {
            check(lanes, roll_source, AttitudeUse::None);
        }
    }
    // ... and with the frames' camera attitude taken (the known line of sight's sectors and position)
    for attitude in [AttitudeUse::Pole, AttitudeUse::Full] {
        check(2, RollSource::Auto, attitude);
    }
}

fn check(lanes: u8, roll_source: RollSource, attitude_use: AttitudeUse) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let bundle = Bundle::load(&dir).unwrap();
    let mut est = Estimator::new(&bundle, &EstimatorConfig { lanes, roll_source, attitude_use, ..EstimatorConfig::default() }).unwrap();
    let q_bc = Some([0.5, 0.5, -0.5, 0.5]);
    let frames: Vec<Vec<u8>> = (0..4).map(|k| common::lit_disc(6.0 * k as f32)).collect();
    // A roll prior on every frame: a north-up bundle needs it, a free-roll one ignores it.
    let prior = Some(12.5f32);
    for f in &frames {
        est.estimate(&Frame::u8(224, 224, f).with_roll_prior(prior).with_attitude(q_bc));
    }
    // Frames answered before any net runs: nothing at all.
    let black = vec![0u8; 224 * 224];
    let white = vec![255u8; 224 * 224];
    for (what, f) in [("black", &black), ("saturated", &white), ("short", &black[..100].to_vec())] {
        let n = if what == "short" { 224 * 224 } else { f.len() };
        let (allocs, live, e) = count(|| est.estimate(&Frame::u8(224, 224.min(n as u32 / 224), f).with_roll_prior(prior)));
        assert!(!e.status.has_pose());
        assert_eq!((allocs, live), (0, 0), "lanes {lanes}: {what} frame allocated");
    }
    // Full frames: what each net's run costs alone, in its own session.
    let mut sessions = std::collections::HashMap::new();
    let mut per_run = |role: Role, sector: Option<u32>| -> u64 {
        let n = bundle.net(role, sector).unwrap();
        let s = sessions.entry(n.name.clone()).or_insert_with(|| {
            let k = n.input_size as usize;
            Session::new(Net::load(&dir.join(&n.file), &[vec![1, 1, k, k]]).unwrap()).unwrap()
        });
        s.run().unwrap();
        let (a, live, r) = count(|| s.run());
        r.unwrap();
        assert_eq!(live, 0, "{} kept memory after a run", n.name);
        a
    };
    for f in &frames {
        let (allocs, live, e) = count(|| est.estimate(&Frame::u8(224, 224, f).with_roll_prior(prior).with_attitude(q_bc)));
        assert!(e.status == Status::Ok || e.status == Status::LowConfidence, "{e:?}");
        assert_eq!(e.attitude_used, attitude_use, "the frames' attitude was not taken as configured");
        assert_eq!(live, 0, "a frame kept {live} bytes");
        let mut want = per_run(Role::Shift, None) + per_run(Role::Sector, None);
        for s in [Some(e.sector), e.second_sector].into_iter().flatten() {
            want += per_run(Role::Position, Some(s as u32));
            if !est.roll_from_prior() {
                want += per_run(Role::Roll, Some(s as u32));
            }
        }
        assert_eq!(allocs, want, "the estimator's own code allocated {} times", allocs as i64 - want as i64);
        eprintln!(
            "lanes {lanes}, roll {roll_source:?}, attitude {attitude_use:?}, frame: {allocs} allocations, all inside tract's plan runs, 0 bytes kept"
        );
    }
}
