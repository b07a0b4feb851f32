//! The `bennunet` binary: renders from the embedded asteroid, and answers bad
//! arguments with an error that names them (never a panic).

mod common;

use std::process::Command;

fn bennunet() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bennunet"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

const RENDER: &[&str] = &[
    "render",
    "--preset",
    "samcam",
    "--size",
    "96",
    "--lat",
    "-20",
    "--lon",
    "300",
    "--roll",
    "45",
    "--shift",
    "10,-5",
    "--bits",
    "16",
    "--noise-sigma",
    "0.01",
    "--seed",
    "3",
    "-o",
];

#[test]
fn render_writes_png_and_geometry() {
    let d = common::temp_dir("cli");
    let out = d.join("img.png");
    let render = |out: &std::path::Path| bennunet().args(RENDER).arg(out).output().unwrap();
    let st = render(&out);
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let img = image::open(&out).unwrap();
    assert_eq!((img.width(), img.height()), (96, 96));
    assert!(matches!(img, image::DynamicImage::ImageLuma16(_)));
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("img.json")).unwrap()).unwrap();
    assert!((meta["lat_deg"].as_f64().unwrap() + 20.0).abs() < 1e-9);
    assert_eq!(meta["roll_deg"].as_f64(), Some(45.0));
    let o = meta["origin_px"].as_array().unwrap();
    assert!((o[0].as_f64().unwrap() - 58.0).abs() < 1e-6 && (o[1].as_f64().unwrap() - 43.0).abs() < 1e-6);
    assert!(meta["lit_fraction"].as_f64().unwrap() > 0.02);
    // Same arguments, same bytes.
    let out2 = d.join("img2.png");
    assert!(render(&out2).status.success());
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&out2).unwrap());
}

#[test]
fn bad_arguments_are_named() {
    let d = common::temp_dir("cli-bad");
    let o = d.join("x.png");
    let o = o.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["render", "--lat", "100", "-o", o], "--lat must be in [-90, 90]"),
        (&["render", "--bits", "12", "-o", o], "--bits must be 8 or 16"),
        (&["render", "--preset", "polycam", "-o", o], "polycam"),
        (&["render", "--shift", "1,2,3", "-o", o], "expected 2 comma-separated numbers"),
        (&["render", "--position", "0,0,0", "-o", o], "zero or not finite"),
        (&["render", "--sun", "0,0,0", "-o", o], "Sun direction"),
        (&["render", "--size", "3", "-o", o], "image size 3x3"),
        (&["render", "--supersample", "7", "-o", o], "supersample factor 7"),
        (&["render", "--shape", "no-such", "-o", o], "shape 'no-such'"),
        (&["render", "--fov", "200", "-o", o], "field of view 200"),
        (&["throughput", "--count", "0"], "--count must be at least 1"),
    ];
    for (args, want) in cases {
        let out = bennunet().args(*args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(want), "{args:?}: stderr does not mention '{want}':\n{err}");
        assert!(!err.contains("panicked"), "{args:?} panicked:\n{err}");
    }
}

/// The hostile operator's ground-tool cases: each once panicked, hung, held every repeat
/// in memory or did nothing with exit 0; each now exits non-zero naming the flag or path.
#[test]
fn replay_and_dataset_refuse_what_they_cannot_do() {
    let d = common::temp_dir("cli-hostile");
    let run = |args: &[&str]| {
        let out = bennunet().args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        (out.status.code(), err)
    };
    let out = d.join("r");
    let o = out.to_str().unwrap();
    for (args, want) in [
        (vec!["replay", "--frames", "cross/frames", "--rate", "1e-19", "--out", o], "--rate"),
        (vec!["replay", "--frames", "cross/frames", "--rate", "1e-300", "--out", o], "--rate"),
        (vec!["replay", "--frames", "cross/frames", "--timeout-ms", "0", "--out", o], "--timeout-ms"),
        (vec!["replay", "--frames", "cross/frames", "--models", "/nonexistent", "--out", o], "/nonexistent"),
        (vec!["replay", "--frames", "cross/frames", "--repeat", "100000000", "--out", o], "--repeat"),
    ] {
        let (code, err) = run(&args);
        assert_eq!(code, Some(1), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let (code, err) = run(&["dataset", empty.to_str().unwrap(), "--out", o]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("no data-set specs"), "{err}");
}

/// Reads refine.csv: the header and the rows.
fn refine_rows(path: &std::path::Path) -> (Vec<String>, Vec<Vec<String>>) {
    let csv = std::fs::read_to_string(path).unwrap();
    let mut lines = csv.lines();
    let head = lines.next().unwrap().split(',').map(String::from).collect();
    (head, lines.map(|l| l.split(',').map(String::from).collect()).collect())
}

/// `bennunet refine` end to end on a small centred set of the embedded asteroid (the
/// candidates rendered from the same model): from the truth moved by 2 % of range most
/// refined fixes are within 1.5 %, refine.csv lists every refinement, and what the tool
/// cannot do is refused with the flag named.
#[test]
fn refine_moves_perturbed_starts_towards_the_truth() {
    let d = common::temp_dir("cli-refine");
    let data = d.join("data");
    let (o, ds) = (d.join("out"), data.to_str().unwrap());
    let o = o.to_str().unwrap();
    let out = bennunet()
        .args([
            "dataset",
            "config/datasets/sr_rr_br.toml",
            "--count",
            "1",
            "--test-count",
            "4",
            "--shape",
            "procedural",
            "--set",
            "sun.max_phase_deg=90",
        ])
        .args(["--set", "augment.roll_deg=[-2, 2]", "--set", "augment.brightness=[-0.5, 1.0]", "--out", ds])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let set = data.join("sr_rr_br");
    let set = set.to_str().unwrap();
    let out = bennunet().args(["refine", "--data", set, "--shape", "procedural", "--limit", "4", "--basin-pct", "2", "--out", o]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let (head, rows) = refine_rows(&d.join("out/refine.csv"));
    let col = |k: &str| head.iter().position(|h| h == k).unwrap();
    let basin: Vec<&Vec<String>> = rows.iter().filter(|r| r[col("start")] == "truth+2.0%").collect();
    assert_eq!(basin.len(), 4, "{rows:?}");
    // the estimator's fixes where it posed, then the four perturbed truths
    assert!(rows.len() > 4 && rows.len() <= 8, "{rows:?}");
    let mut after: Vec<f64> = basin.iter().map(|r| r[col("err_pct")].parse().unwrap()).collect();
    // the start's position is the truth (the set's labels) moved by 2 % of its range
    let truth: std::collections::HashMap<String, [f64; 3]> =
        bennunet::dataset::labels::read(&data.join("sr_rr_br/labels.csv")).unwrap().into_iter().map(|l| (l.file, l.position_m)).collect();
    for r in &basin {
        assert!((r[col("start_err_pct")].parse::<f64>().unwrap() - 2.0).abs() < 1e-3, "{r:?}");
        let t = truth[&r[col("file")]];
        let s = ["start_x_m", "start_y_m", "start_z_m"].map(|k| r[col(k)].parse::<f64>().unwrap());
        let off = (0..3).map(|k| (s[k] - t[k]).powi(2)).sum::<f64>().sqrt();
        let range = t.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((off / range * 100.0 - 2.0).abs() < 0.01, "start {s:?} is {:.4} % of range from the truth {t:?}", off / range * 100.0);
    }
    after.sort_by(f64::total_cmp);
    assert!(after[2] < 1.5, "refined errors {after:?} % of range from 2 %");
    for (args, want) in [
        (vec!["refine", "--data", set, "--basin-pct", "200", "--out", o], "--basin-pct"),
        (vec!["refine", "--data", set, "--basin-pct", "2", "--basin-shift-px", "200", "--out", o], "--basin-shift-px"),
        (vec!["refine", "--data", set, "--no-estimator", "--out", o], "--no-estimator"),
        (vec!["refine", "--data", set, "--no-roll-prior", "--out", o], "--no-roll-prior"),
        (vec!["refine", "--data", "/nonexistent", "--out", o], "/nonexistent"),
        (vec!["refine", "--real", "--data", set, "--out", o], "--real"),
        (vec!["refine", "--real", "--limit", "3", "--out", o], "--limit"),
        (vec!["refine", "--real", "--directions", "0", "--data-dir", "/nonexistent", "--out", o], "--directions"),
        (vec!["refine", "--out", o], "--data"),
        // eval's --real goes with every other eval flag (only refine's --real replaces the set)
        (vec!["eval", "--models", "models/trunk", "--limit", "3", "--real", "--data", "/nonexistent", "--out", o], "/nonexistent"),
    ] {
        let out = bennunet().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(want) && !err.contains("panicked"), "{args:?}: {err}");
    }
}

/// On the committed hostile sample (shifts up to 100 px, the shift eraser, noise, dark
/// frames: bodies half out of the frame or erased) the refinement may fail, but every
/// answer off by more than 5 % of range is declared not converged.
#[test]
fn refine_declares_what_it_cannot_explain() {
    let Some(dd) = common::data_dir() else { return };
    let d = common::temp_dir("cli-refine-hostile");
    let o = d.join("out");
    let args =
        ["--data-dir", dd.to_str().unwrap(), "refine", "--data", "cross/frames", "--limit", "4", "--basin-pct", "2", "--out", o.to_str().unwrap()];
    let out = bennunet().args(args).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (head, rows) = refine_rows(&o.join("refine.csv"));
    let col = |k: &str| head.iter().position(|h| h == k).unwrap();
    assert!(rows.len() >= 4, "{rows:?}");
    for r in &rows {
        let err: f64 = r[col("err_pct")].parse().unwrap();
        assert!(err <= 5.0 || r[col("converged")] == "0", "a {err} % answer declared converged: {r:?}");
    }
}
