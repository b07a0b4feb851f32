//! The bundle contract: checksums, completeness, clear errors; and the committed bundle in
//! models/ loads in tract and runs on integer kernels.

mod common;

use bennunet::bundle::{Bundle, BundleError, Quantization, Role, sha256_file};
use bennunet::nn::Net;
use std::path::Path;

fn entry(name: &str, role: &str, sector: i32, file: &str, sum: &str) -> String {
    let (scale, offset) = match role {
        "shift" => ("[112.0, 112.0]", "[0.0, 0.0]"),
        "position" => ("[1000.0, 1000.0, 1000.0]", "[0.0, 0.0, 0.0]"),
        _ => ("[]", "[]"),
    };
    format!(
        "[[net]]\nname = \"{name}\"\nrole = \"{role}\"\nfile = \"{file}\"\nsha256 = \"{sum}\"\nsector = {sector}\ninput_size = 112\nsource_size = 224\n\
normalisation = \"unit\"\ninputs = [\"image\"]\noutputs = [\"output\"]\noutput_scale = {scale}\noutput_offset = {offset}\nquantization = \"int8-qoperator\"\n\
arch = \"compact\"\nmacs = 1\nparams = 1\ndataset = \"x\"\ndataset_seed = 1\nseed = 1\n\n"
    )
}

/// A synthetic bundle (dummy model bytes) with every role, optionally without one sector.
fn fake(dir: &Path, skip_roll_sector: Option<i32>) -> String {
    std::fs::write(dir.join("m.onnx"), b"not really onnx").unwrap();
    let sum = sha256_file(&dir.join("m.onnx")).unwrap();
    let mut s = String::from("format = 1\n\n");
    s += &entry("shift", "shift", -1, "m.onnx", &sum);
    s += &entry("sector", "sector", -1, "m.onnx", &sum);
    for k in 0..32 {
        s += &entry(&format!("position_s{k:02}"), "position", k, "m.onnx", &sum);
        if Some(k) != skip_roll_sector {
            s += &entry(&format!("roll_s{k:02}"), "roll", k, "m.onnx", &sum);
        }
    }
    std::fs::write(dir.join("manifest.toml"), &s).unwrap();
    s
}

#[test]
fn contract_errors_name_the_problem() {
    let d = common::temp_dir("bundle");
    let text = fake(&d, None);
    let b = Bundle::load(&d).unwrap();
    assert_eq!(b.nets.len(), 66);
    assert_eq!(b.net(Role::Roll, Some(7)).unwrap().name, "roll_s07");
    fake(&d, Some(13));
    let e = Bundle::load(&d).unwrap_err();
    assert!(matches!(e, BundleError::Incomplete { .. }) && e.to_string().contains("[13]"), "{e}");
    fake(&d, None);
    std::fs::write(d.join("m.onnx"), b"tampered").unwrap();
    let e = Bundle::load(&d).unwrap_err();
    assert!(matches!(e, BundleError::Checksum { .. }) && e.to_string().contains("m.onnx"), "{e}");
    fake(&d, None);
    std::fs::write(d.join("manifest.toml"), text.replace("role = \"sector\"", "role = \"sectr\"")).unwrap();
    let e = Bundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("manifest.toml") && e.contains("sectr"), "{e}");
    std::fs::write(d.join("manifest.toml"), text.replacen("sector = 5\n", "sector = 40\n", 1)).unwrap();
    let e = Bundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("position_s05") && e.contains("0..=31"), "{e}");
    std::fs::write(d.join("manifest.toml"), text.replace("format = 1", "format = 9")).unwrap();
    assert!(matches!(Bundle::load(&d), Err(BundleError::Format { got: 9, .. })));
    // A non-finite scale was accepted, then every frame was invalid_frame.
    std::fs::write(d.join("manifest.toml"), text.replacen("output_scale = [112.0, 112.0]", "output_scale = [nan, nan]", 1)).unwrap();
    let e = Bundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("shift") && e.contains("finite"), "{e}");
    // A misspelt key in a [[net]] entry was ignored.
    std::fs::write(d.join("manifest.toml"), text.replacen("input_size = 112\n", "input_size = 112\ninput_sise = 96\n", 1)).unwrap();
    let e = Bundle::load(&d).unwrap_err().to_string();
    assert!(e.contains("input_sise"), "{e}");
}

#[test]
fn committed_bundles_run_in_tract_on_integer_kernels() {
    for sub in ["models", "models/trunk"] {
        committed_bundle_runs(&Path::new(env!("CARGO_MANIFEST_DIR")).join(sub));
    }
}

fn committed_bundle_runs(dir: &Path) {
    let b = Bundle::load(dir).unwrap();
    assert!(b.size_bytes() < 16_000_000, "bundle is {} bytes", b.size_bytes());
    // a trunk's features: its last 1x1 convolution's `width` channels at 112 / 16 = 7 px
    let features = b.net(Role::Trunk, None).map_or(0, |t| t.width as usize * 7 * 7);
    for n in &b.nets {
        let s = n.input_size as usize;
        let shapes: Vec<Vec<usize>> = match n.role {
            Role::SectorTdGru => vec![vec![1, 64], vec![1, 64]],
            // the trunk's features and the aux inputs
            Role::SectorHead | Role::PositionHead => {
                vec![vec![1, features + n.inputs[1..].iter().map(|i| if i == "sun_cam" { 3 } else { 1 }).sum::<usize>()]]
            }
            _ => vec![vec![1, 1, s, s]],
        };
        let net = Net::load(&dir.join(&n.file), &shapes).unwrap();
        let inputs: Vec<Vec<f32>> = shapes.iter().map(|sh| (0..sh.iter().product::<usize>()).map(|k| (k % 97) as f32 / 97.0).collect()).collect();
        let refs: Vec<&[f32]> = inputs.iter().map(|v| v.as_slice()).collect();
        let out = net.run(&refs).unwrap();
        assert!(out.iter().flatten().all(|v| v.is_finite()), "{}: non-finite output", n.name);
        let want = match n.role {
            Role::Shift | Role::Roll => 2,
            Role::Position => 3,
            Role::Sector => 32,
            Role::SectorTdCnn => 64,
            Role::SectorTdGru => 32,
            Role::Trunk => features,
            Role::SectorHead => 32,
            Role::PositionHead => 4,
        };
        assert_eq!(out[0].len(), want, "{}", n.name);
        if n.quantization == Quantization::Int8QOperator {
            let c = net.kernel_census();
            assert!(c.integer > 0 && c.float == 0, "{}: kernels {:?}", n.name, c.nodes);
        }
    }
}
