//! Which dtp message a key carries, the time stamp a message carries, and
//! which keys act on the arm.

use dtp_interfaces::{Keys, Msg, Topic};

/// The topic of `key` under `keys` (`None`: not a dtp put key, e.g. a key of
/// another tool under the same prefix).
pub fn topic_of(keys: &Keys, key: &str) -> Option<Topic> {
    let base = keys.to_string();
    let leaf = key.strip_prefix(&base)?.strip_prefix('/')?;
    if let Some(peer) = leaf.strip_prefix("health/") {
        return (!peer.is_empty() && !peer.contains('/')).then_some(Topic::Health);
    }
    Topic::ALL
        .into_iter()
        .find(|t| *t != Topic::Health && t.key(keys) == key)
}

/// The part of `key` after `<prefix>/<robot>/` (`None` if not under it).
pub fn leaf<'a>(keys: &Keys, key: &'a str) -> Option<&'a str> {
    key.strip_prefix(&keys.to_string())?.strip_prefix('/')
}

/// Topics that make the arm move when a peer receives them: the torque the
/// sim applies, the reference the controller tracks, the horizon the
/// selector follows, and the goal and disturbances that start motions.
/// `dtp replay` never republishes them onto a live robot unless asked.
pub const ACTUATION: [Topic; 5] = [
    Topic::Torque,
    Topic::Reference,
    Topic::Horizon,
    Topic::GoalActive,
    Topic::Disturbance,
];

pub fn is_actuation(t: Topic) -> bool {
    ACTUATION.contains(&t)
}

/// The message's own time stamp on the active clock, s: its `t` (for an
/// active goal, `t_accepted`). `None` for a horizon (a vector of times, all
/// in the future) and a disturbance (`t_start`, `t_end` are when it acts),
/// which get the newest time seen when they arrived instead.
pub fn stamp(m: &Msg) -> Option<f64> {
    Some(match m {
        Msg::Reference(r) => r.t,
        Msg::Lock(l) => l.t,
        Msg::EeState(e) => e.t,
        Msg::JointState(j) => j.t,
        Msg::Torque(c) => c.t,
        Msg::Clock(c) => c.t,
        Msg::PlannerStatus(s) => s.t,
        Msg::Health(h) => h.t,
        Msg::GoalActive(g) => g.t_accepted,
        Msg::Horizon(_) | Msg::Disturbance(_) => return None,
    })
}

/// Seconds on the active clock as MCAP nanoseconds (negative times, which a
/// wall clock with a future epoch could give, clamp to 0).
pub fn nanos(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn keys_map_to_topics() {
        let k = Keys::new("lab/dtp", "left").unwrap();
        for t in Topic::ALL {
            assert_eq!(topic_of(&k, &t.key_of(&k, "sim")), Some(t), "{t:?}");
        }
        assert_eq!(topic_of(&k, "lab/dtp/left/health/a/b"), None);
        assert_eq!(topic_of(&k, "lab/dtp/left/ready/sim"), None);
        assert_eq!(topic_of(&k, "lab/dtp/right/torque"), None);
        assert_eq!(topic_of(&k, "lab/dtp/lefty/torque"), None);
        assert_eq!(leaf(&k, "lab/dtp/left/goal/active"), Some("goal/active"));
        assert_eq!(nanos(1.5), 1_500_000_000);
        assert_eq!(nanos(-1.0), 0);
    }
}
