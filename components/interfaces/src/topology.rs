//! Who is who on the wire: the four peers of an arm ([`PeerId`]) and what
//! each machine declares to its runtime ([`Manifest`]). The runtime holds a
//! machine to its manifest (it publishes only there, asks only that); the
//! access-control lists of `dtp up --secure`, the topology `dtp interfaces`
//! prints (and `protocol.json` carries), the benchmark's traffic twin and
//! the Python simulator's keys are derived from the manifests.

use crate::machine::{Service, Topic};

/// One of the four peers of an arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PeerId {
    Planner,
    Selector,
    Controller,
    Sim,
}

impl PeerId {
    /// The four, in `dtp up`'s start order.
    pub const ALL: [PeerId; 4] = [
        PeerId::Planner,
        PeerId::Selector,
        PeerId::Controller,
        PeerId::Sim,
    ];

    /// The four names, in [`PeerId::ALL`]'s order.
    pub const NAMES: [&'static str; 4] = [
        PeerId::ALL[0].name(),
        PeerId::ALL[1].name(),
        PeerId::ALL[2].name(),
        PeerId::ALL[3].name(),
    ];

    /// Its name: the peer's subcommand, its health key's last segment, its
    /// liveliness token `ready/<name>`, its user under `--secure`.
    pub const fn name(self) -> &'static str {
        match self {
            PeerId::Planner => "planner",
            PeerId::Selector => "selector",
            PeerId::Controller => "controller",
            PeerId::Sim => "sim",
        }
    }

    /// The peer of a name.
    pub fn from_name(name: &str) -> Option<PeerId> {
        PeerId::ALL.into_iter().find(|p| p.name() == name)
    }
}

impl std::fmt::Display for PeerId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a machine declares: who it is, what it hears, says, answers and
/// asks, and its timer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Manifest {
    pub peer: PeerId,
    /// Topics it receives.
    pub subscribes: &'static [Topic],
    /// Topics it publishes (it never receives its own messages, even on a
    /// topic it also subscribes to, e.g. health).
    pub publishes: &'static [Topic],
    /// Queryables it answers.
    pub serves: &'static [Service],
    /// Services it queries: its start's asks and its polls.
    pub asks: &'static [Service],
    /// Period of its timer (`Event::Tick`), s; `None` for no timer.
    pub tick_period: Option<f64>,
}

/// Every peer's manifest on each clock, in [`PeerId::ALL`]'s order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Topology {
    pub lockstep: [Manifest; 4],
    pub wall: [Manifest; 4],
}

impl Topology {
    /// The peers for which `f` holds, with the clock where it holds on one
    /// only: `"selector, planner (lockstep)"`.
    fn peers(&self, f: impl Fn(&Manifest) -> bool) -> String {
        let mut v = Vec::new();
        for (l, w) in self.lockstep.iter().zip(&self.wall) {
            match (f(l), f(w)) {
                (true, true) => v.push(l.peer.to_string()),
                (true, false) => v.push(format!("{} (lockstep)", l.peer)),
                (false, true) => v.push(format!("{} (wall clock)", l.peer)),
                (false, false) => {}
            }
        }
        v.join(", ")
    }

    /// Who publishes `t`.
    pub fn publishers(&self, t: Topic) -> String {
        self.peers(|m| m.publishes.contains(&t))
    }

    /// Who subscribes `t`.
    pub fn subscribers(&self, t: Topic) -> String {
        self.peers(|m| m.subscribes.contains(&t))
    }

    /// Who answers `s`.
    pub fn servers(&self, s: Service) -> String {
        self.peers(|m| m.serves.contains(&s))
    }

    /// Who asks `s`.
    pub fn askers(&self, s: Service) -> String {
        self.peers(|m| m.asks.contains(&s))
    }

    /// Per peer and clock, the key names (the [`crate::Keys`] methods) it
    /// subscribes, publishes, serves and asks, and its timer's period, s.
    pub fn to_json(&self) -> serde_json::Value {
        let names = |m: &Manifest| {
            let topics = |ts: &[Topic]| ts.iter().map(|t| t.name()).collect::<Vec<_>>();
            let services = |ss: &[Service]| ss.iter().map(|s| s.name()).collect::<Vec<_>>();
            serde_json::json!({
                "subscribes": topics(m.subscribes),
                "publishes": topics(m.publishes),
                "serves": services(m.serves),
                "asks": services(m.asks),
                "tick_period_s": m.tick_period,
            })
        };
        let mut peers = serde_json::Map::new();
        for (l, w) in self.lockstep.iter().zip(&self.wall) {
            peers.insert(
                l.peer.to_string(),
                serde_json::json!({"lockstep": names(l), "wall": names(w)}),
            );
        }
        serde_json::Value::Object(peers)
    }
}

#[cfg(test)]
impl Topology {
    /// Four peers that declare nothing (for tests of what does not depend
    /// on the topology).
    pub(crate) fn silent() -> Topology {
        let m = |peer| Manifest {
            peer,
            subscribes: &[],
            publishes: &[],
            serves: &[],
            asks: &[],
            tick_period: None,
        };
        let all = PeerId::ALL.map(m);
        Topology {
            lockstep: all,
            wall: all,
        }
    }
}
