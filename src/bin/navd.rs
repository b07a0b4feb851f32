//! navd: the flight daemon (`navd --config config/navd.toml`). Frames in over iceoryx2,
//! poses out; stops cleanly on SIGINT/SIGTERM. Part of the flight build (no ground
//! features needed).

use bennunet::flight::navd::{LogFormat, Navd, NavdConfig, StopFlag};
use std::path::PathBuf;
use std::process::ExitCode;

const USAGE: &str = "usage: navd [--config config/navd.toml] [--models DIR] [--telemetry FILE] [--log-format human|json] [--log-level LEVEL]";

fn main() -> ExitCode {
    // First: a stop request during the start-up is kept for the loop.
    let stop = match StopFlag::install() {
        Ok(f) => f,
        Err(e) => {
            eprintln!("navd: {}", bennunet::flight::services::chain(&e));
            return ExitCode::from(1);
        }
    };
    let mut config = PathBuf::from("config/navd.toml");
    let mut overrides: Vec<(String, String)> = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "-h" | "--help" => {
                println!("{USAGE}");
                return ExitCode::SUCCESS;
            }
            "--config" | "--models" | "--telemetry" | "--log-format" | "--log-level" => match args.next() {
                Some(v) if a == "--config" => config = PathBuf::from(v),
                Some(v) => overrides.push((a.trim_start_matches("--").to_string(), v)),
                None => {
                    eprintln!("navd: {a} needs a value\n{USAGE}");
                    return ExitCode::from(2);
                }
            },
            other => {
                eprintln!("navd: unknown argument '{other}'\n{USAGE}");
                return ExitCode::from(2);
            }
        }
    }
    let mut cfg = match NavdConfig::load(&config) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("navd: {e}");
            return ExitCode::from(2);
        }
    };
    for (k, v) in overrides {
        match k.as_str() {
            "models" => cfg.models = v,
            "telemetry" => cfg.telemetry = v,
            "log-level" => cfg.log_level = v,
            _ => {
                cfg.log_format = match v.as_str() {
                    "json" => LogFormat::Json,
                    "human" => LogFormat::Human,
                    _ => {
                        eprintln!("navd: --log-format must be human or json, got '{v}'");
                        return ExitCode::from(2);
                    }
                }
            }
        }
    }
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&cfg.log_level));
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match cfg.log_format {
        LogFormat::Json => builder.json().init(),
        LogFormat::Human => builder.init(),
    }
    // Paths in the config are relative to the working directory, as the systemd unit sets it.
    let mut navd = match Navd::new(cfg, std::path::Path::new(".")) {
        Ok(n) => n,
        Err(e) => {
            tracing::error!("start-up failed: {}", bennunet::flight::services::chain(&e));
            return ExitCode::from(1);
        }
    };
    match navd.run(|| stop.requested()) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("navd failed: {}", bennunet::flight::services::chain(&e));
            ExitCode::from(1)
        }
    }
}
