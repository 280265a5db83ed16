//! `dtp replay`: republishes a recording on zenoh with its original timing
//! (`--speed X`: X times faster), under `replay/<robot>` by default. The
//! actuation keys (torque, reference, horizon, active goal, disturbance) are
//! held back when the target namespace is the recording's own or has live
//! peers, unless `--allow-actuation`: a replay never moves an arm by accident.

use std::path::PathBuf;
use std::time::Duration;

use dtp_interfaces::Keys;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording.
    pub file: PathBuf,
    #[command(flatten)]
    pub zenoh: dtp_peer::session::ZenohArgs,
    /// Prefix to republish under.
    #[arg(long, default_value = "replay")]
    pub prefix: String,
    /// Robot name to republish under (default: the recording's).
    #[arg(long)]
    pub robot: Option<String>,
    /// Playback speed: 1 = the recorded timing, 2 = twice as fast, 0 = as
    /// fast as possible.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Also republish actuation keys onto a live (or the recording's own)
    /// namespace. This can move a real arm.
    #[arg(long)]
    pub allow_actuation: bool,
    /// Wait this long after opening the session before the first message,
    /// s (lets subscribers connect).
    #[arg(long, default_value_t = 0.5)]
    pub delay: f64,
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    crate::exit_code("dtp replay", replay(&a))
}

fn replay(a: &Args) -> anyhow::Result<()> {
    let bad = |e: String| anyhow::Error::new(crate::BadInput(e));
    if !(a.speed.is_finite() && a.speed >= 0.0) {
        return Err(bad("--speed: must be >= 0".into()));
    }
    if !(a.delay.is_finite() && a.delay >= 0.0) {
        return Err(bad("--delay: must be >= 0".into()));
    }
    let loaded = dtp_record::read(&a.file).map_err(|e| bad(e.to_string()))?;
    let robot = a
        .robot
        .clone()
        .unwrap_or_else(|| loaded.robot().to_string());
    let target = Keys::new(&a.prefix, &robot).map_err(|e| bad(e.to_string()))?;
    let stop = crate::stop_on_signals()?;
    let session = a.zenoh.open().map_err(|e| bad(e.to_string()))?;
    std::thread::sleep(Duration::from_secs_f64(a.delay));
    let guard = !a.allow_actuation && dtp_record::replay::must_guard(&session, &loaded, &target);
    let plan = dtp_record::replay::plan(&loaded, &target, guard)?;
    if guard && !plan.held_back.is_empty() {
        eprintln!(
            "dtp replay: {target} is a live or the recorded namespace: holding back the actuation keys {:?} (--allow-actuation to send them)",
            plan.held_back.keys().collect::<Vec<_>>()
        );
    }
    eprintln!(
        "dtp replay: {} messages of {} onto {target}/… at {}x",
        plan.items.len(),
        a.file.display(),
        a.speed
    );
    let st = dtp_record::replay::run(&session, &loaded, &plan, a.speed, &stop)?;
    println!("{}", serde_json::to_string_pretty(&st)?);
    Ok(())
}
