//! The committed config documents the built-in defaults, and bad configs name the key.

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
