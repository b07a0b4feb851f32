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

/// `bennunet refine` end to end on the committed sample (49k-model MapCam renders, the
/// real shape model from the data directory): from the truth moved by 2 % of range the
/// refined fixes are closer to the truth than the starts, refine.csv lists every
/// refinement, and what it cannot do is refused with the flag named.
#[test]
fn refine_moves_perturbed_starts_towards_the_truth() {
    let Some(dd) = common::data_dir() else { return };
    let d = common::temp_dir("cli-refine");
    let o = d.join("out");
    let (o, dd) = (o.to_str().unwrap(), dd.to_str().unwrap());
    let out =
        bennunet().args(["--data-dir", dd, "refine", "--data", "cross/frames", "--limit", "4", "--basin-pct", "2", "--out", o]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let csv = std::fs::read_to_string(d.join("out/refine.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let head: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = |k: &str| head.iter().position(|h| *h == k).unwrap();
    // the estimator's fixes (where it posed) and the four perturbed truths
    let basin: Vec<&Vec<&str>> = rows.iter().filter(|r| r[col("start")] == "truth+2.0%").collect();
    assert_eq!(basin.len(), 4, "{csv}");
    assert!(rows.len() > 4 && rows.len() <= 8, "{csv}");
    let mut after: Vec<f64> = basin.iter().map(|r| r[col("err_pct")].parse().unwrap()).collect();
    for r in &basin {
        assert!((r[col("start_err_pct")].parse::<f64>().unwrap() - 2.0).abs() < 1e-3, "{r:?}");
    }
    after.sort_by(f64::total_cmp);
    assert!(after[1] < 1.5, "refined errors {after:?} % of range from 2 %");
    for (args, want) in [
        (vec!["refine", "--data", "cross/frames", "--basin-pct", "200", "--out", o], "--basin-pct"),
        (vec!["refine", "--data", "cross/frames", "--no-estimator", "--out", o], "--no-estimator"),
        (vec!["refine", "--data", "cross/frames", "--no-roll-prior", "--out", o], "--no-roll-prior"),
        (vec!["refine", "--data", "/nonexistent", "--out", o], "/nonexistent"),
    ] {
        let out = bennunet().args(["--data-dir", dd]).args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(want) && !err.contains("panicked"), "{args:?}: {err}");
    }
}
