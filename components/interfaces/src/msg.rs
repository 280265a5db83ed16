//! Message payloads. Times are seconds on the active clock (wall clock in
//! real-time mode, the simulator's clock in simulated-time mode). Positions are
//! metres in the robot base frame; a Cartesian state vector is ordered as in the
//! paper: `[X, Ẋ, Ẍ, Y, Ẏ, Ÿ, Z, Ż, Z̈]`.

use serde::{Deserialize, Serialize};

/// Length of a Cartesian state `[X, Ẋ, Ẍ, Y, Ẏ, Ÿ, Z, Ż, Z̈]`.
pub const STATE_DIM: usize = 9;

/// Cartesian state in the paper's order.
pub type CartState = [f64; STATE_DIM];

/// A joint vector (`q`, `qd`, `tau` of the 1 kHz messages): a `Vec` whose
/// first 8 entries live inline, so decoding, cloning or building one for an
/// arm of up to 8 joints allocates nothing (a longer one moves to the heap).
/// Derefs to `[f64]`; `vec.into()` and `JointVec::from_slice` build one.
pub type JointVec = smallvec::SmallVec<[f64; 8]>;

/// Reading a `Vec` field with room reserved first: a JSON array gives
/// serde no length, so a plain `Vec` grows 4 → 8 → 16 elements, one
/// allocation each. A horizon's samples reserve 16 (N = 11 gives 12).
/// Writing is unchanged.
mod reserve {
    use std::marker::PhantomData;

    use serde::de::{Deserialize, Deserializer, SeqAccess, Visitor};

    /// A horizon's samples (times, states).
    pub fn samples<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
        d: D,
    ) -> Result<Vec<T>, D::Error> {
        d.deserialize_seq(Reserved::<T>(16, PhantomData))
    }

    struct Reserved<T>(usize, PhantomData<T>);

    impl<'de, T: Deserialize<'de>> Visitor<'de> for Reserved<T> {
        type Value = Vec<T>;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an array")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<T>, A::Error> {
            // A length the source knows (a parsed value) is trusted up to a
            // bound, as serde's own `Vec` does.
            let hint = seq.size_hint().unwrap_or(0).min(4096);
            let mut v = Vec::with_capacity(hint.max(self.0));
            while let Some(x) = seq.next_element()? {
                v.push(x);
            }
            Ok(v)
        }
    }
}

/// Kind of horizon the planner publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HorizonKind {
    /// An optimal predictive horizon (a solution of the QP, eq. 10).
    #[default]
    Plan,
    /// Hold the given position: the planner found no solution while locked
    /// (Sec. IV-B, case 2) and waits for a new target.
    Hold,
}

/// One predictive horizon `k` (Sec. IV-A): times `t_{k,0..N}` and states
/// `x_{k,0..N}`. Published by the planner, consumed by the selector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Horizon {
    /// Increasing id of the horizon (k); unique per planner run.
    pub id: u64,
    /// Id of the goal this horizon drives to.
    pub goal_id: u64,
    pub kind: HorizonKind,
    /// `t_{k,0} < t_{k,1} < … < t_{k,N}`, N+1 values.
    #[serde(deserialize_with = "reserve::samples")]
    pub t: Vec<f64>,
    /// `x_{k,i}`, N+1 states.
    #[serde(deserialize_with = "reserve::samples")]
    pub x: Vec<CartState>,
    /// The orientation plan, when the goal has an orientation (absent
    /// otherwise: the selector then holds the orientation it has).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation: Option<RotationPlan>,
}

/// The orientation part of a horizon: the rotation from the goal's start
/// orientation `q_0` as a rotation vector φ (base frame), planned as three
/// more decoupled triple-integrator axes on the horizon's times:
/// `q(t_{k,i}) = exp(φ_{k,i}) ⊗ q_0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotationPlan {
    /// `q_0`, the orientation the rotation vectors are relative to (the
    /// orientation measured when the goal was accepted), xyzw, base frame.
    pub origin_xyzw: [f64; 4],
    /// `[φx, φ̇x, φ̈x, φy, φ̇y, φ̈y, φz, φ̇z, φ̈z]` at each `t_{k,i}` (rad, rad/s,
    /// rad/s²); as many as `t`.
    #[serde(deserialize_with = "reserve::samples")]
    pub x: Vec<CartState>,
}

/// Reference fed to the controller by the selector at each tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    pub t: f64,
    /// Id of the horizon the reference was interpolated from (0 before the first).
    pub horizon_id: u64,
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    pub acceleration: [f64; 3],
    /// Orientation reference: the planned orientation, or, while no horizon
    /// carries a rotation, the one held (initially the measured one).
    pub quaternion_xyzw: [f64; 4],
    /// Angular velocity of the orientation reference, base frame, rad/s.
    pub angular_velocity: [f64; 3],
    /// Angular acceleration of the orientation reference, base frame, rad/s².
    pub angular_acceleration: [f64; 3],
    /// Locking condition (eq. 13, or the orientation error reaching
    /// `theta_max`) active at this tick.
    pub locked: bool,
    /// Locked time accumulated on `horizon_id` (t_cum of eq. 14).
    pub t_cum: f64,
}

impl Reference {
    /// Hold the measured pose: the reference is the measured position and
    /// orientation at rest (what the controller tracks before the selector
    /// speaks, and what the selector outputs before the first horizon).
    pub fn holding(ee: &EeState) -> Reference {
        Reference {
            t: ee.t,
            horizon_id: 0,
            position: ee.position,
            velocity: [0.0; 3],
            acceleration: [0.0; 3],
            quaternion_xyzw: ee.quaternion_xyzw,
            angular_velocity: [0.0; 3],
            angular_acceleration: [0.0; 3],
            locked: false,
            t_cum: 0.0,
        }
    }
}

/// Locking report of the selector, consumed by the planner (Sec. IV-B).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct LockState {
    pub t: f64,
    /// The horizon whose locked time is `t_cum`.
    pub horizon_id: u64,
    pub locked: bool,
    pub t_cum: f64,
}

/// Measured end-effector state (controller → selector, planner).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EeState {
    pub t: f64,
    pub position: [f64; 3],
    pub velocity: [f64; 3],
    pub acceleration: [f64; 3],
    pub quaternion_xyzw: [f64; 4],
    /// Angular velocity, base frame, rad/s.
    pub angular_velocity: [f64; 3],
    /// Angular acceleration estimate, base frame, rad/s².
    pub angular_acceleration: [f64; 3],
    /// External force on the tip estimated by the controller's momentum
    /// observer from joint torques (not a force sensor), base frame, N;
    /// absent when no observer runs (the point-mass plant, older peers).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimated_force: Option<[f64; 3]>,
}

impl EeState {
    /// At rest at `position`, in the base frame's orientation, at time `t`
    /// (no force estimate).
    pub fn at_rest(t: f64, position: [f64; 3]) -> EeState {
        EeState {
            t,
            position,
            velocity: [0.0; 3],
            acceleration: [0.0; 3],
            quaternion_xyzw: [0.0, 0.0, 0.0, 1.0],
            angular_velocity: [0.0; 3],
            angular_acceleration: [0.0; 3],
            estimated_force: None,
        }
    }

    /// The Cartesian state `[X, Ẋ, Ẍ, Y, Ẏ, Ÿ, Z, Ż, Z̈]`.
    pub fn cart_state(&self) -> CartState {
        let mut x = [0.0; STATE_DIM];
        for ax in 0..3 {
            x[3 * ax] = self.position[ax];
            x[3 * ax + 1] = self.velocity[ax];
            x[3 * ax + 2] = self.acceleration[ax];
        }
        x
    }
}

/// A point-to-point goal: reach `target` (position, at rest) `duration`
/// seconds after the goal is accepted, or, without a duration, as soon as
/// the planner's limits allow; with an `orientation`, reach that too, at
/// the same time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    pub target: [f64; 3],
    /// Time to reach the target after acceptance, s; `None` (null or absent):
    /// the shortest the limits allow (the planner's reply says which).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration: Option<f64>,
    /// Orientation to reach, xyzw, base frame; `None`: keep the orientation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<[f64; 4]>,
}

impl Goal {
    /// A position goal with a duration (no orientation).
    pub fn at(target: [f64; 3], duration: f64) -> Goal {
        Goal {
            target,
            duration: Some(duration),
            orientation: None,
        }
    }
}

/// Joint state of the arm (simulator → controller), with the interaction
/// force the simulator applies on the tip through active disturbances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointState {
    pub t: f64,
    /// Step counter of the simulator; a torque command answers one `seq`.
    pub seq: u64,
    pub q: JointVec,
    pub qd: JointVec,
    /// Torque applied during the last step (after saturation).
    pub tau: JointVec,
    /// Force the environment (holder, pusher) applies on the tip, base frame, N.
    pub interaction_force: [f64; 3],
    /// Moment the environment applies on the tip (about the tip origin),
    /// base frame, N·m.
    pub interaction_torque: [f64; 3],
}

/// Joint torque command (controller → simulator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueCommand {
    pub t: f64,
    /// The `JointState::seq` this command was computed from.
    pub seq: u64,
    pub tau: JointVec,
}

/// What a disturbance does to the tip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum DisturbanceKind {
    /// A stiff spring-damper anchoring the tip where it is at `t_start`
    /// (a person holding the arm); released at `t_end`. With `rot_stiffness`
    /// / `rot_damping` (N·m/rad, N·m·s/rad; absent or null = 0) it anchors
    /// the tip's orientation too.
    Hold {
        stiffness: f64,
        damping: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        rot_stiffness: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        rot_damping: Option<f64>,
    },
    /// A force on the tip, base frame, ramped linearly from zero over `ramp`
    /// seconds (0 = a step), then held until `t_end`.
    Push { force: [f64; 3], ramp: f64 },
}

impl DisturbanceKind {
    /// A hold of the position only.
    pub const fn hold(stiffness: f64, damping: f64) -> DisturbanceKind {
        DisturbanceKind::Hold {
            stiffness,
            damping,
            rot_stiffness: None,
            rot_damping: None,
        }
    }
}

/// A scripted disturbance active on `[t_start, t_end)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Disturbance {
    pub t_start: f64,
    pub t_end: f64,
    pub kind: DisturbanceKind,
}

/// Simulated clock tick (simulator → everyone, in simulated-time mode).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Clock {
    pub t: f64,
}

/// Answer to a query on the goal key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalReply {
    /// True when the planner adopted the goal.
    pub accepted: bool,
    /// Id of the accepted (or, for a query without payload, the active) goal;
    /// 0 when rejected or when there is none.
    pub goal_id: u64,
    /// Why the goal was rejected (unreachable in time, outside the workspace,
    /// malformed); empty when accepted.
    pub reason: String,
    /// The goal the reply is about (`None` when there is none or the request
    /// could not be decoded).
    pub goal: Option<Goal>,
}

/// Outcome of one MPC instant, as reported on `planner_status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// The planner had nothing to plan for (before the first goal). In
    /// lockstep one status per MPC instant is published, so the selector
    /// knows there is no horizon to wait for.
    NoGoal,
    /// An MPC instant a (re)started planner was not there for.
    Missed,
    /// No goal, or the goal is finished or held: waiting for new targets.
    Idle,
    /// A new horizon was computed.
    Solved,
    /// No solution while unlocked: the last horizon is kept.
    InfeasibleKept,
    /// No solution while locked: a hold horizon was published.
    InfeasibleHold,
    /// The remaining horizon is shorter than `min_horizon` (stop rule).
    Finishing,
    /// Not planned: the EE or lock state was stale (wall clock); the last
    /// horizon stays in force.
    Skipped,
}

impl RunStatus {
    /// Every status, in wire spelling.
    pub const NAMES: [&'static str; 8] = [
        "no_goal",
        "missed",
        "idle",
        "solved",
        "infeasible_kept",
        "infeasible_hold",
        "finishing",
        "skipped",
    ];

    /// Whether a QP was solved (successfully or not) in this run.
    pub fn solved_a_qp(self) -> bool {
        matches!(
            self,
            RunStatus::Solved | RunStatus::InfeasibleKept | RunStatus::InfeasibleHold
        )
    }

    /// Whether this is an MPC run at all (not `no_goal`/`missed`/`skipped`).
    pub fn is_run(self) -> bool {
        !matches!(
            self,
            RunStatus::NoGoal | RunStatus::Missed | RunStatus::Skipped
        )
    }
}

/// One report per MPC run, for observers and `dtp up`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerStatus {
    /// Active-clock time the run was sampled at.
    pub t: f64,
    pub goal_id: u64,
    /// Id of the horizon published by this run, 0 if none.
    pub horizon_id: u64,
    /// Outcome of the run.
    pub status: RunStatus,
    /// Whether the run saw the locking condition (case 2 of Sec. IV-B).
    pub locked: bool,
    /// Computation time the run assumed, t_ct of eq. (15), s.
    pub estimated_ct: f64,
    /// Measured computation time of the run on the active clock, s.
    pub computation_time: f64,
    /// Locked time t_cum the run used (eqs. 16-17), s.
    pub t_cum_used: f64,
}

/// The goal the planner is driving to, kept by the selector for a planner
/// that restarts (it resumes the goal with the same final time).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActiveGoal {
    pub goal_id: u64,
    /// The goal, its duration the one chosen (always present).
    pub goal: Goal,
    /// Active-clock time the goal was accepted; it is due at
    /// `t_accepted + goal.duration`.
    pub t_accepted: f64,
}

/// What a peer is doing, as its health reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PeerState {
    /// Working normally.
    #[default]
    Ok,
    /// In a safe state while an input is missing or refused: the controller
    /// holds the measured pose, the selector holds the reference, the
    /// planner skips runs.
    Holding,
    /// Protective stop: the sim (the arm's driver) has braked the arm to rest
    /// and holds its joints.
    Stopped,
}

/// Why a peer left `ok` (or counted a fault).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// Sim: no valid torque command for `torque_timeout`.
    TorqueTimeout,
    /// Sim: torque commands keep arriving late (deadline monitor).
    DeadlineMissed,
    /// Controller: started or restarted; holding until a usable reference.
    Startup,
    /// Controller: no reference for `reference_timeout`.
    ReferenceStale,
    /// Controller: the reference is farther than `max_reference_offset` from
    /// the measured pose.
    ReferenceFar,
    /// Controller: no joint state for `joint_state_timeout`.
    JointStateStale,
    /// Selector, planner: no EE state for `ee_timeout`.
    EeStale,
    /// Planner: no lock state for `lock_timeout`.
    LockStale,
    /// Selector: no planner status for `planner_timeout` (it keeps
    /// following the last horizon).
    PlannerSilent,
    /// Controller, selector: the sim reports a protective stop; they hold
    /// until it is back.
    ArmStopped,
    /// Sim: a joint moved faster than its URDF velocity limit (times
    /// `speed_limit_scale`): a loop gone unstable (a link too slow for the
    /// impedance loop), so a protective stop.
    JointSpeed,
    /// Sim: `latch_after` joint-speed stops within `latch_window` (an
    /// unstable loop); it stays stopped until its commands pause for
    /// `latch_silence` and begin again.
    Latched,
}

impl FaultKind {
    pub const NAMES: [&'static str; 12] = [
        "torque_timeout",
        "deadline_missed",
        "startup",
        "reference_stale",
        "reference_far",
        "joint_state_stale",
        "ee_stale",
        "lock_stale",
        "planner_silent",
        "arm_stopped",
        "joint_speed",
        "latched",
    ];
}

/// The last fault a peer saw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    pub kind: FaultKind,
    /// When it started, active clock, s.
    pub t: f64,
    /// What happened, for people.
    pub detail: String,
}

/// Messages a peer dropped, by reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Drops {
    /// Did not decode (bad JSON, schema version, size, type, non-finite).
    pub malformed: u64,
    /// Lockstep: a time or `seq` that cannot belong to the current step
    /// (ahead of the clock, behind the window, off the schedule's grid).
    pub out_of_step: u64,
    /// Older than what the peer already has. (A copy of a message already
    /// taken — a re-send, a duplicate delivery — is no drop: nothing is lost.)
    pub out_of_order: u64,
    /// Well formed but refused (a reference too far away, a torque of the
    /// wrong size, a horizon for another goal, a stale input).
    pub refused: u64,
}

impl Drops {
    pub fn total(&self) -> u64 {
        self.malformed + self.out_of_step + self.out_of_order + self.refused
    }
}

/// A peer's health (`…/health/<peer>`), published at a low rate and on every
/// change of state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Health {
    /// Active-clock time of the report (in lockstep: the newest simulated
    /// time the peer has seen), s.
    pub t: f64,
    /// `planner`, `selector`, `controller` or `sim`.
    pub peer: String,
    pub state: PeerState,
    /// The fault that holds it in `state` (or the last one, once ok again);
    /// absent (or null) before the first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_fault: Option<Fault>,
    /// Faults entered since start.
    pub faults: u64,
    pub dropped: Drops,
    /// Sim: torque commands that answered after their step was due.
    pub deadlines_missed: u64,
}
