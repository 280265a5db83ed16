//! Peer parameters: one typed file shared by the four peers, so their rates
//! (and hence the lockstep schedule) always agree. Every field has a
//! documented default; unknown fields are refused; [`Params::validate`]
//! names the bad field. [`machines`] builds the four peer machines from
//! them: the zenoh peers, the in-process runner and the virtual wall clock
//! all build them there.
//!
//! This crate is what a deployed peer links: no plotting, no transport;
//! TOML and JSON5 files only with the `files` feature (JSON always).

pub mod machines;

use std::path::{Path, PathBuf};

use dtp_interfaces::{Disturbance, Timing};
use dtp_planner::peer::ScheduledGoal;
use serde::{Deserialize, Serialize};

/// Why parameters were refused; the message names the file or the field.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ParamsError {
    #[error("--params {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("--params {path}: {msg}")]
    Parse { path: PathBuf, msg: String },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("robot.urdf {path}: {reason}")]
    Robot { path: String, reason: String },
}

fn invalid(field: impl Into<String>, reason: impl std::fmt::Display) -> ParamsError {
    ParamsError::Invalid {
        field: field.into(),
        reason: reason.to_string(),
    }
}

/// Which robot the controller and the sim load.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotSpec {
    /// URDF file; `null` (the default) is the shipped arm
    /// (`urdf/dtp_arm6.urdf`, embedded in the binary).
    pub urdf: Option<PathBuf>,
    /// Default `base_link`.
    pub base: String,
    /// Default `tool0`.
    pub tip: String,
}

impl Default for RobotSpec {
    fn default() -> Self {
        RobotSpec {
            urdf: None,
            base: dtp_robot::arm6::BASE_LINK.into(),
            tip: dtp_robot::arm6::TIP_LINK.into(),
        }
    }
}

impl RobotSpec {
    /// Whether this is the shipped arm (its home pose is the default `q0`).
    pub fn is_shipped_arm(&self) -> bool {
        self.urdf.is_none()
            && self.base == dtp_robot::arm6::BASE_LINK
            && self.tip == dtp_robot::arm6::TIP_LINK
    }

    /// The URDF text (the embedded one for the shipped arm).
    pub fn urdf_text(&self) -> Result<String, ParamsError> {
        match &self.urdf {
            None => Ok(dtp_robot::arm6::URDF.to_string()),
            Some(p) => std::fs::read_to_string(p).map_err(|e| ParamsError::Robot {
                path: p.display().to_string(),
                reason: e.to_string(),
            }),
        }
    }

    pub fn load(&self) -> Result<dtp_robot::RobotModel, ParamsError> {
        let text = self.urdf_text()?;
        dtp_robot::RobotModel::from_urdf_str(&text, &self.base, &self.tip).map_err(|e| {
            ParamsError::Robot {
                path: self
                    .urdf
                    .as_ref()
                    .map_or("(shipped arm)".into(), |p| p.display().to_string()),
                reason: e.to_string(),
            }
        })
    }
}

/// The safe-state rules of every peer (watchdogs, timeouts, the protective
/// stop); every field has a documented default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Safety {
    pub planner: dtp_planner::peer::PlannerSafety,
    pub selector: dtp_selector::peer::SelectorSafety,
    pub controller: dtp_controller::peer::ControllerSafety,
    pub sim: dtp_sim::peer::SimSafety,
}

impl Safety {
    /// The wall-clock watchdogs loosened for a shared, non-real-time host
    /// (a CI VM, a laptop); part of [`Params::shared_host`]. Such a host stalls one
    /// process now and then for tens of ms (a vCPU taken away, a preempted
    /// thread not migrated); with the defaults, which are for a real-time
    /// host next to people, each stall of the controller is a protective
    /// stop (no on-time command for 20 ms, or 10 of 100 late) and a motion
    /// may never complete. This rides through stalls up to about 50 ms:
    ///
    /// - sim: `torque_timeout` 60 ms (default 20), `max_late` 60 of 100 (10);
    /// - controller: `joint_state_timeout` and `reference_timeout` 100 ms (50);
    /// - selector: `ee_timeout` 100 ms (50);
    /// - planner: `ee_timeout` and `lock_timeout` 100 ms (50).
    ///
    /// Every watchdog still acts, later: a silent controller still brakes
    /// the arm to rest, now after 60 ms of the last torque held. The
    /// `command_deadline` (3 ms) stays: a command that answers a state more
    /// than 3 ms old is refused and the last one held. A stall's late
    /// answers, applied, are a delay in the loop, and the impedance on the
    /// shipped arm's light wrist goes unstable with a few ms of it (seen
    /// with 10 ms: joint-speed stops on the tool axis until the sim
    /// latched). Everything else is left as it is.
    pub fn shared_host(mut self) -> Safety {
        self.sim.torque_timeout = 0.06;
        self.sim.max_late = 60;
        self.controller.joint_state_timeout = 0.1;
        self.controller.reference_timeout = 0.1;
        self.selector.ee_timeout = 0.1;
        self.planner.ee_timeout = 0.1;
        self.planner.lock_timeout = 0.1;
        self
    }
}

/// Everything the peers are parameterised by.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    pub timing: Timing,
    pub planner: dtp_planner::PlannerConfig,
    /// Locking thresholds (`d_max` or `f_max`, `theta_max` or `tau_max`),
    /// resolved with `controller.stiffness` when the selector is built.
    pub selector: dtp_selector::SelectorParams,
    pub controller: dtp_controller::ControllerConfig,
    /// The controller peer's contact observer (generalised momentum, on the
    /// controller's model), whose tip-force estimate goes out on the EE
    /// state. `viscous_friction` empty = the simulator's default
    /// (`dtp_sim::DEFAULT_VISCOUS_FRICTION` on every joint): the friction the
    /// nominal model has; give zeros for none.
    pub observer: dtp_controller::ObserverConfig,
    /// Simulator settings; `q0` empty = the arm's home pose.
    pub sim: dtp_sim::SimConfig,
    pub robot: RobotSpec,
    /// Goals adopted by the planner at given times.
    pub goals: Vec<ScheduledGoal>,
    /// Disturbances the simulator applies (times on the active clock).
    pub disturbances: Vec<Disturbance>,
    /// Watchdogs and safe states.
    pub safety: Safety,
}

/// Rotational stiffness of [`Params::shared_host`], N·m/rad (Table I: 150).
pub const SHARED_HOST_ROT_STIFFNESS: f64 = 25.0;

impl Params {
    /// These parameters for a shared, non-real-time host (a CI VM, a
    /// laptop): `dtp up --shared-host`, and the wall-clock system tests
    /// whose subject is not the default timeouts. The watchdogs of
    /// [`Safety::shared_host`], and a rotational stiffness of
    /// [`SHARED_HOST_ROT_STIFFNESS`] on the three rotational axes: while a
    /// stall holds the sim's last torque for tens of ms, Table I's
    /// 150 N·m/rad on the shipped arm's light tool axis (2.6e-4 kg·m²) goes
    /// unstable (the joint-speed stop catches it, three of them latch the
    /// sim), as it does with the Python sim's slower loop
    /// (components/pysim/README.md). The translational impedance, and so
    /// the force on a person holding the arm, is unchanged.
    pub fn shared_host(mut self) -> Params {
        self.safety = self.safety.shared_host();
        self.controller.stiffness[3..].fill(SHARED_HOST_ROT_STIFFNESS);
        self
    }

    /// Reads a parameter file and validates it: TOML (`.toml`) or JSON5
    /// (anything else) with the `files` feature, JSON without it.
    pub fn load(path: &Path) -> Result<Self, ParamsError> {
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let p =
            Params::parse(&text, path.extension().is_some_and(|e| e == "toml")).map_err(|msg| {
                ParamsError::Parse {
                    path: path.to_path_buf(),
                    msg,
                }
            })?;
        p.validate()?;
        Ok(p)
    }

    #[cfg(feature = "files")]
    fn parse(text: &str, toml: bool) -> Result<Params, String> {
        if toml {
            toml::from_str(text).map_err(|e| e.to_string())
        } else {
            json5::from_str(text).map_err(|e| e.to_string())
        }
    }

    #[cfg(not(feature = "files"))]
    fn parse(text: &str, toml: bool) -> Result<Params, String> {
        if toml {
            return Err("TOML parameter files need dtp-params' `files` feature".into());
        }
        serde_json::from_str(text).map_err(|e| e.to_string())
    }

    /// Loads `path` or returns the defaults.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, ParamsError> {
        match path {
            Some(p) => Params::load(p),
            None => Ok(Params::default()),
        }
    }

    /// Checks the fields; the error names the bad one.
    pub fn validate(&self) -> Result<(), ParamsError> {
        self.timing
            .validate()
            .map_err(|e| invalid(e.field, e.reason))?;
        if (self.sim.dt - self.timing.dt).abs() > 1e-12 {
            return Err(invalid(
                "timing.dt",
                format!("{} differs from sim.dt {}", self.timing.dt, self.sim.dt),
            ));
        }
        self.planner.validate().map_err(|e| invalid("planner", e))?;
        self.controller
            .validate()
            .map_err(|e| invalid("controller", e))?;
        // Per-joint values need the robot's joint count.
        let obs = &self.observer;
        let dof = if obs.viscous_friction.is_empty() && obs.coulomb_friction.is_empty() {
            0
        } else {
            self.robot.load()?.dof()
        };
        obs.validate(dof).map_err(|e| invalid("observer", e))?;
        self.selector_config()?;
        let sf = &self.safety;
        sf.planner
            .validate()
            .map_err(|e| invalid("safety.planner", e))?;
        sf.selector
            .validate()
            .map_err(|e| invalid("safety.selector", e))?;
        sf.controller
            .validate()
            .map_err(|e| invalid("safety.controller", e))?;
        sf.sim.validate().map_err(|e| invalid("safety.sim", e))?;
        for (i, g) in self.goals.iter().enumerate() {
            if !g.t.is_finite() || g.target.iter().any(|v| !v.is_finite()) {
                return Err(invalid(
                    format!("goals[{i}]"),
                    "t and target must be finite",
                ));
            }
            if let Some(d) = g.duration {
                if !(d.is_finite() && d > 0.0) {
                    return Err(invalid(
                        format!("goals[{i}].duration"),
                        "must be a finite number > 0 (or null: as soon as the limits allow)",
                    ));
                }
            }
            if let Some(q) = g.orientation {
                let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                if !(n.is_finite() && (n - 1.0).abs() <= dtp_interfaces::codec::QUATERNION_NORM_TOL)
                {
                    return Err(invalid(
                        format!("goals[{i}].orientation"),
                        format!("must be a unit quaternion xyzw (norm {n})"),
                    ));
                }
            }
        }
        for (i, d) in self.disturbances.iter().enumerate() {
            dtp_interfaces::Message::check(d)
                .map_err(|e| invalid(format!("disturbances[{i}]"), e))?;
        }
        Ok(())
    }

    /// The selector's thresholds: `selector` with `f_max`/`tau_max` turned
    /// into `d_max`/`theta_max` by eq. (22) with `controller.stiffness`, so
    /// every peer and the in-process runner resolve them alike.
    pub fn selector_config(&self) -> Result<dtp_selector::SelectorConfig, ParamsError> {
        self.selector
            .resolve(&self.controller.stiffness)
            .map_err(|e| invalid("selector", e))
    }

    /// The controller's observer config for a robot with `dof` joints (the
    /// default viscous friction filled in).
    pub fn observer_config(&self, dof: usize) -> dtp_controller::ObserverConfig {
        let mut cfg = self.observer.clone();
        if cfg.viscous_friction.is_empty() {
            cfg.viscous_friction = vec![dtp_sim::DEFAULT_VISCOUS_FRICTION; dof];
        }
        cfg
    }

    /// The simulator config for the robot: `q0` defaults to the shipped
    /// arm's home pose.
    pub fn sim_config(&self, dof: usize) -> dtp_sim::SimConfig {
        let mut cfg = self.sim.clone();
        if cfg.q0.is_empty() && self.robot.is_shipped_arm() && dof == dtp_robot::arm6::HOME_Q.len()
        {
            cfg.q0 = dtp_robot::arm6::HOME_Q.to_vec();
        }
        cfg
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use dtp_interfaces::{Machine, TimeMode, Topic};

    /// The runtime drops as a machine's own echo every message on a topic
    /// it publishes (health: by the peer's name). That is right only while
    /// every topic but health has one publisher among the four machines,
    /// on either clock.
    #[test]
    fn every_topic_but_health_has_one_publisher() {
        let p = Params::default();
        for mode in [TimeMode::Sim, TimeMode::Wall] {
            let sim = dtp_sim::peer::SimPeerConfig {
                mode,
                ..Default::default()
            };
            let ms: Vec<Box<dyn Machine>> = vec![
                Box::new(machines::planner(&p, mode).unwrap()),
                Box::new(machines::selector(&p, mode).unwrap()),
                Box::new(machines::controller(&p, mode).unwrap()),
                Box::new(machines::sim(&p, sim).unwrap()),
            ];
            for t in Topic::ALL.into_iter().filter(|&t| t != Topic::Health) {
                let by: Vec<&str> = ms
                    .iter()
                    .filter(|m| m.publications().contains(&t))
                    .map(|m| m.name())
                    .collect();
                assert!(by.len() <= 1, "{mode:?}: {t:?} published by {by:?}");
            }
            let all: Vec<Topic> = ms.iter().flat_map(|m| m.publications()).copied().collect();
            assert!(
                all.contains(&Topic::Health) && all.len() >= 8,
                "{mode:?}: {all:?}"
            );
        }
    }

    /// The arm's planner refuses a target out of the arm's reach, naming
    /// the distance and the reach; a target within it is planned.
    #[test]
    fn the_arms_planner_refuses_targets_out_of_reach() {
        use dtp_interfaces::{Action, EeState, Event, Goal, Machine, Msg, Query, Reply};
        let p = Params::default();
        let reach = p.robot.load().unwrap().reach();
        let mut m = crate::machines::planner(&p, dtp_interfaces::TimeMode::Sim).unwrap();
        let mut out = Vec::new();
        m.handle(0.0, Event::Start, &mut out);
        let home = [-0.4956, -0.1333, 0.2603];
        let ee = EeState::at_rest(0.0, home);
        m.handle(0.0, Event::Message(Msg::EeState(ee)), &mut out);
        let mut ask = |target: [f64; 3], id| {
            let mut out = Vec::new();
            let goal = Goal {
                target,
                duration: Some(5.0),
                orientation: None,
            };
            let query = Query::SubmitGoal(Ok(goal));
            m.handle(0.0, Event::Query { id, query }, &mut out);
            out.into_iter()
                .find_map(|a| match a {
                    Action::Reply {
                        reply: Some(Reply::Goal(r)),
                        ..
                    } => Some(r),
                    _ => None,
                })
                .unwrap()
        };
        let far = ask([-0.4, -0.2, 3.3], 1);
        assert!(!far.accepted, "{far:?}");
        assert!(
            far.reason.starts_with("out of reach: the target is 3.1")
                && far.reason.contains(&format!("{:.3} m", reach.radius)),
            "{}",
            far.reason
        );
        let near = ask([home[0] + 0.1, home[1], home[2]], 2);
        assert!(near.accepted, "{near:?}");
    }

    #[test]
    fn defaults_are_valid_and_round_trip() {
        let p = Params::default();
        p.validate().unwrap();
        let text = serde_json::to_string(&p).unwrap();
        let back: Params = json5::from_str(&text).unwrap();
        assert_eq!(back, p);
        assert!(p.robot.load().is_ok(), "the embedded arm loads");
    }

    /// F_max (and tau_max) resolve with the controller's stiffness (eq. 22),
    /// here and wherever the machines are built.
    #[test]
    fn forces_resolve_to_thresholds_with_the_controller_stiffness() {
        let p: Params = json5::from_str(
            "{selector: {f_max: 30, tau_max: 6}, controller: {stiffness: [600, 600, 600, 60, 60, 60]}}",
        )
        .unwrap();
        p.validate().unwrap();
        let c = p.selector_config().unwrap();
        assert!((c.d_max - 0.05).abs() < 1e-15 && (c.theta_max - 0.1).abs() < 1e-15);
        let m = crate::machines::selector(&p, dtp_interfaces::TimeMode::Sim).unwrap();
        assert_eq!(m.core().config(), &c);
        // A time-optimal goal (duration null) is a valid goal.
        let p: Params =
            json5::from_str("{goals: [{t: 0, target: [0.1, 0, 0], duration: null}]}").unwrap();
        p.validate().unwrap();
    }

    fn field(e: ParamsError) -> String {
        match e {
            ParamsError::Invalid { field, .. } => field,
            other => panic!("not a field error: {other}"),
        }
    }

    #[test]
    fn unknown_and_bad_fields_are_named() {
        let e = json5::from_str::<Params>("{timing: {dt: 0.001, selectr_hz: 3}}").unwrap_err();
        assert!(e.to_string().contains("selectr_hz"), "{e}");
        let p: Params = json5::from_str("{timing: {selector_hz: -1}}").unwrap();
        assert_eq!(field(p.validate().unwrap_err()), "timing.selector_hz");
        let p: Params = toml::from_str("[timing]\ndt = 0.002\n").unwrap();
        assert_eq!(field(p.validate().unwrap_err()), "timing.dt");
        let p: Params =
            json5::from_str("{goals: [{t: 0, target: [0.4, 0, 0.5], duration: 0}]}").unwrap();
        assert_eq!(field(p.validate().unwrap_err()), "goals[0].duration");
        let p: Params =
            json5::from_str("{goals: [{t: 0, target: [0.4, 0, 0.5], orientation: [0, 0, 0, 2]}]}")
                .unwrap();
        assert_eq!(field(p.validate().unwrap_err()), "goals[0].orientation");
        let p: Params = json5::from_str("{selector: {d_max: 0.05, f_max: 45}}").unwrap();
        let e = p.validate().unwrap_err();
        assert_eq!(e.to_string(), "selector: d_max and f_max are both given: give one (the other follows from the controller's stiffness, eq. 22)");
        let p: Params = json5::from_str("{robot: {urdf: '/nonexistent.urdf'}}").unwrap();
        let e = p.robot.load().unwrap_err().to_string();
        assert!(e.starts_with("robot.urdf /nonexistent.urdf"), "{e}");
    }
}
