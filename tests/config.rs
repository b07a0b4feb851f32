//! The committed config documents the built-in defaults, and bad configs name the key.

mod common;

use bennunet::config::{ConfigError, ProjectConfig};
use std::path::Path;

#[test]
fn committed_config_equals_the_defaults() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/bennunet.toml");
    let cfg = ProjectConfig::load(&path).unwrap();
    assert_eq!(cfg, ProjectConfig::default());
}

#[test]
fn unknown_keys_and_bad_values_are_named() {
    let d = std::env::temp_dir().join(format!("bennunet-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("bad.toml");
    std::fs::write(&p, "[render]\nsupersampel = 2\n").unwrap();
    let e = ProjectConfig::load(&p).unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }));
    let msg = e.to_string();
    assert!(msg.contains("bad.toml") && msg.contains("supersampel"), "{msg}");
    std::fs::write(&p, "[photometry]\nmodel = \"phong\"\n").unwrap();
    let msg = ProjectConfig::load(&p).unwrap_err().to_string();
    assert!(msg.contains("phong") && msg.contains("lunar-lambert"), "{msg}");
    let cfg = ProjectConfig::default();
    let e = cfg.resolve_shape("no-such-model", Some(&d)).unwrap_err().to_string();
    assert!(e.contains("no-such-model") && e.contains("spo-v054-49k"), "{e}");
    let e = cfg.data_dir(Some(&d.join("missing"))).unwrap_err().to_string();
    assert!(e.contains("missing") && e.contains("BENNUNET_DATA"), "{e}");
}

/// Each body's pair of configs (config/bennunet.toml with config/navd.toml, and every
/// config/bodies/<body>/ directory) says the same of the body: the flight daemon's GM,
/// rotation and refinement radius are the project's [body], the project's navd_config is
/// the pair's navd file, the bundle it flies is committed, every shape a data-set spec
/// names is an alias of [shapes], and a body without an albedo map has no spec asking for
/// one.
#[test]
fn every_bodys_project_and_flight_configs_agree() {
    use bennunet::dataset::spec::DatasetSpec;
    use bennunet::flight::navd::NavdConfig;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut pairs = vec![(root.join("config/bennunet.toml"), root.join("config/datasets"))];
    for d in std::fs::read_dir(root.join("config/bodies")).unwrap() {
        let d = d.unwrap().path();
        if d.is_dir() {
            pairs.push((d.join("bennunet.toml"), d.join("datasets")));
        }
    }
    assert!(pairs.len() >= 2, "config/bodies holds no body");
    let mut names = Vec::new();
    for (project, specs) in &pairs {
        let cfg = ProjectConfig::load(project).unwrap();
        let navd_path = root.join(&cfg.navd_config);
        assert_eq!(navd_path.parent(), project.parent(), "{}: navd_config {} is not its own directory's", project.display(), cfg.navd_config);
        let navd = NavdConfig::load(&navd_path).unwrap();
        let at = |what: &str| format!("{} against {}: {what}", navd_path.display(), project.display());
        assert_eq!(navd.filter.gm_m3_s2, cfg.body.gm_m3_s2, "{}", at("[filter] gm_m3_s2"));
        assert_eq!(navd.filter.rotation_period_h, cfg.body.rotation_period_h, "{}", at("[filter] rotation_period_h"));
        assert_eq!(navd.refine.body_radius_m, cfg.body.mean_radius_m, "{}", at("[refine] body_radius_m"));
        // the committed bundle it flies (a ground tool's default with this config)
        assert!(root.join(&navd.models).join("manifest.toml").exists(), "{}", at("models: no manifest.toml there"));
        let mut n = 0;
        for f in std::fs::read_dir(specs).unwrap() {
            let f = f.unwrap().path();
            if f.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let s = DatasetSpec::load(&f).unwrap();
            assert!(
                cfg.shapes.contains_key(&s.scene.shape) || s.scene.shape == "procedural",
                "{}: shape '{}' is no alias of {}",
                f.display(),
                s.scene.shape,
                project.display()
            );
            assert!(!(s.scene.albedo && cfg.albedo.map.is_empty()), "{}: asks for an albedo map {} has not", f.display(), project.display());
            n += 1;
        }
        assert!(n > 0, "{}: no data-set specs", specs.display());
        names.push(cfg.body.name.clone());
    }
    names.sort();
    names.dedup();
    assert_eq!(names.len(), pairs.len(), "two config directories name the same body: {names:?}");
}

/// A body whose config names no albedo map renders with uniform albedo only: asking for
/// the map is an error that says what to do, not a silent Bennu map.
#[test]
fn a_body_without_an_albedo_map_refuses_to_render_one() {
    let d = common::temp_dir("noalbedo");
    let obj = d.join("tetra.obj");
    std::fs::write(&obj, "v 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nv -0.1 -0.1 -0.1\nf 1 2 3\nf 1 4 2\nf 2 4 3\nf 3 4 1\n").unwrap();
    let mut cfg = ProjectConfig::default();
    cfg.albedo.map = String::new();
    let unit = bennunet::shape::LengthUnit::Auto;
    let e = bennunet::scene::SceneAssets::load(&cfg, Some(&d), obj.to_str().unwrap(), unit, true).unwrap_err().to_string();
    assert!(e.contains("albedo") && e.contains("scene.albedo = false"), "{e}");
    let ok = bennunet::scene::SceneAssets::load(&cfg, Some(&d), obj.to_str().unwrap(), unit, false).unwrap();
    assert!(matches!(ok.albedo, bennunet::albedo::Albedo::Uniform));
    std::fs::remove_dir_all(&d).ok();
}
