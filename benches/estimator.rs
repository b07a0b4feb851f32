//! The flight nets on tract, one core: each role's net alone and the whole estimator per
//! frame (frames/s), int8 (the bundle's files) and float (the float/ twins, when the
//! bundle has them). `cargo bench --bench estimator`; BENNUNET_MODELS picks another
//! bundle (default models/). The same nets in onnxruntime: training/py
//! training/bench_onnxruntime.py (docs/estimator.md has both side by side).

use bennunet::bundle::{Bundle, Role};
use bennunet::estimator::frame::Frame;
use bennunet::estimator::{Estimator, EstimatorConfig, Precision};
use bennunet::nn::{Net, Session};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use std::path::PathBuf;
use std::time::Duration;

fn frame() -> Vec<u8> {
    (0..224 * 224)
        .map(|i| {
            let (x, y) = ((i % 224) as f32 - 120.0, (i / 224) as f32 - 104.0);
            if x * x + y * y < 4000.0 { (90.0 + 0.5 * x + 0.3 * y).clamp(0.0, 255.0) as u8 } else { 0 }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let dir = std::env::var_os("BENNUNET_MODELS").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("models"));
    let bundle = match Bundle::load(&dir) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("no bundle: {e}");
            return;
        }
    };
    let mut g = c.benchmark_group("net");
    g.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    for role in [Role::Shift, Role::Sector, Role::SectorTdCnn, Role::Position, Role::Roll] {
        let Some(n) = bundle.net(role, if matches!(role, Role::Position | Role::Roll) { Some(0) } else { None }) else { continue };
        let s = n.input_size as usize;
        let files = [("int8", Some(n.file.clone())), ("float", n.float_file.clone())];
        for (label, file) in files {
            let Some(f) = file.map(|f| dir.join(f)).filter(|p| p.exists()) else { continue };
            let mut sess = Session::new(Net::load(&f, &[vec![1, 1, s, s]]).expect("net loads")).expect("session");
            if let Ok(x) = sess.input_mut(0) {
                x.iter_mut().enumerate().for_each(|(k, v)| *v = (k % 251) as f32 / 251.0);
            }
            g.bench_function(format!("{role:?}/{label}/{s}px"), |b| b.iter(|| sess.run().expect("run")));
        }
    }
    g.finish();
    let mut g = c.benchmark_group("estimator");
    g.sample_size(10).measurement_time(Duration::from_secs(5)).warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(1));
    let px = frame();
    for precision in [Precision::Int8, Precision::Float] {
        let cfg = EstimatorConfig { precision, ..EstimatorConfig::default() };
        let mut est = match Estimator::new(&bundle, &cfg) {
            Ok(e) => e,
            Err(e) => {
                eprintln!("estimator {precision:?} skipped: {e}");
                continue;
            }
        };
        // Pin the frame to one sector's regressors (no border case) so runs compare.
        let mut cfg1 = cfg.clone();
        cfg1.border_margin = 0.0;
        let mut one = Estimator::new(&bundle, &cfg1).expect("same bundle");
        // With a roll prior, which a north-up bundle needs (a free-roll one ignores it).
        let frame = Frame::u8(224, 224, &px).with_roll_prior(Some(10.0));
        g.bench_function(format!("frame/{precision:?}/single-sector"), |b| b.iter(|| one.estimate(&frame)));
        g.bench_function(format!("frame/{precision:?}/as-configured"), |b| b.iter(|| est.estimate(&frame)));
    }
    g.finish();
}

/// The frame's reduction to the nets' source size (`imaging::resample_into`): a 1024 px
/// MapCam frame (area average at 4.57 frame pixels per output pixel) and a 672 px one
/// (the integer 3 x 3 block mean), each to 224 px.
fn resample(c: &mut Criterion) {
    let mut g = c.benchmark_group("resample");
    g.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
    let mut out = vec![0.0f32; 224 * 224];
    for side in [1024u32, 672] {
        let px: Vec<u8> = (0..side * side).map(|i| ((i * 7919) % 251) as u8).collect();
        let get = |x: u32, y: u32| px[(y * side + x) as usize] as f32 / 255.0;
        g.bench_function(format!("{side}px_to_224"), |b| b.iter(|| bennunet::imaging::resample_into(side, side, get, 224, 224, &mut out)));
    }
    g.finish();
}

/// The navigation filter per frame, tracking: time update (60 s: one propagation step,
/// or 83 ms at 12 frames/s), the sector prior, and a measurement update of a fix.
fn filter(c: &mut Criterion) {
    use bennunet::filter::{FilterConfig, Fix, NavFilter};
    use nalgebra::Vector3;
    let mut g = c.benchmark_group("filter");
    g.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
    for (label, step_ns) in [("60s", 60_000_000_000u64), ("12Hz", 83_333_333)] {
        let mut f = NavFilter::new(&FilterConfig::default(), None).expect("default config");
        let r = Vector3::new(8000.0, 1000.0, 3000.0);
        let mut t = 0u64;
        let mut prior = [0f32; 32];
        // Initialise (init_fixes agreeing fixes), then time each frame.
        for _ in 0..8 {
            t += step_ns;
            f.time_update(t);
            f.measurement_update(Some(&Fix { position_b: r, sector: 20, confidence: 0.9 }));
        }
        g.bench_function(format!("frame/{label}"), |b| {
            b.iter(|| {
                t += step_ns;
                f.time_update(t);
                let has = f.sector_prior(&mut prior);
                let m = f.measurement_update(Some(&Fix { position_b: r, sector: 20, confidence: 0.9 }));
                (has, m.gate)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench, filter, resample);
criterion_main!(benches);
