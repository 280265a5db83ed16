//! The vocabulary of the **peer machines**: what a shell feeds a machine
//! ([`Event`]) and what the machine asks the shell to do ([`Action`]).
//!
//! A peer machine (`dtp_planner::peer`, `dtp_selector::peer`,
//! `dtp_controller::peer`, `dtp_sim::peer`) is everything a peer decides —
//! which messages it accepts, when it runs its core, restarts, resends,
//! watchdogs — with no transport and no clock: time comes in as the `now`
//! argument of [`Machine::handle`], messages as decoded [`Msg`]s. The zenoh
//! shell (`dtp-peer`) and the in-process runner (`dtp-scenario`) both only
//! deliver events and perform actions, so a run in one process and a run of
//! four processes are the same machines by construction.

use crate::keys::Keys;
use crate::msg::*;
pub use crate::topology::Manifest;

/// A put key of dtp, one per message stream (see [`Keys`] for who publishes
/// and subscribes each).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    Horizon,
    Reference,
    Lock,
    EeState,
    JointState,
    Torque,
    GoalActive,
    Disturbance,
    Clock,
    PlannerStatus,
    /// `…/health/<peer>`: each peer publishes its own.
    Health,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 11] = [
        Topic::Horizon,
        Topic::Reference,
        Topic::Lock,
        Topic::EeState,
        Topic::JointState,
        Topic::Torque,
        Topic::GoalActive,
        Topic::Disturbance,
        Topic::Clock,
        Topic::PlannerStatus,
        Topic::Health,
    ];

    /// The key expression to publish this topic on as `peer` (only the
    /// health key depends on the publisher).
    pub fn key_of(self, keys: &Keys, peer: &str) -> String {
        match self {
            Topic::Health => keys.health(peer),
            t => t.key(keys),
        }
    }

    /// The key expression of this topic (to subscribe: for health, every
    /// peer's).
    pub fn key(self, keys: &Keys) -> String {
        match self {
            Topic::Horizon => keys.horizon(),
            Topic::Reference => keys.reference(),
            Topic::Lock => keys.lock(),
            Topic::EeState => keys.ee_state(),
            Topic::JointState => keys.joint_state(),
            Topic::Torque => keys.torque(),
            Topic::GoalActive => keys.goal_active(),
            Topic::Disturbance => keys.disturbance(),
            Topic::Clock => keys.clock(),
            Topic::PlannerStatus => keys.planner_status(),
            Topic::Health => keys.health_all(),
        }
    }

    /// Index in [`Topic::ALL`] (for tables indexed by topic).
    pub fn index(self) -> usize {
        self as usize
    }

    /// Its key's name: the [`Keys`] method (`joint_state`, …).
    pub fn name(self) -> &'static str {
        match self {
            Topic::Horizon => "horizon",
            Topic::Reference => "reference",
            Topic::Lock => "lock",
            Topic::EeState => "ee_state",
            Topic::JointState => "joint_state",
            Topic::Torque => "torque",
            Topic::GoalActive => "goal_active",
            Topic::Disturbance => "disturbance",
            Topic::Clock => "clock",
            Topic::PlannerStatus => "planner_status",
            Topic::Health => "health",
        }
    }
}

/// A message on its topic.
#[derive(Debug, Clone, PartialEq)]
pub enum Msg {
    Horizon(Horizon),
    Reference(Reference),
    Lock(LockState),
    EeState(EeState),
    JointState(JointState),
    Torque(TorqueCommand),
    GoalActive(ActiveGoal),
    Disturbance(Disturbance),
    Clock(Clock),
    PlannerStatus(PlannerStatus),
    Health(Health),
}

impl Msg {
    pub fn topic(&self) -> Topic {
        match self {
            Msg::Horizon(_) => Topic::Horizon,
            Msg::Reference(_) => Topic::Reference,
            Msg::Lock(_) => Topic::Lock,
            Msg::EeState(_) => Topic::EeState,
            Msg::JointState(_) => Topic::JointState,
            Msg::Torque(_) => Topic::Torque,
            Msg::GoalActive(_) => Topic::GoalActive,
            Msg::Disturbance(_) => Topic::Disturbance,
            Msg::Clock(_) => Topic::Clock,
            Msg::PlannerStatus(_) => Topic::PlannerStatus,
            Msg::Health(_) => Topic::Health,
        }
    }

    /// Encodes with the one codec.
    pub fn encode(&self) -> Result<Vec<u8>, crate::CodecError> {
        self.encode_with(CodecPath::Fast)
    }

    /// Encodes through the codec's checked path only
    /// ([`crate::codec::encode_checked`]; benchmarks, tests).
    pub fn encode_checked(&self) -> Result<Vec<u8>, crate::CodecError> {
        self.encode_with(CodecPath::Checked)
    }

    fn encode_with(&self, p: CodecPath) -> Result<Vec<u8>, crate::CodecError> {
        match self {
            Msg::Horizon(m) => p.encode(m),
            Msg::Reference(m) => p.encode(m),
            Msg::Lock(m) => p.encode(m),
            Msg::EeState(m) => p.encode(m),
            Msg::JointState(m) => p.encode(m),
            Msg::Torque(m) => p.encode(m),
            Msg::GoalActive(m) => p.encode(m),
            Msg::Disturbance(m) => p.encode(m),
            Msg::Clock(m) => p.encode(m),
            Msg::PlannerStatus(m) => p.encode(m),
            Msg::Health(m) => p.encode(m),
        }
    }

    /// Decodes a payload received on `topic`.
    pub fn decode(topic: Topic, bytes: &[u8]) -> Result<Msg, crate::CodecError> {
        Self::decode_with(topic, bytes, CodecPath::Fast)
    }

    /// Decodes through the codec's checked path only
    /// ([`crate::codec::decode_checked`]; benchmarks, tests).
    pub fn decode_checked(topic: Topic, bytes: &[u8]) -> Result<Msg, crate::CodecError> {
        Self::decode_with(topic, bytes, CodecPath::Checked)
    }

    fn decode_with(topic: Topic, bytes: &[u8], p: CodecPath) -> Result<Msg, crate::CodecError> {
        Ok(match topic {
            Topic::Horizon => Msg::Horizon(p.decode(bytes)?),
            Topic::Reference => Msg::Reference(p.decode(bytes)?),
            Topic::Lock => Msg::Lock(p.decode(bytes)?),
            Topic::EeState => Msg::EeState(p.decode(bytes)?),
            Topic::JointState => Msg::JointState(p.decode(bytes)?),
            Topic::Torque => Msg::Torque(p.decode(bytes)?),
            Topic::GoalActive => Msg::GoalActive(p.decode(bytes)?),
            Topic::Disturbance => Msg::Disturbance(p.decode(bytes)?),
            Topic::Clock => Msg::Clock(p.decode(bytes)?),
            Topic::PlannerStatus => Msg::PlannerStatus(p.decode(bytes)?),
            Topic::Health => Msg::Health(p.decode(bytes)?),
        })
    }

    /// Name of the message type (as in `dtp interfaces`).
    pub fn type_name(topic: Topic) -> &'static str {
        use crate::codec::Message;
        match topic {
            Topic::Horizon => Horizon::NAME,
            Topic::Reference => Reference::NAME,
            Topic::Lock => LockState::NAME,
            Topic::EeState => EeState::NAME,
            Topic::JointState => JointState::NAME,
            Topic::Torque => TorqueCommand::NAME,
            Topic::GoalActive => ActiveGoal::NAME,
            Topic::Disturbance => Disturbance::NAME,
            Topic::Clock => Clock::NAME,
            Topic::PlannerStatus => PlannerStatus::NAME,
            Topic::Health => Health::NAME,
        }
    }
}

/// A queryable a machine answers (get/reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Service {
    /// `…/goal`: submit a goal (payload `Goal`) or, without payload, ask for
    /// the active one; answered with a `GoalReply`. The planner.
    Goal,
    /// `…/horizon`: the newest horizon. The planner.
    NewestHorizon,
    /// `…/lock`: the newest lock state. The selector.
    NewestLock,
    /// `…/goal/active`: the goal being driven to. The selector.
    ActiveGoal,
    /// `…/ee_state`: the newest measured EE state. The controller (the
    /// wall-clock planner asks it at each of its ticks instead of
    /// receiving all of them).
    NewestEe,
}

impl Service {
    /// Every service.
    pub const ALL: [Service; 5] = [
        Service::Goal,
        Service::NewestHorizon,
        Service::NewestLock,
        Service::ActiveGoal,
        Service::NewestEe,
    ];

    /// Its key's name (the [`Keys`] method; all but `goal` share a topic's).
    pub fn name(self) -> &'static str {
        match self {
            Service::Goal => "goal",
            Service::NewestHorizon => "horizon",
            Service::NewestLock => "lock",
            Service::ActiveGoal => "goal_active",
            Service::NewestEe => "ee_state",
        }
    }

    pub fn key(self, keys: &Keys) -> String {
        match self {
            Service::Goal => keys.goal(),
            Service::NewestHorizon => keys.horizon(),
            Service::NewestLock => keys.lock(),
            Service::ActiveGoal => keys.goal_active(),
            Service::NewestEe => keys.ee_state(),
        }
    }
}

/// A query received on a [`Service`].
#[derive(Debug, Clone, PartialEq)]
pub enum Query {
    /// A goal to adopt, or why its payload did not decode.
    SubmitGoal(Result<Goal, String>),
    /// What is the active goal?
    ShowGoal,
    NewestHorizon,
    NewestLock,
    ActiveGoal,
    NewestEe,
}

impl Query {
    /// The query a shell asks for `service` without payload.
    pub fn plain(service: Service) -> Query {
        match service {
            Service::Goal => Query::ShowGoal,
            Service::NewestHorizon => Query::NewestHorizon,
            Service::NewestLock => Query::NewestLock,
            Service::ActiveGoal => Query::ActiveGoal,
            Service::NewestEe => Query::NewestEe,
        }
    }
}

/// The answer to a [`Query`].
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Goal(GoalReply),
    Horizon(Horizon),
    Lock(LockState),
    ActiveGoal(ActiveGoal),
    Ee(EeState),
}

/// Identifies a query in flight (chosen by the shell).
pub type QueryId = u64;

/// What a shell feeds a machine.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Once, first, before any other event (the machine may `Ask`).
    Start,
    /// A decoded message on one of [`Machine::subscriptions`].
    Message(Msg),
    /// A query on one of [`Machine::services`]; answer with `Action::Reply`.
    Query { id: QueryId, query: Query },
    /// An answer to this machine's `Action::Ask` or `Action::Poll`.
    Answer(Reply),
    /// The `Action::Poll` of `service` is over: every answer it got came
    /// before this (none if nobody answered within its timeout).
    Polled(Service),
    /// The periodic timer ([`Machine::tick_period`]).
    Tick,
    /// A payload on `topic` did not decode (the shell logged it); counted
    /// in the machine's health.
    Malformed(Topic),
}

/// Severity of a log line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Info,
    Warn,
}

/// What a machine asks its shell to do, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Publish on the message's topic.
    Publish(Msg),
    /// Answer query `to` (`None`: no answer, the query ends empty).
    Reply {
        to: QueryId,
        reply: Option<Reply>,
    },
    /// Ask a service (only while handling `Event::Start`); every answer
    /// comes back as `Event::Answer` before the next event.
    Ask(Service),
    /// Ask a service now, at any time after start, without waiting: its
    /// answers come back later as `Event::Answer`s, then `Event::Polled`
    /// once every answer is in or `timeout` (s) has passed.
    Poll {
        service: Service,
        timeout: f64,
    },
    Log {
        level: Level,
        text: String,
    },
    /// The peer is done: exit with `code`, printing `output` (one line) on
    /// standard output when given.
    Exit {
        code: i32,
        output: Option<String>,
    },
}

impl Action {
    /// The message of a `Publish`.
    pub fn published(&self) -> Option<&Msg> {
        match self {
            Action::Publish(m) => Some(m),
            _ => None,
        }
    }

    pub fn info(text: impl Into<String>) -> Action {
        Action::Log {
            level: Level::Info,
            text: text.into(),
        }
    }

    pub fn warn(text: impl Into<String>) -> Action {
        Action::Log {
            level: Level::Warn,
            text: text.into(),
        }
    }
}

/// A peer's logic, pure: events and time in, actions out.
///
/// `now` is the shell's clock in seconds: the active wall clock
/// (`unix_time − epoch`) in real time; in lockstep a monotonic clock used
/// only for timers (simulated time comes from the messages themselves).
pub trait Machine: Send {
    /// Who it is, what it hears, says, answers and asks, and its timer.
    fn manifest(&self) -> Manifest;
    /// Peer name: `planner`, `selector`, `controller`, `sim`.
    fn name(&self) -> &'static str {
        self.manifest().peer.name()
    }
    /// Topics this machine receives.
    fn subscriptions(&self) -> &'static [Topic] {
        self.manifest().subscribes
    }
    /// Topics this machine publishes.
    fn publications(&self) -> &'static [Topic] {
        self.manifest().publishes
    }
    /// Queryables this machine answers.
    fn services(&self) -> &'static [Service] {
        self.manifest().serves
    }
    /// Period of [`Event::Tick`], s; `None` for no timer.
    fn tick_period(&self) -> Option<f64> {
        self.manifest().tick_period
    }
    /// Whether the shell may drop a publication when a link is congested
    /// (its queue full: the link is cut or too slow) instead of blocking
    /// until it drains. Lockstep must not lose a step, so blocking is the
    /// default; on the wall clock a late message is worthless and a blocked
    /// peer would stop its own clock and watchdogs (the sim's protective
    /// stop) for as long as a cut link lasts.
    fn drop_when_congested(&self) -> bool {
        false
    }
    /// Handles one event; appends the actions to perform to `out`.
    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>);
    /// Called right after the actions of a `Tick` or of an `Event::Polled`
    /// were performed, with the shell's clock then (the planner measures its
    /// computation time, eq. 15, as the time from the tick until its horizon
    /// was out; on the wall clock it plans once its tick's polls are over).
    fn after_tick(&mut self, _now: f64, _out: &mut Vec<Action>) {}
}

/// A boxed machine is a machine (the in-process transports hold several
/// kinds in one list).
impl<M: Machine + ?Sized> Machine for Box<M> {
    fn manifest(&self) -> Manifest {
        (**self).manifest()
    }
    fn drop_when_congested(&self) -> bool {
        (**self).drop_when_congested()
    }
    fn handle(&mut self, now: f64, event: Event, out: &mut Vec<Action>) {
        (**self).handle(now, event, out)
    }
    fn after_tick(&mut self, now: f64, out: &mut Vec<Action>) {
        (**self).after_tick(now, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_map_to_distinct_keys_and_indices() {
        let k = Keys::default();
        let mut keys: Vec<String> = Topic::ALL.iter().map(|t| t.key_of(&k, "<peer>")).collect();
        for (i, t) in Topic::ALL.iter().enumerate() {
            assert_eq!(t.index(), i);
        }
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), Topic::ALL.len());
        let described: Vec<String> = k
            .describe(&crate::topology::Topology::silent())
            .into_iter()
            .map(|d| d.key)
            .collect();
        for key in keys {
            assert!(described.contains(&key), "{key} not in Keys::describe");
        }
    }

    #[test]
    fn messages_round_trip_through_their_topic() {
        let m = Msg::Clock(Clock { t: 1.5 });
        let b = m.encode().expect("encode");
        assert_eq!(Msg::decode(Topic::Clock, &b), Ok(m));
        assert!(Msg::decode(Topic::EeState, &b).is_err());
        assert_eq!(Msg::type_name(Topic::Torque), "TorqueCommand");
    }
}

/// The codec's fast path (with the checked one as its fallback) or the
/// checked one alone.
#[derive(Clone, Copy)]
enum CodecPath {
    Fast,
    Checked,
}

impl CodecPath {
    fn encode<M: crate::codec::Message>(self, m: &M) -> Result<Vec<u8>, crate::CodecError> {
        match self {
            CodecPath::Fast => crate::codec::encode(m),
            CodecPath::Checked => crate::codec::encode_checked(m),
        }
    }

    fn decode<M: crate::codec::Message>(self, bytes: &[u8]) -> Result<M, crate::CodecError> {
        match self {
            CodecPath::Fast => crate::codec::decode(bytes),
            CodecPath::Checked => crate::codec::decode_checked(bytes),
        }
    }
}
