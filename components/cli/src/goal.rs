//! `dtp goal X Y Z [--duration T] [--quat X Y Z W]`: send a goal to the
//! running planner and print its answer (accepted with the goal id and the
//! duration chosen, or rejected with the reason). Without `--duration` the
//! planner reaches the target as soon as its limits allow; with `--quat` it
//! also turns the tool to that orientation (base frame). `dtp goal --show`
//! prints the active goal.

use std::time::Duration;

use dtp_interfaces::{Goal, GoalReply, Keys};

use dtp_peer::link::query;
use dtp_peer::session::ZenohArgs;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Target position in the base frame, m.
    #[arg(num_args = 3, value_names = ["X", "Y", "Z"], allow_negative_numbers = true)]
    pub target: Vec<f64>,
    /// Time to reach the target, s (default: as soon as the limits allow).
    #[arg(long, short)]
    pub duration: Option<f64>,
    /// Orientation to reach, a unit quaternion x y z w in the base frame
    /// (default: keep the orientation).
    #[arg(long, num_args = 4, value_names = ["QX", "QY", "QZ", "QW"], allow_negative_numbers = true)]
    pub quat: Option<Vec<f64>>,
    /// Print the active goal instead of sending one.
    #[arg(long)]
    pub show: bool,
    /// How long to wait for the planner's answer, s.
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    #[command(flatten)]
    pub names: dtp_peer::KeyArgs,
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
    let keys = match a.names.keys() {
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
        if let Some(d) = a.duration {
            if !(d.is_finite() && d > 0.0) {
                return bad("--duration: must be a finite number > 0".into());
            }
        }
        let orientation = match a.quat.as_deref() {
            None => None,
            Some([x, y, z, w]) => {
                let q = [*x, *y, *z, *w];
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                if !(n.is_finite() && (n - 1.0).abs() <= dtp_interfaces::codec::QUATERNION_NORM_TOL)
                {
                    return bad(format!(
                        "--quat: must be a unit quaternion x y z w (norm {n})"
                    ));
                }
                Some(q)
            }
            Some(_) => return bad("--quat: expected X Y Z W".into()),
        };
        Some(Goal {
            target: [a.target[0], a.target[1], a.target[2]],
            duration: a.duration,
            orientation,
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
                match r.goal {
                    Some(g) => println!(
                        "accepted: goal {} to {:?}{} in {} s",
                        r.goal_id,
                        g.target,
                        g.orientation
                            .map_or(String::new(), |q| format!(" oriented {q:?}")),
                        g.duration.map_or("?".into(), |d| format!("{d:.4}"))
                    ),
                    None => println!("accepted: goal {}", r.goal_id),
                }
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
