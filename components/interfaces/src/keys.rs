//! Every key expression of dtp, one function each.
//!
//! All keys live under `<prefix>/<robot>/…` (default `dtp/<robot>/…`), so one
//! zenoh network can carry several robots and `dtp/**` observes everything.
//! Payloads are the JSON messages of [`crate::msg`] encoded by [`crate::codec`].

use std::fmt;

use crate::machine::{Service, Topic};
use crate::topology::Topology;

/// Default first chunk of every key.
pub const DEFAULT_PREFIX: &str = "dtp";
/// Default robot name.
pub const DEFAULT_ROBOT: &str = "arm6";

/// A bad prefix or robot name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("{field}: must not be empty")]
    Empty { field: &'static str },
    #[error("{field}: chunk {index} of {value:?} is empty (no leading, trailing or double '/')")]
    EmptyChunk {
        field: &'static str,
        value: String,
        index: usize,
    },
    #[error("{field}: {value:?} contains {ch:?}; only letters, digits, '_', '-' and '.' are allowed (no wildcards)")]
    BadChar {
        field: &'static str,
        value: String,
        ch: char,
    },
}

/// Checks one name: `/`-separated chunks, none empty, each made of
/// `[A-Za-z0-9_.-]` (which excludes the zenoh wildcards `*`, `**`, `$*` and
/// the reserved `?`, `#`).
pub fn validate_name(field: &'static str, value: &str) -> Result<(), KeyError> {
    if value.is_empty() {
        return Err(KeyError::Empty { field });
    }
    for (index, chunk) in value.split('/').enumerate() {
        if chunk.is_empty() {
            return Err(KeyError::EmptyChunk {
                field,
                value: value.to_string(),
                index,
            });
        }
        if let Some(ch) = chunk
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
        {
            return Err(KeyError::BadChar {
                field,
                value: value.to_string(),
                ch,
            });
        }
    }
    Ok(())
}

/// The key expressions of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Keys {
    base: String,
}

impl Default for Keys {
    fn default() -> Self {
        Keys {
            base: format!("{DEFAULT_PREFIX}/{DEFAULT_ROBOT}"),
        }
    }
}

impl fmt::Display for Keys {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.base)
    }
}

/// Description of one key for `dtp interfaces --json` and the docs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct KeyInfo {
    /// Name of the [`Keys`] method.
    pub name: &'static str,
    /// Full key expression.
    pub key: String,
    /// `"put"` (publish/subscribe) or `"query"` (queryable, get/reply).
    pub kind: &'static str,
    pub publisher: String,
    pub subscribers: String,
    pub rate: &'static str,
    /// Message type of the payload (of the query payload for queries).
    pub payload: &'static str,
    /// Message type of the reply (queries only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reply: Option<&'static str>,
}

impl Keys {
    /// Keys under `<prefix>/<robot>`; both are validated.
    pub fn new(prefix: &str, robot: &str) -> Result<Self, KeyError> {
        validate_name("prefix", prefix)?;
        validate_name("robot", robot)?;
        Ok(Keys {
            base: format!("{prefix}/{robot}"),
        })
    }

    fn k(&self, leaf: &str) -> String {
        format!("{}/{leaf}", self.base)
    }

    /// `…/horizon`: a predictive horizon ([`crate::Horizon`]).
    /// Publisher: planner, on every MPC run that yields one (≤ `planner_hz`:
    /// 5 Hz by default, up to the selector's 320 Hz).
    /// Subscribers: selector (adopts newer ids), observers.
    /// The planner also answers queries on this key with its newest horizon,
    /// so a selector that starts late or restarts gets it at once.
    pub fn horizon(&self) -> String {
        self.k("horizon")
    }

    /// `…/reference`: the controller reference ([`crate::Reference`]).
    /// Publisher: selector, 320 Hz. Subscribers: controller, observers.
    pub fn reference(&self) -> String {
        self.k("reference")
    }

    /// `…/lock`: locking state and locked time t_cum ([`crate::LockState`]).
    /// Publisher: selector, 320 Hz (also a queryable answering the newest).
    /// Subscribers: planner (eq. 14–17), observers.
    pub fn lock(&self) -> String {
        self.k("lock")
    }

    /// `…/ee_state`: measured end-effector state ([`crate::EeState`]).
    /// Publisher: controller, 1 kHz (one per joint state; with
    /// `timing.ee_state = when_used` only those the selector and the planner
    /// act on, 320 per second). Subscribers: selector, planner, observers.
    pub fn ee_state(&self) -> String {
        self.k("ee_state")
    }

    /// `…/joint_state`: arm joint state and interaction force
    /// ([`crate::JointState`]). Publisher: simulator (or the real arm), 1 kHz.
    /// Subscribers: controller, observers.
    pub fn joint_state(&self) -> String {
        self.k("joint_state")
    }

    /// `…/torque`: joint torque command ([`crate::TorqueCommand`]), answering
    /// one joint-state `seq`. Publisher: controller, 1 kHz. Subscriber: simulator.
    pub fn torque(&self) -> String {
        self.k("torque")
    }

    /// `…/goal`: queryable. A `get` whose payload is a [`crate::Goal`] is answered
    /// with a [`crate::GoalReply`] (accepted with the goal id and the duration
    /// chosen — the shortest the limits allow when the goal has none —, or rejected with
    /// a reason). Queryable: planner. Callers: `dtp goal`, `dtp up`, anyone.
    /// A `get` without payload returns the active goal as a `GoalReply`.
    pub fn goal(&self) -> String {
        self.k("goal")
    }

    /// `…/goal/active`: the goal being driven to ([`crate::ActiveGoal`]).
    /// Publisher: planner, on each accepted goal. Subscriber: selector, which
    /// keeps the newest and answers queries on this key, so a planner that
    /// restarts resumes it.
    pub fn goal_active(&self) -> String {
        self.k("goal/active")
    }

    /// `…/disturbance`: a disturbance to add at runtime ([`crate::Disturbance`],
    /// times on the active clock). Publishers: people, tests (`zenoh put`).
    /// Subscriber: simulator. On demand.
    pub fn disturbance(&self) -> String {
        self.k("disturbance")
    }

    /// `…/clock`: the active clock ([`crate::Clock`]) in simulated-time mode.
    /// Publisher: simulator, once per step (1 kHz of simulated time).
    /// Subscribers: observers. (The peers take the simulated time from the
    /// joint and EE states they step on, which carry it.)
    pub fn clock(&self) -> String {
        self.k("clock")
    }

    /// `…/planner_status`: one report per MPC run ([`crate::PlannerStatus`]).
    /// Publisher: planner, `planner_hz` (5 Hz by default). Subscribers: selector (in lockstep it waits
    /// for the outcome of each run it must see), `dtp up`, observers.
    pub fn planner_status(&self) -> String {
        self.k("planner_status")
    }

    /// `…/health/<peer>`: a peer's health ([`crate::Health`]: ok / holding /
    /// stopped, the last fault, drop counters). Publisher: each peer, 2 Hz
    /// and on every change of state. Subscribers: `dtp status`, `dtp up`,
    /// observers.
    pub fn health(&self, peer: &str) -> String {
        self.k(&format!("health/{peer}"))
    }

    /// `…/health/*`: every peer's health.
    pub fn health_all(&self) -> String {
        self.k("health/*")
    }

    /// `…/ready/<peer>`: liveliness token of a peer (`planner`, `selector`,
    /// `controller`, `sim`), no payload. Declared by each peer once its
    /// subscribers are up; `dtp up` waits for all four before starting.
    pub fn ready(&self, peer: &str) -> String {
        self.k(&format!("ready/{peer}"))
    }

    /// `…/ready/*`: every peer's liveliness token.
    pub fn ready_all(&self) -> String {
        self.k("ready/*")
    }

    /// `…/**`: everything of this robot (for observers).
    pub fn all(&self) -> String {
        self.k("**")
    }

    /// Every key with its publisher, subscribers, rate and payload: the
    /// peers' from their manifests (`topology`), the tools' and people's
    /// named beside them.
    pub fn describe(&self, topology: &Topology) -> Vec<KeyInfo> {
        let join = |parts: [String; 2]| {
            parts
                .into_iter()
                .filter(|p| !p.is_empty())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let queryable = |t: Topic| {
            Service::ALL
                .into_iter()
                .filter(|s| *s != Service::Goal && s.name() == t.name())
                .map(|s| {
                    format!(
                        " (also queryable: {}, asked by {})",
                        topology.servers(s),
                        topology.askers(s)
                    )
                })
                .collect::<String>()
        };
        let put = |t: Topic, also_pub: &str, also_sub: &str, rate, payload| KeyInfo {
            name: t.name(),
            key: t.key_of(self, "<peer>"),
            kind: "put",
            publisher: join([topology.publishers(t), also_pub.into()]) + &queryable(t),
            subscribers: join([topology.subscribers(t), also_sub.into()]),
            rate,
            payload,
            reply: None,
        };
        vec![
            put(
                Topic::Horizon,
                "",
                "",
                "<= planner_hz (5 Hz; one per MPC run)",
                "Horizon",
            ),
            put(Topic::Reference, "", "", "320 Hz", "Reference"),
            put(Topic::Lock, "", "", "320 Hz", "LockState"),
            put(
                Topic::EeState,
                "",
                "",
                "1 kHz (320 Hz: timing.ee_state = when_used)",
                "EeState",
            ),
            put(Topic::JointState, "", "", "1 kHz", "JointState"),
            put(Topic::Torque, "", "", "1 kHz", "TorqueCommand"),
            KeyInfo {
                name: Service::Goal.name(),
                key: self.goal(),
                kind: "query",
                publisher: format!("{} (queryable)", topology.servers(Service::Goal)),
                subscribers: join([
                    topology.askers(Service::Goal),
                    "dtp goal, dtp up (get)".into(),
                ]),
                rate: "on demand",
                payload: "Goal",
                reply: Some("GoalReply"),
            },
            put(
                Topic::GoalActive,
                "",
                "",
                "on each accepted goal",
                "ActiveGoal",
            ),
            put(
                Topic::Disturbance,
                "people, tests (e.g. zenoh-cli put)",
                "",
                "on demand",
                "Disturbance",
            ),
            put(
                Topic::Clock,
                "",
                "observers",
                "1 kHz simulated (lockstep)",
                "Clock",
            ),
            put(
                Topic::PlannerStatus,
                "",
                "dtp up",
                "planner_hz (5 Hz)",
                "PlannerStatus",
            ),
            put(
                Topic::Health,
                "",
                "dtp status, dtp up, observers",
                "2 Hz and on change",
                "Health",
            ),
            KeyInfo {
                name: "ready",
                key: self.ready("<peer>"),
                kind: "liveliness",
                publisher: "each peer".into(),
                subscribers: "dtp up".into(),
                rate: "once",
                payload: "none",
                reply: None,
            },
        ]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn default_keys() {
        let k = Keys::default();
        assert_eq!(k.horizon(), "dtp/arm6/horizon");
        assert_eq!(k.all(), "dtp/arm6/**");
        assert_eq!(k.ready("sim"), "dtp/arm6/ready/sim");
    }

    #[test]
    fn multi_chunk_prefix() {
        let k = Keys::new("lab/dtp", "left_arm").unwrap();
        assert_eq!(k.goal(), "lab/dtp/left_arm/goal");
    }

    #[test]
    fn rejects_bad_names() {
        assert_eq!(Keys::new("", "a"), Err(KeyError::Empty { field: "prefix" }));
        assert!(matches!(
            Keys::new("dtp", "a//b"),
            Err(KeyError::EmptyChunk {
                field: "robot",
                index: 1,
                ..
            })
        ));
        assert!(matches!(
            Keys::new("dtp/", "a"),
            Err(KeyError::EmptyChunk {
                field: "prefix",
                ..
            })
        ));
        for bad in ["*", "**", "a*", "$*", "a?b", "a#", "a b", "é"] {
            assert!(
                matches!(
                    Keys::new("dtp", bad),
                    Err(KeyError::BadChar { field: "robot", .. })
                ),
                "{bad}"
            );
        }
    }

    #[test]
    fn keys_are_distinct() {
        let k = Keys::default();
        let d = k.describe(&crate::topology::Topology::silent());
        let mut keys: Vec<_> = d.iter().map(|i| i.key.clone()).collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), d.len());
    }
}
