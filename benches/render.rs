//! Renderer throughput (images/s) at 224 and 480 px with the 49k and 218k Bennu models
//! (and the embedded asteroid), shadows on, a batch of random views over both cores.
//!
//! `cargo bench --bench render`; the data directory comes from BENNUNET_DATA or
//! ../shared/data (models that are missing are skipped with a note).

use bennunet::camera::{Camera, CameraPreset};
use bennunet::config::ProjectConfig;
use bennunet::render::{RenderSettings, Renderer};
use bennunet::scene::SceneAssets;
use bennunet::throughput::random_view;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

const BATCH: usize = 32;

fn bench(c: &mut Criterion) {
    let cfg = ProjectConfig::default();
    let dd = std::env::var_os("BENNUNET_DATA").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("../shared/data"));
    let settings = RenderSettings::default();
    let mut group = c.benchmark_group("render");
    group.sample_size(10).measurement_time(Duration::from_secs(4)).warm_up_time(Duration::from_secs(1));
    group.throughput(Throughput::Elements(BATCH as u64));
    for shape in ["procedural", "spo-v054-49k", "ola-218k"] {
        let assets = match SceneAssets::load(&cfg, Some(&dd), shape, Default::default(), true) {
            Ok(a) => a,
            Err(e) => {
                eprintln!("skipping {shape}: {e}");
                continue;
            }
        };
        let scene = assets.scene();
        for (preset, size, band) in [
            (CameraPreset::MapCam, 224, [6000.0, 20000.0]),
            (CameraPreset::MapCam, 480, [6000.0, 20000.0]),
            (CameraPreset::DoubleSamCam, 224, [500.0, 1000.0]),
        ] {
            let cam = Camera::from_preset(preset, size).expect("preset camera");
            let mut round = 0u64;
            group.bench_function(format!("{shape}/{preset}/{size}"), |b| {
                b.iter(|| {
                    round += 1;
                    (0..BATCH).into_par_iter().for_each_init(Renderer::new, |r, i| {
                        let v = random_view(&cam, band.map(|h: f64| h + bennunet::geometry::BENNU_MEAN_RADIUS_M), round, i as u64);
                        std::hint::black_box(r.render(&scene, &v, &settings).expect("render"));
                    });
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
