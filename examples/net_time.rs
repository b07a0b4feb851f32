//! Times ONNX nets alone in tract, one core, one image per run: the per-architecture
//! numbers of docs/models.md. Built for the flight target and run under qemu:
//!
//!     cargo run --release --no-default-features --target aarch64-unknown-linux-gnu \
//!         --example net_time -- FILE.onnx [FILE.onnx ...]
//!
//! Each file's input is taken to be 1x1xSxS with S read from the graph. Prints the
//! median and minimum of 15 runs after 3 warm-up runs.

use bennunet::nn::{Net, Session, declared_input_shapes};
use std::time::Instant;

fn main() {
    let files: Vec<String> = std::env::args().skip(1).collect();
    if files.is_empty() {
        eprintln!("usage: net_time FILE.onnx [FILE.onnx ...]");
        std::process::exit(2);
    }
    for f in files {
        match time(&f) {
            Ok((med, min, n)) => println!("{f}: median {med:.2} ms, min {min:.2} ms over {n} runs"),
            Err(e) => {
                eprintln!("{f}: {e}");
                std::process::exit(1);
            }
        }
    }
}

fn time(f: &str) -> Result<(f64, f64, usize), String> {
    let path = std::path::Path::new(f);
    let shapes = declared_input_shapes(path).map_err(|e| e.to_string())?;
    let net = Net::load(path, &shapes).map_err(|e| e.to_string())?;
    let mut s = Session::new(net).map_err(|e| e.to_string())?;
    if let Ok(x) = s.input_mut(0) {
        x.iter_mut().enumerate().for_each(|(k, v)| *v = (k % 251) as f32 / 251.0);
    }
    for _ in 0..3 {
        s.run().map_err(|e| e.to_string())?;
    }
    let mut ms = Vec::new();
    for _ in 0..15 {
        let t = Instant::now();
        s.run().map_err(|e| e.to_string())?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    Ok((ms[ms.len() / 2], ms[0], ms.len()))
}
