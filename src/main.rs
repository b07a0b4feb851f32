//! `bennunet`: the ground tool (render, validate-render, throughput, shape-info).

use anyhow::{Context, Result, bail};
use bennunet::attitude::{self, Pointing};
use bennunet::camera::{Camera, CameraPreset};
use bennunet::config::{PROCEDURAL, ProjectConfig};
use bennunet::geometry::LatLon;
use bennunet::imaging::{GrayImage, side_by_side};
use bennunet::render::{Antialias, RenderSettings, Renderer, View};
use bennunet::scene::SceneAssets;
use bennunet::shape::LengthUnit;
use bennunet::validate::{self, RealFrame};
use clap::{Args, Parser, Subcommand};
use nalgebra::Vector3;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(name = "bennunet", version, about = "Optical navigation around Bennu: synthetic images, data sets, networks, flight")]
struct Cli {
    /// Project config (default: config/bennunet.toml when present, else built-in defaults).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Data directory (overrides BENNUNET_DATA and the config's data_dir).
    #[arg(long, global = true)]
    data_dir: Option<PathBuf>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render one synthetic image (PNG) and its geometry (JSON).
    Render(RenderArgs),
    /// Render the real MapCam frame's geometry and compare (NCC, SSIM) with the frame and reference renders.
    ValidateRender(ValidateArgs),
    /// Measure renderer throughput (images/s) on all threads.
    Throughput(ThroughputArgs),
    /// Print vertex/face counts, volume, centroid and bounds of shape models.
    ShapeInfo(ShapeInfoArgs),
    /// Generate (or --resume, --verify, --preview) data sets from specs in config/datasets/.
    Dataset(DatasetArgs),
    /// Load an ONNX model in tract, run it, compare with expected outputs, list its kernels.
    NnCheck(NnCheckArgs),
    /// Run the estimator over a labelled data set (and the real frames): errors, status counts, latency per stage, int8 vs float.
    Eval(EvalArgs),
    /// The navigation filter alone again over a recorded arc (filter_inputs.csv of `bennunet eval` on a trajectory set) under another [filter]: seconds where the eval takes minutes.
    Refilter(RefilterArgs),
    /// Render-and-compare refinement over a labelled set: from the estimator's fixes and/or the truth moved by given errors (the basin of convergence).
    Refine(RefineArgs),
    /// Hardware-in-the-loop replay: publish image files as camera frames to a running navd and report its poses.
    Replay(ReplayArgs),
    /// Print a navd telemetry log (postcard records), or convert it to CSV.
    Telemetry(TelemetryArgs),
}

#[derive(Args)]
struct RefilterArgs {
    /// filter_inputs.csv written by `bennunet eval` on a trajectory set (each frame's fix
    /// and refined answer as that run gave them, and the truth); several: each in turn.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// One line per arc instead of the tables (for sweeps): filtered median / p95 % of
    /// range, NEES in band position / velocity / state, the position's and the state's
    /// share above their bands, the state's below, the median NEES of the position and of
    /// the velocity given it, answers accepted.
    #[arg(long)]
    brief: bool,
    /// navd config whose [filter] runs (default: the project config's navd_config).
    #[arg(long)]
    navd_config: Option<PathBuf>,
    /// Override a key of the navd config: KEY=VALUE with a dotted key and a TOML value,
    /// e.g. --set filter.refined_bias_share=0.1 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Bundle whose [residuals] give the fixes' sigma (default: the navd config's models,
    /// as `bennunet eval`).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Output directory for filter.csv, breakdown.txt and summary.json.
    #[arg(long, default_value = "out/refilter")]
    out: PathBuf,
}

#[derive(Args)]
struct ReplayArgs {
    /// A labelled data set (its split is replayed, errors reported) or a directory of PNGs.
    #[arg(long)]
    frames: PathBuf,
    /// Split of a labelled set.
    #[arg(long, default_value = "test")]
    split: String,
    #[arg(long)]
    limit: Option<usize>,
    /// Frames per second; without it, lockstep (each frame waits for its pose).
    #[arg(long)]
    rate: Option<f64>,
    /// Longest wait for a pose, ms.
    #[arg(long, default_value_t = 5000)]
    timeout_ms: u64,
    /// First frame sequence number.
    #[arg(long, default_value_t = 0)]
    start_seq: u64,
    /// Send the frames this many times over (a long run from a small sample).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// The navd config whose [services] to use (default: navd_config of the project
    /// config, config/navd.toml).
    #[arg(long)]
    navd_config: Option<PathBuf>,
    /// The bundle navd runs, for its source size, to compare shifts (default: that navd
    /// config's `models`, models/trunk).
    #[arg(long)]
    models: Option<PathBuf>,
    /// The roll prior (deg from north-up) sent with every frame that has no labels, e.g. a
    /// directory of real frames whose roll is known (a north-up bundle needs one).
    #[arg(long, conflicts_with = "roll_priors")]
    unlabelled_roll_deg: Option<f64>,
    /// Per-frame roll priors of an unlabelled frame directory: a CSV of
    /// `file,roll_prior_deg` lines (the attitude system's log beside the images).
    #[arg(long)]
    roll_priors: Option<PathBuf>,
    #[command(flatten)]
    onboard: OnboardArgs,
    #[arg(long, default_value = "out/replay")]
    out: PathBuf,
}

/// The simulated attitude system of the ground tools (eval, replay, refine): the roll
/// prior and the Sun direction each labelled frame carries (issue "Accuracy" lever 4;
/// the bundle's manifest says which it needs).
#[derive(Args)]
struct OnboardArgs {
    /// The simulated attitude system's roll error (deg): each labelled frame carries its
    /// true roll plus this Gaussian error as the roll prior (north-up bundles need it).
    #[arg(long, default_value_t = 1.0)]
    roll_prior_sigma_deg: f64,
    /// Seed of that error's draws (default: the simulator's own): another seed is another
    /// realisation of the attitude system over the same frames.
    #[arg(long)]
    roll_prior_seed: Option<u64>,
    /// Send no roll prior (a north-up bundle then answers every frame no_roll_prior).
    #[arg(long)]
    no_roll_prior: bool,
    /// Send no Sun direction (a bundle whose heads take `sun_cam` then answers every frame
    /// with a target no_sun_direction).
    #[arg(long)]
    no_sun: bool,
    /// Give each frame the camera attitude too (star tracker and the body's rotation),
    /// the true one turned by this Gaussian error per axis, deg: refinements then hold
    /// the pointing to it instead of searching the shift and roll, and the estimator
    /// takes what its `attitude_use` says (default: not given).
    #[arg(long)]
    attitude_sigma_deg: Option<f64>,
    /// Seed of that error's draws (default: the simulator's own).
    #[arg(long, requires = "attitude_sigma_deg")]
    attitude_seed: Option<u64>,
}

impl OnboardArgs {
    fn sim(&self) -> Result<Option<bennunet::attitude::RollPriorSim>> {
        let sigma_deg = self.roll_prior_sigma_deg;
        if !(sigma_deg.is_finite() && sigma_deg >= 0.0) {
            bail!("--roll-prior-sigma-deg must be a non-negative number of degrees, got {sigma_deg}");
        }
        let d = bennunet::attitude::RollPriorSim::default();
        Ok((!self.no_roll_prior).then_some(bennunet::attitude::RollPriorSim { sigma_deg, seed: self.roll_prior_seed.unwrap_or(d.seed) }))
    }

    fn get(&self) -> Result<bennunet::eval::Onboard> {
        let attitude = match self.attitude_sigma_deg {
            Some(s) if !(s.is_finite() && s >= 0.0) => bail!("--attitude-sigma-deg must be a non-negative number of degrees, got {s}"),
            Some(sigma_deg) => {
                Some(bennunet::attitude::AttitudeSim { sigma_deg, seed: self.attitude_seed.unwrap_or(bennunet::attitude::AttitudeSim::SEED) })
            }
            None => None,
        };
        Ok(bennunet::eval::Onboard { roll: self.sim()?, sun: !self.no_sun, attitude })
    }
}

#[derive(Args)]
struct TelemetryArgs {
    file: PathBuf,
    /// Write the pose records as CSV here.
    #[arg(long)]
    csv: Option<PathBuf>,
}

#[derive(Args)]
struct EvalArgs {
    /// Model bundle directory (manifest.toml; default: the navd config's `models`,
    /// models/trunk).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Labelled data set directory(ies) written by `bennunet dataset`.
    #[arg(long)]
    data: Vec<PathBuf>,
    /// Split to evaluate: test (held out), val or train.
    #[arg(long, default_value = "test")]
    split: String,
    /// Evaluate at most this many images per set.
    #[arg(long)]
    limit: Option<usize>,
    /// Which weights: int8, float or both (float needs the bundle's float/ twins).
    #[arg(long, value_enum, default_value_t = EvalPrecision::Both)]
    precision: EvalPrecision,
    /// The navd config whose [estimator], [filter] and [refine] sections to use (default:
    /// navd_config of the project config, config/navd.toml).
    #[arg(long)]
    navd_config: Option<PathBuf>,
    /// Sector classifier (overrides [estimator] classifier).
    #[arg(long, value_enum)]
    classifier: Option<bennunet::estimator::Classifier>,
    /// Border margin (overrides [estimator] border_margin; 0 = never run a second sector).
    #[arg(long)]
    border_margin: Option<f32>,
    /// The frames' field of view in degrees for every set (default: each set's own, from
    /// its labels; the real frames: [estimator] fov_deg); a set that differs is refused.
    #[arg(long)]
    fov_deg: Option<f64>,
    /// Where the roll comes from (overrides [estimator] roll_source).
    #[arg(long, value_enum)]
    roll_source: Option<bennunet::estimator::RollSource>,
    /// What the estimator takes from the frames' camera attitude (overrides [estimator]
    /// attitude_use; the frames carry one with --attitude-sigma-deg).
    #[arg(long, value_enum)]
    attitude_use: Option<bennunet::estimator::AttitudeUse>,
    /// Also evaluate the real frames of the data directory.
    #[arg(long)]
    real: bool,
    #[command(flatten)]
    onboard: OnboardArgs,
    /// Output directory for eval.csv and summary.json.
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
    /// Trajectory sets: do not run the navigation filter (navd config's [filter] as the
    /// estimator's prior and the filtered state) even where `enabled = true`.
    #[arg(long)]
    no_filter: bool,
    /// Trajectory sets: replace COUNT fixes from frame START with wrong-sector ones
    /// (START,COUNT).
    #[arg(long, value_parser = parse_pair)]
    inject_wrong: Option<(usize, usize)>,
    /// Trajectory sets: drop COUNT frames from frame START (START,COUNT).
    #[arg(long, value_parser = parse_pair)]
    inject_drop: Option<(usize, usize)>,
    /// Trajectory sets: a camera restart before this frame.
    #[arg(long)]
    inject_restart: Option<usize>,
    /// Write the int8 fixes' per-sector residuals (median error / range of status-ok
    /// fixes, by the sector the estimator chose; sectors with fewer than 10 such frames
    /// left 0 = not measured) into the bundle's manifest.toml as `[residuals]`, the
    /// navigation filter's measurement model. Measured over every --data set given.
    #[arg(long)]
    record_residuals: bool,
    /// Trajectory sets: the filter's state seeds render-and-compare refinements of the
    /// frames (`[refine]` of the project config: candidates, search, `period_s`, the
    /// start's largest sigma, the answer's sigma), a converged one a measurement of the
    /// filter (docs/refine.md "Seeded by the filter").
    #[arg(long)]
    refine: bool,
    /// With --refine: the least time between two refinements, s (overrides [refine] period_s).
    #[arg(long)]
    refine_period_s: Option<f64>,
    /// With --refine: the frames after a refinement's own at which its answer enters the
    /// filter, as navd's `[refine] lag_frames` (default 0: at its own frame).
    #[arg(long)]
    refine_lag_frames: Option<u32>,
    /// With --refine: the candidates' shape model (overrides [refine] shape).
    #[arg(long)]
    refine_shape: Option<String>,
}

#[derive(Args)]
struct RefineArgs {
    /// Labelled data set directory written by `bennunet dataset`.
    #[arg(long, required_unless_present = "real", conflicts_with = "real")]
    data: Option<PathBuf>,
    /// Refine the real MapCam frames of the data directory instead (those `eval --real`
    /// evaluates), from their SUMFILE / SPICE pose and from it moved by --basin-pct in
    /// --directions random directions: the best pose the frame and the shape model allow,
    /// beside the pose, with an overlay per frame (frame | render at the pose | at the best match).
    #[arg(long, conflicts_with_all = ["split", "limit", "models", "no_estimator"])]
    real: bool,
    /// With --real: random directions per --basin-pct error and frame.
    #[arg(long, default_value_t = 8)]
    directions: u64,
    /// Split: test (held out), val or train.
    #[arg(long, default_value = "test")]
    split: String,
    /// Refine at most this many frames (each refinement renders up to [refine]
    /// max_renders candidates a search, two searches with verify_offset_pct).
    #[arg(long, default_value_t = 30)]
    limit: usize,
    /// Model bundle of the estimator whose fixes are the first start (default: the
    /// project's navd config's `models`, models/trunk).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Also start from the truth moved by each of these errors, % of range in a random
    /// direction (comma-separated): the basin of convergence.
    #[arg(long, value_delimiter = ',')]
    basin_pct: Vec<f64>,
    /// ... with the true shift moved by this many px (of the frame) in a random direction
    /// too: the shift net's error the loop's starts carry (0: the true shift)
    #[arg(long, default_value_t = 0.0)]
    basin_shift_px: f64,
    /// Do not start from the estimator's fixes (only the --basin-pct starts).
    #[arg(long)]
    no_estimator: bool,
    /// Shape model of the candidates (overrides [refine] shape).
    #[arg(long)]
    shape: Option<String>,
    #[command(flatten)]
    onboard: OnboardArgs,
    /// Output directory for refine.csv and summary.json.
    #[arg(long, default_value = "out/refine")]
    out: PathBuf,
}

/// `--models` of eval, refine and replay: the flag's bundle, else the navd config's (what
/// the body's navd flies).
fn bundle_dir(flag: Option<&PathBuf>, navd: &bennunet::flight::navd::NavdConfig) -> PathBuf {
    flag.cloned().unwrap_or_else(|| PathBuf::from(&navd.models))
}

/// `--split` of eval, refine and replay.
fn parse_split(s: &str) -> Result<bennunet::dataset::labels::Split> {
    match bennunet::dataset::labels::Split::parse(s) {
        Some(split) => Ok(split),
        None => bail!("--split must be test, val or train, got '{s}'"),
    }
}

fn parse_pair(s: &str) -> std::result::Result<(usize, usize), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("'{s}' is not START,COUNT"))?;
    let n = |v: &str| v.trim().parse::<usize>().map_err(|_| format!("'{v}' in '{s}' is not a frame count"));
    Ok((n(a)?, n(b)?))
}

/// `bennunet eval --precision`.
#[derive(Clone, Copy, PartialEq, Eq, Debug, clap::ValueEnum)]
enum EvalPrecision {
    Int8,
    Float,
    /// int8, then float when the bundle has its float twins.
    Both,
}

#[derive(Args)]
struct NnCheckArgs {
    model: PathBuf,
    /// Input shape(s), e.g. 1,1,112,112 (one per input, in order).
    #[arg(long = "shape", required = true, value_delimiter = ';')]
    shapes: Vec<String>,
    /// JSON with "inputs" (flat f32 arrays) and "outputs" (expected flat arrays) to compare against.
    #[arg(long)]
    io: Option<PathBuf>,
    /// Timed runs for the latency figure.
    #[arg(long, default_value_t = 20)]
    runs: usize,
}

#[derive(Args)]
struct DatasetArgs {
    /// Spec files or directories of specs (e.g. config/datasets/sr.toml, config/datasets).
    #[arg(required = true)]
    specs: Vec<PathBuf>,
    /// Where the sets go (one directory per set).
    #[arg(long, default_value = "data/datasets")]
    out: PathBuf,
    /// Override the number of train + validation images (sequences).
    #[arg(long)]
    count: Option<usize>,
    /// Override the number of held-out test images (sequences).
    #[arg(long)]
    test_count: Option<usize>,
    /// Override the shape model.
    #[arg(long)]
    shape: Option<String>,
    /// Override the image size.
    #[arg(long)]
    size: Option<u32>,
    /// Override the camera preset (its altitude band comes along unless the spec sets one).
    #[arg(long)]
    preset: Option<CameraPreset>,
    /// Override: no albedo map.
    #[arg(long)]
    no_albedo: bool,
    /// Only these sectors of regional specs.
    #[arg(long, value_delimiter = ',')]
    sectors: Option<Vec<u32>>,
    /// Override any spec key before the others: KEY=VALUE with a dotted key and a TOML
    /// value, e.g. --set 'augment.roll_deg=[-50, 50]' --set name=effects_rr (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Complete an interrupted set.
    #[arg(long)]
    resume: bool,
    /// Re-check counts and checksums of existing sets (no rendering).
    #[arg(long)]
    verify: bool,
    /// Write a contact sheet preview.png per set (after generating, or of existing sets with --verify).
    #[arg(long)]
    preview: bool,
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args, Clone)]
struct SceneArgs {
    /// Shape model: 'procedural', an alias from [shapes] in the config, or a path (absolute or under the data directory).
    #[arg(long, default_value = PROCEDURAL)]
    shape: String,
    /// Length unit of the shape file.
    #[arg(long, default_value = "auto")]
    units: LengthUnit,
    /// Plain surface (no albedo map).
    #[arg(long)]
    no_albedo: bool,
    /// Samples per pixel along each axis (1..=4), overriding the config.
    #[arg(long)]
    supersample: Option<u32>,
    /// Anti-aliasing: limb (coverage at the limb, one shading sample per interior pixel) or full (every sample shaded).
    #[arg(long)]
    antialias: Option<Antialias>,
    /// Disable cast shadows.
    #[arg(long)]
    no_shadows: bool,
    /// Facet normals instead of interpolated vertex normals.
    #[arg(long)]
    facet_normals: bool,
}

#[derive(Args)]
struct RenderArgs {
    #[command(flatten)]
    scene: SceneArgs,
    /// Camera preset: mapcam (3.97 deg), samcam (20.44 deg), 2xsamcam (40.88 deg).
    #[arg(long, default_value = "mapcam")]
    preset: CameraPreset,
    /// Full field of view in degrees (overrides the preset's).
    #[arg(long)]
    fov: Option<f64>,
    /// Image size in pixels (square).
    #[arg(long, default_value_t = 224)]
    size: u32,
    /// Camera position x,y,z in metres, body frame (instead of --lat/--lon/--altitude).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, conflicts_with_all = ["lat", "lon", "altitude"])]
    position: Option<Vector3<f64>>,
    #[arg(long, allow_hyphen_values = true)]
    lat: Option<f64>,
    #[arg(long, allow_hyphen_values = true)]
    lon: Option<f64>,
    /// Altitude above the body's mean radius ([body] mean_radius_m), metres (default: the preset's mid band: 10 km, 2 km, 750 m).
    #[arg(long)]
    altitude: Option<f64>,
    /// Roll about the boresight, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    roll: f64,
    /// Target shift dx,dy in pixels (projection of the body origin minus the image centre).
    #[arg(long, value_parser = parse_vec2, allow_hyphen_values = true, default_value = "0,0")]
    shift: [f64; 2],
    /// Direction towards the Sun x,y,z, body frame (default: camera latitude, longitude + 30 deg).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true, conflicts_with_all = ["sun_lat", "sun_lon"])]
    sun: Option<Vector3<f64>>,
    #[arg(long, allow_hyphen_values = true)]
    sun_lat: Option<f64>,
    #[arg(long, allow_hyphen_values = true)]
    sun_lon: Option<f64>,
    /// Brightness factor (1 + b).
    #[arg(long, default_value_t = 1.0)]
    brightness: f64,
    /// Gaussian sensor noise, standard deviation as a fraction of full scale.
    #[arg(long, default_value_t = 0.0)]
    noise_sigma: f64,
    /// Seed of the noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// PNG bit depth: 8 or 16.
    #[arg(long, default_value_t = 8)]
    bits: u32,
    /// Output PNG.
    #[arg(long, short)]
    out: PathBuf,
    /// Geometry JSON (default: the output path with .json).
    #[arg(long)]
    meta: Option<PathBuf>,
}

#[derive(Args)]
struct ValidateArgs {
    /// Shape models to compare (default: every alias in [shapes]).
    #[arg(long = "shape", num_args = 1..)]
    shapes: Vec<String>,
    #[arg(long, default_value = "auto")]
    units: LengthUnit,
    #[arg(long)]
    no_albedo: bool,
    #[arg(long)]
    supersample: Option<u32>,
    /// Anti-aliasing for the comparison (full shades every sample; limb is the data-set default).
    #[arg(long, default_value = "full")]
    antialias: Antialias,
    /// Where to write side-by-side PNGs and the JSON table (nothing written if absent).
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// Also run the convention checks (image orientation, albedo longitude origin) on the first shape.
    #[arg(long)]
    convention_checks: bool,
}

#[derive(Args)]
struct ThroughputArgs {
    #[command(flatten)]
    scene: SceneArgs,
    #[arg(long, default_value = "mapcam")]
    preset: CameraPreset,
    #[arg(long, default_value_t = 224)]
    size: u32,
    /// Altitude band min,max in metres (default: the preset's band).
    #[arg(long, value_parser = parse_vec2)]
    altitudes: Option<[f64; 2]>,
    #[arg(long, default_value_t = 2000)]
    count: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

#[derive(Args)]
struct ShapeInfoArgs {
    /// Shape names (procedural, aliases, paths); default: every alias plus procedural.
    shapes: Vec<String>,
    #[arg(long, default_value = "auto")]
    units: LengthUnit,
}

fn parse_floats<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {N} comma-separated numbers, got '{s}'"));
    }
    let mut out = [0.0f64; N];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p.parse().map_err(|_| format!("'{p}' is not a number"))?;
        if !o.is_finite() {
            return Err(format!("'{p}' is not finite"));
        }
    }
    Ok(out)
}

/// A command-line value named as in the config files (the enum's serde name), so the flag
/// and the `[estimator]` key accept the same words; the error lists them.
fn parse_vec3(s: &str) -> Result<Vector3<f64>, String> {
    let v = parse_floats::<3>(s)?;
    Ok(Vector3::new(v[0], v[1], v[2]))
}

fn parse_vec2(s: &str) -> Result<[f64; 2], String> {
    parse_floats::<2>(s)
}

fn settings_from(cfg: &ProjectConfig, a: &SceneArgs) -> Result<RenderSettings> {
    let mut s = cfg.render.clone();
    if let Some(k) = a.supersample {
        s.supersample = k;
    }
    if let Some(m) = a.antialias {
        s.antialias = m;
    }
    s.shadows &= !a.no_shadows;
    s.smooth_normals &= !a.facet_normals;
    s.validate()?;
    Ok(s)
}

fn load_assets(cfg: &ProjectConfig, data_dir: Option<&Path>, shape: &str, units: LengthUnit, albedo: bool) -> Result<SceneAssets> {
    let t = std::time::Instant::now();
    let a = SceneAssets::load(cfg, data_dir, shape, units, albedo).with_context(|| format!("loading shape '{shape}'"))?;
    eprintln!(
        "shape {}: {} vertices, {} faces, volume {:.5} km^3 ({:.2} s){}",
        a.mesh.name,
        a.mesh.vertices.len(),
        a.mesh.faces.len(),
        a.mesh.volume_m3() * 1e-9,
        t.elapsed().as_secs_f64(),
        if a.mesh.notes.is_empty() { String::new() } else { format!("; {}", a.mesh.notes.join("; ")) }
    );
    Ok(a)
}

/// The data directory when a real shape needs it; procedural runs need none.
fn data_dir_for(cfg: &ProjectConfig, cli: Option<&Path>, shape: &str) -> Result<Option<PathBuf>> {
    if shape == PROCEDURAL {
        return Ok(cfg.data_dir(cli).ok());
    }
    Ok(Some(cfg.data_dir(cli)?))
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let cfg = ProjectConfig::load_or_default(cli.config.as_deref())?;
    match cli.cmd {
        Cmd::Render(a) => render(&cfg, cli.data_dir.as_deref(), a),
        Cmd::ValidateRender(a) => validate_render(&cfg, cli.data_dir.as_deref(), a),
        Cmd::Throughput(a) => throughput(&cfg, cli.data_dir.as_deref(), a),
        Cmd::ShapeInfo(a) => shape_info(&cfg, cli.data_dir.as_deref(), a),
        Cmd::Dataset(a) => dataset(&cfg, cli.data_dir.as_deref(), a),
        Cmd::NnCheck(a) => nn_check(a),
        Cmd::Eval(a) => eval(&cfg, cli.data_dir.as_deref(), a),
        Cmd::Refilter(a) => refilter(&cfg, a),
        Cmd::Refine(a) => refine(&cfg, cli.data_dir.as_deref(), a),
        Cmd::Replay(a) => replay(&cfg, a),
        Cmd::Telemetry(a) => telemetry(a),
    }
}

fn render(cfg: &ProjectConfig, dd: Option<&Path>, a: RenderArgs) -> Result<()> {
    if ![8, 16].contains(&a.bits) {
        bail!("--bits must be 8 or 16, got {}", a.bits);
    }
    if !(a.brightness.is_finite() && a.brightness >= 0.0) {
        bail!("--brightness must be a non-negative factor, got {}", a.brightness);
    }
    if !(a.noise_sigma.is_finite() && (0.0..=1.0).contains(&a.noise_sigma)) {
        bail!("--noise-sigma must be in [0, 1] (fraction of full scale), got {}", a.noise_sigma);
    }
    let settings = settings_from(cfg, &a.scene)?;
    let camera = match a.fov {
        Some(f) => Camera::new(f, a.size, a.size)?,
        None => Camera::from_preset(a.preset, a.size)?,
    };
    let position = match a.position {
        Some(p) => p,
        None => {
            let lat = a.lat.unwrap_or(0.0);
            if !(-90.0..=90.0).contains(&lat) {
                bail!("--lat must be in [-90, 90], got {lat}");
            }
            let band = a.preset.altitude_band_m();
            let alt = a.altitude.unwrap_or(0.5 * (band[0] + band[1]));
            let radius = cfg.body.mean_radius_m;
            if !(alt.is_finite() && alt > -radius) {
                bail!("--altitude {alt} m puts the camera at or below the body origin");
            }
            LatLon { lat_deg: lat, lon_deg: a.lon.unwrap_or(0.0) }.at_range(alt + radius)
        }
    };
    let ll = LatLon::of(&position)?;
    let sun = match a.sun {
        Some(s) => s,
        None => LatLon { lat_deg: a.sun_lat.unwrap_or(ll.lat_deg), lon_deg: a.sun_lon.unwrap_or(ll.lon_deg + 30.0) }.unit_vector(),
    };
    let pointing = Pointing { roll_deg: a.roll, shift_px: a.shift };
    let att = attitude::attitude(&position, &pointing, &camera)?;
    let dd = data_dir_for(cfg, dd, &a.scene.shape)?;
    let assets = load_assets(cfg, dd.as_deref(), &a.scene.shape, a.scene.units, !a.scene.no_albedo)?;
    let view = View { camera, position_b: position, attitude_bc: att, sun_b: sun, brightness: a.brightness };
    let t = std::time::Instant::now();
    let mut out = Renderer::new().render(&assets.scene(), &view, &settings)?;
    let dt = t.elapsed().as_secs_f64();
    bennunet::augment::gaussian_noise(&mut out.image, a.noise_sigma, a.seed);
    out.image.save_png(&a.out, a.bits)?;
    let meta_path = a.meta.unwrap_or_else(|| a.out.with_extension("json"));
    let mut meta = serde_json::to_value(&out.meta)?;
    meta["altitude_m"] = (out.meta.range_m - cfg.body.mean_radius_m).into();
    meta["roll_deg"] = pointing.roll_deg.into();
    meta["shift_px"] = serde_json::json!(pointing.shift_px);
    meta["brightness"] = a.brightness.into();
    meta["noise_sigma"] = a.noise_sigma.into();
    std::fs::write(&meta_path, serde_json::to_string_pretty(&meta)?).with_context(|| format!("writing {}", meta_path.display()))?;
    println!(
        "wrote {} ({}x{}, {} bit) and {}: lat {:.2} lon {:.2} range {:.1} m, phase {:.1} deg, lit {:.1} %, origin at {:?}, {:.1} ms",
        a.out.display(),
        camera.width,
        camera.height,
        a.bits,
        meta_path.display(),
        out.meta.lat_deg,
        out.meta.lon_deg,
        out.meta.range_m,
        out.meta.phase_deg,
        100.0 * out.meta.lit_fraction,
        out.meta.origin_px.map(|p| [(p[0] * 100.0).round() / 100.0, (p[1] * 100.0).round() / 100.0]),
        dt * 1e3
    );
    Ok(())
}

fn validate_render(cfg: &ProjectConfig, dd: Option<&Path>, a: ValidateArgs) -> Result<()> {
    let dd = cfg.data_dir(dd)?;
    let real = RealFrame::load_mapcam(&dd)?;
    let mut settings = cfg.render.clone();
    if let Some(k) = a.supersample {
        settings.supersample = k;
    }
    settings.antialias = a.antialias;
    settings.validate()?;
    let shapes: Vec<String> = if a.shapes.is_empty() { cfg.shapes.keys().cloned().collect() } else { a.shapes.clone() };
    let s = &real.sumfile;
    println!(
        "frame {} ({}): {}x{}, range {:.3} km, FOV {:.3} deg, phase {:.1} deg, lit area {:.1} % of the frame",
        s.name,
        s.time,
        s.npx,
        s.nln,
        s.scobj_km.norm(),
        real.view.camera.fov_deg(),
        s.scobj_km.normalize().dot(&(-s.sz.normalize())).acos().to_degrees(),
        100.0 * real.mask.iter().filter(|&&m| m).count() as f64 / real.mask.len() as f64
    );
    let refs: Vec<&str> = real.references.iter().map(|(l, _)| l.as_str()).collect();
    println!("\nNCC / SSIM over the real frame's lit area (albedo {}):", if a.no_albedo { "off" } else { "on" });
    println!("{:<22} {:>9} {:>15} {:>15}", "image", "faces", "vs real", refs.join(" | "));
    let mut rows = Vec::new();
    for (label, img) in &real.references {
        let sim = validate::similarity(img, &real.frame, &real.mask)?;
        println!("{:<22} {:>9} {:>7.3} / {:.3}   (reference render)", label, "-", sim.ncc, sim.ssim);
        rows.push(serde_json::json!({"image": label, "vs_real": sim}));
    }
    let mut first: Option<(SceneAssets, GrayImage)> = None;
    for shape in &shapes {
        let assets = load_assets(cfg, Some(&dd), shape, a.units, !a.no_albedo)?;
        let t = std::time::Instant::now();
        let out = real.render(&assets, &settings)?;
        let dt = t.elapsed().as_secs_f64();
        let vs_real = validate::similarity(&out.image, &real.frame, &real.mask)?;
        let mut cells = Vec::new();
        let mut vs_refs = serde_json::Map::new();
        for (label, img) in &real.references {
            let sim = validate::similarity(&out.image, img, &real.mask)?;
            cells.push(format!("{:.3} / {:.3}", sim.ncc, sim.ssim));
            vs_refs.insert(label.clone(), serde_json::to_value(sim)?);
        }
        println!("{:<22} {:>9} {:>7.3} / {:.3}   {}   ({:.2} s)", shape, assets.model.face_count(), vs_real.ncc, vs_real.ssim, cells.join(" | "), dt);
        rows.push(
            serde_json::json!({"image": shape, "faces": assets.model.face_count(), "vs_real": vs_real, "vs_references": vs_refs, "render_s": dt}),
        );
        if let Some(dir) = &a.out_dir {
            let ours = validate::display_scaled(&out.image, &real.mask, 0.35).resize(384, 384);
            let realv = validate::display_scaled(&real.frame, &real.mask, 0.35).resize(384, 384);
            let refv = validate::display_scaled(&real.references[1].1, &real.mask, 0.35).resize(384, 384);
            let sbs = side_by_side(&[&realv, &ours, &refv], 8);
            let p = dir.join(format!("validate_{shape}.png"));
            sbs.save_png(&p, 8)?;
        }
        if first.is_none() {
            first = Some((assets, out.image));
        }
    }
    if let Some(dir) = &a.out_dir {
        std::fs::create_dir_all(dir)?;
        let p = dir.join("validate_render.json");
        std::fs::write(&p, serde_json::to_string_pretty(&rows)?)?;
        println!("\nwrote {} and validate_<shape>.png (real | ours | terrasaur-3.24m)", p.display());
    }
    if a.convention_checks
        && let Some((assets, img)) = first
    {
        println!("\nconvention checks on {} (NCC vs real over the lit area):", assets.mesh.name);
        for (label, ncc) in validate::convention_checks(&real, assets, &img, &settings)? {
            println!("  {label:<40} {ncc:.3}");
        }
    }
    Ok(())
}

fn throughput(cfg: &ProjectConfig, dd: Option<&Path>, a: ThroughputArgs) -> Result<()> {
    let settings = settings_from(cfg, &a.scene)?;
    let dd = data_dir_for(cfg, dd, &a.scene.shape)?;
    let assets = load_assets(cfg, dd.as_deref(), &a.scene.shape, a.scene.units, !a.scene.no_albedo)?;
    let camera = Camera::from_preset(a.preset, a.size)?;
    let band = a.altitudes.unwrap_or(a.preset.altitude_band_m()).map(|h| h + cfg.body.mean_radius_m);
    if a.count == 0 {
        bail!("--count must be at least 1");
    }
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(t) = a.threads {
        pool = pool.num_threads(t);
    }
    let pool = pool.build()?;
    let bar = indicatif::ProgressBar::new(a.count as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} images, {per_sec}, eta {eta}")?);
    let report = pool.install(|| bennunet::throughput::measure(&assets, &settings, &camera, band, a.count, &|n| bar.inc(n)))?;
    bar.finish_and_clear();
    println!(
        "throughput: {:.1} images/s ({} images of {}x{} {} in {:.2} s, {} threads, {} faces, shadows {}, supersample {}, mean lit fraction {:.3})",
        report.images_per_s,
        report.images,
        report.size,
        report.size,
        a.preset,
        report.seconds,
        report.threads,
        report.faces,
        settings.shadows,
        settings.supersample,
        report.mean_lit_fraction
    );
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

fn shape_info(cfg: &ProjectConfig, dd: Option<&Path>, a: ShapeInfoArgs) -> Result<()> {
    let mut names = a.shapes.clone();
    if names.is_empty() {
        names.push(PROCEDURAL.to_string());
        names.extend(cfg.shapes.keys().cloned());
    }
    println!("{:<16} {:>8} {:>8} {:>11} {:>9} {:>24} {:>9}", "shape", "verts", "faces", "vol km^3", "edge m", "centroid m", "bound m");
    for n in names {
        let dd = data_dir_for(cfg, dd, &n)?;
        let path = cfg.resolve_shape(&n, dd.as_deref())?;
        let mesh = match path {
            None => bennunet::shape::procedural::generate(&cfg.procedural)?,
            Some(p) => bennunet::shape::load(&p, a.units)?,
        };
        let s = mesh.stats();
        println!(
            "{:<16} {:>8} {:>8} {:>11.5} {:>9.2} {:>24} {:>9.1}",
            n,
            s.vertices,
            s.faces,
            s.volume_m3 * 1e-9,
            s.mean_edge_m,
            format!("({:.1}, {:.1}, {:.1})", s.centroid_m[0], s.centroid_m[1], s.centroid_m[2]),
            s.bounding_radius_m
        );
        for note in &mesh.notes {
            println!("{:<16} note: {note}", "");
        }
    }
    Ok(())
}

fn dataset(cfg: &ProjectConfig, dd: Option<&Path>, a: DatasetArgs) -> Result<()> {
    use bennunet::dataset::{self, spec::DatasetSpec};
    use std::sync::atomic::{AtomicBool, Ordering};
    // Load, override and validate every spec before rendering anything.
    let mut specs: Vec<(PathBuf, DatasetSpec)> = Vec::new();
    for p in &a.specs {
        for (path, mut s) in DatasetSpec::load_all(p, &a.set)? {
            if let Some(c) = a.count {
                s.count = c;
            }
            if let Some(c) = a.test_count {
                s.test_count = c;
            }
            if let Some(sh) = &a.shape {
                s.scene.shape = sh.clone();
            }
            if let Some(z) = a.size {
                s.camera.size = z;
            }
            if let Some(pr) = a.preset {
                s.camera.preset = pr;
            }
            if a.no_albedo {
                s.scene.albedo = false;
            }
            if let (Some(secs), Some(r)) = (&a.sectors, s.regional.as_mut()) {
                r.sectors = secs.clone();
            }
            if s.kind == bennunet::dataset::spec::SetKind::Trajectory {
                // The body's GM and period unless the spec names its own (the manifest
                // records the values used).
                s.trajectory = Some(s.trajectory.take().unwrap_or_default().with_body(cfg.body.gm_m3_s2, cfg.body.rotation_period_h));
            }
            s.body_radius_m = cfg.body.mean_radius_m;
            s.validate(&path)?;
            for e in s.expand() {
                specs.push((path.clone(), e));
            }
        }
    }
    if a.verify {
        for (_, s) in &specs {
            let dir = a.out.join(&s.name);
            let m = dataset::verify(&dir)?;
            println!(
                "{}: ok ({} train, {} val, {} test images; labels sha256 {})",
                dir.display(),
                m.counts.train,
                m.counts.val,
                m.counts.test,
                &m.labels_sha256[..16]
            );
            if a.preview {
                println!("  preview {}", dataset::preview::contact_sheet(&dir, 8, 8, 112)?.display());
            }
        }
        return Ok(());
    }
    let stop: &'static AtomicBool = Box::leak(Box::new(AtomicBool::new(false)));
    ctrlc::set_handler(move || {
        if stop.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("\ninterrupt: finishing the current chunk (Ctrl-C again to quit now; --resume completes the set)");
    })?;
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(t) = a.threads {
        pool = pool.num_threads(t);
    }
    let pool = pool.build()?;
    // Scenes are loaded once per (shape, albedo).
    let mut cache: Vec<((String, bool), SceneAssets)> = Vec::new();
    let total: usize = specs.len();
    for (k, (path, s)) in specs.iter().enumerate() {
        let key = (s.scene.shape.clone(), s.scene.albedo);
        if !cache.iter().any(|(c, _)| *c == key) {
            let dd = data_dir_for(cfg, dd, &s.scene.shape)?;
            let assets = load_assets(cfg, dd.as_deref(), &s.scene.shape, LengthUnit::Auto, s.scene.albedo)
                .with_context(|| format!("spec {}", path.display()))?;
            cache.push((key.clone(), assets));
        }
        let assets = &cache.iter().find(|(c, _)| *c == key).map(|(_, a)| a).context("scene cache")?;
        let images = (s.count + s.test_count) * s.frames() as usize;
        let bar = indicatif::ProgressBar::new(images as u64);
        bar.set_style(indicatif::ProgressStyle::with_template(&format!(
            "[{}/{}] {{prefix}} {{bar:30}} {{pos}}/{{len}} {{per_sec}} eta {{eta}}",
            k + 1,
            total
        ))?);
        bar.set_prefix(s.name.clone());
        let opts = dataset::GenerateOptions { resume: a.resume, stop, progress: &|n| bar.inc(n), chunk_items: dataset::CHUNK_ITEMS };
        let report = pool.install(|| dataset::generate(s, assets, &cfg.render, &assets.photometry, &a.out, &opts));
        bar.finish_and_clear();
        let report = report?;
        if report.already_complete {
            println!("{}: already complete ({} images); --verify re-checks it", report.dir.display(), report.counts.images);
        } else {
            println!(
                "{}: {} images ({} train, {} val, {} test), rendered {} in {:.1} s = {:.1} images/s",
                report.dir.display(),
                report.counts.images,
                report.counts.train,
                report.counts.val,
                report.counts.test,
                report.rendered,
                report.seconds,
                report.rendered as f64 / report.seconds.max(1e-9)
            );
        }
        if a.preview {
            println!("  preview {}", dataset::preview::contact_sheet(&report.dir, 8, 8, 112)?.display());
        }
    }
    Ok(())
}

fn nn_check(a: NnCheckArgs) -> Result<()> {
    use bennunet::nn::Net;
    let shapes: Vec<Vec<usize>> = a
        .shapes
        .iter()
        .map(|s| s.split(',').map(|d| d.trim().parse::<usize>().with_context(|| format!("bad dimension '{d}' in --shape {s}"))).collect())
        .collect::<Result<_>>()?;
    let net = Net::load(&a.model, &shapes)?;
    let (inputs, expected): (Vec<Vec<f32>>, Option<Vec<Vec<f32>>>) = match &a.io {
        Some(p) => {
            let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)?;
            let arr = |k: &str| -> Result<Vec<Vec<f32>>> {
                v[k].as_array()
                    .with_context(|| format!("{}: no '{k}' array", p.display()))?
                    .iter()
                    .map(|x| {
                        x.as_array()
                            .map(|a| a.iter().map(|f| f.as_f64().unwrap_or(f64::NAN) as f32).collect())
                            .with_context(|| format!("{}: '{k}' holds a non-array", p.display()))
                    })
                    .collect()
            };
            (arr("inputs")?, v.get("outputs").map(|_| arr("outputs")).transpose()?)
        }
        None => (shapes.iter().map(|s| vec![0.5f32; s.iter().product()]).collect(), None),
    };
    let refs: Vec<&[f32]> = inputs.iter().map(|v| v.as_slice()).collect();
    let out = net.run(&refs)?;
    let t = std::time::Instant::now();
    for _ in 0..a.runs {
        std::hint::black_box(net.run(&refs)?);
    }
    let latency_ms = t.elapsed().as_secs_f64() * 1e3 / a.runs.max(1) as f64;
    let max_abs_diff =
        expected.as_ref().map(|e| out.iter().zip(e).flat_map(|(o, w)| o.iter().zip(w).map(|(a, b)| (a - b).abs())).fold(0.0f32, f32::max));
    if let Some(e) = &expected {
        for (k, (o, w)) in out.iter().zip(e).enumerate() {
            if o.len() != w.len() {
                bail!("output {k} has {} values, expected {}", o.len(), w.len());
            }
        }
    }
    let census = net.kernel_census();
    println!(
        "{}",
        serde_json::json!({"model": a.model, "outputs": out, "max_abs_diff": max_abs_diff, "latency_ms": latency_ms, "integer_kernels": census.integer, "float_kernels": census.float, "kernels": census.nodes, "ops": net.op_names()})
    );
    Ok(())
}

fn eval(cfg: &ProjectConfig, dd: Option<&Path>, a: EvalArgs) -> Result<()> {
    use bennunet::estimator::{AttitudeUse, Estimator, Precision};
    use bennunet::eval as ev;
    use std::fmt::Write as _;
    let split = parse_split(&a.split)?;
    let precisions: Vec<Precision> = match a.precision {
        EvalPrecision::Int8 => vec![Precision::Int8],
        EvalPrecision::Float => vec![Precision::Float],
        EvalPrecision::Both => vec![Precision::Int8, Precision::Float],
    };
    let navd_config = a.navd_config.clone().unwrap_or_else(|| PathBuf::from(&cfg.navd_config));
    let navd = bennunet::flight::navd::NavdConfig::load(&navd_config)?;
    let models = bundle_dir(a.models.as_ref(), &navd);
    let fcfg = (navd.filter.enabled && !a.no_filter).then_some(navd.filter.clone());
    let faults = ev::track::Faults { wrong: a.inject_wrong, drop: a.inject_drop, restart: a.inject_restart };
    let mut ecfg = navd.estimator.clone();
    if let Some(c) = a.classifier {
        ecfg.classifier = c;
    }
    if let Some(m) = a.border_margin {
        ecfg.border_margin = m;
    }
    if let Some(r) = a.roll_source {
        ecfg.roll_source = r;
    }
    if let Some(u) = a.attitude_use {
        ecfg.attitude_use = u;
    }
    if let Some(f) = a.fov_deg {
        ecfg.fov_deg = f;
    }
    if a.data.is_empty() && !a.real {
        bail!("nothing to evaluate: give --data <set> and/or --real");
    }
    let bundle = bennunet::bundle::Bundle::load(&models)?;
    // the bundle of a camera: --models for every set, else the navd config's, as navd
    // serves the camera (the [[cameras]] entry of the labels' camera id, else of that field
    // of view; its own bundle, else models)
    let bundle_for = |id: Option<u32>, fov_deg: f64| -> PathBuf {
        if a.models.is_some() {
            return models.clone();
        }
        match navd.camera_entry(id, fov_deg) {
            Some(c) => PathBuf::from(navd.bundle_of(c)),
            None => {
                if !navd.cameras.is_empty() {
                    eprintln!(
                        "warning: no [[cameras]] entry of {} is camera {id:?} or {fov_deg} deg (navd would answer unknown_camera): served by {}",
                        navd_config.display(),
                        models.display()
                    );
                }
                models.clone()
            }
        }
    };
    // each set's camera from its first label: (camera id, field of view)
    let camera_of = |set: &Path| -> Result<Option<(Option<u32>, f64)>> {
        let first = bennunet::dataset::labels::read_split(set, split, Some(1))?;
        Ok(first.first().map(|r| (r.camera_id(), r.fov_deg)))
    };
    // the estimators for one camera; each set's own (its labels' field of view) unless
    // --fov-deg fixes one for all
    // (the bundle that serves the camera, its sequence window, the estimators by precision)
    type Served = (PathBuf, Option<u32>, Vec<(String, Estimator)>);
    let build = |dir: PathBuf, fov_deg: f64| -> Result<Served> {
        let own;
        let bundle = if dir == models {
            &bundle
        } else {
            own = bennunet::bundle::Bundle::load(&dir)?;
            &own
        };
        let window = bundle.net(bennunet::bundle::Role::SectorTdCnn, None).map(|n| n.frames);
        let mut estimators = Vec::new();
        for p in &precisions {
            let c = bennunet::estimator::EstimatorConfig { precision: *p, fov_deg, ..ecfg.clone() };
            let t = std::time::Instant::now();
            match Estimator::new(bundle, &c) {
                Ok(e) => {
                    let roll = if e.roll_from_prior() { "the roll prior alone" } else { "the roll nets" };
                    eprintln!(
                        "estimator {p:?}: {} nets of {} built in {:.1} s for a {fov_deg} deg field of view; roll from {roll}",
                        bundle.nets.len(),
                        dir.display(),
                        t.elapsed().as_secs_f64()
                    );
                    estimators.push((format!("{p:?}").to_lowercase(), e));
                }
                Err(e) if a.precision == EvalPrecision::Both && *p == Precision::Float => eprintln!("float variant skipped: {e}"),
                Err(e) => return Err(e.into()),
            }
        }
        Ok((dir, window, estimators))
    };
    let (mut served_by, mut window, mut estimators) = build(bundle_for(None, ecfg.fov_deg), ecfg.fov_deg)?;
    let onboard = a.onboard.get()?;
    if bundle.north_up() {
        match onboard.roll {
            Some(p) => eprintln!("north-up bundle: each frame's roll prior is its true roll + N(0, {} deg)", p.sigma_deg),
            None => eprintln!("north-up bundle with --no-roll-prior: every frame with a target is answered no_roll_prior"),
        }
    }
    if bundle.needs_sun() {
        match onboard.sun {
            true => eprintln!("the bundle's heads take the Sun direction: each frame carries its label's"),
            false => eprintln!(
                "the bundle's heads take the Sun direction and --no-sun withholds it: every frame with a target is answered no_sun_direction"
            ),
        }
    }
    if let Some(at) = onboard.attitude {
        let nets = match ecfg.attitude_use {
            AttitudeUse::None => "the estimator does not read it (attitude_use = none)",
            AttitudeUse::Pole => "the estimator takes the line of sight's latitude from it (attitude_use = pole)",
            AttitudeUse::Full => "the estimator takes the line of sight from it (attitude_use = full)",
        };
        let lane = if a.refine { "the refinements hold the pointing to it" } else { "no refinements (--refine)" };
        eprintln!("each frame carries its camera attitude, the true one turned by N(0, {} deg) per axis: {nets}; {lane}", at.sigma_deg);
    } else if ecfg.attitude_use != AttitudeUse::None {
        eprintln!(
            "warning: attitude_use = {:?} but the frames carry no camera attitude (give --attitude-sigma-deg): the nets alone answer",
            ecfg.attitude_use
        );
    }
    let mut csv = String::from(ev::CSV_HEADER);
    csv.push('\n');
    let mut track_csv = String::from(ev::track::CSV_HEADER);
    track_csv.push('\n');
    let mut inputs_csv = String::from(ev::track::INPUTS_HEADER);
    inputs_csv.push('\n');
    let mut report = serde_json::Map::new();
    let tracking = fcfg.as_ref().map(|cfg| ev::Tracking { cfg, residuals: bundle.residual_fractions(), faults });
    // render-and-compare refinements seeded by the filter (--refine)
    if !a.refine && (a.refine_period_s.is_some() || a.refine_shape.is_some() || a.refine_lag_frames.is_some()) {
        bail!("--refine-period-s, --refine-shape and --refine-lag-frames go with --refine");
    }
    let rcfg = bennunet::refine::RefineConfig {
        shape: a.refine_shape.clone().unwrap_or_else(|| cfg.refine.shape.clone()),
        period_s: a.refine_period_s.unwrap_or(cfg.refine.period_s),
        ..cfg.refine.clone()
    };
    let refine_assets = if a.refine {
        if tracking.is_none() {
            bail!("--refine needs the navigation filter: [filter] enabled = true in {} and no --no-filter", navd_config.display());
        }
        let dd = data_dir_for(cfg, dd, &rcfg.shape)?;
        // the body's albedo map where it has one (a body without renders uniform albedo)
        Some(load_assets(cfg, dd.as_deref(), &rcfg.shape, LengthUnit::Auto, cfg.albedo.has_map())?)
    } else {
        None
    };
    // navd's refinement lane, its answer at its own frame; the candidates as the project
    // config renders them
    let mut in_loop = refine_assets
        .map(|assets| {
            // navd's lane (its answers' covariance as navd declares it), with the project
            // config's search and candidates, the frames' camera and the answer at its frame
            let lane = bennunet::refine::lane::LaneConfig {
                fov_deg: ecfg.fov_deg,
                body_radius_m: cfg.body.mean_radius_m,
                search: rcfg.clone(),
                render: cfg.render.clone(),
                lag_frames: a.refine_lag_frames.unwrap_or(0),
                ..navd.refine.clone()
            };
            let assets = bennunet::refine::lane::LaneAssets::new(&assets.mesh, assets.albedo, cfg.photometry.clone());
            ev::track::InLoopRefine::new(&lane, assets, ecfg.max_frame_side)
        })
        .transpose()?;
    // (chosen sector, error / range) of the int8 fixes with status ok, for --record-residuals.
    let mut fixes: Vec<(u8, f64)> = Vec::new();
    if a.record_residuals && !precisions.contains(&Precision::Int8) {
        bail!("--record-residuals measures the int8 estimator: use --precision int8 or both");
    }
    // where the error lives (by phase, range, sector-border distance), breakdown.txt
    let mut breakdown = String::new();
    // --record-residuals writes the fixes into one bundle: every set must be its
    if a.record_residuals && a.models.is_none() {
        for set in &a.data {
            if let Some((id, fov)) = camera_of(set)?
                && let served = bundle_for(id, fov)
                && served != models
            {
                bail!(
                    "--record-residuals writes into {} but {} is served by {} (its camera's bundle in {}): give --models",
                    models.display(),
                    set.display(),
                    served.display(),
                    navd_config.display()
                );
            }
        }
    }
    for set in &a.data {
        if a.fov_deg.is_none()
            && let Some((id, fov)) = camera_of(set)?
        {
            let dir = bundle_for(id, fov);
            if dir != served_by || estimators.first().is_some_and(|(_, e)| !bennunet::camera::same_fov(e.camera().fov_deg(), fov)) {
                (served_by, window, estimators) = build(dir, fov)?;
            }
        }
        let mut sums = Vec::new();
        let mut tracks = Vec::new();
        for (name, est) in estimators.iter_mut() {
            let bar = indicatif::ProgressBar::new(0);
            bar.set_style(indicatif::ProgressStyle::with_template(&format!(
                "{name:>5} {{bar:40}} {{pos}}/{{len}} frames, {{per_sec}}, eta {{eta}}"
            ))?);
            // A trajectory set (its labels carry time) runs through the filter too.
            let (rows, track) = ev::evaluate_set(est, set, split, a.limit, onboard, tracking.as_ref(), in_loop.as_mut(), |k, n| {
                bar.set_length(n as u64);
                bar.set_position(k as u64);
            })?;
            let mut blocks = None;
            if let Some(track) = track {
                ev::track::csv_lines(name, &track, &mut track_csv);
                ev::track::inputs_csv_lines(name, &track, &mut inputs_csv);
                tracks.push((name.clone(), ev::track::summarise(&track, &faults)));
                blocks = Some(ev::track::blocks(&track, ev::track::BLOCKS));
            }
            bar.finish_and_clear();
            ev::csv_lines(name, &rows, &mut csv);
            if name == "int8" && a.record_residuals {
                let ok = rows.iter().filter(|r| r.estimate.status == bennunet::estimator::Status::Ok);
                fixes.extend(ok.map(|r| (r.estimate.sector, r.err.position_pct / 100.0)));
            }
            let seq = rows.iter().any(|r| r.sequence_id >= 0);
            sums.push((name.clone(), ev::summarise(&rows, if seq { window } else { None })));
            let _ = writeln!(breakdown, "{} ({} split)", set.display(), split.as_str());
            let bins = ev::Axis::ALL.map(|axis| (axis, ev::breakdown(&rows, axis)));
            breakdown.push_str(&ev::breakdown_table(name, &bins));
            report.insert(format!("{} {name} breakdown", set.display()), serde_json::to_value(bins)?);
            if let Some(blocks) = blocks {
                breakdown.push_str(&ev::track::blocks_table(name, &blocks));
                report.insert(format!("{} {name} filter by time", set.display()), serde_json::to_value(blocks)?);
            }
        }
        println!("\n{} ({} split, classifier {:?}):", set.display(), split.as_str(), ecfg.classifier);
        let cols: Vec<(&str, &ev::Summary)> = sums.iter().map(|(n, s)| (n.as_str(), s)).collect();
        print!("{}", ev::table(&cols));
        report.insert(set.display().to_string(), serde_json::to_value(sums.iter().map(|(n, s)| (n.clone(), s.clone())).collect::<Vec<_>>())?);
        if !tracks.is_empty() {
            println!("\nnavigation filter ({}; faults {faults:?}):", navd_config.display());
            let cols: Vec<(&str, &ev::track::TrackSummary)> = tracks.iter().map(|(n, s)| (n.as_str(), s)).collect();
            print!("{}", ev::track::table(&cols));
            report.insert(format!("{} filter", set.display()), serde_json::to_value(&tracks)?);
        }
    }
    if a.record_residuals {
        let names: Vec<String> = a.data.iter().map(|d| format!("{} ({} split)", d.display(), split.as_str())).collect();
        let r = ev::residuals(&fixes, names.join(", "));
        let path = ev::record_residuals(&models, &r)?;
        let measured = r.frames.iter().filter(|&&n| n as usize >= ev::RESIDUAL_MIN_FRAMES).count();
        println!("\nwrote [residuals] into {} ({measured} of 32 sectors measured, {} fixes)", path.display(), fixes.len());
    }
    if track_csv.lines().count() > 1 {
        let p = a.out.join("filter.csv");
        ev::write(&p, &track_csv)?;
        println!("wrote {}; plots: training/py -m bennunet_train plot-track {}", p.display(), p.display());
        let p = a.out.join("filter_inputs.csv");
        ev::write(&p, &inputs_csv)?;
        println!("wrote {}; the filter alone again under another [filter]: bennunet refilter {}", p.display(), p.display());
    }
    if a.real {
        if !cfg.body.name.eq_ignore_ascii_case("bennu") {
            bail!(
                "--real: the real frames of the data directory are Bennu's, but the project config's body is {} (leave out --real, or run with config/bennunet.toml)",
                cfg.body.name
            );
        }
        // the real frames are MapCam's, [estimator] fov_deg (or --fov-deg)
        let dir = bundle_for(bennunet::camera::CameraPreset::MapCam.id().into(), ecfg.fov_deg);
        if dir != served_by || estimators.first().is_some_and(|(_, e)| !bennunet::camera::same_fov(e.camera().fov_deg(), ecfg.fov_deg)) {
            (_, _, estimators) = build(dir, ecfg.fov_deg)?;
        }
        let data_dir = cfg.data_dir(dd)?;
        let (cases, skipped) = ev::real_cases(&data_dir, ecfg.fov_deg, cfg.body.mean_radius_m);
        println!("\nreal frames ({}):", data_dir.display());
        println!("{}", ev::real_table_header());
        let mut real = Vec::new();
        for c in &cases {
            for (name, est) in estimators.iter_mut() {
                let r = ev::evaluate_real(est, c, onboard);
                let overlay = a.out.join(format!("deshift_{}_{name}.png", c.name.replace(['/', ' ', '.'], "_")));
                ev::deshift_overlay(&c.image, est, r.estimate.shift_px).save_png(&overlay, 8)?;
                println!("{}", ev::real_table_row(&c.name, name, &r));
                ev::csv_lines(&format!("{name}-real"), std::slice::from_ref(&r), &mut csv);
                real.push(serde_json::json!({"frame": c.name, "variant": name, "note": c.note, "range_m": r.truth.range_m,
                    "status": r.estimate.status.name(), "position_err_m": r.err.position_m, "position_err_pct": r.err.position_pct,
                    "roll_err_deg": r.err.roll_deg, "shift_err_px": r.err.shift_px, "sector": r.estimate.sector, "true_sector": r.truth.sector}));
            }
        }
        for (f, why) in &skipped {
            println!("{f:<48} not evaluated: {why}");
        }
        report.insert("real".into(), serde_json::Value::Array(real));
    }
    // the assumption level the figures hold at (issue "Accuracy" lever 4)
    report.insert(
        "onboard".into(),
        serde_json::json!({
            "roll_prior_sigma_deg": onboard.roll.map(|r| r.sigma_deg),
            "sun": onboard.sun,
            "attitude_sigma_deg": onboard.attitude.map(|at| at.sigma_deg),
            "attitude_use": ecfg.attitude_use,
        }),
    );
    let csv_path = a.out.join("eval.csv");
    ev::write(&csv_path, &csv)?;
    if !breakdown.is_empty() {
        let p = a.out.join("breakdown.txt");
        ev::write(&p, &breakdown)?;
        println!("\nwhere the error lives (by phase, range, distance to a sector border; a tracked arc's filter by time): {}", p.display());
    }
    ev::write(&a.out.join("summary.json"), &serde_json::to_string_pretty(&report)?)?;
    println!("\nwrote {} and summary.json; plots: training/py -m bennunet_train plot-eval {}", csv_path.display(), csv_path.display());
    Ok(())
}

fn refilter(cfg: &ProjectConfig, a: RefilterArgs) -> Result<()> {
    use bennunet::eval as ev;
    use std::fmt::Write as _;
    let navd_config = a.navd_config.clone().unwrap_or_else(|| PathBuf::from(&cfg.navd_config));
    let navd = bennunet::flight::navd::NavdConfig::load_with(&navd_config, &a.set)?;
    let models = bundle_dir(a.models.as_ref(), &navd);
    let bundle = bennunet::bundle::Bundle::load(&models)?;
    let mut track_csv = String::from(ev::track::CSV_HEADER);
    track_csv.push('\n');
    let mut breakdown = String::new();
    let mut report = serde_json::Map::new();
    report.insert("navd_config".into(), serde_json::Value::String(navd_config.display().to_string()));
    report.insert("set".into(), serde_json::to_value(&a.set)?);
    let overrides = if a.set.is_empty() { String::new() } else { format!(" with {}", a.set.join(" ")) };
    for inputs in &a.inputs {
        let arcs = ev::track::read_inputs(inputs)?;
        for (k, (name, arc)) in arcs.iter().enumerate() {
            let track = ev::track::replay(&navd.filter, bundle.residual_fractions(), arc)?;
            ev::track::csv_lines(name, &track, &mut track_csv);
            let faults = ev::track::faults_of(&track);
            let summary = ev::track::summarise(&track, &faults);
            let blocks = ev::track::blocks(&track, ev::track::BLOCKS);
            // the whole arc as one block: its shares above and below the bands
            let whole = ev::track::blocks(&track, 1);
            let label = format!("{} arc {} ({name})", inputs.display(), k + 1);
            if a.brief {
                let (below, above, pos_above) =
                    whole.first().map_or((f64::NAN, f64::NAN, f64::NAN), |w| (w.state_below, w.state_above, w.position_above));
                println!(
                    "{label}: {:.2} / {:.2} %, in band {:.3} / {:.3} / {:.3}, above pos {pos_above:.3} state {above:.3}, below state {below:.3}, NEES median pos {:.2} vel given pos {:.2}, accepted {}{overrides}",
                    summary.filtered_pct.0,
                    summary.filtered_pct.1,
                    summary.nees_pos_in_band,
                    summary.nees_vel_in_band,
                    summary.nees_in_band,
                    summary.nees_median_pos_vel_given_pos.0,
                    summary.nees_median_pos_vel_given_pos.1,
                    summary.refined_accepted
                );
            } else {
                println!("\n{label}, {} frames, faults {faults:?}; the filter of {}{overrides}:", track.len(), navd_config.display());
                print!("{}", ev::track::table(&[(name.as_str(), &summary)]));
            }
            let _ = writeln!(breakdown, "{label}");
            breakdown.push_str(&ev::track::blocks_table(name, &blocks));
            report.insert(format!("{label} filter"), serde_json::to_value(&summary)?);
            report.insert(format!("{label} filter by time"), serde_json::to_value(&blocks)?);
        }
    }
    let p = a.out.join("filter.csv");
    ev::write(&p, &track_csv)?;
    ev::write(&a.out.join("breakdown.txt"), &breakdown)?;
    ev::write(&a.out.join("summary.json"), &serde_json::to_string_pretty(&report)?)?;
    println!("\nwrote {}, breakdown.txt and summary.json; plots: training/py -m bennunet_train plot-track {}", p.display(), p.display());
    Ok(())
}

fn refine(cfg: &ProjectConfig, dd: Option<&Path>, a: RefineArgs) -> Result<()> {
    use bennunet::dataset::labels;
    use bennunet::estimator::{Estimator, Precision};
    use bennunet::eval as ev;
    use bennunet::refine::tool::{self as rt, Case, StartFrom};
    use bennunet::refine::{RefineConfig, Refiner};
    use rayon::prelude::*;
    let split = parse_split(&a.split)?;
    if a.no_estimator && a.basin_pct.is_empty() {
        bail!("nothing to start from: drop --no-estimator or give --basin-pct");
    }
    if let Some(p) = a.basin_pct.iter().find(|p| !(p.is_finite() && **p >= 0.0 && **p <= 100.0)) {
        bail!("--basin-pct values must be in [0, 100] % of range, got {p}");
    }
    if !(a.basin_shift_px.is_finite() && (0.0..=100.0).contains(&a.basin_shift_px)) {
        bail!("--basin-shift-px must be in [0, 100] px of the frame, got {}", a.basin_shift_px);
    }
    let rcfg = RefineConfig { shape: a.shape.clone().unwrap_or_else(|| cfg.refine.shape.clone()), ..cfg.refine.clone() };
    let onboard = a.onboard.get()?;
    let Some(prior) = onboard.roll else { bail!("refine needs the roll about the boresight (the attitude system's): drop --no-roll-prior") };
    if a.real {
        return refine_real(cfg, dd, &a, &rcfg, prior);
    }
    let Some(data) = a.data.as_ref() else { bail!("give --data DATASET_DIR or --real") };
    let rows = labels::read_split(data, split, Some(a.limit))?;
    let Some(first) = rows.first() else { bail!("{}: no {} frames", data.join("labels.csv").display(), split.as_str()) };
    if let Some(r) = rows.iter().find(|r| r.fov_deg != first.fov_deg) {
        bail!(
            "{}: frame {} has a {} deg field of view, the first {} deg: refine one camera at a time",
            data.display(),
            r.file,
            r.fov_deg,
            first.fov_deg
        );
    }
    let dd = data_dir_for(cfg, dd, &rcfg.shape)?;
    let assets = load_assets(cfg, dd.as_deref(), &rcfg.shape, LengthUnit::Auto, cfg.albedo.has_map())?;
    // checks the settings once (each worker thread builds its own below)
    Refiner::new(&rcfg, assets.scene(), &cfg.render, first.fov_deg)?;
    let mut cases = Vec::with_capacity(rows.len());
    for (k, r) in rows.iter().enumerate() {
        let p = data.join(&r.file);
        let img = bennunet::imaging::GrayImage::load(&p)?;
        let attitude = onboard.attitude.map(|s| bennunet::attitude::quaternion_wxyz(s.known_q_bc(r.q_bc, k as u64)).to_rotation_matrix());
        cases.push(Case::of_label(k, r, img).with_attitude(attitude));
    }
    // the roll the attitude system gives (the same simulated prior as `eval`'s)
    let roll: Vec<f64> = rows.iter().enumerate().map(|(k, r)| prior.prior_deg(r.roll_deg, k as u64)).collect();
    let mut starts: Vec<(StartFrom, Vec<Option<bennunet::refine::Start>>)> = Vec::new();
    if !a.no_estimator {
        let navd = bennunet::flight::navd::NavdConfig::load(Path::new(&cfg.navd_config))?;
        let models = bundle_dir(a.models.as_ref(), &navd);
        let bundle = bennunet::bundle::Bundle::load(&models)?;
        let mut est = Estimator::new(&bundle, &bennunet::estimator::EstimatorConfig { precision: Precision::Int8, ..navd.estimator })?;
        let (erows, _) = ev::evaluate_set(&mut est, data, split, Some(a.limit), onboard, None, None, |_, _| {})?;
        let s = cases
            .iter()
            .zip(&erows)
            .zip(&roll)
            .map(|((c, e), &rl)| e.estimate.status.has_pose().then(|| c.start_at(e.estimate.position_m.into(), e.est_shift_px, rl)))
            .collect();
        starts.push((StartFrom::Estimator, s));
    }
    for &p in &a.basin_pct {
        let from = StartFrom::Perturbed { fraction: p / 100.0, shift_px: a.basin_shift_px };
        starts.push((from, cases.iter().zip(&roll).map(|(c, &rl)| Some(c.perturbed(p / 100.0, a.basin_shift_px, rl, 0))).collect()));
    }
    let total: usize = starts.iter().map(|(_, s)| s.iter().flatten().count()).sum();
    eprintln!(
        "refine: {} frames of {} ({} split), candidates from {} at {} px, {total} refinements",
        cases.len(),
        data.display(),
        split.as_str(),
        rcfg.shape,
        rcfg.size
    );
    let bar = indicatif::ProgressBar::new(total as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("refine {bar:40} {pos}/{len}, {per_sec}, eta {eta}")?);
    let mut csv = String::from(rt::CSV_HEADER);
    csv.push('\n');
    let mut sums = Vec::new();
    for (from, s) in &starts {
        let work: Vec<(&Case, bennunet::refine::Start)> = cases.iter().zip(s).filter_map(|(c, st)| st.map(|st| (c, st))).collect();
        let outcomes: Vec<rt::Outcome> = work
            .par_iter()
            .map_init(
                || Refiner::new(&rcfg, assets.scene(), &cfg.render, first.fov_deg),
                |r, (c, st)| {
                    bar.inc(1);
                    match r {
                        Ok(r) => rt::refine_case(r, c, *from, st).map_err(|e| anyhow::anyhow!("{}: {e}", c.file)),
                        Err(e) => Err(anyhow::anyhow!("{e}")),
                    }
                },
            )
            .collect::<Result<_>>()?;
        rt::csv_lines(&outcomes, &mut csv);
        sums.push(rt::summarise(&from.name(), &outcomes));
    }
    bar.finish_and_clear();
    println!("\n{} ({} split), refined against {} at {} then {} px:", data.display(), split.as_str(), rcfg.shape, rcfg.size, rcfg.fine_size);
    print!("{}", rt::table(&sums));
    let p = a.out.join("refine.csv");
    ev::write(&p, &csv)?;
    ev::write(&a.out.join("summary.json"), &serde_json::to_string_pretty(&serde_json::json!({"config": rcfg, "starts": sums}))?)?;
    println!("\nwrote {} and summary.json; plots: training/py -m bennunet_train plot-refine {}", p.display(), p.display());
    Ok(())
}

/// `bennunet refine --real`: the real MapCam frames from their SUMFILE / SPICE pose and
/// from it moved by each --basin-pct in --directions directions; each answer compared with
/// the pose and with the answer from the pose (the frame's own best match), and an overlay
/// per frame.
fn refine_real(
    cfg: &ProjectConfig,
    dd: Option<&Path>,
    a: &RefineArgs,
    rcfg: &bennunet::refine::RefineConfig,
    prior: bennunet::attitude::RollPriorSim,
) -> Result<()> {
    use bennunet::attitude::{Pointing, attitude};
    use bennunet::camera::Camera;
    use bennunet::eval as ev;
    use bennunet::imaging::{GrayImage, side_by_side};
    use bennunet::refine::Refiner;
    use bennunet::refine::tool::{self as rt, Case, StartFrom};
    use bennunet::render::{Renderer, View};
    use rayon::prelude::*;
    if a.directions == 0 || a.directions > 64 {
        bail!("--directions must be in 1..=64 (random directions per --basin-pct error and frame), got {}", a.directions);
    }
    let data_dir = cfg.data_dir(dd)?;
    let side = rcfg.fine_size.max(rcfg.size);
    let (real, skipped) = ev::real_cases(&data_dir, bennunet::camera::CameraPreset::MapCam.fov_deg(), cfg.body.mean_radius_m);
    for (f, why) in &skipped {
        // the estimator's reasons; the refiner renders any field of view, but a pinhole one
        let lens =
            if why.contains("distorts") { " (the refiner renders pinhole views: the lens distortion would have to be undone first)" } else { "" };
        eprintln!("{f}: not refined: {why}{lens}");
    }
    if real.is_empty() {
        bail!("{}: no real frame to refine (each is listed above with why)", data_dir.display());
    }
    let sdd = data_dir_for(cfg, dd, &rcfg.shape)?;
    let assets = load_assets(cfg, sdd.as_deref(), &rcfg.shape, LengthUnit::Auto, cfg.albedo.has_map())?;
    let mut csv = String::from(rt::CSV_HEADER);
    csv.push('\n');
    let mut report = Vec::new();
    println!(
        "\nreal frames ({}), refined against {} at {} then {} px (the frames area-averaged to {side} px); offsets from the frame's pose:",
        data_dir.display(),
        rcfg.shape,
        rcfg.size,
        rcfg.fine_size
    );
    println!(
        "{:<44}{:>9}{:>16}{:>11}{:>11}{:>10}{:>13}{:>13}{:>10}",
        "frame / start", "range km", "converged", "off pose %", "(p95)", "to best %", "NCC at pose", "NCC answer", "renders"
    );
    for (k, c) in real.iter().enumerate() {
        let case = Case::of_real(k, c, side).map_err(|e| anyhow::anyhow!(e))?;
        let fov_deg = c.camera.fov_deg();
        Refiner::new(rcfg, assets.scene(), &cfg.render, fov_deg)?;
        let roll = prior.prior_deg(case.truth.roll_deg, k as u64);
        // the pose itself, then each error in its directions (a 0 % error is the pose's)
        let pose = StartFrom::Perturbed { fraction: 0.0, shift_px: 0.0 };
        let mut groups = vec![(pose, vec![case.perturbed(0.0, 0.0, roll, 0)])];
        for &p in a.basin_pct.iter().filter(|p| **p > 0.0) {
            groups.push((
                StartFrom::Perturbed { fraction: p / 100.0, shift_px: 0.0 },
                (0..a.directions).map(|d| case.perturbed(p / 100.0, 0.0, roll, d)).collect(),
            ));
        }
        let work: Vec<(StartFrom, &bennunet::refine::Start)> = groups.iter().flat_map(|(from, s)| s.iter().map(move |st| (*from, st))).collect();
        let bar = indicatif::ProgressBar::new(work.len() as u64);
        bar.set_style(indicatif::ProgressStyle::with_template(&format!("refine {} {{bar:30}} {{pos}}/{{len}}, eta {{eta}}", c.name))?);
        let outcomes: Vec<rt::Outcome> = work
            .par_iter()
            .map_init(
                || Refiner::new(rcfg, assets.scene(), &cfg.render, fov_deg),
                |r, (from, st)| {
                    bar.inc(1);
                    match r {
                        Ok(r) => rt::refine_case(r, &case, *from, st).map_err(|e| anyhow::anyhow!("{}: {e}", c.name)),
                        Err(e) => Err(anyhow::anyhow!("{e}")),
                    }
                },
            )
            .collect::<Result<_>>()?;
        bar.finish_and_clear();
        rt::csv_lines(&outcomes, &mut csv);
        // the frame's best match any start reached (a start at the pose may stop short of it)
        let best_of = outcomes.iter().max_by(|x, y| x.refined.ncc.total_cmp(&y.refined.ncc)).context("no refinement")?;
        let best = best_of.refined;
        let b = Vector3::from(best.position_m);
        let t = Vector3::from(case.truth.position_m);
        let off_pct = 100.0 * (b - t).norm() / t.norm();
        let (range_pct, direction_deg, roll_deg) =
            (100.0 * (b.norm() / t.norm() - 1.0), b.angle(&t).to_degrees(), best.roll_deg - case.truth.roll_deg);
        println!(
            "{:<44} best match (NCC {:.4}, from {}): {off_pct:.2} % of range from the pose ({range_pct:+.2} % in range, {direction_deg:.3} deg in direction), roll {roll_deg:+.2} deg",
            short_name(&c.name),
            best.ncc,
            best_of.start.replace("truth", "pose"),
        );
        report.push(serde_json::json!({"frame": c.name, "best": {"ncc": best.ncc, "detail_ncc": best.detail_ncc, "position_m": best.position_m,
            "off_pose_pct": off_pct, "range_off_pct": range_pct, "direction_off_deg": direction_deg, "roll_off_deg": roll_deg}}));
        let to_best = |o: &rt::Outcome| 100.0 * (Vector3::from(o.refined.position_m) - b).norm() / case.truth.range_m;
        // the outcomes come in the groups' order
        let mut rest = &outcomes[..];
        for (from, starts) in &groups {
            let (g, r) = rest.split_at(starts.len());
            rest = r;
            let sum = rt::summarise(&from.name(), g);
            let (tb, _) = ev::median_p95(g.iter().map(to_best));
            let (ncc, _) = ev::median_p95(g.iter().map(|o| o.refined.ncc));
            let (ncc0, _) = ev::median_p95(g.iter().map(|o| o.refined.ncc_start));
            let label = if *from == pose { "the pose".to_string() } else { from.name().replace("truth", "pose") };
            println!(
                "{:<44}{:>9.3}{:>16}{:>11.2}{:>11.2}{:>10.2}{:>13.4}{:>13.4}{:>10.0}",
                format!("{} / {label}", short_name(&c.name)),
                case.truth.range_m / 1e3,
                format!("{}/{} ", sum.converged, sum.frames),
                sum.refined_pct.0,
                sum.refined_pct.1,
                tb,
                ncc0,
                ncc,
                sum.renders_mean
            );
            report.push(serde_json::json!({"frame": c.name, "note": c.note, "start": label, "answers": sum.frames, "converged": sum.converged,
                "off_pose_pct": [sum.refined_pct.0, sum.refined_pct.1], "to_best_pct": tb, "ncc_start": ncc0, "ncc": ncc, "renders": sum.renders_mean}));
        }
        // frame | render at the pose | render at the best match (each stretched)
        let cam = Camera::new(fov_deg, side, side)?;
        let scene = assets.scene();
        let mut renderer = Renderer::new();
        let mut view_at = |r: Vector3<f64>, roll_deg: f64, shift_px: [f64; 2]| -> Result<GrayImage> {
            let att = attitude(&r, &Pointing { roll_deg, shift_px }, &cam)?;
            let v = View { camera: cam, position_b: r, attitude_bc: att, sun_b: att * case.sun_c, brightness: 1.0 };
            Ok(renderer.render(&scene, &v, &cfg.render)?.image.stretched(0.999, 0.9))
        };
        let at_pose = view_at(Vector3::from(case.truth.position_m), case.truth.roll_deg, case.truth.shift_px)?;
        let at_best = view_at(Vector3::from(best.position_m), best.roll_deg, best.shift_px)?;
        let overlay = side_by_side(&[&case.frame.stretched(0.999, 0.9), &at_pose, &at_best], 8);
        let p = a.out.join(format!("real_{}.png", c.name.replace(['/', ' ', '.'], "_")));
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        overlay.save_png(&p, 8)?;
        eprintln!("{}: frame | render at its pose | render at the best match: {}", c.name, p.display());
    }
    println!(
        "(off pose: the answers' distance from the frame's SUMFILE / SPICE pose, median and p95; to best: from the best match, median; % of range)"
    );
    let p = a.out.join("refine.csv");
    ev::write(&p, &csv)?;
    ev::write(&a.out.join("summary.json"), &serde_json::to_string_pretty(&serde_json::json!({"config": rcfg, "real": report}))?)?;
    println!("wrote {} and summary.json", p.display());
    Ok(())
}

/// A real frame's name, cut for a table column.
fn short_name(name: &str) -> &str {
    name.get(..name.len().min(28)).unwrap_or(name)
}

/// `replay --rate` bounds: below, a frame's due time overflows; above, no camera.
const MIN_RATE_HZ: f64 = 0.001;
const MAX_RATE_HZ: f64 = 10_000.0;
/// The most frames one replay sends: it keeps every pose for its report (~150 bytes each).
const MAX_REPLAY_FRAMES: usize = 2_000_000;

fn replay(cfg: &ProjectConfig, a: ReplayArgs) -> Result<()> {
    use bennunet::flight::navd::NavdConfig;
    use bennunet::replay as rp;
    let split = parse_split(&a.split)?;
    if let Some(r) = a.rate
        && !(MIN_RATE_HZ..=MAX_RATE_HZ).contains(&r)
    {
        bail!("--rate must be in [{MIN_RATE_HZ}, {MAX_RATE_HZ}] frames per second, got {r}");
    }
    if a.timeout_ms == 0 || a.timeout_ms > 3_600_000 {
        bail!("--timeout-ms must be in 1..=3600000 (the longest wait for one pose), got {}", a.timeout_ms);
    }
    let navd_config = a.navd_config.clone().unwrap_or_else(|| PathBuf::from(&cfg.navd_config));
    let ncfg = if navd_config.exists() { NavdConfig::load(&navd_config)? } else { NavdConfig::default() };
    let models = bundle_dir(a.models.as_ref(), &ncfg);
    let bundle = bennunet::bundle::Bundle::load(&models).with_context(|| format!("--models {}: the bundle navd runs", models.display()))?;
    let source_size = bundle.nets.first().map_or(224, |n| n.source_size);
    let mut one = rp::load_frames(&a.frames, split, a.limit)?;
    if let Some(r) = a.unlabelled_roll_deg {
        if !r.is_finite() {
            bail!("--unlabelled-roll-deg must be a number of degrees, got {r}");
        }
        for f in one.iter_mut().filter(|f| f.truth.is_none()) {
            f.roll_prior_deg = Some(r);
        }
    }
    if let Some(p) = &a.roll_priors {
        rp::attach_roll_priors(&mut one, p)?;
    }
    if a.repeat == 0 || a.repeat.saturating_mul(one.len()) > MAX_REPLAY_FRAMES {
        bail!(
            "--repeat must be at least 1 and send at most {MAX_REPLAY_FRAMES} frames in all ({} frames x {} asked); split a longer soak into runs",
            one.len(),
            a.repeat
        );
    }
    let frames = rp::Repeated { frames: &one, times: a.repeat };
    eprintln!("{} frames from {} ({} x {})", frames.len(), a.frames.display(), one.len(), a.repeat);
    let (_node, cam, sink) = rp::ports(&format!("replay-{}", std::process::id()), &ncfg.services)?;
    let timeout = std::time::Duration::from_millis(a.timeout_ms);
    rp::wait_for_navd(&sink, &ncfg.services, timeout.max(std::time::Duration::from_secs(2)))?;
    let onboard = a.onboard.get()?;
    let opt = rp::ReplayOptions {
        rate_hz: a.rate,
        timeout,
        start_sequence: a.start_seq,
        camera_id: 1,
        exposure_us: 1000,
        roll_prior: onboard.roll,
        sun: onboard.sun,
        attitude: onboard.attitude,
    };
    let bar = indicatif::ProgressBar::new(frames.len() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {per_sec}, eta {eta}")?);
    let run = rp::run(&cam, &sink, frames, &opt, |k| bar.set_position(k as u64))?;
    bar.finish_and_clear();
    let s = rp::summarise(frames, &run, source_size);
    let mode = a.rate.map_or("lockstep".to_string(), |r| format!("{r} frames/s"));
    println!("replay of {} ({mode}):\n{}", a.frames.display(), rp::table(&s));
    rp::write_report(&a.out, frames, &run, &s, source_size)?;
    println!(
        "wrote {}/replay.csv, summary.json, poses.bin; plots: training/py -m bennunet_train plot-replay {}/replay.csv",
        a.out.display(),
        a.out.display()
    );
    Ok(())
}

fn telemetry(a: TelemetryArgs) -> Result<()> {
    use bennunet::flight::telemetry::{self as tm, Record};
    let log = tm::read(&a.file)?;
    let poses: Vec<&bennunet::flight::messages::PoseMessage> =
        log.records.iter().filter_map(|r| if let Record::Pose(p) = r { Some(p) } else { None }).collect();
    let health: Vec<&bennunet::flight::messages::HealthMessage> =
        log.records.iter().filter_map(|r| if let Record::Health(h) = r { Some(h) } else { None }).collect();
    println!("{}: {} records ({} poses, {} heartbeats)", a.file.display(), log.records.len(), poses.len(), health.len());
    if log.trailing_bytes > 0 {
        match log.corrupt_at {
            Some(at) => println!("corrupt record at byte {at}: {} bytes after the last good record ignored", log.trailing_bytes),
            None => println!("truncated: {} bytes of an unfinished record ignored", log.trailing_bytes),
        }
    }
    if let Some(h) = health.last() {
        println!(
            "last heartbeat: uptime {:.1} s, received {}, processed {}, dropped {}, missed {}, camera restarts {}, deadline misses {}, invalid {}, telemetry {}",
            h.uptime_ms as f64 / 1e3,
            h.frames_received,
            h.frames_processed,
            h.frames_dropped,
            h.frames_missed,
            h.camera_restarts,
            h.deadline_misses,
            h.invalid_frames,
            match h.telemetry_state {
                1 => "writing",
                2 => "FAILED (a write error: see navd's log)",
                _ => "off",
            }
        );
    }
    let counts: Vec<String> =
        bennunet::estimator::Status::ALL.iter().map(|s| format!("{} {}", s.name(), poses.iter().filter(|p| p.status == *s as u8).count())).collect();
    println!("pose status: {}", counts.join(", "));
    if let Some(path) = a.csv {
        let mut out = String::from(tm::CSV_HEADER);
        out.push('\n');
        for p in &poses {
            out.push_str(&tm::pose_csv_line(p));
            out.push('\n');
        }
        std::fs::write(&path, out).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
