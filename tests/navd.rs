//! navd and the replay bench as separate processes over iceoryx2: every frame answered
//! with its sequence number and poses bit-identical to the in-process estimator; a
//! camera publisher killed and restarted mid-run; malformed frames answered with an
//! invalid-frame status; clean stop on SIGTERM with readable telemetry.

mod common;

use bennunet::attitude::RollPriorSim;
use bennunet::dataset::labels::Split;
use bennunet::estimator::frame::FrameFault;
use bennunet::estimator::{Estimator, EstimatorConfig, Status};
use bennunet::flight::messages::{FrameHeader, PoseMessage, pixels_crc32};
use bennunet::flight::navd::{NavdConfig, Processor};
use bennunet::flight::services::{self, CameraPort, PoseSink};
use bennunet::flight::telemetry::{self, Record};
use bennunet::replay;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A navd config with services of this test only, in `dir`.
fn config(dir: &Path, tag: &str) -> (PathBuf, NavdConfig) {
    let mut c = NavdConfig::default();
    let p = format!("bennunet-test/{tag}-{}", std::process::id());
    c.models = root().join("models").display().to_string();
    c.telemetry = dir.join("telemetry.bin").display().to_string();
    c.node_name = format!("navd-{tag}");
    c.heartbeat_ms = 100;
    c.services.frames = format!("{p}/frames");
    c.services.frame_ready = format!("{p}/frame-ready");
    c.services.poses = format!("{p}/poses");
    c.services.pose_ready = format!("{p}/pose-ready");
    c.services.health = format!("{p}/health");
    let path = dir.join("navd.toml");
    std::fs::write(&path, toml::to_string(&c).unwrap()).unwrap();
    (path, c)
}

struct Daemon(Child);

impl Daemon {
    fn start(cfg: &Path) -> Daemon {
        let child = Command::new(env!("CARGO_BIN_EXE_navd"))
            .args(["--config", cfg.to_str().unwrap(), "--log-level", "warn"])
            .stdout(Stdio::null())
            .spawn()
            .expect("navd starts");
        Daemon(child)
    }

    fn stop(mut self) -> std::process::ExitStatus {
        let pid = self.0.id().to_string();
        Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        let t = Instant::now();
        loop {
            if let Some(s) = self.0.try_wait().unwrap() {
                return s;
            }
            assert!(t.elapsed() < Duration::from_secs(10), "navd did not stop on SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A labelled set of the procedural asteroid (its test split holds `n` frames), made by
/// the CLI: the replay sends each frame's roll prior from its labels, which a north-up
/// bundle needs and a free-roll one ignores.
fn frames(dir: &Path, n: usize) -> PathBuf {
    let out = dir.join("frames");
    let spec = root().join("config/datasets/sr_rr.toml");
    let st = Command::new(env!("CARGO_BIN_EXE_bennunet"))
        .args([
            "dataset",
            spec.to_str().unwrap(),
            "--shape",
            "procedural",
            "--count",
            "2",
            "--test-count",
            &n.to_string(),
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "bennunet dataset failed");
    out.join("sr_rr")
}

fn wait_ready(sink: &PoseSink) {
    let t = Instant::now();
    while sink.latest_health().is_none() {
        assert!(t.elapsed() < Duration::from_secs(60), "navd gave no heartbeat");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn replay_cmd(cfg: &Path, frames: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bennunet"));
    c.args(["replay", "--frames", frames.to_str().unwrap(), "--navd-config", cfg.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    c.args(["--models", root().join("models").to_str().unwrap()]);
    c
}

/// The header the replay sends with a frame: MapCam, the capture time as the mission time.
fn header_of(f: &replay::ReplayFrame, sequence: u64, time_ns: u64) -> FrameHeader {
    FrameHeader {
        sequence,
        capture_time_ns: time_ns,
        mission_time_ns: time_ns,
        camera_id: 1,
        width: f.width,
        height: f.width,
        bit_depth: f.bit_depth,
        exposure_us: 1000,
        crc32: pixels_crc32(&f.pixels),
        ..FrameHeader::default()
    }
}

fn poses_of(path: &Path) -> Vec<PoseMessage> {
    telemetry::read(path).unwrap().records.iter().filter_map(|r| if let Record::Pose(p) = r { Some(*p) } else { None }).collect()
}

#[test]
fn replay_through_navd_matches_the_estimator_in_process_bit_for_bit() {
    let dir = common::temp_dir("navd-e2e");
    let (cfg_path, cfg) = config(&dir, "e2e");
    let fdir = frames(&dir, 6);
    let navd = Daemon::start(&cfg_path);
    let out = dir.join("replay");
    let st = replay_cmd(&cfg_path, &fdir, &out).args(["--timeout-ms", "20000"]).status().unwrap();
    assert!(st.success(), "replay failed");
    let got = poses_of(&out.join("poses.bin"));
    assert_eq!(got.iter().map(|p| p.frame_sequence).collect::<Vec<_>>(), (0..6).collect::<Vec<u64>>(), "every frame answered, in order");
    // The same frames through the same code in this process.
    let mut proc = Processor::of_config(&cfg, &root().join("models"), &root()).unwrap();
    for (k, (f, p)) in replay::load_frames(&fdir, Split::Test, None).unwrap().iter().zip(&got).enumerate() {
        // The roll prior the replay sent (its default simulation of the attitude system).
        let prior = f.truth.as_ref().map(|t| RollPriorSim::default().prior_deg(t.roll_deg, k as u64));
        assert!(prior.is_some(), "labelled frames carry a roll prior");
        // Untimed frames: the replay sends the capture time as the mission time.
        let h = header_of(f, p.frame_sequence, p.capture_time_ns).with_roll_prior(prior);
        let want = proc.process(&h, &f.pixels, 0, Instant::now());
        assert!(p.status <= Status::LowConfidence as u8, "{p:?}");
        assert_eq!(p.pose_bits(), want.pose_bits(), "frame {}", p.frame_sequence);
    }
    let status = navd.stop();
    assert!(status.success(), "navd exit {status:?}");
    let log = telemetry::read(&dir.join("telemetry.bin")).unwrap();
    assert_eq!(log.trailing_bytes, 0);
    let logged = log.records.iter().filter(|r| matches!(r, Record::Pose(_))).count();
    assert_eq!(logged, 6);
    let last = log.records.iter().rev().find_map(|r| if let Record::Health(h) = r { Some(*h) } else { None }).unwrap();
    assert_eq!((last.state, last.frames_processed), (2, 6), "final heartbeat after a clean stop");
    // A truncated telemetry file still reads up to its last whole record.
    let bytes = std::fs::read(dir.join("telemetry.bin")).unwrap();
    let cut = telemetry::parse(&bytes[..bytes.len() - 3]).unwrap();
    assert_eq!(cut.records.len(), log.records.len() - 1);
    assert!(cut.trailing_bytes > 0 && cut.corrupt_at.is_none());
}

#[test]
fn a_camera_that_dies_and_comes_back_is_picked_up() {
    let dir = common::temp_dir("navd-restart");
    let (cfg_path, _) = config(&dir, "restart");
    let fdir = frames(&dir, 4);
    let navd = Daemon::start(&cfg_path);
    let node = services::node("restart-watch").unwrap();
    let (_, c) = config(&dir, "restart");
    let sink = PoseSink::open(&node, &c.services).unwrap();
    wait_ready(&sink);
    // A publisher killed mid-run (SIGKILL: no clean-up of its ports).
    let mut first = replay_cmd(&cfg_path, &fdir, &dir.join("r1")).args(["--rate", "2"]).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    first.kill().unwrap();
    first.wait().unwrap();
    // Its successor starts again at sequence 0 and gets every frame answered.
    let out = dir.join("r2");
    let st = replay_cmd(&cfg_path, &fdir, &out).args(["--timeout-ms", "20000"]).status().unwrap();
    assert!(st.success());
    let got = poses_of(&out.join("poses.bin"));
    assert_eq!(got.iter().map(|p| p.frame_sequence).collect::<Vec<_>>(), vec![0, 1, 2, 3]);
    assert!(navd.stop().success());
}

#[test]
fn malformed_frames_get_an_invalid_frame_status() {
    let dir = common::temp_dir("navd-bad");
    let (cfg_path, cfg) = config(&dir, "bad");
    let navd = Daemon::start(&cfg_path);
    let node = services::node("bad-camera").unwrap();
    let cam = CameraPort::open(&node, &cfg.services).unwrap();
    let sink = PoseSink::open(&node, &cfg.services).unwrap();
    wait_ready(&sink);
    let good: Vec<u16> =
        (0..224 * 224).map(|i| if (i % 224 as usize) > 80 && (i / 224) > 80 && (i % 224) < 150 && (i / 224) < 150 { 180 } else { 0 }).collect();
    let h = |seq: u64| FrameHeader {
        sequence: seq,
        capture_time_ns: 1,
        camera_id: 7,
        width: 224,
        height: 224,
        bit_depth: 8,
        exposure_us: 500,
        crc32: 0,
        ..FrameHeader::default()
    };
    let mut hot = good.clone();
    hot[5] = 300;
    let black = vec![0u16; 224 * 224];
    let cases: Vec<(FrameHeader, Vec<u16>, bool, u8, u8)> = vec![
        // header, pixels, compute CRC, expected status, expected fault
        (h(0), good.clone(), false, Status::InvalidFrame as u8, FrameFault::code(Some(FrameFault::Crc))),
        (FrameHeader { exposure_us: 0, ..h(1) }, good.clone(), true, Status::InvalidFrame as u8, FrameFault::code(Some(FrameFault::Exposure))),
        (FrameHeader { width: 300, ..h(2) }, good.clone(), true, Status::InvalidFrame as u8, FrameFault::code(Some(FrameFault::NotSquare))),
        (h(3), hot, true, Status::InvalidFrame as u8, FrameFault::code(Some(FrameFault::PixelRange))),
        (FrameHeader { bit_depth: 4, ..h(4) }, good.clone(), true, Status::InvalidFrame as u8, FrameFault::code(Some(FrameFault::BitDepth))),
        (h(5), black, true, Status::TargetNotFound as u8, FrameFault::code(None)),
        (h(6), vec![0u16; 100], true, Status::InvalidFrame as u8, FrameFault::code(Some(FrameFault::PixelCount))),
        (
            FrameHeader { roll_prior_valid: 3, ..h(7) },
            good.clone(),
            true,
            Status::InvalidFrame as u8,
            FrameFault::code(Some(FrameFault::NoRollPrior)),
        ),
    ];
    for (hd, px, crc, status, fault) in cases {
        if crc {
            cam.send(hd, &px).unwrap()
        } else {
            cam.send_raw(FrameHeader { crc32: 0xdead_beef, ..hd }, &px).unwrap()
        }
        let t = Instant::now();
        let p = loop {
            if let Some(p) = sink.next(Duration::from_millis(200)).unwrap() {
                break p;
            }
            assert!(t.elapsed() < Duration::from_secs(20), "frame {} not answered", hd.sequence);
        };
        assert_eq!((p.frame_sequence, p.status, p.fault), (hd.sequence, status, fault), "{p:?}");
        assert!(p.position_m.iter().chain(&p.q_bc).all(|v| v.is_finite()));
    }
    assert!(navd.stop().success());
}

#[test]
fn waits_with_no_time_left_return_at_once() {
    // A timeout that rounds to zero microseconds is "no timeout" to the socket under the
    // listener; with no event coming, such a wait would never return.
    let dir = common::temp_dir("navd-zero-wait");
    let (_, c) = config(&dir, "zero-wait");
    let (tx, rx) = std::sync::mpsc::channel();
    let services = c.services.clone();
    std::thread::spawn(move || {
        let node = services::node("zero-wait").unwrap();
        let sink = PoseSink::open(&node, &services).unwrap();
        let frames = services::FramePort::open(&node, &services).unwrap();
        for t in [Duration::ZERO, Duration::from_nanos(500), Duration::from_micros(999)] {
            assert!(sink.next(t).unwrap().is_none());
            frames.wait(t).unwrap();
        }
        tx.send(()).unwrap();
    });
    assert!(rx.recv_timeout(Duration::from_secs(20)).is_ok(), "a wait with no time left blocked");
}

#[test]
fn unlabelled_frames_carry_the_given_roll_prior() {
    let dir = common::temp_dir("navd-unlabelled");
    let (cfg_path, _) = config(&dir, "unlabelled");
    // A directory of bare PNGs (no labels): the frames of a small labelled set.
    let set = frames(&dir, 3);
    let bare = dir.join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    for e in std::fs::read_dir(set.join("images")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, bare.join(p.file_name().unwrap())).unwrap();
    }
    let needs = Estimator::load(&root().join("models"), &EstimatorConfig::default()).unwrap().needs_roll_prior();
    let navd = Daemon::start(&cfg_path);
    let run = |tag: &str, extra: &[&str]| -> Vec<PoseMessage> {
        let out = dir.join(tag);
        let st = replay_cmd(&cfg_path, &bare, &out).args(["--timeout-ms", "20000"]).args(extra).stdout(Stdio::null()).status().unwrap();
        assert!(st.success(), "replay {tag} failed");
        poses_of(&out.join("poses.bin"))
    };
    let none = run("none", &[]);
    let given = run("given", &["--unlabelled-roll-deg", "20"]);
    // One prior per frame from the attitude system's log (file name order = send order).
    let mut names: Vec<String> = std::fs::read_dir(&bare).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    let want: Vec<f64> = (0..names.len()).map(|k| 10.0 + 37.5 * k as f64).collect();
    let log = dir.join("roll_priors.csv");
    let lines: String = names.iter().zip(&want).map(|(n, d)| format!("{n},{d}\n")).collect();
    std::fs::write(&log, format!("file,roll_prior_deg\n{lines}")).unwrap();
    let logged = run("logged", &["--roll-priors", log.to_str().unwrap()]);
    // A frame missing from the log: refused before anything is sent, naming the frame.
    let short = dir.join("short_priors.csv");
    std::fs::write(&short, names[1..].iter().map(|n| format!("{n},5\n")).collect::<String>()).unwrap();
    let out = replay_cmd(&cfg_path, &bare, &dir.join("short")).args(["--roll-priors", short.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains(&names[0]) && err.contains("short_priors.csv"), "{err}");
    assert!(navd.stop().success());
    assert_eq!((none.len(), given.len(), logged.len()), (5, 5, 5), "every frame answered");
    // Without a prior a north-up bundle refuses every frame with a target; with one, or
    // with a free-roll bundle, frames get poses.
    let refused = |p: &PoseMessage| p.status == Status::InvalidFrame as u8 && p.fault == FrameFault::code(Some(FrameFault::NoRollPrior));
    let posed = |ps: &[PoseMessage]| ps.iter().filter(|p| p.status <= Status::LowConfidence as u8).count();
    if needs {
        assert!(none.iter().all(|p| refused(p) || p.status == Status::TargetNotFound as u8), "{none:?}");
        assert_eq!(posed(&none), 0);
    } else {
        assert!(!none.iter().any(refused));
    }
    assert!(!given.iter().any(refused) && posed(&given) > 0, "{given:?}");
    assert!(posed(&logged) > 0, "{logged:?}");
    if needs && Estimator::load(&root().join("models"), &EstimatorConfig::default()).unwrap().roll_from_prior() {
        // The roll of a north-up bundle is the frame's own prior: each pose says which one
        // it was sent.
        for (p, w) in logged.iter().zip(&want).filter(|(p, _)| p.status <= Status::LowConfidence as u8) {
            let d = (p.roll_deg - w).rem_euclid(360.0);
            assert!(d.min(360.0 - d) < 1e-3, "frame {}: roll {} for the logged prior {w}", p.frame_sequence, p.roll_deg);
        }
    }
}

fn signal(child: &Child, sig: &str) {
    assert!(Command::new("kill").args([sig, &child.id().to_string()]).status().unwrap().success());
}

/// Waits for the process to end (at most `secs`) and returns its status.
fn ended(child: &mut Child, secs: u64) -> Option<std::process::ExitStatus> {
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(secs) {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    None
}

fn health_of(path: &Path) -> Vec<bennunet::flight::messages::HealthMessage> {
    telemetry::read(path).unwrap().records.iter().filter_map(|r| if let Record::Health(h) = r { Some(*h) } else { None }).collect()
}

/// systemd stops a unit with SIGTERM followed at once by SIGCONT (systemd.kill(5)):
/// iceoryx2's signal capture kept only the last signal, so navd ran on until SIGKILL.
/// Each stop must end navd with a final heartbeat in its telemetry.
#[test]
fn sigterm_followed_by_sigcont_stops_navd_every_time() {
    let dir = common::temp_dir("navd-sigcont");
    let (cfg_path, cfg) = config(&dir, "sigcont");
    let node = services::node("sigcont-watch").unwrap();
    let sink = PoseSink::open(&node, &cfg.services).unwrap();
    for k in 0..5 {
        let mut navd = Daemon::start(&cfg_path);
        wait_ready(&sink);
        signal(&navd.0, "-TERM");
        signal(&navd.0, "-CONT");
        let st = ended(&mut navd.0, 10).unwrap_or_else(|| panic!("stop {k}: navd ignored SIGTERM + SIGCONT"));
        assert!(st.success(), "stop {k}: {st:?}");
        let h = health_of(&dir.join("telemetry.bin"));
        assert_eq!(h.last().map(|h| h.state), Some(2), "stop {k}: the last record is the stopping heartbeat");
        // Every start appended to the one record: k + 1 stopping heartbeats.
        assert_eq!(h.iter().filter(|h| h.state == 2).count(), k + 1);
        while sink.latest_health().is_some() {}
    }
}

/// A second navd on the same services would answer every frame twice.
#[test]
fn a_second_navd_on_the_same_services_refuses_to_start() {
    let dir = common::temp_dir("navd-twice");
    let (cfg_path, cfg) = config(&dir, "twice");
    let first = Daemon::start(&cfg_path);
    let node = services::node("twice-watch").unwrap();
    let sink = PoseSink::open(&node, &cfg.services).unwrap();
    wait_ready(&sink);
    let out = Command::new(env!("CARGO_BIN_EXE_navd"))
        .args(["--config", cfg_path.to_str().unwrap(), "--telemetry", dir.join("second.bin").to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("another navd already serves frame service"), "{err}");
    // The first one still runs and stops cleanly.
    assert!(first.stop().success());
}

/// After kill -9 the record holds every pose up to the last heartbeat's flush, and a
/// restarted navd appends to it instead of truncating it.
#[test]
fn kill_9_keeps_the_flight_record_and_a_restart_appends_to_it() {
    let dir = common::temp_dir("navd-kill9");
    let (cfg_path, cfg) = config(&dir, "kill9");
    let fdir = frames(&dir, 4);
    let mut navd = Daemon::start(&cfg_path);
    let node = services::node("kill9-watch").unwrap();
    let sink = PoseSink::open(&node, &cfg.services).unwrap();
    wait_ready(&sink);
    let st = replay_cmd(&cfg_path, &fdir, &dir.join("r1")).args(["--timeout-ms", "20000"]).stdout(Stdio::null()).status().unwrap();
    assert!(st.success());
    // Two heartbeat periods (100 ms) after the last pose: flushed at least once since.
    std::thread::sleep(Duration::from_millis(400));
    signal(&navd.0, "-KILL");
    ended(&mut navd.0, 10).expect("navd ends on SIGKILL");
    let tm = dir.join("telemetry.bin");
    let poses = poses_of(&tm);
    assert_eq!(poses.iter().map(|p| p.frame_sequence).collect::<Vec<_>>(), vec![0, 1, 2, 3], "every pose before the last flush");
    let before = telemetry::read(&tm).unwrap().records.len();
    // A restart keeps them (and the lock of the killed navd is gone with it). The killed
    // navd's last heartbeats are drained first: wait_ready must see the new one's.
    while sink.latest_health().is_some() {}
    let again = Daemon::start(&cfg_path);
    wait_ready(&sink);
    assert!(again.stop().success());
    let log = telemetry::read(&tm).unwrap();
    assert!(log.records.len() > before, "appended: {} records, {before} before", log.records.len());
    assert_eq!(poses_of(&tm).len(), 4);
}

/// The frame header's camera attitude reaches the estimator through navd's frame path
/// where `[estimator] attitude_use` takes it: with `full`, each pose's direction is off
/// the truth by exactly the angle between the shift net's ray and the true one (the
/// attitude sent is the true one) and its flags say so; with `none`, a header with an
/// attitude gives the same bits as one without.
#[test]
fn the_header_s_attitude_places_the_camera_where_navd_takes_it() {
    use bennunet::estimator::AttitudeUse;
    let dir = common::temp_dir("navd-attitude");
    let (_, cfg) = config(&dir, "attitude");
    let fdir = frames(&dir, 4);
    let full_cfg = NavdConfig { estimator: EstimatorConfig { attitude_use: AttitudeUse::Full, ..cfg.estimator.clone() }, ..cfg.clone() };
    let models = root().join("models");
    let (mut without, mut with) = (Processor::of_config(&cfg, &models, &root()).unwrap(), Processor::of_config(&cfg, &models, &root()).unwrap());
    let mut full = Processor::of_config(&full_cfg, &models, &root()).unwrap();
    let camera = *Estimator::load(&models, &cfg.estimator).unwrap().camera();
    let angle = |a: &nalgebra::Vector3<f64>, b: &nalgebra::Vector3<f64>| a.normalize().dot(&b.normalize()).clamp(-1.0, 1.0).acos();
    let mut posed = 0;
    for (k, f) in replay::load_frames(&fdir, Split::Test, None).unwrap().iter().enumerate() {
        let t = f.truth.as_ref().unwrap();
        let h = header_of(f, k as u64, 1_000_000 * k as u64).with_roll_prior(Some(t.roll_deg)).with_sun(f.sun_cam);
        let a = without.process(&h, &f.pixels, 0, Instant::now());
        let b = with.process(&h.with_attitude(Some(t.q_bc)), &f.pixels, 0, Instant::now());
        assert_eq!(a.pose_bits(), b.pose_bits(), "frame {k}: attitude_use none read the attitude");
        let p = full.process(&h.with_attitude(Some(t.q_bc)), &f.pixels, 0, Instant::now());
        if p.status > Status::LowConfidence as u8 {
            continue;
        }
        posed += 1;
        use bennunet::flight::messages::flags;
        assert_eq!(p.flags & (flags::LATITUDE_KNOWN | flags::LINE_OF_SIGHT_KNOWN), flags::LATITUDE_KNOWN | flags::LINE_OF_SIGHT_KNOWN, "frame {k}");
        assert_eq!(b.flags & (flags::LATITUDE_KNOWN | flags::LINE_OF_SIGHT_KNOWN), 0, "frame {k}: none took it");
        // the truth's shift is at the frame's scale, the pose's at the bundle's source size
        let s = camera.width as f64 / f.width as f64;
        let ray = |d: [f64; 2]| bennunet::attitude::target_direction_c(&camera, d);
        let centre_err = angle(&ray([p.shift_px[0] as f64, p.shift_px[1] as f64]), &ray([t.shift_px[0] * s, t.shift_px[1] * s]));
        let dir_err = angle(&p.position_m.into(), &t.position_m.into());
        assert!((dir_err - centre_err).abs() < 1e-6 * (1.0 + centre_err), "frame {k}: direction {dir_err} rad, the centre's ray {centre_err} rad");
    }
    assert!(posed >= 2, "only {posed} of 4 frames posed");
}
