//! `dtp goal X Y Z --duration T`: send a goal to the running planner and
//! print its answer (accepted with the goal id, or rejected with the reason).
//! Without coordinates (`dtp goal --show`), prints the active goal.

use std::time::Duration;

use dtp_interfaces::{Goal, GoalReply, Keys};

use dtp_peer::link::query;
use dtp_peer::session::ZenohArgs;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Target position in the base frame, m.
    #[arg(num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
    pub target: Vec<f64>,
    /// Time to reach the target, s.
    #[arg(long, short)]
    pub duration: Option<f64>,
    /// Print the active goal instead of sending one.
    #[arg(long)]
    pub show: bool,
    /// How long to wait for the planner's answer, s.
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    /// First chunk(s) of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_PREFIX)]
    pub prefix: String,
    /// Robot name, second chunk of every key.
    #[arg(long, default_value = dtp_interfaces::keys::DEFAULT_ROBOT)]
    pub robot: String,
    /// Print the reply as JSON.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Sends `goal` (or asks for the active one) and returns the planner's reply.
pub fn send(
    session: &zenoh::Session,
    keys: &Keys,
    goal: Option<&Goal>,
    timeout: Duration,
) -> anyhow::Result<GoalReply> {
    let replies: Vec<GoalReply> = query(session, &keys.goal(), goal, timeout)?;
    replies
        .into_iter()
        .next()
        .ok_or_else(|| anyhow::anyhow!("no planner answered on {} within {timeout:?}", keys.goal()))
}

pub fn run(a: Args) -> i32 {
    dtp_peer::init_log();
    let bad = |m: String| {
        eprintln!("dtp goal: {m}");
        2
    };
    let keys = match Keys::new(&a.prefix, &a.robot) {
        Ok(k) => k,
        Err(e) => return bad(e.to_string()),
    };
    if !(a.timeout.is_finite() && a.timeout > 0.0) {
        return bad("--timeout: must be a finite number > 0".into());
    }
    let goal = if a.show {
        None
    } else {
        if a.target.len() != 3 {
            return bad("target: expected X Y Z".into());
        }
        if let Some(i) = a.target.iter().position(|v| !v.is_finite()) {
            return bad(format!("target[{i}]: must be finite"));
        }
        let Some(duration) = a.duration else {
            return bad("--duration: required with a target".into());
        };
        if !(duration.is_finite() && duration > 0.0) {
            return bad("--duration: must be a finite number > 0".into());
        }
        Some(Goal {
            target: [a.target[0], a.target[1], a.target[2]],
            duration,
        })
    };
    let session = match a.zenoh.open() {
        Ok(s) => s,
        Err(e) => return bad(e.to_string()),
    };
    match send(
        &session,
        &keys,
        goal.as_ref(),
        Duration::from_secs_f64(a.timeout),
    ) {
        Ok(r) => {
            if a.json {
                println!("{}", serde_json::to_string(&r).unwrap_or_default());
            } else if r.accepted {
                println!("accepted: goal {} {:?}", r.goal_id, r.goal);
            } else {
                println!("rejected: {}", r.reason);
            }
            if r.accepted || a.show {
                0
            } else {
                1
            }
        }
        Err(e) => {
            eprintln!("dtp goal: {e:#}");
            1
        }
    }
}
